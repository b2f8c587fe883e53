"""A node short of one arm: hidden behind a nearer surface (partial) or ending (no node)."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception.occlusion import RayIndex
from rebartie.perception.pipeline import perceive

DEPTH = 1.0  # the crossing's front bar, metres along +y from the camera at the origin
RADIUS = 0.008
PLATE_Y = DEPTH - 0.06  # a formwork lip's face, 6 cm in front of the mesh
PLATE = ((-0.05, 0.05), (0.011, 0.25))  # its x and z extent (m): over the upper arm


def _plate_points(rng, spacing=0.002) -> np.ndarray:
    """The lip's camera-facing face: a flat rectangle at PLATE_Y."""
    (x0, x1), (z0, z1) = PLATE
    n = int((x1 - x0) * (z1 - z0) / spacing**2)
    return np.column_stack([rng.uniform(x0, x1, n), np.full(n, PLATE_Y), rng.uniform(z0, z1, n)])


def _behind_plate(points: np.ndarray) -> np.ndarray:
    """Mask of points whose ray from the origin crosses the plate before reaching them."""
    scale = PLATE_Y / points[:, 1]
    x, z = points[:, 0] * scale, points[:, 2] * scale
    (x0, x1), (z0, z1) = PLATE
    return (scale < 1.0) & (x > x0) & (x < x1) & (z > z0) & (z < z1)


def _crossing(make_bar, hide, vertical_top: float, seed: int = 3):
    """Points `(N, 3)` of a horizontal front bar and a vertical back bar reaching up to
    `vertical_top` (m), sampled from the origin; and the true center `(3,)`."""
    rng = np.random.default_rng(seed)
    back = DEPTH + 2 * RADIUS
    bars = [
        ((-0.2, DEPTH, 0.0), (0.2, DEPTH, 0.0), RADIUS),
        ((0.0, back, -0.2), (0.0, back, vertical_top), RADIUS),
    ]
    points = np.concatenate([make_bar(s, e, r, rng, 3e5) for s, e, r in bars])
    return points[~hide(points, bars)], np.array([0.0, DEPTH + RADIUS, 0.0])


def test_an_arm_hidden_behind_a_lip_gives_a_partial_node(make_bar, hide_by_bars):
    bars, center = _crossing(make_bar, hide_by_bars, vertical_top=0.2)
    lip = _plate_points(np.random.default_rng(4))
    points = np.concatenate([bars[~_behind_plate(bars)], lip])
    result = perceive(points)
    near = [n for n in result.nodes if np.linalg.norm(n.center - center) < 0.005]
    assert len(near) == 1
    assert "partial" in near[0].flags


def test_a_bar_ending_at_the_crossing_gives_no_node(make_bar, hide_by_bars):
    # the same three arms with nothing in front of the fourth: a T, nothing to tie
    points, center = _crossing(make_bar, hide_by_bars, vertical_top=0.012)
    result = perceive(points)
    assert all(np.linalg.norm(n.center - center) > 0.02 for n in result.nodes)


@pytest.mark.parametrize(("range_m", "blocked"), [(1.0, True), (0.9, False)])
def test_rays_are_blocked_only_by_nearer_returns(range_m, blocked):
    wall = np.column_stack([np.linspace(-0.01, 0.01, 21), np.full(21, 0.95), np.zeros(21)])
    rays = RayIndex(wall)
    position = np.array([[0.0, range_m, 0.0]])
    assert rays.blocked(position, clearance_m=0.02, angle=0.002)[0] == blocked
