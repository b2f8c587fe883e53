"""Mesh lines: bars fitted at several nodes merged, and the crossings they imply."""

from __future__ import annotations

import numpy as np

from rebartie.perception import PerceptionParams
from rebartie.perception.crossing import BarFit, CrossingFit
from rebartie.perception.mesh_lines import (
    crossing_bars_along,
    line_crossings,
    mesh_lines,
    rescue_partial_nodes,
)
from rebartie.perception.nodes import CheckedNode, NodeCandidate

X, Z, Y = np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, 1.0, 0])


def _node(x: float, z: float, arms: int = 4, reason: str = "") -> CheckedNode:
    """A fitted node of a vertical mesh at y = 1: a horizontal bar in front of a vertical."""
    center = np.array([x, 1.0, z])
    horizontal = BarFit(center - 0.008 * Y, X, 0.008, 1e-4, 1.0, 100, 2)
    vertical = BarFit(center + 0.008 * Y, Z, 0.008, 1e-4, 1.0, 100, arms - 2)
    fit = CrossingFit(center, Y, (horizontal, vertical), 0.016, 1.0)
    return CheckedNode(NodeCandidate(-1, center, 10), center, fit, reason, ())


def test_bars_seen_at_several_nodes_merge_into_lines():
    nodes = [_node(0.0, 0.0), _node(0.2, 0.0), _node(0.0, 0.2)]
    lines = mesh_lines(nodes, noise_m=0.0)
    assert len(lines) == 4  # rows z = 0, 0.2 and columns x = 0, 0.2


def test_line_crossings_point_at_the_missing_node():
    lines = mesh_lines([_node(0.0, 0.0), _node(0.2, 0.0), _node(0.0, 0.2)], noise_m=0.0)
    crossings = line_crossings(lines, noise_m=0.0)
    assert len(crossings) == 4
    assert np.min(np.linalg.norm(crossings - [0.2, 1.0, 0.2], axis=1)) < 1e-9


def test_bars_bunching_beside_a_line_mark_a_crossing(make_grid):
    scene = make_grid(rows=1, columns=3, spacing=0.2, diameter=0.016, seed=1)
    line = mesh_lines([_node(0.0, 0.0)], noise_m=0.0)[0]  # the horizontal bar's line
    guesses = crossing_bars_along(line, scene.points, 0.016, 0.0)
    for x in (-0.2, 0.0, 0.2):
        assert np.min(np.abs(guesses[:, 0] - x)) < 0.016


def test_three_armed_nodes_on_mesh_lines_are_rescued_and_lone_ones_are_not():
    params = PerceptionParams()
    full = [_node(0.0, 0.0), _node(0.2, 0.0), _node(0.0, 0.2), _node(0.2, 0.2)]
    hidden = _node(0.2, 0.2, arms=3, reason="too few bar arms")
    lone = _node(0.6, 0.6, arms=3, reason="too few bar arms")
    rescued = rescue_partial_nodes([*full[:3], hidden, lone], 0.0, params)
    assert rescued[3].accepted and "partial" in rescued[3].flags
    np.testing.assert_allclose(rescued[3].center, [0.2, 1.0, 0.2], atol=1e-9)
    assert not rescued[4].accepted
