"""Arms a camera could not see: a node's missing arm hidden behind a surface in front.

A crossing shows four arms unless something hides one. A bar that ends on the other
(a T, a bar end on an obstacle's edge) leaves its missing side open to the camera: the
rays there meet whatever lies behind the mesh, or nothing. A bar that runs on behind a
formwork lip, a wall's edge or a box leaves those rays stopped short, on that surface in
front of where the arm would be. Only a scan in its camera's frame (camera at the origin)
tells the two apart. The occluders are the scan's flat surfaces: behind another layer's
bars a node is vouched for by the mesh's lines instead (`mesh_lines`), and a cage's far
side, seen through its near side, is placed centimetres off under stereo noise and edge
fattening (counted as rescued, those nodes added false positives on the dev cages).

The same rays say how much of a bar's length the camera saw at all (`visible_share`): a
far layer's bars, or a cage's far side, lie partly behind nearer bars and hold fewer
returns than their range gives; the range check judges them over the length in view.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.crossing import BarFit, CrossingFit, arm_reach
from rebartie.perception.mesh_lines import matching_line, mesh_lines
from rebartie.perception.nodes import CheckedNode, check_fit
from rebartie.perception.params import PerceptionParams

ARM_SAMPLES = 6  # positions along a missing arm whose rays are looked at
HIDDEN_SHARE = 0.5  # over this share of those rays stopped in front of the arm: it is hidden
RAY_PIXELS = 1.5  # a ray's neighbourhood, in the camera's pixel pitch
MIN_RAY_ANGLE = 0.001  # radians: the neighbourhood where the pitch is unknown


class RayIndex:
    """The scan's returns `(F, 3)` (camera frame) by the direction of their rays."""

    def __init__(self, points: np.ndarray):
        ranges = np.linalg.norm(points, axis=1)
        usable = ranges > 1e-6
        self.ranges = ranges[usable]
        self.tree = cKDTree(points[usable] / self.ranges[:, None])

    def blocked(
        self, positions: np.ndarray, clearance_m: float, angle: float, returns: int = 1
    ) -> np.ndarray:
        """Whether each position `(K, 3)` lies behind at least `returns` returns over
        `clearance_m` nearer to the camera, on rays within `angle` (radians) of its own
        `(K,)`."""
        ranges = np.linalg.norm(positions, axis=1)
        rays = positions / np.maximum(ranges, 1e-12)[:, None]
        chord = 2.0 * np.sin(angle / 2.0)
        near = self.tree.query_ball_point(rays, chord)
        return np.array(
            [
                int(np.sum(self.ranges[k] < r - clearance_m)) >= returns
                for k, r in zip(near, ranges, strict=True)
            ],
            dtype=bool,
        )


@dataclass(frozen=True)
class HiddenArms:
    """What the hidden-arm check needs: the scan's flat-surface returns `surfaces (S, 3)`
    (camera frame), its camera's angular `pitch` (radians between pixel rays; 0 where the
    voxel grid hides it) and `voxel_m`."""

    surfaces: np.ndarray
    pitch: float
    voxel_m: float
    returns: np.ndarray | None = None  # every return `(F, 3)`: what may hide a bar's length

    @cached_property
    def rays(self) -> RayIndex:
        """The surfaces by ray, indexed at the first look: a scan with no node short of one
        arm needs none (7 of 20 development scans; the index took up to 130 ms on a wall's
        330k returns)."""
        return RayIndex(self.surfaces)

    @cached_property
    def all_rays(self) -> RayIndex:
        """Every return by ray (the surfaces where `returns` is not given), at first use."""
        return RayIndex(self.surfaces if self.returns is None else self.returns)

    def angle(self, range_m: float) -> float:
        """A ray's neighbourhood (radians) at a range: a pixel and a half, or a voxel."""
        return max(RAY_PIXELS * self.pitch, self.voxel_m / max(range_m, 1e-6), MIN_RAY_ANGLE)


def accept_hidden_arms(
    checked: list[CheckedNode],
    hidden: HiddenArms,
    diameter_m: float,
    noise_m: float,
    params: PerceptionParams,
) -> list[CheckedNode]:
    """The nodes, with those rejected for one missing arm accepted, flagged `partial`,
    where that arm's rays are stopped in front of it (`missing_arm_hidden`) and the fit
    passes every other check of a crossing."""
    short_one = replace(params, min_arms=params.min_arms - 1)
    accepted = []
    for node in checked:
        if (
            node.reason == "too few bar arms"
            and node.fit is not None
            and node.fit.arms == short_one.min_arms
            and missing_arm_hidden(node.fit, hidden, noise_m)
        ):
            reason, flags = check_fit(node.fit, node.candidate.mean, diameter_m, noise_m, short_one)
            if not reason:
                node = CheckedNode(node.candidate, node.center, node.fit, "", (*flags, "partial"))
        accepted.append(node)
    return accepted


def missing_arm_hidden(fit: CrossingFit, hidden: HiddenArms, noise_m: float) -> bool:
    """Whether most rays to one side of the one-armed bar meet a return clearly in front
    of that bar's surface (more than its diameter nearer, beyond the noise). The seen
    arm's own rays meet the arm, so only a hidden side can pass."""
    short = [k for k, bar in enumerate(fit.bars) if bar.arms == 1]
    if len(short) != 1:
        return False
    bar, other = fit.bars[short[0]], fit.bars[1 - short[0]]
    angle = hidden.angle(float(np.linalg.norm(fit.center)))
    clearance = 2 * bar.radius + 3 * noise_m + 0.002
    return any(
        hidden.rays.blocked(arm_positions(fit, bar, other, side), clearance, angle).mean()
        > HIDDEN_SHARE
        for side in (1.0, -1.0)
    )


def arm_positions(fit: CrossingFit, bar: BarFit, other: BarFit, side: float) -> np.ndarray:
    """Points `(ARM_SAMPLES, 3)` on the front surface of `bar`'s arm on `side` (+1 or -1
    along its direction): from where an arm starts to three radii beyond."""
    along = (bar.point - fit.center) @ bar.direction
    start = arm_reach(bar.direction, bar.radius, other.direction, other.radius)
    steps = np.linspace(start, start + 3 * bar.radius, ARM_SAMPLES)
    foot = bar.point - along * bar.direction  # the axis where it crosses the other bar
    front = foot - bar.radius * fit.normal  # the normal points away from the camera
    return front + side * np.outer(steps, bar.direction)


LENGTH_SAMPLES = 12  # positions along a bar's fitted length whose rays are looked at
LEAST_VISIBLE = 0.25  # a bar seen over less of its length is judged as if seen over this
OCCLUDER_RETURNS = 3  # a bar in front fills a ray's neighbourhood; flying pixels dot it
NEARER_LAYER_M = 0.05  # occluders this far in front: another layer, a cage's near side
SHARP_ENOUGH = 0.35  # of a bar's radius: rougher sections place a far side's node poorly


def visible_share(fit: CrossingFit, k: int, reach_m: float, hidden: HiddenArms,
                  noise_m: float) -> float:  # fmt: skip
    """Share of bar `k`'s front surface within `reach_m` of the node (past the other bar's
    half-width, which hides the back bar at every node alike) whose rays reach it: a far
    layer's or a cage's far side's bars lie partly behind the near bars, and so hold fewer
    returns than their range gives."""
    bar, other = fit.bars[k], fit.bars[1 - k]
    start = arm_reach(bar.direction, bar.radius, other.direction, other.radius)
    if start >= reach_m:
        return 1.0
    steps = np.linspace(start, reach_m, LENGTH_SAMPLES // 2)
    along = (bar.point - fit.center) @ bar.direction
    front = bar.point - along * bar.direction - bar.radius * fit.normal
    positions = front + np.outer(np.concatenate([steps, -steps]), bar.direction)
    angle = hidden.angle(float(np.linalg.norm(fit.center)))
    clearance = max(2 * bar.radius + 3 * noise_m + 0.002, NEARER_LAYER_M)
    blocked = hidden.all_rays.blocked(positions, clearance, angle, OCCLUDER_RETURNS)
    return max(1.0 - float(blocked.mean()), LEAST_VISIBLE)


def length_in_view(
    checked: list[CheckedNode], hidden: HiddenArms, reach_m: float, noise_m: float
) -> Callable[[CrossingFit], tuple[float, float]]:
    """`visible_share` for the range check, credited only to a node with a bar along the
    mesh line of another accepted node (a far layer's nodes line up with each other, while
    a fit on a wall behind the mesh, its rays stopped by the mesh, stands alone) and with
    sharp sections: with residuals past a third of a bar's radius (stereo past 1.3 m,
    where edge fattening fills a far bar's silhouette at the near bar's depth) a far
    side's node comes out a centimetre or two toward the camera, a false node."""
    accepted = [c for c in checked if c.accepted and c.fit is not None]

    def shares(fit: CrossingFit) -> tuple[float, float]:
        roughest = max(bar.residual_m for bar in fit.bars)
        if roughest > SHARP_ENOUGH * max(bar.radius for bar in fit.bars):
            return (1.0, 1.0)
        lines = mesh_lines([c for c in accepted if c.fit is not fit], noise_m)
        if all(matching_line(bar, lines, noise_m) is None for bar in fit.bars):
            return (1.0, 1.0)
        return (
            visible_share(fit, 0, reach_m, hidden, noise_m),
            visible_share(fit, 1, reach_m, hidden, noise_m),
        )

    return shares
