"""Synthetic rebar crossings for perception's tests: camera-sampled cylinder surfaces.

A pinhole-like sampler: points drawn uniformly on each bar's surface, kept where the
surface faces the camera at the origin and no other bar hides them. Small, seeded and
independent of the scene simulator, so the core is tested on geometry we fully control.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest


@dataclass(frozen=True)
class SyntheticScene:
    """Points `(N, 3)`, true node centers `(K, 3)` in the paper's order, bar diameter (m)."""

    points: np.ndarray
    centers: np.ndarray
    diameter: float


def bar_surface(start, end, radius, rng, density, camera=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Points on the camera-facing side of a cylinder from `start` to `end` (metres).

    Like a depth camera's pixels, the points fall evenly across the bar's silhouette:
    uniform along the bar and across it (perpendicular to the view), on the front surface.
    """
    start, end, camera = (np.asarray(v, float) for v in (start, end, camera))
    length = np.linalg.norm(end - start)
    u = (end - start) / length
    view = (start + end) / 2 - camera
    view -= (view @ u) * u
    view /= np.linalg.norm(view)
    across = np.cross(u, view)
    n = int(density * 2 * radius * length)
    along, lateral = rng.uniform(0, length, n), rng.uniform(-radius, radius, n)
    depth = -np.sqrt(radius**2 - lateral**2)
    return start + along[:, None] * u + lateral[:, None] * across + depth[:, None] * view


def hidden_by_bars(points, bars, camera=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Mask of points whose ray from the camera passes through a bar before reaching them."""
    camera = np.asarray(camera, float)
    hidden = np.zeros(len(points), dtype=bool)
    ray = points - camera
    for start, end, radius in bars:
        start, end = np.asarray(start, float), np.asarray(end, float)
        u = (end - start) / np.linalg.norm(end - start)
        w0 = camera - start
        rr, ru = np.einsum("ij,ij->i", ray, ray), ray @ u
        s = (ru * (w0 @ u) - ray @ w0) / np.maximum(rr - ru**2, 1e-12)
        s = np.clip(s, 0.0, 0.98)
        closest = camera + s[:, None] * ray - start
        perpendicular = closest - (closest @ u)[:, None] * u
        hidden |= (np.linalg.norm(perpendicular, axis=1) < 0.98 * radius) & (s < 0.97)
    return hidden


def grid_scene(
    rows: int = 2,
    columns: int = 2,
    spacing: float = 0.2,
    diameter: float = 0.016,
    depth: float = 1.0,
    noise: float = 0.0,
    seed: int = 0,
    density: float = 3e5,
    overhang: float = 0.1,
) -> SyntheticScene:
    """A vertical mesh at `depth` along +y: horizontal bars in front of vertical ones."""
    rng = np.random.default_rng(seed)
    r = diameter / 2
    xs = (np.arange(columns) - (columns - 1) / 2) * spacing
    zs = (np.arange(rows) - (rows - 1) / 2) * spacing
    bars = [((xs[0] - overhang, depth, z), (xs[-1] + overhang, depth, z), r) for z in zs]
    bars += [
        ((x, depth + 2 * r, zs[0] - overhang), (x, depth + 2 * r, zs[-1] + overhang), r) for x in xs
    ]
    points = np.concatenate([bar_surface(s, e, radius, rng, density) for s, e, radius in bars])
    points = points[~hidden_by_bars(points, bars)]
    points = points + noise * rng.standard_normal(points.shape)
    centers = np.array([(x, depth + r, z) for z in zs for x in xs])  # bottom row first
    return SyntheticScene(points, centers, diameter)


def skewed_crossing(
    angle_deg: float,
    gap: float = 0.0,
    diameter: float = 0.016,
    depth: float = 1.0,
    seed: int = 0,
    density: float = 3e5,
) -> SyntheticScene:
    """One crossing at `depth` along +y: a horizontal front bar and a back bar leaning
    `angle_deg` from it in the mesh plane, their surfaces `gap` metres apart."""
    rng = np.random.default_rng(seed)
    r = diameter / 2
    lean = np.array([np.cos(np.radians(angle_deg)), 0.0, np.sin(np.radians(angle_deg))])
    front, along = np.array([0.0, depth, 0.0]), np.array([0.2, 0.0, 0.0])
    back = front + np.array([0.0, 2 * r + gap, 0.0])
    bars = [
        (tuple(front - along), tuple(front + along), r),
        (tuple(back - 0.2 * lean), tuple(back + 0.2 * lean), r),
    ]
    points = np.concatenate([bar_surface(s, e, radius, rng, density) for s, e, radius in bars])
    points = points[~hidden_by_bars(points, bars)]
    return SyntheticScene(points, ((front + back) / 2)[None], diameter)


def plane_patch(center, normal, size, rng, spacing=0.003) -> np.ndarray:
    """Points on a square patch (side `size` m) about `center` with `normal`."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    n = int((size / spacing) ** 2)
    a, b = rng.uniform(-size / 2, size / 2, (2, n))
    return np.asarray(center, float) + a[:, None] * u + b[:, None] * v


@pytest.fixture
def make_grid():
    """The `grid_scene` factory."""
    return grid_scene


@pytest.fixture
def make_skewed():
    """The `skewed_crossing` factory."""
    return skewed_crossing


@pytest.fixture
def make_plane():
    """The `plane_patch` factory."""
    return plane_patch


@pytest.fixture
def make_bar():
    """The `bar_surface` factory."""
    return bar_surface


@pytest.fixture
def hide_by_bars():
    """The `hidden_by_bars` mask function."""
    return hidden_by_bars
