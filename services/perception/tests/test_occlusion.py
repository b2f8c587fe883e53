"""A node short of one arm: hidden behind a nearer surface (partial) or ending (no node)."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception.crossing import BarFit, CrossingFit
from rebartie.perception.nodes import CheckedNode, NodeCandidate
from rebartie.perception.occlusion import HiddenArms, RayIndex, length_in_view, visible_share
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


def _far_layer_fit(x: float = 0.0, residual_m: float = 0.001) -> CrossingFit:
    """A crossing 1 m ahead at `x` (m): bar 0 along x in front, bar 1 along z behind it."""
    center = np.array([x, DEPTH + RADIUS, 0.0])
    offsets = [np.array([0.0, side * RADIUS, 0.0]) for side in (-1.0, 1.0)]
    bars = tuple(
        BarFit(center + offset, np.array(direction), RADIUS, residual_m, 1.0, 200, 2)
        for offset, direction in zip(offsets, ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]), strict=True)
    )
    return CrossingFit(center, np.array([0.0, 1.0, 0.0]), bars, 2 * RADIUS, 1.0)


def _near_bar(x: float, count: int) -> np.ndarray:
    """Returns of a near layer's vertical bar at x (m), 15 cm in front of the crossing."""
    z = np.linspace(-0.06, 0.06, count)
    return np.column_stack([np.full(count, x), np.full(count, DEPTH - 0.15), z])


@pytest.mark.parametrize(
    ("occluders", "share"),
    [
        (np.zeros((0, 3)), 1.0),  # nothing in front
        (np.concatenate([_near_bar(x, 400) for x in np.arange(0.01, 0.06, 0.002)]), 0.5),
        (_near_bar(0.03, 3), 1.0),  # a few flying pixels hide nothing
    ],
)
def test_a_far_layers_bar_is_judged_over_the_length_the_camera_sees(occluders, share):
    # bar 0's arm on +x lies behind near bars 1-6 cm off the node: half its length hidden
    hidden = HiddenArms(np.zeros((0, 3)), pitch=0.002, voxel_m=0.002, returns=occluders)
    seen = visible_share(_far_layer_fit(), 0, reach_m=0.05, hidden=hidden, noise_m=0.001)
    assert seen == pytest.approx(share, abs=0.01)


def _accepted(fit: CrossingFit) -> CheckedNode:
    return CheckedNode(NodeCandidate(0, fit.center, 50), fit.center, fit, "", ())


@pytest.mark.parametrize(
    ("neighbour_x", "residual_m", "share"),
    [(0.2, 0.001, 0.5), (None, 0.001, 1.0), (0.2, 0.004, 1.0)],
)
def test_only_a_sharp_node_on_the_mesh_lines_is_judged_over_its_length_in_view(
    neighbour_x, residual_m, share
):
    # a node whose bar runs on to another accepted node is a far layer's; a lone fit with
    # its rays stopped by the mesh may be a wall behind it, and gets no credit; nor does a
    # node too rough (half its bars' radius) to say where its bars are in depth
    node = _accepted(_far_layer_fit(residual_m=residual_m))
    checked = [node] + ([] if neighbour_x is None else [_accepted(_far_layer_fit(neighbour_x))])
    occluders = np.concatenate([_near_bar(x, 400) for x in np.arange(0.01, 0.06, 0.002)])
    hidden = HiddenArms(np.zeros((0, 3)), pitch=0.002, voxel_m=0.002, returns=occluders)
    seen = length_in_view(checked, hidden, reach_m=0.05, noise_m=0.001)
    assert seen(node.fit)[0] == pytest.approx(share, abs=0.01)
