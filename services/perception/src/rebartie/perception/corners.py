"""Stirrup corners: a straight bar sitting in the bend of a bar that turns about it.

A cage's corner bar sits inside its stirrup's bend: the stirrup leaves the node along two
arms at about a right angle, both square to the corner bar, with the bend between them.
The two-bar fit sees the L of the stirrup as one bar along its chord that is not round.
Here the straight bar is kept, the stirrup's points (a slab one stirrup thick across the
straight bar) are split by the chord into its two arms, and each arm must be a straight
line leaving the corner. The node lies on the bend's middle, where the bars touch: half
their axes' distance out from the straight bar along the outward bisector of the arms.
The fit is returned as two bars, the straight one and the stirrup's tangent at the bend's
middle (the chord direction), so that frames and checks treat it as any crossing.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rebartie.perception.crossing import (
    BarFit,
    CrossingFit,
    count_arms,
    distance_to_axis,
    is_round,
    surface_tolerance,
)
from rebartie.perception.geometry import cross3, principal_axes
from rebartie.perception.scale import uniform_width

CORNER_DEG = (70.0, 110.0)  # angles between a stirrup's arms taken for a corner (90)
ARM_STRAIGHTNESS = 0.35  # RMS off an arm's line, of its radius: a visible half-surface ~0.22
ARM_ELONGATION = 6.0  # an arm's points: first principal variance over the second, at least
MIN_STIRRUP_RADIUS = 0.25  # of the straight bar's radius: thinner slabs are noise


def fit_corner(
    points: np.ndarray,
    fit: CrossingFit,
    diameter_m: float,
    noise_m: float,
    min_bar_points: int,
) -> CrossingFit | None:
    """The corner fit of points `(M, 3)` about a round bar of `fit` (the smoother first when
    both are round); None when the points show no stirrup's two straight arms about one.

    A straight bar crossing the round one fails: its two halves are collinear, not at a
    corner's angle.
    """
    for straight in _round_bars(fit, noise_m):
        corner = _corner_about(points, fit, straight, noise_m, min_bar_points)
        if corner is not None:
            return corner
    return None


def _round_bars(fit: CrossingFit, noise_m: float) -> list[BarFit]:
    """The bars of a fit that are round, the smoother first."""
    round_bars = [bar for bar in fit.bars if is_round(bar, noise_m)]
    return sorted(round_bars, key=lambda bar: bar.residual_m)


def _corner_about(
    points: np.ndarray, fit: CrossingFit, straight: BarFit, noise_m: float, min_bar_points: int
) -> CrossingFit | None:
    """The corner fit about the round bar `straight` of `fit`, or None."""
    axis = straight.direction
    relative = points - straight.point
    off_bar = distance_to_axis(points, straight) > straight.radius + surface_tolerance(
        straight.radius, noise_m
    )
    if off_bar.sum() < 2 * min_bar_points:
        return None
    height = float(np.median(relative[off_bar] @ axis))
    stirrup_radius = _slab_radius(relative[off_bar] @ axis - height, straight.radius)
    if stirrup_radius is None or noise_m > stirrup_radius:
        return None  # depth noise past the stirrup's radius blurs its bend away
    slack = 3 * noise_m + 0.001
    slab = off_bar & (np.abs(relative @ axis - height) < stirrup_radius + slack)
    foot = straight.point + height * axis
    arms = _stirrup_arms(points[slab] - foot, axis, fit, straight, stirrup_radius, noise_m)
    if arms is None or min(len(arm[1]) for arm in arms) < min_bar_points:
        return None
    return _corner_fit(points, foot, straight, arms, stirrup_radius, fit.normal, noise_m)


def _slab_radius(heights: np.ndarray, bar_radius: float) -> float | None:
    """The stirrup's radius: half the width of its points' heights `(K,)` along the straight
    bar (a camera sees a bar's full width), None when implausible."""
    if len(heights) < 10:
        return None
    core = heights[np.abs(heights) < 2.5 * bar_radius]
    width, _ = uniform_width(core[None], np.ones((1, len(core)), dtype=bool))
    radius = float(width[0]) / 2
    return radius if MIN_STIRRUP_RADIUS * bar_radius <= radius <= 1.5 * bar_radius else None


def _stirrup_arms(
    offsets: np.ndarray,
    axis: np.ndarray,
    fit: CrossingFit,
    straight: BarFit,
    radius: float,
    noise_m: float,
) -> tuple[tuple[np.ndarray, np.ndarray], ...] | None:
    """The stirrup's two arms: each arm's direction `(3,)` leaving the corner and its points'
    offsets `(K, 3)` from the straight bar's axis; None unless both are straight lines at a
    corner's angle, each passing the straight bar closely."""
    other = fit.bars[1] if fit.bars[0] is straight else fit.bars[0]
    chord = other.direction - (other.direction @ axis) * axis
    if np.linalg.norm(chord) < 0.5:
        return None
    chord /= np.linalg.norm(chord)
    clear = straight.radius + 2 * radius  # past the bend's nearest part
    planar = offsets - np.outer(offsets @ axis, axis)
    outside = np.linalg.norm(planar, axis=1) > clear
    arms = []
    for side in (1.0, -1.0):
        member = outside & (side * (planar @ chord) > 0)
        if member.sum() < 6:
            return None
        arm = _straight_arm(planar[member], straight.radius, radius, noise_m)
        if arm is None:
            return None
        arms.append((arm, offsets[member]))
    cosine = float(arms[0][0] @ arms[1][0])
    if not np.cos(np.radians(CORNER_DEG[1])) < cosine < np.cos(np.radians(CORNER_DEG[0])):
        return None
    return tuple(arms)


def _straight_arm(
    planar: np.ndarray, bar_radius: float, radius: float, noise_m: float
) -> np.ndarray | None:
    """An arm's direction `(3,)` leaving the corner, from its points' offsets `(K, 3)` across
    the straight bar; None if they are not a straight line passing the bar within touch."""
    mean, variances, axes = principal_axes(planar)
    if variances[0] < ARM_ELONGATION * variances[1]:
        return None  # a blob: noise as large as the arm hides its line
    direction = axes[:, 0] if mean @ axes[:, 0] >= 0 else -axes[:, 0]
    spread = np.sqrt(max(variances[1], 0.0))
    if spread > ARM_STRAIGHTNESS * radius + 2 * noise_m + 0.001:
        return None
    # the line's distance from the straight bar's axis: the arm hugs the bar
    miss = np.linalg.norm(mean - (mean @ direction) * direction)
    if miss > bar_radius + 2.5 * radius + 3 * noise_m + 0.002:
        return None
    return direction


def _corner_fit(
    points: np.ndarray,
    foot: np.ndarray,
    straight: BarFit,
    arms: tuple[tuple[np.ndarray, np.ndarray], ...],
    radius: float,
    normal: np.ndarray,
    noise_m: float,
) -> CrossingFit | None:
    """The corner as a two-bar fit: the straight bar and the stirrup's tangent at the bend's
    middle, the node halfway between their axes; `normal` orients the approach (the outward
    bisector, signed away from the camera as `normal` is)."""
    outward = -(arms[0][0] + arms[1][0])
    if np.linalg.norm(outward) < 1e-6:
        return None
    outward /= np.linalg.norm(outward)
    gap = straight.radius + radius  # touching bars' axes
    center = foot + 0.5 * gap * outward
    tangent = cross3(straight.direction, outward)
    # a bend has no circle to fit (its arms were found straight): the straight bar's surface
    # stands for the node's roughness, which the mesh-wide checks compare
    stirrup = BarFit(
        point=foot + gap * outward,
        direction=tangent / np.linalg.norm(tangent),
        radius=radius,
        residual_m=straight.residual_m,
        inliers=1.0,
        count=sum(len(offsets) for _, offsets in arms),
        arms=2,
    )
    along = (points - center) @ straight.direction
    on_bar = np.abs(distance_to_axis(points, straight) - straight.radius) < surface_tolerance(
        straight.radius, noise_m
    )
    bar = replace(straight, arms=count_arms(along[on_bar], straight.radius + radius, 3))
    approach = outward if outward @ normal >= 0 else -outward
    explained = _explained(points, center, bar, foot, radius, noise_m)
    return CrossingFit(center, approach, (bar, stirrup), gap, explained, 0.0)


def _explained(
    points: np.ndarray,
    center: np.ndarray,
    bar: BarFit,
    foot: np.ndarray,
    radius: float,
    noise_m: float,
) -> float:
    """Share of the points within two straight-bar diameters of the node lying on the straight
    bar's surface or in the stirrup's slab."""
    core = np.linalg.norm(points - center, axis=1) < 4 * bar.radius
    near = points[core]
    if len(near) == 0:
        return 0.0
    on_bar = np.abs(distance_to_axis(near, bar) - bar.radius) < surface_tolerance(
        bar.radius, noise_m
    )
    in_slab = np.abs((near - foot) @ bar.direction) < radius + 3 * noise_m + 0.001
    return float(np.mean(on_bar | in_slab))
