"""From the orthogonal filter's points to verified nodes: clustering, fitting, checking."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.clustering import dbscan_labels
from rebartie.perception.corners import fit_corner
from rebartie.perception.crossing import NOISY_SECTION, CrossingFit, fit_crossing, is_round
from rebartie.perception.params import PerceptionParams


@dataclass(frozen=True)
class NodeCandidate:
    """A cluster of filter points: its DBSCAN `label`, mean `(3,)` (the paper's node), size."""

    label: int
    mean: np.ndarray
    count: int


@dataclass(frozen=True)
class CheckedNode:
    """A candidate after the bar fit: `center` `(3,)`, the fit (None if none), the verdict
    (`reason` is empty when accepted) and flags for nodes seen too poorly to tie."""

    candidate: NodeCandidate
    center: np.ndarray
    fit: CrossingFit | None
    reason: str
    flags: tuple[str, ...]

    @property
    def accepted(self) -> bool:
        """True when the candidate passed every check."""
        return not self.reason


def node_candidates(
    kept: np.ndarray, eps_m: float, min_points: int
) -> tuple[np.ndarray, list[NodeCandidate]]:
    """DBSCAN labels `(K,)` of the filter's kept points `(K, 3)` and one candidate per cluster."""
    labels = dbscan_labels(kept, eps_m, min_points)
    candidates = [
        NodeCandidate(k, kept[labels == k].mean(axis=0), int(np.sum(labels == k)))
        for k in range(int(labels.max()) + 1 if len(labels) else 0)
    ]
    return labels, candidates


def check_fit(
    fit: CrossingFit | None,
    guess: np.ndarray,
    diameter_m: float,
    noise_m: float,
    params: PerceptionParams,
) -> tuple[str, tuple[str, ...]]:
    """Why a fit is not a real crossing ('' if it is), and its quality flags.

    A real crossing is two line-like bars of sensible size that touch (axes about
    r1 + r2 apart), seen on at least `min_arms` sides, explaining most nearby points.
    Obstacle corners and faces fail the explained share, the bar sizes or the surface
    residual (set by the sensor `noise_m`); bar ends and stray filter hits fail the arm
    count.
    """
    if fit is None:
        return "no two bars", ()
    radii = np.array([bar.radius for bar in fit.bars])
    reach = params.fit_radius_factor * diameter_m
    if not np.all((radii > 0.25 * diameter_m / 2) & (radii < 2.0 * diameter_m / 2)):
        return "bar size", ()
    if not all(is_round(bar, noise_m) for bar in fit.bars):
        return "not round bars", ()
    if abs(fit.bars[0].direction @ fit.bars[1].direction) > np.cos(np.radians(MIN_NODE_DEG)):
        return "bars nearly parallel", ()
    if fit.arms < params.min_arms:
        return "too few bar arms", ()
    if fit.beside > MAX_BESIDE:
        return "a surface, not free bars", ()
    if fit.explained < params.min_explained:
        return "not two bars alone", ()
    if not touching(fit.gap_m, radii.sum(), noise_m):
        return "bars do not touch", ()
    if np.linalg.norm(fit.center - guess) > reach:
        return "center far from the filter points", ()
    return "", quality_flags(fit, params)


MAX_BESIDE = 0.15  # points beside a bar's arms per point on them; a surface gives ~1
MIN_NODE_DEG = 45.0  # bars crossing at a shallower angle are not tied (sites: 55-90 degrees)
MAX_TIE_GAP_M = 0.006  # a tie closes bars up to this far apart (sites: gaps up to 5 mm)


def touching(axis_gap_m: float, radii_sum_m: float, noise_m: float) -> bool:
    """Whether two bar axes `axis_gap_m` apart (radii summing to `radii_sum_m`) are close
    enough to tie: bars in contact, or a gap of up to MAX_TIE_GAP_M between them, within
    the fits' slack (half the radii in depth, three noise deviations, 1 mm)."""
    slack = 3 * noise_m + 0.001
    surface_gap = axis_gap_m - radii_sum_m
    widest = max(0.5 * radii_sum_m, MAX_TIE_GAP_M)
    return -0.5 * radii_sum_m - slack <= surface_gap <= widest + slack


def quality_flags(fit: CrossingFit, params: PerceptionParams) -> tuple[str, ...]:
    """Flags of an accepted node seen too poorly to tie without a look."""
    flags = []
    if min(bar.count for bar in fit.bars) < 3 * params.min_bar_points:
        flags.append("sparse")
    if any(bar.residual_m > 0.5 * bar.radius for bar in fit.bars):
        flags.append("noisy")
    if fit.explained < 0.85:
        flags.append("cluttered")
    return tuple(flags)


def check_candidates(
    candidates: list[NodeCandidate],
    cloud: np.ndarray,
    tree: cKDTree,
    diameter_m: float,
    noise_m: float,
    away: np.ndarray | None,
    params: PerceptionParams,
) -> list[CheckedNode]:
    """Fit and check every candidate against the fine cloud `(M, 3)` (with its tree).

    A fit whose center moved in-plane by over a fifth of a diameter is fitted once more
    from there: the bars' core, where the front bar hides the back one, is then centred.
    """
    checked = []
    for candidate in candidates:
        guess = candidate.mean
        fit = None
        for _ in range(2):
            local = local_points(guess, cloud, tree, diameter_m, params)
            fit = (
                fit_crossing(local, guess, diameter_m, away, params.min_bar_points, noise_m) or fit
            )
            if fit is None:
                break
            move = fit.center - guess
            if np.linalg.norm(move - (move @ fit.normal) * fit.normal) < 0.2 * diameter_m:
                break
            guess = fit.center
        reason, flags = check_fit(fit, candidate.mean, diameter_m, noise_m, params)
        if fit is not None and (reason in CORNER_REASONS or not reason):
            fit, reason, flags = _as_corner(
                fit, reason, flags, local, candidate, away, noise_m, diameter_m, params
            )
        center = fit.center if fit is not None and params.refine_centers else candidate.mean
        checked.append(CheckedNode(candidate, center, fit, reason, flags))
    return checked


CORNER_REASONS = ("not round bars", "too few bar arms")  # a stirrup's bend fails as a bar


def _as_corner(fit, reason, flags, local, candidate, away, noise_m, diameter_m, params):
    """The fit, verdict and flags of a stirrup corner where the points show one, else
    the two-bar fit's as they were.

    A corner seen from inside its cage (the far side's, through the gaps) shows both arms
    and can pass as two crossing bars (the bend fitted as a straight bar, round enough
    under ToF noise), its center centimetres off: the corner fit is tried on accepted fits
    too and replaces them where it holds (a crossing's straight bar has collinear halves,
    no corner). Where
    a rejected fit found no round bar, the corner's points span no plane: the bars are
    fitted again in the plane across the view (`away`).
    """
    corner = fit_corner(local, fit, diameter_m, noise_m, params.min_bar_points)
    across = None
    if corner is None and reason and away is not None:
        across = fit_crossing(
            local, candidate.mean, diameter_m, away, params.min_bar_points, noise_m, away
        )
        if across is not None:
            corner = fit_corner(local, across, diameter_m, noise_m, params.min_bar_points)
    if corner is None:
        return _across_or(fit, reason, flags, across, candidate, diameter_m, noise_m, params)
    corner_reason, corner_flags = check_fit(corner, candidate.mean, diameter_m, noise_m, params)
    if corner_reason:
        return fit, reason, flags
    return corner, "", (*corner_flags, "corner")


def _across_or(fit, reason, flags, across, candidate, diameter_m, noise_m, params):
    """The bars fitted in the plane across the view where they pass more of the checks
    (all of them: a crossing), else the fit, verdict and flags as they were.

    The bars' plane is the crop's own (its points' least spread) unless clutter beside the
    node tilts it: a formwork lip standing out of the mesh a few centimetres from a bar
    turned it by over 20 degrees, and a bar's section taken across a tilted axis smears
    into a band no circle fits. The view across the mesh is then the better plane. Only
    where one bar's section came out sharp (its residual within the share `NOISY_SECTION`
    of its radius that `fit_bar` allows a free circle fit): under noise near a bar's size
    the crop's plane is the noise's, and refitting there
    found 14 more real nodes on 100 development scenes but passed 21 false ones, stereo
    returns 2 m away, in two others (whose scan-wide noise estimate was 0-7 mm against
    14 mm: the residuals judge instead).
    """
    if across is None or not any(bar.residual_m <= NOISY_SECTION * bar.radius for bar in fit.bars):
        return fit, reason, flags
    across_reason, across_flags = check_fit(across, candidate.mean, diameter_m, noise_m, params)
    if _check_rank(across_reason) > _check_rank(reason):  # it got further through the checks
        return across, across_reason, across_flags
    return fit, reason, flags


# check_fit's verdicts in the order it gives them (keep in step with it)
CHECK_ORDER = ("no two bars", "bar size", "not round bars", "bars nearly parallel",
               "too few bar arms", "a surface, not free bars", "not two bars alone",
               "bars do not touch", "center far from the filter points", "")  # fmt: skip


def _check_rank(reason: str) -> int:
    """How far through `check_fit` a verdict got (its reason's place in CHECK_ORDER)."""
    return CHECK_ORDER.index(reason) if reason in CHECK_ORDER else -1


ROUGHNESS_FACTOR = 4.0  # a node's bars this much rougher than the mesh's smoothest are not bars
ROUGHNESS_SLACK_M = 0.0005


def reject_rough_nodes(nodes: list[CheckedNode]) -> list[CheckedNode]:
    """The nodes, with accepted ones whose bar surfaces are far rougher than the mesh's
    rejected (`reason` "rougher than the mesh's bars").

    One sensor sees every bar of a mesh at about the same range, so real nodes' circle-fit
    residuals agree; an obstacle's edge or face fitted as two bars leaves residuals several
    times larger. The reference is the lower quartile of the accepted nodes' residuals (a
    scan-wide noise estimate is thrown by obstacles); with under three nodes nothing is judged.
    """
    return _reject_unlike_the_mesh(
        nodes,
        lambda node: max(bar.residual_m for bar in node.fit.bars),
        lambda values: ROUGHNESS_FACTOR * float(np.percentile(values, 25)) + ROUGHNESS_SLACK_M,
        above=True,
        reason="rougher than the mesh's bars",
    )


SPARSE_SHARE = 0.05  # a node's bars with this share of the mesh's typical points are specks


def reject_sparse_nodes(nodes: list[CheckedNode]) -> list[CheckedNode]:
    """The nodes, with accepted ones whose thinner bar holds under SPARSE_SHARE of the
    accepted nodes' median rejected (`reason` "far sparser than the mesh's bars").

    Range and bar size change a bar's points a few times over within one mesh (a node
    twice as far: a quarter); a speck of stray returns fitted as two bars has a
    twentieth or less. With under three nodes nothing is judged.
    """
    return _reject_unlike_the_mesh(
        nodes,
        lambda node: min(bar.count for bar in node.fit.bars),
        lambda values: SPARSE_SHARE * float(np.median(values)),
        above=False,
        reason="far sparser than the mesh's bars",
    )


THIN_SHARE = 0.45  # of the mesh's upper-quartile points for the range: fewer, a speck


def reject_thin_nodes(
    nodes: list[CheckedNode],
    spacing: Callable[[float], float],
    visible: Callable[[CrossingFit], tuple[float, float]] | None = None,
) -> list[CheckedNode]:
    """The nodes, with accepted ones whose bars hold far fewer points than bars at their
    range do rejected (`reason` "far fewer points than its range gives").

    A camera's samples on a surface thin with range: a bar of radius r holds about
    r / spacing(z)^2 points per length, `spacing` the sampling distance (m) at range z.
    Scaled so, a mesh's real nodes agree within a few times; a few stray returns far out
    in the noise, fitted as two bars, hold a small share of that, however many such
    specks there are (the reference is the upper quartile). With under three nodes
    nothing is judged. `visible(fit)`, where given, is the share of each bar's length the
    camera's rays reach: a node below the limit is judged again over those shares only.
    """

    def density(node: CheckedNode, shares: tuple[float, float] = (1.0, 1.0)) -> float:
        scale = spacing(float(np.linalg.norm(node.center))) ** 2
        return min(
            bar.count * scale / bar.radius / share
            for bar, share in zip(node.fit.bars, shares, strict=True)
        )

    return _reject_unlike_the_mesh(
        nodes,
        density,
        lambda values: THIN_SHARE * float(np.percentile(values, 75)),
        above=False,
        reason="far fewer points than its range gives",
        second_look=None if visible is None else (lambda node: density(node, visible(node.fit))),
    )


def _reject_unlike_the_mesh(nodes, measure, limit_of, above: bool, reason: str,
                           second_look=None):  # fmt: skip
    """The nodes, with accepted ones whose fit's `measure` lies beyond the limit that
    `limit_of` sets from every accepted node's (above it when `above`, else below it)
    rejected with `reason`; with under three accepted nodes nothing is judged. A node
    beyond the limit is measured again by `second_look`, where given (a costlier, finer
    measure), and kept if that brings it within."""
    values = {i: measure(node) for i, node in enumerate(nodes) if node.accepted and node.fit}
    if len(values) < 3:
        return nodes
    limit = limit_of(list(values.values()))

    def beyond(value: float) -> bool:
        return value > limit if above else value < limit

    def rejected(i: int, node: CheckedNode) -> bool:
        if i not in values or not beyond(values[i]):
            return False
        return second_look is None or beyond(second_look(node))

    return [
        CheckedNode(node.candidate, node.center, node.fit, reason, ())
        if rejected(i, node)
        else node
        for i, node in enumerate(nodes)
    ]


def fitted_noise(nodes: list[CheckedNode]) -> float | None:
    """The sensor noise (m) the candidates' bar fits show: the lower quartile of their
    roughest bar's residual over the fits that failed no check but roundness (None with
    under three). Where the scan-wide estimate found no straight bar piece, or a stereo
    camera's noise grows past it with range, real nodes fail only on roundness."""
    residuals = [
        max(bar.residual_m for bar in node.fit.bars)
        for node in nodes
        if node.fit is not None and node.reason in ("", "not round bars")
    ]
    if len(residuals) < 3:
        return None
    return float(np.percentile(residuals, 25))


def local_points(
    guess: np.ndarray, cloud: np.ndarray, tree: cKDTree, diameter_m: float, params: PerceptionParams
) -> np.ndarray:
    """The fine points `(M, 3)` a node's fit at `guess` `(3,)` uses: those within the fits'
    window (`fit_radius_factor` diameters), thinned to `max_fit_points`."""
    local = cloud[tree.query_ball_point(guess, params.fit_radius_factor * diameter_m)]
    return _thinned(local, params.max_fit_points)


def _thinned(points: np.ndarray, limit: int) -> np.ndarray:
    """At most `limit` of `points` `(M, 3)`, evenly spread over their order (a tree's)."""
    if len(points) <= limit:
        return points
    return points[np.linspace(0, len(points) - 1, limit).astype(np.int64)]


def near_any(points: np.ndarray, centers: np.ndarray, radius_m: float) -> np.ndarray:
    """Mask `(K,)` of points `(K, 3)` within `radius_m` of any center `(C, 3)`."""
    if len(centers) == 0 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    return cKDTree(centers).query(points, distance_upper_bound=radius_m)[0] < radius_m


def merge_duplicates(nodes: list[CheckedNode], min_distance_m: float) -> list[CheckedNode]:
    """Accepted nodes with duplicates (centers closer than `min_distance_m`) dropped,
    keeping the best fit: the most nearby points on its two bars, then the lowest residual."""

    def quality(node: CheckedNode) -> tuple[float, float]:
        fit = node.fit
        if fit is None:
            return (0.0, 0.0)
        return (fit.explained, -max(bar.residual_m for bar in fit.bars))

    accepted = sorted((n for n in nodes if n.accepted), key=quality, reverse=True)
    kept: list[CheckedNode] = []
    for node in accepted:
        if all(np.linalg.norm(node.center - k.center) >= min_distance_m for k in kept):
            kept.append(node)
    return kept
