"""`rebartie eval poses`: the paper's Fig. 9 (R_s and E_r against T_g) for the pose sampler.

For each scene of each suite the node model runs on node crops, either perception's
(`--crops perception`: the whole pipeline, detected nodes matched to the truth within
1 cm, missed nodes count as failures) or balls around the true centers jittered by
`--jitter-mm` (`--crops truth`). Baselines show what the model adds: perception's node
frame used as the pose, and the PCA frame of the crop; `model, unrefined` is the model's
pose before its refinement on the bars, `model, not anchored` its refined pose at its own
tying point (on perception's crops the tying point moves to perception's node center
when the model's lies within the anchoring gate, and the pose is reviewed against
perception's node frame: camera side, bisector of the bars). Writes `reports/poses.md` and
`reports/poses_fig9.png`.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rebartie.shared import NODE_CROP_RADIUS_M, metrics, se3

THRESHOLDS = np.round(np.arange(1, 11) / 10, 1)  # T_g from 0.1 to 1
PAPER_PEAK_RS = {"test-2": 74.50, "test-5": 69.52, "test-8": 79.63}  # Fig. 9 at T_g = 1
PAPER_ER = 0.6  # "about 0.6 for every threshold"
METHODS = ("model", "model, not anchored", "model, unrefined", "perception frame", "PCA frame")


@dataclass
class SuiteResult:
    """Per-method pose scores of every scene of one suite, and the time spent per node."""

    suite: str
    scores: dict[str, list[metrics.PoseScores]] = field(default_factory=dict)
    node_seconds: list[float] = field(default_factory=list)
    detection: list[metrics.NodeMatch] = field(default_factory=list)
    refined: list[bool] = field(default_factory=list)  # per model pose: refinement accepted
    anchored: list[bool] = field(default_factory=list)  # per model pose: on the node center
    flagged: list[bool] = field(default_factory=list)  # per model pose: needs_review
    checked: list[bool] = field(default_factory=list)  # per model pose: the review's reasons
    confidence: list[float] = field(default_factory=list)  # per model pose

    def add(self, method: str, score: metrics.PoseScores) -> None:
        self.scores.setdefault(method, []).append(score)


def unanchored(estimate) -> np.ndarray:
    """The estimate's pose `(4, 4)` at the model's own tying point (the refinement on the
    bars turns a pose about it, so that is the consensus pose's position)."""
    pose = estimate.pose.copy()
    pose[:3, 3] = estimate.model_pose[:3, 3]
    return pose


def pca_frame(crop: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """The crop's PCA frame `(4, 4)` at its mean: z the least-variance axis, turned away
    from the camera position `(3,)`, x the most-variance axis."""
    mean = crop.mean(0)
    _, vectors = np.linalg.eigh(np.cov((crop - mean).T))
    z = vectors[:, 0] if vectors[:, 0] @ (mean - camera) > 0 else -vectors[:, 0]
    return se3.make_transform(se3.frame_from_axes(z, vectors[:, 2]), mean)


def truth_crops(scene, rng: np.random.Generator, jitter_m: float) -> list[np.ndarray]:
    """Ball crops of the rebar points around each true center, jittered by `jitter_m` std."""
    from rebartie.shared.scene import LABEL_REBAR

    rebar = scene.points[scene.labels == LABEL_REBAR]
    out = []
    for node in scene.nodes:
        center = node.center + rng.normal(0, jitter_m, 3)
        out.append(rebar[np.linalg.norm(rebar - center, axis=1) <= NODE_CROP_RADIUS_M])
    return out


def evaluate_truth_crops(scene, sampler, result: SuiteResult, args, rng) -> None:
    """Score the model and the PCA frame on jittered ball crops of every true node."""
    crops = truth_crops(scene, rng, args.jitter_mm / 1000)
    truth = np.stack([n.pose for n in scene.nodes])
    start = time.perf_counter()
    estimates = sampler.sample(crops, n_samples=args.samples, seed=args.seed)
    result.node_seconds.append((time.perf_counter() - start) / len(crops))
    camera = scene.camera_pose[:3, 3]
    result.add("model", metrics.score_poses(np.stack([e.pose for e in estimates]), truth))
    unrefined = np.stack([e.model_pose for e in estimates])
    result.add("model, unrefined", metrics.score_poses(unrefined, truth))
    result.refined.extend(e.refined for e in estimates)
    pca = np.stack([pca_frame(c, camera) for c in crops])
    result.add("PCA frame", metrics.score_poses(pca, truth))


@dataclass(frozen=True)
class PerceivedPoses:
    """The node model's estimates at the nodes perception found and matched to the truth
    (`nodes`, `estimates` and `truth (K, 4, 4)` in the same order), and the match."""

    match: metrics.NodeMatch
    nodes: list
    estimates: list
    truth: np.ndarray
    n_nodes: int
    seconds_per_node: float


def perceived_poses(scene, planner, samples: int | None, seed: int) -> PerceivedPoses:
    """The whole pipeline on one scene: predetect, perceive, the node model on the found
    nodes' crops (matched to the truth within 1 cm), reviewed against their frames."""
    from rebartie.perception import perceive

    truth = np.stack([n.pose for n in scene.nodes])
    t_prev = None
    if planner.predetect is not None:
        t_prev = planner.predetect.sample([scene.points], seed=seed)[0].pose
    perception = perceive(scene.points, t_prev=t_prev)
    match = metrics.match_nodes(truth[:, :3, 3], perception.centers)
    nodes = [perception.nodes[i] for i in match.detected_index]
    if not nodes:
        return PerceivedPoses(match, [], [], np.zeros((0, 4, 4)), len(truth), 0.0)
    start = time.perf_counter()
    estimates = planner.node.sample(
        [n.crop for n in nodes],
        n_samples=samples,
        seed=seed,
        scenes=[scene.points] * len(nodes),
        anchors=np.array([n.center for n in nodes]),
        frames=np.stack([n.frame for n in nodes]),
        node_flags=[n.flags for n in nodes],
    )
    seconds = (time.perf_counter() - start) / len(nodes)
    return PerceivedPoses(match, nodes, estimates, truth[match.truth_index], len(truth), seconds)


def evaluate_perception(scene, planner, result: SuiteResult, args, index: int) -> None:
    """Score the whole pipeline on scene `index`: perception's crops, matched to the truth
    within 1 cm; with `args.records`, its nodes' confidence records are cached there."""
    perceived = perceived_poses(scene, planner, args.samples, args.seed)
    if args.records is not None and args.samples is None:  # as `eval calibrate` samples
        from rebartie.pose_sampler import calibration

        path = calibration.cache_path(args.records, result.suite, index, args.seed)
        calibration.write_records(
            path, calibration.perceived_records(perceived, result.suite, index)
        )
    result.detection.append(perceived.match)
    nodes, estimates, n_nodes = perceived.nodes, perceived.estimates, perceived.n_nodes
    if not nodes:
        for method in METHODS:
            result.add(method, metrics.score_poses(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)),
                                                   n_nodes=n_nodes))  # fmt: skip
        return
    result.node_seconds.append(perceived.seconds_per_node)
    camera = scene.camera_pose[:3, 3]
    result.refined.extend(e.refined for e in estimates)
    result.anchored.extend(e.anchored for e in estimates)
    result.flagged.extend(e.needs_review for e in estimates)
    result.checked.extend(bool(e.checks) for e in estimates)
    result.confidence.extend(e.confidence for e in estimates)
    poses = {
        "model": np.stack([e.pose for e in estimates]),
        "model, not anchored": np.stack([unanchored(e) for e in estimates]),
        "model, unrefined": np.stack([e.model_pose for e in estimates]),
        "perception frame": np.stack([n.frame for n in nodes]),
        "PCA frame": np.stack([pca_frame(n.crop, camera) for n in nodes]),
    }
    for method, predicted in poses.items():
        result.add(method, metrics.score_poses(predicted, perceived.truth, n_nodes=n_nodes))


def evaluate_suite(suite: str, args, planner) -> SuiteResult:
    """Run the chosen evaluation over `args.count` scenes of a suite from `args.first`."""
    from rebartie.shared.scene import generate_scene
    from rebartie.shared.scene.suites import suite_specs

    result, rng = SuiteResult(suite), np.random.default_rng(args.seed)
    specs = suite_specs(suite, args.first + args.count)[args.first :]
    for index, spec in enumerate(specs, start=args.first):
        scene = generate_scene(spec)
        if args.crops == "truth":
            evaluate_truth_crops(scene, planner.node, result, args, rng)
        else:
            evaluate_perception(scene, planner, result, args, index)
    return result


def method_summary(scores: list[metrics.PoseScores]) -> dict:
    """R_s per T_g (%), E_r overall and over successes per T_g, median/p90 errors."""
    distance = np.concatenate([s.distance for s in scores])
    position = np.concatenate([s.position_mm for s in scores])
    angle = np.concatenate([s.angle_deg for s in scores])
    success = [100 * metrics.success_rate(scores, t) for t in THRESHOLDS]
    er_success = [float(distance[distance < t].mean()) if (distance < t).any() else np.nan
                  for t in THRESHOLDS]  # fmt: skip

    def stat(values: np.ndarray, q: float) -> float:
        return float(np.percentile(values, q)) if len(values) else float("nan")

    return {
        "rs": success, "er": metrics.prediction_error(scores), "er_success": er_success,
        "position_median_mm": stat(position, 50), "position_p90_mm": stat(position, 90),
        "angle_median_deg": stat(angle, 50), "angle_p90_deg": stat(angle, 90),
        "poses": len(distance), "nodes": sum(s.n_nodes for s in scores),
    }  # fmt: skip


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `rebartie eval poses`."""
    parser = subparsers.add_parser(
        "poses",
        help="pose accuracy against the paper's Fig. 9 (R_s, E_r against T_g)",
        description=__doc__.split("\n\n")[1],
    )
    parser.add_argument("--suite", default="test-2,test-5,test-8", help="comma-separated suites")
    parser.add_argument("--count", type=int, default=10, help="scenes per suite (paper: 50)")
    parser.add_argument("--first", type=int, default=0, help="index of the first scene")
    parser.add_argument("--crops", choices=("perception", "truth"), default="perception")
    parser.add_argument("--jitter-mm", type=float, default=3.0, help="truth-crop center jitter")
    parser.add_argument("--samples", type=int, help="Langevin samples per node")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", type=Path, default=Path("reports"), help="report folder")
    parser.add_argument(
        "--records", type=Path, help="cache the nodes' confidence records (`eval calibrate`)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Evaluate every suite, print a summary line per suite and method, write the report."""
    from rebartie.pose_sampler.models import LoadedModels
    from rebartie.pose_sampler.report import write_report

    planner = LoadedModels(device=args.device)
    results = []
    for suite in args.suite.split(","):
        result = evaluate_suite(suite.strip(), args, planner)
        results.append(result)
        for method, scores in result.scores.items():
            summary = method_summary(scores)
            print(f"{result.suite:8s} {method:17s} R_s(T_g=1) {summary['rs'][-1]:5.1f}%  "
                  f"E_r {summary['er']:.3f}  position {summary['position_median_mm']:.2f} mm  "
                  f"angle {summary['angle_median_deg']:.2f} deg")  # fmt: skip
    write_report(results, args, planner)
    print(f"report: {args.out / 'poses.md'}")
    return 0
