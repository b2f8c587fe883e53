"""Node centers measured across the camera's view: a crossing seen at a slant."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception import perceive
from rebartie.perception.crossing import fit_crossing

RADIUS = 0.008


def _ray_hits(
    rays: np.ndarray, axis_point: np.ndarray, direction: np.ndarray, radius: float = RADIUS
) -> np.ndarray:
    """Distance `(R,)` along unit rays `(R, 3)` from the origin to a cylinder, inf on a miss."""
    w = rays - np.outer(rays @ direction, direction)
    m = -axis_point - (-axis_point @ direction) * direction
    a, b, c = (w * w).sum(1), 2 * w @ m, m @ m - radius**2
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where((disc > 0) & (t > 0), t, np.inf)


def _slanted_crossing(view_deg: float, noise_m: float, seed: int = 0):
    """Points a camera at the origin sees of two touching 16 mm bars crossing square 0.8 m
    away, the mesh normal `view_deg` off the ray (tilted about bar 1); the contact point
    and the normal (away from the camera)."""
    node = np.array([0.0, 0.0, 0.8])
    tilt = np.radians(view_deg)
    normal = np.array([0.0, np.sin(tilt), np.cos(tilt)])
    u1 = np.array([1.0, 0.0, 0.0])
    u2 = np.cross(normal, u1)
    yaw, pitch = np.meshgrid(np.arange(-0.06, 0.06, 0.0012), np.arange(-0.06, 0.06, 0.0012))
    rays = np.column_stack([yaw.ravel(), pitch.ravel(), np.ones(yaw.size)])
    rays /= np.linalg.norm(rays, axis=1)[:, None]
    hits = np.minimum(
        _ray_hits(rays, node - RADIUS * normal, u1), _ray_hits(rays, node + RADIUS * normal, u2)
    )
    seen = np.isfinite(hits)
    rng = np.random.default_rng(seed)
    ranges = hits[seen] + noise_m * rng.standard_normal(seen.sum())
    return rays[seen] * ranges[:, None], node, normal


@pytest.mark.parametrize(("view_deg", "noise_m"), [(50.0, 0.0005), (65.0, 0.0005), (60.0, 0.002)])
def test_a_slanted_crossing_is_centred_across_the_view(view_deg, noise_m):
    points, node, normal = _slanted_crossing(view_deg, noise_m)
    guess = node + np.array([0.004, -0.003, 0.002])
    fit = fit_crossing(points, guess, 2 * RADIUS, away=normal, noise_m=noise_m, camera=np.zeros(3))
    centred = fit.view_center
    assert np.linalg.norm(centred - node) < 0.5 * np.linalg.norm(fit.center - node)
    assert np.linalg.norm(centred - node) < 0.002


def test_a_crossing_seen_square_keeps_its_center():
    points, node, normal = _slanted_crossing(0.0, 0.0005)
    fit = fit_crossing(points, node + 0.003, 2 * RADIUS, normal, noise_m=0.0005, camera=np.zeros(3))
    centred = fit.view_center
    assert np.linalg.norm(centred - node) < 0.001
    assert np.linalg.norm(centred - fit.center) < 0.001


@pytest.mark.parametrize("seed", [0, 1])
def test_perception_centres_a_noisy_crossing_seen_at_a_slant(seed):
    # 2 mm noise on 16 mm bars 50 degrees off the view: held to their silhouette, the
    # sections along the normal put the node 2.2-3.5 mm toward the camera
    points, node, _ = _slanted_crossing(50.0, 0.002, seed)
    nodes = perceive(points).nodes
    assert len(nodes) == 1
    assert np.linalg.norm(nodes[0].center - node) < 0.0015


def _stirrup_beside_two_bars(noise_m: float, seed: int):
    """A 14 mm stirrup in front of a 28 mm bar 1.5 m away, a second 28 mm bar 45 mm beside
    the first (a cage's corner), noise along the rays; the contact point and normal."""
    node, normal = np.array([0.0, 0.0, 1.5]), np.array([0.0, 0.0, 1.0])
    along_x, along_y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    grid = np.arange(-0.1, 0.1, 0.0008)
    yaw, pitch = np.meshgrid(grid, grid)
    rays = np.column_stack([yaw.ravel(), pitch.ravel(), np.ones(yaw.size)])
    rays /= np.linalg.norm(rays, axis=1)[:, None]
    beside = np.array([0.0, 0.045, 0.0])
    hits = np.minimum.reduce([
        _ray_hits(rays, node - 0.007 * normal, along_y, 0.007),
        _ray_hits(rays, node + 0.014 * normal, along_x, 0.014),
        _ray_hits(rays, node + 0.014 * normal + beside, along_x, 0.014),
    ])  # fmt: skip
    seen = np.isfinite(hits)
    ranges = hits[seen] + noise_m * np.random.default_rng(seed).standard_normal(seen.sum())
    return rays[seen] * ranges[:, None], node, normal


@pytest.mark.parametrize("seed", [0, 1])
def test_bars_are_told_apart_by_their_in_plane_offsets(seed):
    # 8 mm depth noise: a tube of 3 sigma across the bars took in the bar beside (centers
    # 19-20 mm off); the in-plane offsets see a third of it
    points, node, normal = _stirrup_beside_two_bars(0.008, seed)
    guess = node + np.array([0.003, -0.004, -0.01])
    camera = np.zeros(3)
    wide = fit_crossing(points, guess, 0.028, normal, noise_m=0.008, camera=camera)
    narrow = fit_crossing(
        points, guess, 0.028, normal, noise_m=0.008, camera=camera, lateral_noise_m=0.0028
    )
    assert np.linalg.norm(wide.view_center - node) > 0.01
    assert np.linalg.norm(narrow.view_center - node) < 0.003
