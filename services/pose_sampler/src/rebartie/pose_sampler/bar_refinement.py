"""Refinement of a sampled tying pose on the two bars it ties (beyond the paper).

The model's samples settle a few degrees from the truth, mostly in the tilt of the
approach axis. Its pose says which points belong to which bar (the gun's bars lie along
its diagonals x = +-y), so each bar's points can be fitted with a line: the principal
axis of a straight bar's visible surface is the bar's direction, whatever part of the
surface is seen. The approach axis becomes the normal of the two directions and x their
bisector. The position stays the model's: a line through surface points lies in front
of the bar's axis, toward the camera, so its crossing is off the node by millimetres
on an oblique view. A refinement that turns the pose farther than the model's typical
error is refused, so a pose on the wrong bars is never dragged onto them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rebartie.shared import se3

DIAGONALS = np.array([[1.0, 1.0], [1.0, -1.0]]) / math.sqrt(2.0)  # the gun's bars, in its xy


@dataclass(frozen=True)
class BarRefinement:
    """Settings of `refine_on_bars` (metres, radians).

    `core_m`: points nearer the node than this, in the bars' plane, belong to both bars
    and are left out; `tube_m`: a bar's points lie within this of its line; `min_points`
    per bar; `max_turn_rad`: the largest turn accepted;
    `iterations` of assign-and-fit.
    """

    core_m: float = 0.02
    tube_m: float = 0.02
    min_points: int = 12
    # a wrong sample is 45 degrees off or more (on the other bar); on 304 test-5 nodes
    # 20 degrees refused 6% of the poses, most of which turned within 1 degree of the truth
    max_turn_rad: float = math.radians(35.0)
    iterations: int = 6


@dataclass(frozen=True)
class _Line:
    """A fitted bar line in the pose's local frame: a point and a unit direction."""

    point: np.ndarray
    direction: np.ndarray


def refine_on_bars(
    pose: np.ndarray, cloud: np.ndarray, settings: BarRefinement | None = None
) -> np.ndarray | None:
    """The pose `(4, 4)` turned onto the bars of `cloud` `(N, 3)`, or None when refused:
    too few points on a bar, or a turn beyond `settings.max_turn_rad`."""
    settings = settings or BarRefinement()
    refined = pose
    for _ in range(settings.iterations):
        lines = _fit_bars(refined, cloud, settings)
        if lines is None:
            return None
        refined = refined @ se3.make_transform(_turn_onto(lines), np.zeros(3))
    if se3.rotation_angle(pose[:3, :3], refined[:3, :3]) > settings.max_turn_rad:
        return None
    return refined


def _fit_bars(
    pose: np.ndarray, cloud: np.ndarray, settings: BarRefinement
) -> tuple[_Line, _Line] | None:
    """Lines of the two bars (pose's local frame) from the points nearer each diagonal,
    outside the core; each pass starts from the pose the last pass corrected."""
    local = se3.transform_points(se3.invert(pose), cloud)
    planar = local[:, :2]
    along = np.abs(planar @ DIAGONALS.T)  # (N, 2) distance along each diagonal
    lateral = np.abs(planar @ (DIAGONALS @ [[0.0, 1.0], [-1.0, 0.0]]).T)  # off each diagonal
    lines = []
    for k in range(2):
        member = (lateral[:, k] < lateral[:, 1 - k]) & (lateral[:, k] < settings.tube_m)
        member &= along[:, k] > settings.core_m
        if member.sum() < settings.min_points:
            return None
        lines.append(_principal_line(local[member], np.append(DIAGONALS[k], 0.0)))
    return lines[0], lines[1]


def _principal_line(points: np.ndarray, towards: np.ndarray) -> _Line:
    """The least-squares line of points `(M, 3)`, its direction signed along `towards`,
    refitted once without the points far off it (an obstacle touching the bar)."""
    line = _line_through(points, towards)
    distance = np.linalg.norm(np.cross(points - line.point, line.direction), axis=1)
    near = distance < 2.0 * np.median(distance) + 0.001
    return _line_through(points[near], towards) if near.sum() >= 3 else line


def _line_through(points: np.ndarray, towards: np.ndarray) -> _Line:
    """Principal axis of points `(M, 3)` through their mean, signed along `towards`."""
    mean = points.mean(axis=0)
    _, vectors = np.linalg.eigh((points - mean).T @ (points - mean))
    direction = vectors[:, -1] * (1.0 if vectors[:, -1] @ towards >= 0 else -1.0)
    return _Line(mean, direction)


def _turn_onto(lines: tuple[_Line, _Line]) -> np.ndarray:
    """Local rotation `(3, 3)` onto the fitted bars: z the normal of their directions (the
    diagonals' order keeps it near the old z), x their bisector."""
    first, second = lines
    z = np.cross(second.direction, first.direction)  # diagonals (1,-1) x (1,1) give +z
    return se3.frame_from_axes(z, first.direction + second.direction)
