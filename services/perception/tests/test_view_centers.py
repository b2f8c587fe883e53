"""Node centers measured across the camera's view: a crossing seen at a slant."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rebartie.perception import PerceptionParams, perceive
from rebartie.perception.crossing import fit_crossing
from rebartie.perception.nodes import CheckedNode, NodeCandidate
from rebartie.perception.view_centers import centered_in_view

RADIUS = 0.008


def _ray_hits(rays: np.ndarray, axis_point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Distance `(R,)` along unit rays `(R, 3)` from the origin to a cylinder, inf on a miss."""
    w = rays - np.outer(rays @ direction, direction)
    m = -axis_point - (-axis_point @ direction) * direction
    a, b, c = (w * w).sum(1), 2 * w @ m, m @ m - RADIUS**2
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


def test_a_section_lost_in_noise_is_not_refitted():
    points, node, normal = _slanted_crossing(50.0, 0.002)
    tree = cKDTree(points)
    fit = fit_crossing(points, node, 2 * RADIUS, normal, noise_m=0.002)
    checked = [CheckedNode(NodeCandidate(0, node, 100), fit.center, fit, "", ())]
    params = PerceptionParams()
    moved = centered_in_view(checked, points, tree, 2 * RADIUS, 0.002, normal, params)[0]
    kept = centered_in_view(checked, points, tree, 2 * RADIUS, 0.005, normal, params)[0]
    assert np.linalg.norm(moved.center - fit.center) > 0.001
    assert kept is checked[0]
