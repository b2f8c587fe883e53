"""Bars followed past their node: straight bars and a cage's spiral run on, hoses curl."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.crossing import BarFit, CrossingFit
from rebartie.perception.curls import bend_radius, reject_curled_nodes, track
from rebartie.perception.nodes import CheckedNode, NodeCandidate

DEPTH = 1.0  # the crossing, metres along +y from a camera at the origin
RADIUS = 0.008


def _arc(center_xz, radius_m, start_deg, end_deg, y, steps=400) -> np.ndarray:
    """A centerline `(steps, 3)`: an arc in the plane y = `y`, angles about +y."""
    angle = np.radians(np.linspace(start_deg, end_deg, steps))
    x = center_xz[0] + radius_m * np.cos(angle)
    z = center_xz[1] + radius_m * np.sin(angle)
    return np.column_stack([x, np.full(steps, y), z])


def _line(start, end, steps=400) -> np.ndarray:
    return np.linspace(np.asarray(start, float), np.asarray(end, float), steps)


def _tube(centerline: np.ndarray, rng, per_station=40) -> np.ndarray:
    """Points on the camera-facing half of a tube of RADIUS about `centerline` `(K, 3)`,
    with 0.5 mm noise."""
    tangent = np.gradient(centerline, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    points = []
    for point, along in zip(centerline, tangent, strict=True):
        side = np.cross(along, [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        toward = np.cross(side, along)  # across the tube, in the plane of the view
        toward *= -np.sign(toward[1]) or 1.0  # toward the camera (-y)
        angle = rng.uniform(-np.pi / 2, np.pi / 2, per_station)
        points.append(point + RADIUS * (np.outer(np.sin(angle), side)
                                        + np.outer(np.cos(angle), toward)))  # fmt: skip
    return np.concatenate(points) + rng.normal(0.0, 0.0005, (len(centerline) * per_station, 3))


def _node(center, directions) -> CheckedNode:
    """An accepted node at `center` with two fitted bars along `directions`."""
    center = np.asarray(center, float)
    bars = tuple(
        BarFit(center, np.asarray(d, float) / np.linalg.norm(d), RADIUS, 0.0005, 1.0, 200, 2)
        for d in directions
    )
    fit = CrossingFit(center, np.array([0.0, 1.0, 0.0]), bars, 2 * RADIUS, 1.0)  # type: ignore[arg-type]
    return CheckedNode(NodeCandidate(0, center, 100), center, fit, "", ())


def _followed(points: np.ndarray, center, direction) -> tuple[float, float]:
    """The bend radius and chord of the track from `center` along `direction`."""
    tree = cKDTree(points)
    direction = np.asarray(direction, float)
    return bend_radius(track(points, tree, np.asarray(center, float), direction, RADIUS, 0.0005))


def test_a_straight_bar_tracks_straight_and_an_arc_at_its_radius():
    rng = np.random.default_rng(0)
    straight = _tube(_line((-0.2, DEPTH, 0.0), (0.2, DEPTH, 0.0)), rng)
    radius, chord = _followed(straight, (0.0, DEPTH, 0.0), (1.0, 0.0, 0.0))
    assert chord > 0.05 and radius > 1.0
    hose = _tube(_arc((0.0, -0.03), 0.03, -60.0, 240.0, DEPTH), rng)
    radius, chord = _followed(hose, (0.03, DEPTH, -0.03), (0.0, 0.0, 1.0))
    assert chord > 0.04 and abs(radius - 0.03) < 0.008


def test_a_track_stops_where_the_bar_ends():
    rng = np.random.default_rng(1)
    short = _tube(_line((-0.03, DEPTH, 0.0), (0.03, DEPTH, 0.0)), rng)
    stations = track(short, cKDTree(short), np.array([0.0, DEPTH, 0.0]),
                     np.array([1.0, 0.0, 0.0]), RADIUS, 0.0005)  # fmt: skip
    assert 0 < len(stations) <= 3  # from 16 mm out to the bar's end at 30 mm


def test_two_crossing_hoses_are_rejected_and_crossing_bars_kept():
    rng = np.random.default_rng(2)
    back = DEPTH + 2 * RADIUS
    hoses = np.concatenate([
        _tube(_arc((0.0, -0.03), 0.03, -30.0, 210.0, DEPTH), rng),  # passes (0, 0) along x
        _tube(_arc((-0.03, 0.0), 0.03, -120.0, 120.0, back), rng),  # passes (0, 0) along z
    ])  # fmt: skip
    bars = np.concatenate([
        _tube(_line((-0.2, DEPTH, 0.0), (0.2, DEPTH, 0.0)), rng),
        _tube(_line((0.0, back, -0.2), (0.0, back, 0.2)), rng),
    ])  # fmt: skip
    for points, curled in ((hoses, True), (bars, False)):
        node = _node((0.0, DEPTH + RADIUS, 0.0), [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)])
        (judged,) = reject_curled_nodes([node], points, cKDTree(points))
        assert judged.accepted is not curled


def test_a_rod_crossing_a_cage_spiral_is_kept():
    # the tightest simulated cage: rods on a 9.5 cm circle, the spiral just outside them
    rng = np.random.default_rng(3)
    spiral_radius = 0.095 + 2 * RADIUS
    spiral = _tube(_arc((0.0, -spiral_radius), spiral_radius, 30.0, 150.0, DEPTH), rng)
    rod = _tube(_line((0.0, DEPTH + 2 * RADIUS, -0.2), (0.0, DEPTH + 2 * RADIUS, 0.2)), rng)
    points = np.concatenate([spiral, rod])
    node = _node((0.0, DEPTH + RADIUS, 0.0), [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)])
    (judged,) = reject_curled_nodes([node], points, cKDTree(points))
    assert judged.accepted
