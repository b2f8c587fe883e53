"""Bars run on straight; hoses and cables curl: a node's bars followed past its crop.

Round, 10-20 mm thick and crossing each other, hoses and cables look like bars within a
node's crop (a real ToF frame had 14 such false nodes on a tangle beside a cage). Past the
crop they part: a rebar at a crossing runs straight, or round a cage of 10 cm and more
(a stirrup's tight bend is a corner, judged apart), while a hose curls within a few
centimetres. Each bar is followed along the scan from its node in both directions, one
slab at a time; the circle through a track's first, middle and last station gives its
bend radius. A node is rejected when most of its tracked arms curl tighter than
`CURL_RADIUS_M`, each by more than the noise; arms the scan shows too short (a bar end,
an occluder) say nothing.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.nodes import CheckedNode

TRACK_STEP_M = 0.01  # slab length along a bar while following it
TRACK_LENGTH_M = 0.08  # how far past the node a bar is followed
MIN_TRACK_M = 0.04  # a shorter track's bend is noise
MIN_SLAB_POINTS = 3
MIN_TRACKED_ARMS = 3  # of a node's four arms, tracked at least MIN_TRACK_M
CURL_RADIUS_M = 0.045  # half the tightest cage (rods on a 9.5 cm circle); hoses: 2-5 cm
BEND_NOISES = 2.0  # a bend's sagitta within this many times the fits' noise is noise
MAX_TURN_COS = 0.5  # a step turning the track by over 60 degrees jumped onto something else


def reject_curled_nodes(
    nodes: list[CheckedNode], cloud: np.ndarray, tree: cKDTree
) -> list[CheckedNode]:
    """The nodes, with accepted ones (stirrup corners aside) whose bars curl like hoses
    rejected (`reason` "bars curl like a hose or cable"); `cloud` `(M, 3)` the points the
    bars are followed on, `tree` over them."""
    return [
        CheckedNode(n.candidate, n.center, n.fit, "bars curl like a hose or cable", ())
        if n.accepted and n.fit is not None and "corner" not in n.flags and _curled(n, cloud, tree)
        else n
        for n in nodes
    ]


def _curled(node: CheckedNode, cloud: np.ndarray, tree: cKDTree) -> bool:
    """Whether the median bend radius of the node's arms tracked far enough is a hose's."""
    assert node.fit is not None
    noise = max(max(bar.residual_m for bar in node.fit.bars), 0.001)
    radii = []
    for bar in node.fit.bars:
        for side in (1.0, -1.0):
            stations = track(cloud, tree, node.center, side * bar.direction, bar.radius, noise)
            radius, chord = bend_radius(stations)
            if chord >= MIN_TRACK_M:
                radii.append(radius if _sagitta(stations) > BEND_NOISES * noise else np.inf)
    return len(radii) >= MIN_TRACKED_ARMS and float(np.median(radii)) < CURL_RADIUS_M


def _sagitta(stations: np.ndarray) -> float:
    """How far (m) a track's middle station lies off the line of its first and last."""
    first, middle, last = stations[0], stations[len(stations) // 2], stations[-1]
    chord = (last - first) / max(float(np.linalg.norm(last - first)), 1e-12)
    offset = middle - first
    return float(np.linalg.norm(offset - (offset @ chord) * chord))


def track(
    cloud: np.ndarray,
    tree: cKDTree,
    center: np.ndarray,
    direction: np.ndarray,
    radius: float,
    noise_m: float,
) -> np.ndarray:
    """Stations `(S, 3)` along a bar leaving `center` `(3,)` along `direction` `(3,)`: the
    centroid of each slab of the bar's points, from two radii out (past the other bar) to
    `TRACK_LENGTH_M`, the direction following the last two stations; it stops where a
    slab is empty."""
    heading = direction / np.linalg.norm(direction)
    reach = 1.5 * radius + 2 * noise_m + 0.003  # the bar's points about its axis
    station = center + 2 * radius * heading
    stations: list[np.ndarray] = []
    for _ in range(round(float(TRACK_LENGTH_M - 2 * radius) / TRACK_STEP_M) + 1):
        near = cloud[tree.query_ball_point(station, float(np.hypot(reach, TRACK_STEP_M / 2)))]
        offsets = near - station
        along = offsets @ heading
        across = np.linalg.norm(offsets - np.outer(along, heading), axis=1)
        slab = near[(np.abs(along) <= TRACK_STEP_M / 2) & (across <= reach)]
        if len(slab) < MIN_SLAB_POINTS:
            break
        middle = slab.mean(axis=0)
        middle -= ((middle - station) @ heading) * heading  # keep the slab's place along
        if stations:
            step = middle - stations[-1]
            step /= max(float(np.linalg.norm(step)), 1e-12)
            heading = step if step @ heading > MAX_TURN_COS else heading
        stations.append(middle)
        station = middle + TRACK_STEP_M * heading
    return np.array(stations).reshape(-1, 3)


def bend_radius(stations: np.ndarray) -> tuple[float, float]:
    """The radius (m) of the circle through a track's first, middle and last stations
    `(S, 3)` (inf where they line up or under three) and the track's chord (m)."""
    if len(stations) < 3:
        return float("inf"), 0.0
    first, middle, last = stations[0], stations[len(stations) // 2], stations[-1]
    chord = float(np.linalg.norm(last - first))
    twice_area = float(np.linalg.norm(np.cross(middle - first, last - first)))
    if twice_area < 1e-12:
        return float("inf"), chord
    sides = np.linalg.norm(middle - first) * np.linalg.norm(last - middle) * chord
    return float(sides / (2 * twice_area)), chord
