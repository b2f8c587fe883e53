"""`perceive`: from a scan to ordered, verified nodes with their crops (Sections III-B-D).

Stages: voxel grids; large flat surfaces set aside; DBSCAN clusters; the bar diameter; the
orthogonal feature filter on a bar skeleton; node clusters; a two-bar fit per node that
refines its center and rejects false nodes; rebar clusters; PCA frames; order; crops.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.clustering import (
    attach_fragments,
    dbscan_labels,
    drop_small_clusters,
    rebar_clusters,
    reference_cluster,
    reference_counts,
)
from rebartie.perception.crops import voxel_crops
from rebartie.perception.curls import reject_curled_nodes
from rebartie.perception.diagnosis import diagnose
from rebartie.perception.frames import node_frame, ordering_frame
from rebartie.perception.intake import Intake, take_in
from rebartie.perception.node_search import detect_nodes
from rebartie.perception.nodes import (
    CheckedNode,
    check_candidates,
    fitted_noise,
    merge_duplicates,
    node_candidates,
    reject_rough_nodes,
    reject_sparse_nodes,
    reject_thin_nodes,
)
from rebartie.perception.occlusion import HiddenArms, accept_hidden_arms, length_in_view
from rebartie.perception.ordering import (
    estimate_spacing,
    layer_tolerance,
    order_nodes,
    parse_order,
)
from rebartie.perception.orthogonal_filter import FilterResult, run_orthogonal_filter
from rebartie.perception.params import PerceptionParams
from rebartie.perception.result import DetectedNode, PerceptionResult
from rebartie.perception.sampling import angular_pitch, sample_spacing
from rebartie.perception.scale import estimate_bar_diameter
from rebartie.perception.surfaces import flat_surface_mask
from rebartie.perception.timing import StageTimer
from rebartie.perception.view_centers import centered_in_view
from rebartie.perception.voxels import VoxelGrid, voxel_downsample, voxel_grid
from rebartie.shared.errors import ScanError
from rebartie.shared.se3 import make_transform

FALLBACK_SOURCE = "fallback:node-clusters"  # no T-prev: every cluster holding a verified node
MISSED_SOURCE = "given:missed-mesh"  # T-prev near no node-holding cluster: fallback used
LADDER_DIAMETERS_M = (0.012, 0.02, 0.032)  # tried when the first bar diameter finds no node
NOISIER = 1.5  # fits this much rougher than the scan's noise estimate: the estimate was off


@dataclass
class _Scan:
    """A scan on its voxel grids: the fine `grid` (centroids `(F, 3)`, each point's voxel),
    coarse centroids `(C, 3)` and each fine voxel's coarse voxel `(F,)`, the coarse voxels
    on flat surfaces `(C,)`, cluster labels per fine voxel `(F,)`, the clustered fine
    voxels (`clustered` indices, `cloud` their centroids, `tree` over them), and the
    direction into the scene from the origin when the scan is a camera's own frame
    (`camera_away`, `viewpoint_away`; None otherwise)."""

    grid: VoxelGrid
    coarse: np.ndarray
    coarse_of_fine: np.ndarray
    flat_coarse: np.ndarray
    fine_labels: np.ndarray
    clustered: np.ndarray
    cloud: np.ndarray
    tree: cKDTree
    camera_away: np.ndarray | None

    @property
    def fine(self) -> np.ndarray:
        """Fine voxel centroids `(F, 3)`."""
        return self.grid.centroids

    @property
    def fine_of_point(self) -> np.ndarray:
        """Each input point's fine voxel `(N,)`."""
        return self.grid.voxel_of_point

    def on_points(self, fine_values: np.ndarray) -> np.ndarray:
        """Per-fine-voxel values `(F,)` carried to every input point `(N,)`."""
        return fine_values[self.fine_of_point]

    def cloud_to_points(self, cloud_mask: np.ndarray) -> np.ndarray:
        """A mask over the clustered fine voxels carried to every input point `(N,)`."""
        fine_mask = np.zeros(len(self.fine), dtype=bool)
        fine_mask[self.clustered] = cloud_mask
        return self.on_points(fine_mask)


@dataclass
class _Detection:
    """The node search at one bar diameter: the filter's result, every checked node, the
    away-from-camera direction the nodes agree on (None if unknown) and the noise (m) the
    fits were judged by."""

    diameter: float
    filtered: FilterResult
    checked: list[CheckedNode]
    away: np.ndarray | None
    noise: float


def checked_points(points: np.ndarray) -> np.ndarray:
    """Points as a float64 `(N, 3)` array, refused with a ScanError if unusable."""
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ScanError(f"points must have shape (N, 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ScanError("points hold NaN or infinite coordinates")
    return array


def checked_transform(t_prev: np.ndarray | None) -> np.ndarray | None:
    """T-prev as a `(4, 4)` float64 rigid transform (or None), refused if it is not one."""
    if t_prev is None:
        return None
    matrix = np.asarray(t_prev, dtype=float)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise ScanError(f"t_prev must be a finite 4x4 matrix, got shape {matrix.shape}")
    rotation = matrix[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-5):
        raise ScanError("t_prev is not a rigid transform (its rotation is not orthonormal)")
    return matrix


def perceive(
    points: np.ndarray,
    colors: np.ndarray | None = None,
    t_prev: np.ndarray | None = None,
    up: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 1.0),
    params: PerceptionParams | None = None,
    order: str = "paper",
) -> PerceptionResult:
    """Detect, check, order and crop the rebar nodes of a scan `(N, 3)` (metres).

    `t_prev` `(4, 4)`, the pre-detection pose near some node, only tells whether it found
    the mesh (`t_prev_source`): every cluster holding a verified node is rebar, and the
    bars' curvature orients the frames, so a wrong T-prev costs nothing. `up` `(3,)` is
    the scan's vertical. `order` is `paper`, `serpentine` or three signed axes (see
    `parse_order`). `colors` are accepted for the API and not used.
    """
    del colors  # geometry alone decides; colours vary too much between scans
    timer = StageTimer()
    points, t_prev = checked_points(points), checked_transform(t_prev)
    params = params or PerceptionParams()
    keys, serpentine = parse_order(order)
    up_axis = np.asarray(up, dtype=float) / np.linalg.norm(up)
    rng = np.random.default_rng(params.seed)
    with timer("intake"):
        intake = take_in(points)  # bounded cost: refuses, sets stray points aside, thins
    scan = _prepare(intake.points, params, timer)
    if scan is None:
        return _empty_result(intake, t_prev, params, timer)
    detection = _detect(scan, params, rng, timer)
    if scan.camera_away is not None:  # the camera at the origin: its rays are known
        with timer("fit"):
            detection = _centered_in_view(detection, scan, params)
    with timer("select"):
        nodes = merge_duplicates(detection.checked, max(2 * detection.diameter, 0.04))
        rebar_fine, t_prev_source = _rebar_selection(scan, nodes, t_prev, params)
    with timer("frames"):
        frame = _frame(scan.fine[rebar_fine], nodes, up_axis, detection.away, scan.fine)
    with timer("order"):
        nodes, tolerance = _ordered(nodes, frame, detection.diameter, params, keys, serpentine)
    centers = np.array([n.center for n in nodes]).reshape(-1, 3)
    with timer("crops"):
        crops = _crops(intake.points, scan, rebar_fine, centers, params)
    result = _result(
        scan, detection, nodes, crops, frame, rebar_fine, tolerance, t_prev_source, timer, intake
    )
    return intake.over_input(result)


def _crops(
    points: np.ndarray,
    scan: _Scan,
    rebar_fine: np.ndarray,
    centers: np.ndarray,
    params: PerceptionParams,
) -> list[np.ndarray]:
    """Node crops from the input points of the rebar clusters (a point lies at most a
    voxel diagonal from its voxel's centroid)."""
    if len(centers) == 0:
        return []
    reach = np.sqrt(3) * params.voxel_size_m
    return voxel_crops(
        points,
        scan.grid,
        scan.tree,
        scan.clustered,
        centers,
        params.crop_radius_m,
        reach,
        usable=rebar_fine[scan.clustered],
    )


def _prepare(points: np.ndarray, params: PerceptionParams, timer: StageTimer) -> _Scan | None:
    """Voxel grids, flat surfaces and DBSCAN clusters of a scan (None: nothing clustered)."""
    with timer("voxels"):
        if len(points) == 0:
            return None
        grid = voxel_grid(points, params.voxel_size_m)
        coarse, coarse_of_fine = voxel_downsample(grid.centroids, params.cluster_voxel_m)
    with timer("surfaces"):
        flat_coarse = _flat_surfaces(coarse, params)
    with timer("clusters"):
        fine_labels = _cluster(coarse, flat_coarse, params)[coarse_of_fine]
    clustered = np.flatnonzero(fine_labels >= 0)
    if len(clustered) < 10:
        return None
    cloud = grid.centroids[clustered]
    return _Scan(grid, coarse, coarse_of_fine, flat_coarse, fine_labels, clustered, cloud,
                 cKDTree(cloud), viewpoint_away(cloud))  # fmt: skip


def _detect(
    scan: _Scan, params: PerceptionParams, rng: np.random.Generator, timer: StageTimer
) -> _Detection:
    """The node search, repeated at a better bar diameter when the first guess was off.

    The scan-wide estimate can be thrown by obstacles that look like thick bars, or fail
    on noisy thick bars; the bars fitted at accepted nodes are far more reliable: when
    their diameter differs from the guess by over a quarter, the search runs again at it.
    With no node, or with most fitted candidates rejected, a ladder of stock sizes is
    tried; after a rejected majority, a stock size replaces the estimate only finding
    more clean nodes, and clearly: 1.5 times as many, or accepting 3 times the share of its
    fitted candidates, unless the estimate's own bars did not come out its size.
    The side the bars bulge toward (the camera's) orients the fits, else the view from the
    origin when the scan is a camera's own frame; T-prev never does, so a wrong
    pre-detection cannot cost nodes.
    """
    with timer("scale"):
        diameter, noise, seen_away, estimated = _bar_scale(scan, params, rng)
    away = seen_away if seen_away is not None else scan.camera_away
    spacing, hidden = None, None  # known only for a scan in its camera's frame
    if scan.camera_away is not None:
        pitch = angular_pitch(scan.cloud, scan.tree, params.voxel_size_m)
        spacing = sample_spacing(pitch, params.voxel_size_m)
        surfaces = scan.fine[scan.flat_coarse[scan.coarse_of_fine]]  # lips, walls, boxes
        hidden = HiddenArms(surfaces, pitch, params.voxel_size_m, scan.fine)
    search = partial(_detect_at, scan, noise=noise, params=params, rng=rng, away=away,
                     spacing=spacing, timer=timer, hidden=hidden)  # fmt: skip
    runs = [search(diameter)]
    if params.bar_diameter_m is not None:
        return runs[0]
    fitted = _node_diameter(runs[0].checked)
    if fitted is not None and not _same_size(fitted, diameter):
        runs.append(search(fitted))
    leader = _leader(runs)
    trusted = fitted is not None and estimated  # the scan's own size found nodes
    if trusted and not _poorly_accepted(runs[0]):
        return leader
    ladder = [
        search(size)
        for size in LADDER_DIAMETERS_M
        if all(abs(size - run.diameter) > 0.25 * size for run in runs)
    ]
    if not trusted:  # no node, or a default size that may have found a few by luck
        return max([leader, *ladder], key=_strength)
    # most fitted candidates failed (noise and edge fattening widen far thin bars): a stock
    # size replaces the estimate's run only with clearly more nodes seen cleanly (noisy
    # surfaces give many flagged fits at a wrong size)
    best = max(ladder, key=_clean, default=leader)
    return best if replaces(best, leader) else leader


def _leader(runs: list[_Detection]) -> _Detection:
    """The stronger of the first run and the rerun at its nodes' fitted size; the rerun
    wins when its bars came out the size it searched and the first run's did not, with at
    least as many clean nodes (a first guess a third off the bars accepts a few more nodes,
    flagged and shifted onto their sides: 13 of them, 10 clean, against 12 clean on a
    32 mm mesh)."""
    strongest = max(runs, key=_strength)
    if len(runs) < 2 or strongest is runs[1]:
        return strongest
    first, rerun = runs
    if _its_size(rerun) and not _its_size(first) and _clean(rerun) >= _clean(first):
        return rerun
    return strongest


def _its_size(run: _Detection) -> bool:
    """Whether a run's fitted bars are the size it searched for."""
    fitted = _node_diameter(run.checked)
    return fitted is not None and _same_size(fitted, run.diameter)


def replaces(stock: _Detection, leader: _Detection) -> bool:
    """Whether a stock size's run replaces the estimate's after most of the estimate's
    fits failed: with more clean and accepted nodes, and clearly so (LADDER_MARGIN times
    the clean nodes, or SHARE_MARGIN times the share of its fits accepted where the bars
    it fitted are the size it searched: at 20 mm, 32 mm stereo bars gave 6 false nodes).
    A leader whose own bars are not the size it searched has no size to defend: more
    suffices (a real ToF frame: searched 22 mm, fitted 32 mm, 10 clean nodes, against
    13 clean at the 12 mm stock size, which found 6 of 7 crossings to its 4)."""
    more = _clean(stock) > _clean(leader) and _accepted(stock) > _accepted(leader)
    clearly = (
        not _its_size(leader)
        or _clean(stock) > LADDER_MARGIN * _clean(leader)
        or (_its_size(stock) and _acceptance(stock) > SHARE_MARGIN * _acceptance(leader))
    )
    return more and clearly


LADDER_MARGIN = 1.5  # a stock size must find over this many times the unflagged nodes
SHARE_MARGIN = 3.0  # or accept this many times the share of its fitted candidates


def _same_size(fitted: float, searched: float) -> bool:
    """Whether bars fitted `fitted` m thick are the size searched for: within a quarter."""
    return abs(fitted - searched) <= 0.25 * fitted


def _acceptance(run: _Detection) -> float:
    """Share of a run's fitted candidates that were accepted: at a wrong size most fail
    (a ToF mesh of 16 mm bars searched at 30 mm: 4 of 64; at 12 mm, 7 of 22)."""
    return _accepted(run) / max(sum(c.fit is not None for c in run.checked), 1)


def _clean(run: _Detection) -> int:
    """How many of a run's checked nodes were accepted without a quality flag."""
    return sum(c.accepted and not c.flags for c in run.checked)


def _accepted(run: _Detection) -> int:
    """How many of a run's checked nodes were accepted."""
    return sum(c.accepted for c in run.checked)


def _strength(run: _Detection) -> tuple[int, int, int]:
    """How strongly a run's nodes stand, to rank runs: accepted nodes, then clean ones,
    then the points on their bars (a one-node scene's runs often tie on the counts: a
    speck of a few dozen points fitted at a thin size beside the real node's hundreds)."""
    support = sum(min(bar.count for bar in c.fit.bars) for c in run.checked if c.accepted)
    return _accepted(run), _clean(run), support


POOR_ACCEPTANCE = 0.5  # of the fitted candidates: fewer accepted, the size is doubtful


def _poorly_accepted(run: _Detection) -> bool:
    """Whether under POOR_ACCEPTANCE of a run's fitted candidates were accepted."""
    fitted = sum(c.fit is not None for c in run.checked)  # every accepted node has a fit
    return _accepted(run) < POOR_ACCEPTANCE * fitted


SENSOR_CONE_COS = 0.17  # a single depth frame sees everything within 80 degrees of its axis


def viewpoint_away(cloud: np.ndarray) -> np.ndarray | None:
    """The direction `(3,)` from the scan's origin into the scene when the scan looks like a
    depth camera's own frame (every point ahead of the origin, within 80 degrees of one
    axis, none at it), else None.

    A camera sits at its frame's origin: the side it saw is certain there, while the bars'
    bulge, the other cue, fades once depth noise grows to a bar's size (stereo past 1.5 m).
    """
    distance = np.linalg.norm(cloud, axis=1)
    if len(cloud) < 10 or np.percentile(distance, 1) < 0.05:
        return None
    rays = cloud / distance[:, None]
    axis = rays.mean(axis=0)
    axis /= max(np.linalg.norm(axis), 1e-12)
    return axis if np.percentile(rays @ axis, 0.5) > SENSOR_CONE_COS else None


def _detect_at(
    scan: _Scan,
    diameter: float,
    noise: float,
    params: PerceptionParams,
    rng: np.random.Generator,
    away: np.ndarray | None,
    spacing: Callable[[float], float] | None,
    timer: StageTimer,
    hidden: HiddenArms | None = None,
) -> _Detection:
    """Orthogonal filter, node candidates and bar fits at one bar diameter (metres);
    `spacing` the camera's sampling distance at a range and `hidden` its rays, when the
    scan is in its frame (a node whose one missing arm they show hidden is `partial`)."""
    with timer("filter"):
        filtered = run_orthogonal_filter(scan.cloud, diameter, params, rng)
    with timer("fit"):
        given = away
        checked, away = _checked_nodes(filtered, scan, diameter, noise, away, params)
        fitted = fitted_noise(checked)
        if fitted is not None and fitted > NOISIER * noise + 0.0005:
            # the scan-wide estimate missed the sensor's noise: judge the fits by their own
            checked, away = _checked_nodes(filtered, scan, diameter, fitted, given, params)
            noise = fitted
        if hidden is not None:  # judged like the others from here on
            checked = accept_hidden_arms(checked, hidden, diameter, noise, params)
        checked = reject_sparse_nodes(reject_rough_nodes(checked))
        if spacing is not None:
            reach = params.fit_radius_factor * diameter  # the fits' window
            visible = None if hidden is None else length_in_view(checked, hidden, reach, noise)
            checked = reject_thin_nodes(checked, spacing, visible)
        checked = reject_curled_nodes(checked, scan.cloud, scan.tree)
    return _Detection(diameter, filtered, checked, away, noise)


def _centered_in_view(detection: _Detection, scan: _Scan, params: PerceptionParams) -> _Detection:
    """The chosen size search with its accepted nodes' centers measured across the camera's
    view (`view_centers`); after the choice, which counts nodes and never reads centers."""
    checked = centered_in_view(
        detection.checked, scan.cloud, scan.tree, detection.diameter, detection.noise,
        detection.away, params,
    )  # fmt: skip
    return replace(detection, checked=checked)


def _node_diameter(checked: list[CheckedNode]) -> float | None:
    """Diameter (metres) of the thicker bar at the median accepted node, None without nodes.

    Per node the thicker of its two bars, so a mesh of thin and thick bars gives the thick
    one; the median, so a few false nodes on obstacles do not move it.
    """
    radii = [max(bar.radius for bar in c.fit.bars) for c in checked if c.accepted and c.fit]
    return float(2 * np.median(radii)) if radii else None


def _result(
    scan: _Scan,
    detection: _Detection,
    nodes: list[CheckedNode],
    crops: list[np.ndarray],
    frame: np.ndarray,
    rebar_fine: np.ndarray,
    tolerance: float,
    t_prev_source: str,
    timer: StageTimer,
    intake: Intake,
) -> PerceptionResult:
    """Assemble the public result with its debug layers over the intake's points."""
    camera_frame = scan.camera_away is not None
    detected = [
        _detected(i, n, c, frame, camera_frame)
        for i, (n, c) in enumerate(zip(nodes, crops, strict=True))
    ]
    measured = _measured_diameter(nodes, detection.diameter)
    diagnosis = diagnose(intake, scan, detection, len(detected), measured)
    rejected = [c for c in detection.checked if not c.accepted]
    origin = scan.fine[rebar_fine].mean(axis=0) if rebar_fine.any() else np.zeros(3)
    return PerceptionResult(
        nodes=detected,
        cluster_labels=scan.on_points(scan.fine_labels),
        surface_mask=scan.on_points(scan.flat_coarse[scan.coarse_of_fine]),
        rebar_mask=scan.on_points(rebar_fine),
        filter_mask=scan.cloud_to_points(detection.filtered.point_mask()),
        node_labels=_node_labels(scan, detection, [n.center for n in detected]),
        global_frame=make_transform(frame, origin),
        timings_ms=timer.finish(),
        t_prev_source=t_prev_source,
        bar_diameter_m=measured,
        order_tolerance_m=tolerance,
        rejected_centers=np.array([c.center for c in rejected]).reshape(-1, 3),
        rejected_reasons=tuple(c.reason for c in rejected),
        diagnosis=diagnosis,
    )


def _flat_surfaces(coarse: np.ndarray, params: PerceptionParams) -> np.ndarray:
    """Mask `(C,)` of coarse voxels on large flat surfaces (none when switched off)."""
    if not params.remove_flat_surfaces:
        return np.zeros(len(coarse), dtype=bool)
    return flat_surface_mask(coarse, params.surface_distance_m, seed=params.seed)


def _cluster(coarse: np.ndarray, flat: np.ndarray, params: PerceptionParams) -> np.ndarray:
    """DBSCAN labels `(C,)` of the coarse voxels off flat surfaces (-1 elsewhere); small
    clusters join a big one within twice Eps, or are left as noise."""
    labels = np.full(len(coarse), -1, dtype=np.int64)
    open_voxels = np.flatnonzero(~flat)
    points = coarse[open_voxels]
    raw = dbscan_labels(points, params.cluster_eps_m, params.cluster_min_points)
    big = drop_small_clusters(raw, params.min_cluster_points)
    labels[open_voxels] = attach_fragments(points, raw, big, 2 * params.cluster_eps_m)
    return labels


def _bar_scale(
    scan: _Scan, params: PerceptionParams, rng: np.random.Generator
) -> tuple[float, float, np.ndarray | None, bool]:
    """Bar diameter, sensor noise (metres), the away direction the bars' curvature shows,
    and whether the scan gave an estimate: the given diameter, else the scan's large-bar
    estimate, else the default.

    The filter and the fits scale with the larger bars of a mesh that mixes sizes: at
    that scale thin bars still look like lines, while at a thin bar's scale a thick bar's
    surface looks like a plane.
    """
    pool = scan.coarse[np.unique(scan.coarse_of_fine[scan.clustered])]
    estimate = estimate_bar_diameter(scan.cloud, pool, rng)
    if estimate is None:
        return params.bar_diameter_m or params.default_bar_diameter_m, 0.0, None, False
    return params.bar_diameter_m or estimate.large, estimate.noise, estimate.away, True


def _checked_nodes(
    filtered: FilterResult,
    scan: _Scan,
    diameter: float,
    noise: float,
    away: np.ndarray | None,
    params: PerceptionParams,
) -> tuple[list[CheckedNode], np.ndarray | None]:
    """Find and check nodes, all oriented by one away direction when one is known.

    Without a known direction the best-supported candidates orient themselves by their bars'
    curvature and vote on the away direction the others then use. If none of them is a
    node, every node orients itself; they then vote, and the fits (accepted or not) that
    disagree with the vote are redone with it.
    """
    cloud, tree = scan.cloud, scan.tree
    kept, scores = filtered.kept_points, filtered.score[filtered.kept]
    if away is None:
        away = _away_by_curvature(kept, cloud, tree, diameter, noise, params)
    checked = detect_nodes(kept, scores, cloud, tree, diameter, noise, away, params)
    if away is not None:
        return checked, away
    normals = np.array([c.fit.normal for c in checked if c.accepted]).reshape(-1, 3)
    if len(normals) == 0:
        return checked, None
    away = _consensus_direction(normals)
    redo = [i for i, c in enumerate(checked) if c.fit is not None and c.fit.normal @ away < 0]
    again = check_candidates(
        [checked[i].candidate for i in redo], cloud, tree, diameter, noise, away, params
    )
    for i, refit in zip(redo, again, strict=True):
        checked[i] = refit
    return checked, away


def _away_by_curvature(
    kept: np.ndarray,
    cloud: np.ndarray,
    tree: cKDTree,
    diameter: float,
    noise: float,
    params: PerceptionParams,
    voters: int = 8,
) -> np.ndarray | None:
    """The away-from-camera direction `(3,)` the best `voters` candidates agree on, or None."""
    _, candidates = node_candidates(kept, params.node_eps_factor * diameter, params.node_min_points)
    best = sorted(candidates, key=lambda c: -c.count)[:voters]
    checked = check_candidates(best, cloud, tree, diameter, noise, None, params)
    normals = np.array([c.fit.normal for c in checked if c.accepted]).reshape(-1, 3)
    return _consensus_direction(normals) if len(normals) else None


def _consensus_direction(normals: np.ndarray) -> np.ndarray:
    """Unit mean `(3,)` of normals `(K, 3)` taken as one axis, on the majority's side."""
    axis = (normals * np.sign(normals @ normals[0])[:, None]).sum(axis=0)
    side = np.sign(np.sum(np.sign(normals @ axis))) or 1.0
    return side * axis / np.linalg.norm(axis)


def _rebar_selection(
    scan: _Scan, nodes: list[CheckedNode], t_prev: np.ndarray | None, params: PerceptionParams
) -> tuple[np.ndarray, str]:
    """Mask `(F,)` of the fine voxels in rebar clusters (those holding a node), and whether
    T-prev found the mesh (`given`, `given:missed-mesh`) or there was none (the fallback)."""
    centers = np.array([n.center for n in nodes]).reshape(-1, 3)
    cloud_labels = scan.fine_labels[scan.clustered]
    node_clusters = cloud_labels[scan.tree.query(centers)[1]] if len(nodes) else np.zeros(0, int)
    rebar_fine = np.isin(scan.fine_labels, rebar_clusters(node_clusters))
    if t_prev is None:
        return rebar_fine, FALLBACK_SOURCE
    reference = reference_counts(
        scan.fine,
        scan.fine_labels,
        t_prev[:3, 3],
        params.reference_radius_m,
        params.reference_search_m,
    )
    found = reference_cluster(node_clusters, reference) is not None
    return rebar_fine, "given" if found else MISSED_SOURCE


def _frame(
    rebar_points: np.ndarray,
    nodes: list[CheckedNode],
    up: np.ndarray,
    away: np.ndarray | None,
    fine: np.ndarray,
) -> np.ndarray:
    """The ordering frame `(3, 3)`; with no away direction, the camera is at the origin."""
    cloud = rebar_points if len(rebar_points) >= 3 else fine
    if away is None:
        mean = cloud.mean(axis=0)
        away = mean / np.linalg.norm(mean) if np.linalg.norm(mean) > 1e-9 else np.array([0, 1.0, 0])
    normals = np.array([n.fit.normal for n in nodes if n.fit is not None]).reshape(-1, 3)
    return ordering_frame(cloud, normals, up, away)


def _ordered(
    nodes: list[CheckedNode],
    frame: np.ndarray,
    diameter: float,
    params: PerceptionParams,
    keys: tuple[str, str, str],
    serpentine: bool,
) -> tuple[list[CheckedNode], float]:
    """The nodes in tying order and the grouping tolerance used (half the bar spacing)."""
    centers = np.array([n.center for n in nodes]).reshape(-1, 3)
    tolerance = params.order_tolerance_m
    if tolerance is None:
        spacing = estimate_spacing(centers, frame, same_layer_m=max(3 * diameter, 0.03))
        tolerance = 0.5 * spacing if spacing is not None else 0.05
    # layers by the bars' measured size: the search scale can run well above it
    layers = layer_tolerance(tolerance, _measured_diameter(nodes, diameter))
    order = order_nodes(centers, frame, tolerance, keys, serpentine, layers)
    return [nodes[i] for i in order], tolerance


def _detected(
    index: int, node: CheckedNode, crop: np.ndarray, frame: np.ndarray, camera_frame: bool
) -> DetectedNode:
    """The public form of an accepted node (accepted nodes always have a fit); in the
    camera's own frame (`camera_frame`) its tying frame faces away from the camera."""
    fit = node.fit
    radii = (fit.bars[0].radius, fit.bars[1].radius)
    tying = node_frame(fit, node.center, frame, camera_frame)
    return DetectedNode(index, node.center, tying, crop, node.flags, radii)


def _measured_diameter(nodes: list[CheckedNode], searched: float) -> float:
    """Median diameter (metres) of the bars fitted at the nodes, else the searched one."""
    radii = [bar.radius for node in nodes if node.fit for bar in node.fit.bars]
    return float(2 * np.median(radii)) if radii else searched


def _node_labels(scan: _Scan, detection: _Detection, centers: list[np.ndarray]) -> np.ndarray:
    """Per input point `(N,)`: the tying index of the node whose filter points it fed, the
    nearest node within two bar diameters of its passing candidate (-1: none)."""
    filtered = detection.filtered
    label = np.full(len(filtered.candidates), -1, dtype=np.int64)
    if centers:
        distance, index = cKDTree(np.array(centers)).query(filtered.candidates)
        label = np.where(filtered.kept & (distance < 2 * detection.diameter), index, -1)
    fine_label = np.full(len(scan.fine), -1, dtype=np.int64)
    fine_label[scan.clustered] = label[filtered.point_candidates()]
    return scan.on_points(fine_label)


def _empty_result(
    intake: Intake, t_prev: np.ndarray | None, params: PerceptionParams, timer: StageTimer
) -> PerceptionResult:
    """A result without nodes, over the input points, for a scan with nothing clustered."""
    count = intake.n_input
    none = np.zeros(count, dtype=bool)
    return PerceptionResult(
        nodes=[],
        cluster_labels=np.full(count, -1, dtype=np.int64),
        surface_mask=none,
        rebar_mask=none.copy(),
        filter_mask=none.copy(),
        node_labels=np.full(count, -1, dtype=np.int64),
        global_frame=np.eye(4),
        timings_ms=timer.finish(),
        t_prev_source="given" if t_prev is not None else FALLBACK_SOURCE,
        bar_diameter_m=params.bar_diameter_m or params.default_bar_diameter_m,
        diagnosis=diagnose(intake),
    )
