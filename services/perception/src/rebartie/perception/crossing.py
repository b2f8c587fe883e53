"""Fit the two bars of a crossing near a node and place the node where their axes meet.

The orthogonal filter's points lie on the visible front surface, about a bar radius in
front of the axes; the true node center (the contact point of two touching bars) is the
midpoint of the common perpendicular of the two bar axes. Each bar's axis is found by a
circle fit to its cross-section, so the center is right even with noise and thick bars.
The same fit tells a real crossing (two line-like bars that touch) from a false one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rebartie.perception.geometry import (
    circle_side,
    common_perpendicular,
    cross3,
    fit_circle,
    principal_axes,
)
from rebartie.perception.scale import uniform_width


@dataclass(frozen=True)
class BarFit:
    """One bar near a node: axis point `(3,)`, unit direction `(3,)`, radius and RMS (m)."""

    point: np.ndarray
    direction: np.ndarray
    radius: float
    residual_m: float  # RMS distance of the inlier points from the fitted surface
    inliers: float  # share of the bar's points on its fitted surface
    count: int
    arms: int  # sides of the node (0-2) along which the bar is seen


@dataclass(frozen=True)
class CrossingFit:
    """Two bars fitted near a node; `center` `(3,)` is where their axes meet (metres).

    `normal` `(3,)` is the mesh normal at the node, pointing from the visible surface
    toward the axes (away from the camera); `gap_m` the distance between the two axes;
    `explained` the share of the points within two diameters of the center lying on one
    of the two bars; `beside` how many points lie just beside the bars' arms, at their
    depth, per point on the arms (`beside_share`).
    """

    center: np.ndarray
    normal: np.ndarray
    bars: tuple[BarFit, BarFit]
    gap_m: float
    explained: float
    beside: float = 0.0  # points beside the bars' arms per point on them (a surface: ~1)
    view_center: np.ndarray | None = None  # the center measured across a camera's view

    @property
    def arms(self) -> int:
        """Number of bar arms (0-4) seen leaving the node."""
        return self.bars[0].arms + self.bars[1].arms


MIN_CROSSING_DEG = 40.0  # two bar directions closer than this are one bar (sites: 55-90)
DIRECTION_BINS = 180  # histogram of doubled in-plane angles: one bin per degree of bar angle
DIRECTION_SMOOTHING_DEG = 4.0
PEAK_WINDOW_DEG = 12.0  # a direction is refined on the offsets this close to its peak


def in_plane_directions(
    offsets: np.ndarray, normal: np.ndarray, inner_radius: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """The two in-plane unit directions `(3,)` of the bars crossing among the offsets, and
    how clearly the second one shows (0-1: its peak over the first's).

    Angles of the offsets `(M, 3)` beyond `inner_radius` are doubled (a bar's two arms
    then point the same way) and histogrammed; the two bars are the highest peak and the
    highest one at least MIN_CROSSING_DEG of bar angle away, so crossings need not be at
    right angles. Each direction is the circular mean of the doubled angles near its peak.
    """
    e1 = cross3(normal, np.array([1.0, 0.0, 0.0]))
    if np.linalg.norm(e1) < 0.5:
        e1 = cross3(normal, np.array([0.0, 1.0, 0.0]))
    e1 /= np.linalg.norm(e1)
    e2 = cross3(normal, e1)
    a, b = offsets @ e1, offsets @ e2
    far = np.hypot(a, b) > inner_radius
    if not far.any():
        return e1, e2, 0.0
    doubled = np.mod(2 * np.arctan2(b[far], a[far]), 2 * np.pi)
    density = _circular_density(doubled)
    first = int(np.argmax(density))
    separation = np.abs((np.arange(DIRECTION_BINS) - first + 90) % DIRECTION_BINS - 90)
    second = int(np.argmax(np.where(separation >= MIN_CROSSING_DEG, density, -1.0)))
    angles = [_peak_angle(doubled, peak) / 2 for peak in (first, second)]
    u1, u2 = (np.cos(t) * e1 + np.sin(t) * e2 for t in angles)
    return u1, u2, float(density[second] / max(density[first], 1e-12))


def _circular_density(doubled: np.ndarray) -> np.ndarray:
    """Smoothed histogram `(DIRECTION_BINS,)` of doubled angles `(K,)` (radians, [0, 2 pi))."""
    bins = (doubled / (2 * np.pi) * DIRECTION_BINS).astype(np.int64) % DIRECTION_BINS
    counts = np.bincount(bins, minlength=DIRECTION_BINS).astype(float)
    lag = np.arange(DIRECTION_BINS) - DIRECTION_BINS // 2
    kernel = np.exp(-0.5 * (lag / DIRECTION_SMOOTHING_DEG) ** 2)
    # circular convolution by FFT: the histogram wraps around
    return np.real(np.fft.ifft(np.fft.fft(counts) * np.fft.fft(np.fft.ifftshift(kernel))))


def _peak_angle(doubled: np.ndarray, peak: int) -> float:
    """Circular mean (radians, doubled) of the doubled angles within PEAK_WINDOW_DEG of a
    histogram peak bin."""
    center = (peak + 0.5) * 2 * np.pi / DIRECTION_BINS
    difference = np.angle(np.exp(1j * (doubled - center)))
    near = np.abs(difference) < np.radians(2 * PEAK_WINDOW_DEG)
    return float(center + (np.mean(difference[near]) if near.any() else 0.0))


def bar_section(
    offsets: np.ndarray, direction: np.ndarray, normal: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A bar's refined axis direction `(3,)`, cross-section axes (lateral, depth) and the
    offsets' 2-D cross-section coordinates `(M, 2)`.

    The direction is the bar points' principal axis when they are elongated enough to
    trust it, else the given in-plane `direction`.
    """
    _, variances, axes = principal_axes(offsets)
    axis = axes[:, 0] if variances[0] > 6 * variances[1] else direction
    axis = axis if axis @ direction >= 0 else -axis
    depth = normal - (normal @ axis) * axis
    depth /= np.linalg.norm(depth)
    lateral = cross3(depth, axis)
    return axis, lateral, depth, np.column_stack([offsets @ lateral, offsets @ depth])


SILHOUETTE_AGREEMENT = 0.3  # a free circle's radius this far off the silhouette's is noise
NOISY_SECTION = 0.1  # a free fit's RMS over this share of the radius: the bend is lost in noise
SILHOUETTE_MIN_POINTS = 20


def fit_bar(
    offsets: np.ndarray,
    direction: np.ndarray,
    normal: np.ndarray,
    radius_guess: float,
) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """Axis point `(3,)` (relative to the offsets' origin), direction `(3,)`, radius, RMS and
    inlier share of one bar.

    The cross-section is fitted with a circle whose center lies along +`normal` from the
    visible surface (the side away from the camera). Where depth noise hides the arc's
    bend (a rough fit, or a free radius astray from the silhouette's), it is held at the bar's
    silhouette half-width (pixel rays sample a bar evenly across its width, and their
    directions are exact).
    """
    axis, lateral, depth, section = bar_section(offsets, direction, normal)
    side = np.array([0.0, 1.0])
    center, radius, rms, inliers = fit_circle(section, radius_guess, side=side)
    silhouette = silhouette_radius(section[:, 0], radius_guess)
    if silhouette is not None and (
        rms > NOISY_SECTION * silhouette
        or abs(radius - silhouette) > SILHOUETTE_AGREEMENT * silhouette
    ):
        center, radius, rms, inliers = fit_circle(section, silhouette, side, free_radius=False)
    return center[0] * lateral + center[1] * depth, axis, radius, rms, inliers


def silhouette_radius(lateral: np.ndarray, radius_guess: float) -> float | None:
    """Half the width `(m)` a bar's lateral coordinates `(M,)` span (uniform over the width
    plus noise), or None with too few points or a width far from the guess."""
    if len(lateral) < SILHOUETTE_MIN_POINTS:
        return None
    width, _ = uniform_width(lateral[None], np.ones((1, len(lateral)), dtype=bool))
    radius = float(width[0]) / 2
    return radius if 0.25 * radius_guess <= radius <= 3.0 * radius_guess else None


def curvature_vote(
    offsets: np.ndarray, members: list[np.ndarray], directions: tuple, normal: np.ndarray
) -> float:
    """Sum over bars of +1/-1: is each bar's arc center along +`normal` from its points?"""
    vote = 0.0
    for member, direction in zip(members, directions, strict=True):
        if member.sum() >= 6:
            _, _, _, section = bar_section(offsets[member], direction, normal)
            vote += np.sign(circle_side(section)[1])
    return vote


def bar_lines(
    offsets: np.ndarray, u1: np.ndarray, u2: np.ndarray, normal: np.ndarray, diameter_m: float
) -> tuple[float, float]:
    """In-plane lateral offsets (metres) of the two bars' lines from the offsets' origin.

    Bar k's points away from the crossing (beyond a diameter along u_k, within 1.5
    diameters across) spread evenly over its width: their median lateral offset is the
    bar's line, wherever the node guess fell.
    """
    lines = []
    for along_axis in (u1, u2):
        along, across = offsets @ along_axis, offsets @ cross3(normal, along_axis)
        arm = (np.abs(along) > diameter_m) & (np.abs(across) < 1.5 * diameter_m)
        lines.append(float(np.median(across[arm])) if arm.sum() >= 3 else 0.0)
    return lines[0], lines[1]


def assign_to_bars(
    offsets: np.ndarray,
    u1: np.ndarray,
    u2: np.ndarray,
    normal: np.ndarray,
    lines: tuple[float, float],
    tube_m: float,
) -> list[np.ndarray]:
    """Masks `(M,)` of the offsets on bar 1 and on bar 2, outside the crossing's core.

    A point is on bar k if it lies in-plane within `tube_m` of line k (`lines`: each
    line's lateral offset) and farther than `tube_m` from the other line: in the core the
    front bar hides the back one, and its points would bend the back bar's cross-section.
    """
    to_line1 = np.abs(offsets @ cross3(normal, u1) - lines[0])
    to_line2 = np.abs(offsets @ cross3(normal, u2) - lines[1])
    return [(to_line1 < tube_m) & (to_line2 >= tube_m), (to_line2 < tube_m) & (to_line1 >= tube_m)]


def count_arms(along: np.ndarray, reach_m: float, min_points: int) -> int:
    """How many sides (0-2) of the node hold at least `min_points` beyond `reach_m`."""
    return int((along > reach_m).sum() >= min_points) + int((along < -reach_m).sum() >= min_points)


def fit_crossing(
    points: np.ndarray,
    guess: np.ndarray,
    diameter_m: float,
    away: np.ndarray | None = None,
    min_bar_points: int = 8,
    noise_m: float = 0.0,
    plane_normal: np.ndarray | None = None,
    camera: np.ndarray | None = None,
    lateral_noise_m: float | None = None,
) -> CrossingFit | None:
    """Fit two bars to the points `(M, 3)` around a node guess `(3,)`; None if not two bars.

    `diameter_m` is a typical bar diameter (sets the tube and the start radius); `away`
    `(3,)` orients the normal away from the camera; without it the bars' curvature does.
    `noise_m` is the sensor noise (standard deviation, metres) the surface checks allow.
    With `away`, only points within 1.5 diameters of the guess along it are used.
    The bars' plane is the points' own unless `plane_normal` `(3,)` is given (a stirrup's
    corner spans no plane: the view direction then sets it). With the `camera`'s position
    `(3,)`, the fit also measures the center across its view (`view_center`).
    `lateral_noise_m`, where given, is the noise of the points' in-plane offsets, which
    tell the two bars' points apart (a depth camera's noise lies along its rays); else
    `noise_m`.
    """
    if away is not None:
        # other layers and obstacles in front of or behind the node stay out of the fit
        depth = (points - guess) @ (away / np.linalg.norm(away))
        points = points[np.abs(depth) < 1.5 * diameter_m + 3 * noise_m + 0.002]
    offsets = points - guess
    if len(offsets) < 2 * min_bar_points:
        return None
    normal = principal_axes(offsets)[2][:, 2] if plane_normal is None else plane_normal
    u1, u2, _ = in_plane_directions(offsets, normal, diameter_m)
    lateral = noise_m if lateral_noise_m is None else lateral_noise_m
    tube = 0.5 * diameter_m + max(3 * lateral, 0.15 * diameter_m) + 0.002
    lines = bar_lines(offsets, u1, u2, normal, diameter_m)
    members = assign_to_bars(offsets, u1, u2, normal, lines, tube)
    if min(m.sum() for m in members) < min_bar_points:
        return None
    if away is not None:
        normal = normal if normal @ away >= 0 else -normal
    elif curvature_vote(offsets, members, (u1, u2), normal) < 0:
        normal = -normal
    # cross-sections from near the node only: farther out an obstacle may touch the bar;
    # at least a diameter of each arm past the core the other bar's tube takes
    reach = max(2 * diameter_m, tube + diameter_m)
    near = [m & (np.abs(offsets @ u) < reach) for m, u in zip(members, (u1, u2), strict=True)]
    if min(m.sum() for m in near) < min_bar_points:
        return None
    fits, center, gap = sectioned_center(offsets, near, (u1, u2), guess, normal, diameter_m)
    bars = tuple(
        _bar_fit(points[m], guess + f[0], f, center, other, min_bar_points)
        for m, f, other in zip(members, fits, fits[::-1], strict=True)
    )
    # judged near the node: an obstacle touching a bar farther out does not make it false
    core = np.linalg.norm(points - center, axis=1) < 2 * diameter_m
    explained = explained_share(points[core], bars, noise_m)
    beside = max(beside_share(points, bar, other, center, normal, noise_m)
                 for bar, other in zip(bars, bars[::-1], strict=True))  # fmt: skip
    viewed = None
    if camera is not None:
        viewed = view_center(offsets, near, (u1, u2), guess, normal, diameter_m, camera)
    return CrossingFit(center, normal, bars, gap, explained, beside, viewed)


def view_center(
    offsets: np.ndarray,
    members: list[np.ndarray],
    directions: tuple[np.ndarray, np.ndarray],
    guess: np.ndarray,
    normal: np.ndarray,
    diameter_m: float,
    camera: np.ndarray,
) -> np.ndarray:
    """The node center `(3,)` from its two bars' cross-sections taken along the ray from
    `camera` `(3,)` to the node; `offsets` `(M, 3)` from `guess`, `members` each bar's mask
    near the node, `directions` their in-plane directions.

    A depth camera samples a bar evenly across its silhouette as it sees it, square to the
    ray: at a slant the visible half is turned toward the camera, and a section along the
    mesh normal reads the axis off it, toward the camera by up to the radius times the
    sine of the view angle (real-cage scenes: 3.7 mm at 45-60 degrees, 7.3 mm past 60).
    """
    view = guess - camera
    view = view / max(np.linalg.norm(view), 1e-12)
    view = view if view @ normal >= 0 else -view
    return sectioned_center(offsets, members, directions, guess, normal, diameter_m, view)[1]


def sectioned_center(
    offsets: np.ndarray,
    members: list[np.ndarray],
    directions: tuple[np.ndarray, np.ndarray],
    guess: np.ndarray,
    normal: np.ndarray,
    diameter_m: float,
    view: np.ndarray | None = None,
) -> tuple[list[tuple], np.ndarray, float]:
    """The two bars' fits (`fit_bar`), the node center `(3,)` placed at their contact by
    their measured front surfaces (`contact_depth`) and their axes' gap (m); each bar's
    cross-section taken along `normal`, or along the ray `view` `(3,)` where given
    (`view_center`). `offsets` `(M, 3)` from `guess`, `members` each bar's mask near the
    node, `directions` their in-plane directions."""
    across = normal if view is None else view
    fits = [
        fit_bar(offsets[m], u, across, diameter_m / 2)
        for m, u in zip(members, directions, strict=True)
    ]
    center, gap = common_perpendicular(
        guess + fits[0][0], fits[0][1], guess + fits[1][0], fits[1][1]
    )
    axes = []
    for member, (point, direction, radius, _, _) in zip(members, fits, strict=True):
        at = (center - guess - point) @ direction
        section = offsets[member] - point
        surface = (
            front_surface(section, direction, normal, radius, at)
            if view is None
            else surface_along_normal(section, direction, normal, view, radius, at)
        )
        axes.append((guess + point, direction, radius, surface))
    return fits, contact_depth(center, axes, normal), gap


def surface_along_normal(
    offsets: np.ndarray,
    direction: np.ndarray,
    normal: np.ndarray,
    view: np.ndarray,
    radius: float,
    at_m: float,
) -> float:
    """Depth (m, along `normal`, negative: toward the camera) of a bar's front surface from
    its axis, from its surface measured along the ray `view` (`front_surface` across it).

    The ray meets the bar on its side turned toward the camera, at `cos` (of the view
    angle in the bar's cross-section) of a radius deep along the normal, not the radius.
    """
    ray = _square_to(view, direction)
    across_mesh = _square_to(normal, direction)
    cos = float(ray @ across_mesh)
    return front_surface(offsets, direction, ray, radius, at_m) * cos - radius * (1 - cos)


def _square_to(vector: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """`vector` `(3,)` with its component along unit `direction` removed, normalised."""
    square = vector - (vector @ direction) * direction
    return square / max(np.linalg.norm(square), 1e-12)


def contact_depth(center: np.ndarray, axes: list[tuple], normal: np.ndarray) -> np.ndarray:
    """The node `center` `(3,)` moved along `normal` onto the contact of the two bars, placed
    by their visible front surfaces; `axes`: each bar's (axis point, direction, radius, its
    front surface's depth along `normal` from the axis, `front_surface`).

    A camera sees each bar's front surface exactly where it is, but the radius behind it
    can come out too large (stereo edge fattening widens every silhouette by a pixel or
    two); on the axes' midpoint the error would show whole. Touching bars meet at the back
    bar's front surface, off by half the radii's difference (and half any gap the front
    surfaces show beyond the front bar's diameter): equal errors in both radii cancel.
    """
    depths, radii, surfaces = [], [], []
    for point, direction, radius, surface in axes:
        foot = point + ((center - point) @ direction) * direction  # the axis at the crossing
        depths.append(float(foot @ normal))
        radii.append(radius)
        surfaces.append(depths[-1] + surface)
    # measured surfaces, not fitted axes, say which bar is in front: under noise as large
    # as a bar a circle's center (and so its axis) can land anywhere behind its surface
    front, back = (0, 1) if surfaces[0] <= surfaces[1] else (1, 0)
    gap = max(0.0, surfaces[back] - surfaces[front] - 2 * radii[front])
    target = surfaces[back] + (radii[back] - radii[front] - gap) / 2
    return center + (target - float(center @ normal)) * normal


CENTRAL_STRIP = 0.35  # of the radius: where a bar's front surface is flat to 6% of it


def front_surface(
    offsets: np.ndarray,
    direction: np.ndarray,
    normal: np.ndarray,
    radius: float,
    at_m: float = 0.0,
) -> float:
    """Depth (m, along `normal`, negative: toward the camera) of a bar's front surface from
    its axis at `at_m` along it, measured: the median depth of the points `(M, 3)`
    (relative to an axis point) over the middle of its silhouette; minus `radius` with
    under 8 such points. A bar that bends in depth is read off its bend at `at_m`.

    Depth noise (symmetric along the ray) leaves a median unbiased where a circle fit under
    noise as large as the bar, or on a silhouette widened by stereo fattening, is not.
    """
    along = offsets @ direction
    relative = offsets - np.outer(along, direction)
    depth_axis = normal - (normal @ direction) * direction
    depth_axis /= max(np.linalg.norm(depth_axis), 1e-12)
    lateral = relative @ cross3(depth_axis, direction)
    central = np.abs(lateral) < CENTRAL_STRIP * radius
    if central.sum() < 8:
        return -radius
    # the strip's median point lies a quarter strip off the middle, that much less deep
    bulge = (1.0 - np.sqrt(1.0 - (CENTRAL_STRIP / 2) ** 2)) * radius
    depth = relative[central] @ depth_axis
    surface = bent_depth(along[central] - at_m, depth)
    if surface is None:
        surface = float(np.median(depth))
    return (surface - bulge) * float(depth_axis @ normal)


BEND_SIGNIFICANCE = 4.0  # standard errors a depth bend must exceed to be read as one


def bent_depth(along: np.ndarray, depth: np.ndarray) -> float | None:
    """Depth (m) at along = 0 of a bar surface bending in depth (a helix, a cage's far
    wall seen from inside, a bowed bar), from a quadratic in the along-axis coordinate
    `(M,)`; None where no bend stands out of the noise (a straight bar: the median serves).

    Over a window a few diameters long a cage's helix bends by millimetres toward or away
    from the camera; where the crossing bar hides the middle, the arms' median then lies
    off the surface at the crossing by most of that bend.
    """
    if len(along) < 12:
        return None
    design = np.column_stack([np.ones_like(along), along, along**2])
    coefficients, _, rank, _ = np.linalg.lstsq(design, depth, rcond=None)
    if rank < 3:
        return None
    residual = depth - design @ coefficients
    variance = float(residual @ residual) / (len(along) - 3)
    spread = np.linalg.inv(design.T @ design)
    if abs(coefficients[2]) < BEND_SIGNIFICANCE * np.sqrt(variance * spread[2, 2]):
        return None
    return float(coefficients[0])


def arm_reach(
    direction: np.ndarray, radius: float, other_direction: np.ndarray, other_radius: float
) -> float:
    """How far (m) from the node along a bar (unit `direction`, `radius`) its arm starts:
    past the other bar's half-width where the two cross (wider at a slant, counted as
    30 degrees at most), by the bar's own radius."""
    sine = max(float(np.linalg.norm(cross3(direction, other_direction))), 0.5)
    return other_radius / sine + radius


def _bar_fit(
    points: np.ndarray,
    axis_point: np.ndarray,
    fit: tuple,
    center: np.ndarray,
    other: tuple,
    min_points: int,
) -> BarFit:
    """Bundle one bar's fit with how many arms it shows around the node `center`.

    An arm is the bar seen past the `other` bar's fit: beyond its half-width where the two
    cross (wider when they cross at a slant) by this bar's own radius; a bar ending on the
    other (a T) shows nothing there.
    """
    _, direction, radius, residual, inliers = fit
    along = (points - center) @ direction
    reach = arm_reach(direction, radius, other[1], other[2])
    arms = count_arms(along, reach, max(3, min_points // 2))
    return BarFit(axis_point, direction, radius, residual, inliers, len(points), arms)


SQUARE_COS = float(np.cos(np.radians(80.0)))  # bars crossing nearer square than this


def beside_share(
    points: np.ndarray,
    bar: BarFit,
    other: BarFit,
    center: np.ndarray,
    normal: np.ndarray,
    noise_m: float,
) -> float:
    """Points `(M, 3)` in bands a diameter wide on both sides of a bar's arms, at the bar's
    depth, per point on the arms.

    A bar stands free: beside its silhouette the camera sees past it (other bars of the
    mesh lie a spacing away, the next layer and formwork behind it). A noisy curved
    surface fitted as two bars goes on beside them at the same depth: about one point
    beside for every point on.
    """
    lateral = _in_plane_offset(points, bar, normal)
    depth = (points - bar.point) @ normal
    # the arms' first stretch only: farther out the next bar of the mesh crosses
    reach = arm_reach(bar.direction, bar.radius, other.direction, other.radius)
    along = np.abs((points - center) @ bar.direction)
    arm = (along > reach) & (along < reach + 3 * bar.radius)
    slack = 3 * noise_m + 0.002
    clear = np.ones(len(points), dtype=bool)
    if abs(float(bar.direction @ other.direction)) > SQUARE_COS:
        # at a slant the other bar runs on beside this one's first stretch: the points of
        # its silhouette are its own (nearer square the stretch is clear of it)
        clear = np.abs(_in_plane_offset(points, other, normal)) > other.radius + 0.002
    at_depth = arm & clear & (depth > -bar.radius - slack) & (depth < bar.radius)
    edge = bar.radius + slack
    on = at_depth & (np.abs(lateral) < edge)
    beside = at_depth & (np.abs(lateral) > edge) & (np.abs(lateral) < edge + 2 * bar.radius)
    return float(beside.sum() / max(on.sum(), 1))


def _in_plane_offset(points: np.ndarray, bar: BarFit, normal: np.ndarray) -> np.ndarray:
    """Signed distance `(M,)` m of points `(M, 3)` from a bar's axis across it in the plane
    square to `normal` (depth left out)."""
    across = cross3(normal, bar.direction)
    across /= max(np.linalg.norm(across), 1e-12)
    return (points - bar.point) @ across


def distance_to_axis(points: np.ndarray, bar: BarFit) -> np.ndarray:
    """Distance `(M,)` in metres of points `(M, 3)` from a fitted bar's axis line."""
    relative = points - bar.point
    return np.linalg.norm(relative - np.outer(relative @ bar.direction, bar.direction), axis=1)


MIN_INLIERS = 0.6  # share of a round bar's points on its fitted surface


def is_round(bar: BarFit, noise_m: float) -> bool:
    """Whether a fitted bar is round: its points on its surface within the sensor's
    tolerance, most of them inliers."""
    return bar.residual_m <= surface_tolerance(bar.radius, noise_m) and bar.inliers >= MIN_INLIERS


def surface_tolerance(radius_m: float, noise_m: float) -> float:
    """How far (metres) a point of a bar of `radius_m` may lie off its fitted surface, for a
    sensor noise `noise_m`: three noise deviations, a tenth of the radius for shape
    (ribs, voxels), 1 mm slack."""
    return max(3 * noise_m, 0.1 * radius_m) + 0.001


def explained_share(points: np.ndarray, bars: tuple[BarFit, BarFit], noise_m: float) -> float:
    """Share of points `(M, 3)` lying on the surface of either fitted bar."""
    on_bar = np.zeros(len(points), dtype=bool)
    for bar in bars:
        tolerance = surface_tolerance(bar.radius, noise_m)
        on_bar |= np.abs(distance_to_axis(points, bar) - bar.radius) < tolerance
    return float(on_bar.mean()) if len(points) else 0.0
