"""`rebartie eval calibrate`: fit the node model's confidence to its strict success.

Runs the whole pipeline (predetect, perceive, node model) on training scenes (`--fit`
indices of every suite) and on held-out ones (`--held-out`), records each found node's
evidence features (`confidence.pose_features`) and whether its pose was within
`metrics.STRICT_MM` and 10 degrees, fits a logistic regression on the training records,
chooses the review bound on them alone, and writes the calibration file shipped with the
sampler and a report of the held-out reliability (`calibration.md`, `reliability.png`).
Per-scene records are cached, so a refit reads them back instead of sampling again
(`rebartie eval poses --records` caches those of the scenes it evaluates).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rebartie.pose_sampler.confidence import (
    CALIBRATION_FILE,
    SAMPLE_FEATURES,
    VERSION,
    ConfidenceCalibration,
    derived_features,
    fit_logistic,
    needs_review,
)
from rebartie.shared import metrics

CLEAN_SUITES = ("test-2", "test-5", "test-8")
REALISM_SUITES = (
    "real-stereo", "real-tof", "real-structured", "real-skew",
    "real-bent", "real-cage", "real-oblique", "real-wall",
)  # fmt: skip
# the few features the shipped model uses (see `FEATURES` for their meaning)
MODEL_FEATURES = (
    "agreement", "spread_deg", "refine_turn_deg", "offset_deg", "tilt_deg", "frame_deg",
    "anchor_log_mm", "clearance_mm", "log_points", "flag_partial", "flag_sparse",
    "flag_noisy", "flag_cluttered", "review_checks",
    "roughness_log_mm", "spacing_log_mm", "spread_log_mm", "flag_corner",
)  # fmt: skip
FOLDS = 5  # the review bound is chosen on out-of-fold probabilities (scene index mod 5)
CACHE_KEY = f"v{VERSION}:" + ",".join(SAMPLE_FEATURES)
STRICT_DEG = max(metrics.STRICT_DEG)
# the goals: wrong poses without the flag over the realism suites, flagged on clean scans
GOAL_WRONG_UNFLAGGED, GOAL_CLEAN_FLAGGED = 0.005, 0.05


@dataclass(frozen=True)
class NodeRecord:
    """One found node's evidence and outcome: its scene, the review's own reasons
    (`checks`), the features, and the pose's errors against the truth; for telling the
    sampler's errors from perception's: perception's node center and frame against the
    truth (`center_mm`, `frame_deg`; nan: not recorded), the model's pose before its
    refinement, anchoring and review (`model_deg`), and perception's node `flags`."""

    suite: str
    index: int
    checks: list[str]
    features: dict[str, float]
    position_mm: float
    angle_deg: float
    center_mm: float = float("nan")
    frame_deg: float = float("nan")
    model_deg: float = float("nan")
    flags: list[str] = dataclasses.field(default_factory=list)

    def __post_init__(self) -> None:  # the review's count and the logs, as the sampler adds them
        self.features.setdefault("review_checks", float(len(self.checks)))
        for name, value in derived_features(self.features).items():
            self.features.setdefault(name, value)

    @property
    def right(self) -> bool:
        return self.position_mm <= metrics.STRICT_MM and self.angle_deg <= STRICT_DEG


def scene_records(planner, suite: str, index: int, seed: int) -> list[NodeRecord]:
    """The records of every found node of scene `index` of `suite`."""
    from rebartie.pose_sampler.evaluation import perceived_poses
    from rebartie.shared.scene import generate_scene
    from rebartie.shared.scene.suites import suite_specs

    scene = generate_scene(suite_specs(suite, index + 1)[index])
    return perceived_records(perceived_poses(scene, planner, None, seed), suite, index)


def perceived_records(perceived, suite: str, index: int) -> list[NodeRecord]:
    """The records of the found nodes of an `evaluation.PerceivedPoses`."""
    if not perceived.estimates:
        return []
    truth = perceived.truth
    scores = metrics.score_poses(np.stack([e.pose for e in perceived.estimates]), truth)
    frames = metrics.score_poses(np.stack([n.frame for n in perceived.nodes]), truth)
    model = metrics.score_poses(np.stack([e.model_pose for e in perceived.estimates]), truth)
    centers = 1000 * np.linalg.norm(
        np.stack([n.center for n in perceived.nodes]) - truth[:, :3, 3], axis=1
    )
    return [
        NodeRecord(
            suite,
            index,
            list(e.checks),
            dict(e.features),
            float(scores.position_mm[k]),
            float(scores.angle_deg[k]),
            float(centers[k]),
            float(frames.angle_deg[k]),
            float(model.angle_deg[k]),
            list(node.flags),
        )
        for k, (e, node) in enumerate(zip(perceived.estimates, perceived.nodes, strict=True))
    ]


def cache_path(cache: Path, suite: str, index: int, seed: int) -> Path:
    """Where the records of scene `index` of `suite`, sampled with `seed`, are cached."""
    return Path(cache) / f"{suite}-{index:03d}-seed{seed}.json"


def write_records(path: Path, records: list[NodeRecord]) -> list[dict]:
    """Cache `records` in `path` (its folder is made); their dicts."""
    rows = [asdict(r) for r in records]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": CACHE_KEY, "records": rows}))
    return rows


_PLANNER = None  # one per worker process


def _worker_start() -> None:
    import torch

    from rebartie.pose_sampler.models import LoadedModels

    global _PLANNER
    torch.set_num_threads(1)
    _PLANNER = LoadedModels()


def _cached_scene(job: tuple[str, int, int, str]) -> list[dict] | None:
    """The cached records of one scene as dicts; None when not cached (or stale)."""
    suite, index, seed, cache = job
    path = cache_path(Path(cache), suite, index, seed)
    if not path.exists():
        return None
    content = json.loads(path.read_text())
    return content["records"] if content.get("key") == CACHE_KEY else None


def _sampled_scene(job: tuple[str, int, int, str]) -> list[dict]:
    """The records of one scene as dicts, sampled (in a worker) and cached."""
    suite, index, seed, cache = job
    records = scene_records(_PLANNER, suite, index, seed)
    return write_records(cache_path(Path(cache), suite, index, seed), records)


def collect(suites, indices, seed: int, cache: Path, workers: int) -> list[NodeRecord]:
    """Records of every scene `indices` of every suite: cached ones read back, the others
    sampled by `workers` processes."""
    jobs = [(suite, index, seed, str(cache)) for suite in suites for index in indices]
    scenes = {job: _cached_scene(job) for job in jobs}
    missing = [job for job, rows in scenes.items() if rows is None]
    if missing:
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers, initializer=_worker_start) as pool:
            sampled = pool.map(_sampled_scene, missing, chunksize=1)
        scenes.update(zip(missing, sampled, strict=True))
    return [NodeRecord(**row) for job in jobs for row in scenes[job]]


def feature_matrix(records: list[NodeRecord], names=MODEL_FEATURES) -> np.ndarray:
    """Features `(N, F)` of the records, in the order of `names`."""
    return np.array([[r.features[name] for name in names] for r in records], dtype=np.float64)


def outcomes(records: list[NodeRecord]) -> np.ndarray:
    """1 for a right pose (strict success), 0 for a wrong one, `(N,)`."""
    return np.array([r.right for r in records], dtype=np.float64)


def fit_calibration(
    records: list[NodeRecord], fitted_on: dict, l2: float = 1.0, features=MODEL_FEATURES
) -> ConfidenceCalibration:
    """A logistic calibration of those `features` that vary over `records` (a constant
    one says nothing), fitted on them, its review bound chosen on the same records'
    out-of-fold probabilities (`cross_fitted`, `review_bound`): a fit is surer of the
    poses it was fitted on, so a bound chosen on them let twice the goal's wrong poses
    through on scenes it had not seen (5 folds of training scenes 0-9: 7-10 of 795
    realism poses, against 4-5 with out-of-fold probabilities)."""
    fitted = _fitted(records, features, l2, fitted_on)
    bound = review_bound(records, cross_fitted(records, features, l2))
    return dataclasses.replace(fitted, review_below=bound)


def _fitted(records, features, l2: float, fitted_on: dict) -> ConfidenceCalibration:
    """The logistic calibration of `records` over those of `features` that vary."""
    varying = feature_matrix(records, features).std(0) > 0
    names = tuple(name for name, keep in zip(features, varying, strict=True) if keep)
    mean, scale, coef, intercept = fit_logistic(
        feature_matrix(records, names), outcomes(records), l2
    )
    return ConfidenceCalibration(
        names, tuple(mean), tuple(scale), tuple(coef), intercept, 0.0, fitted_on
    )


def cross_fitted(records: list[NodeRecord], features, l2: float) -> np.ndarray:
    """Each record's probability `(N,)` from a calibration fitted without its scenes
    (`FOLDS` folds by scene index), so the bound is chosen as for scenes not seen."""
    fold = np.array([r.index % FOLDS for r in records])
    probability = np.zeros(len(records))
    for k in np.unique(fold):
        kept = [r for r, f in zip(records, fold, strict=True) if f != k]
        calibration = _fitted(kept, features, l2, {})
        for i in np.flatnonzero(fold == k):
            probability[i] = calibration.probability(records[i].features)
    return probability


def flagged_after(records: list[NodeRecord], probability, bound: float) -> np.ndarray:
    """`needs_review` `(N,)` as the sampler sets it (`confidence.needs_review`)."""
    pairs = zip(records, probability, strict=True)
    return np.array([needs_review(p, bound, r.features) for r, p in pairs])


def flag_figures(records: list[NodeRecord], flagged: np.ndarray) -> tuple[float, float]:
    """Fraction of the records flagged, and of those wrong and not flagged."""
    if not records:
        return float("nan"), float("nan")
    wrong = ~outcomes(records).astype(bool)
    return float(flagged.mean()), float((wrong & ~flagged).mean())


def review_bound(records: list[NodeRecord], probability) -> float:
    """The smallest bound (of a 0.001 grid) at which the wrong poses without a flag over the
    realism suites' records are at most `GOAL_WRONG_UNFLAGGED` of their nodes (flagging
    the fewest poses that meet it)."""
    realism = np.array([r.suite in REALISM_SUITES for r in records])
    kept = [r for r, real in zip(records, realism, strict=True) if real]
    p = np.asarray(probability)[realism]
    for bound in np.round(np.arange(0.0, 1.0005, 0.001), 3):
        _, wrong_unflagged = flag_figures(kept, flagged_after(kept, p, bound))
        if wrong_unflagged <= GOAL_WRONG_UNFLAGGED:
            return float(bound)
    return 1.0


@dataclass(frozen=True)
class Reliability:
    """Predicted confidence against observed strict success in `bins` equal-width bins:
    per bin the count, mean prediction and observed rate (nan when empty); the expected
    calibration error (count-weighted |observed - predicted|) and the Brier score."""

    edges: np.ndarray
    counts: np.ndarray
    predicted: np.ndarray
    observed: np.ndarray
    ece: float
    brier: float


def reliability(probability, right, bins: int = 10) -> Reliability:
    """The reliability of predictions `probability (N,)` of outcomes `right (N,)` (0/1)."""
    p, y = np.asarray(probability, dtype=np.float64), np.asarray(right, dtype=np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(p, edges[1:-1]), 0, bins - 1)
    counts = np.bincount(which, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        predicted = np.bincount(which, p, bins) / counts
        observed = np.bincount(which, y, bins) / counts
    gaps = np.where(counts > 0, np.abs(np.nan_to_num(observed - predicted)), 0.0)
    ece = float((counts * gaps).sum() / max(len(p), 1))
    brier = float(np.mean((p - y) ** 2)) if len(p) else float("nan")
    return Reliability(edges, counts, predicted, observed, ece, brier)


def plot_reliability(curves: dict[str, Reliability], path: Path) -> None:
    """Observed strict success against predicted confidence (top) and counts (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(6, 7), sharex=True,
                                         gridspec_kw={"height_ratios": [3, 1]})  # fmt: skip
    top.plot([0, 1], [0, 1], "k:", label="perfectly calibrated")
    width = 0.8 / (10 * len(curves))
    for shift, (label, curve) in enumerate(curves.items()):
        centers = (curve.edges[:-1] + curve.edges[1:]) / 2
        filled = curve.counts > 0
        top.plot(curve.predicted[filled], curve.observed[filled], "o-",
                 label=f"{label} (ECE {curve.ece:.3f}, Brier {curve.brier:.3f})")  # fmt: skip
        bottom.bar(centers - 0.04 + shift * width, curve.counts, width, label=label)
    top.set(ylabel="observed: within 5 mm and 10 deg", xlim=(0, 1), ylim=(0, 1.02))
    top.legend(fontsize=7, loc="lower right")
    top.grid(alpha=0.3)
    bottom.set(xlabel="predicted confidence", ylabel="poses", yscale="log")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def index_range(text: str) -> range:
    """Scene indices from 'A-B' (both included) or 'A'."""
    first, _, last = text.partition("-")
    try:
        low, high = int(first), int(last or first)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected indices as A-B or A, got {text!r}") from None
    if low < 0 or high < low:
        raise argparse.ArgumentTypeError(f"expected 0 <= A <= B, got {text!r}")
    return range(low, high + 1)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `rebartie eval calibrate`."""
    parser = subparsers.add_parser(
        "calibrate",
        help="fit the node model's confidence to strict pose success (held-out report)",
        description=__doc__.split("\n\n")[1],
    )
    suites = ",".join(CLEAN_SUITES + REALISM_SUITES)
    parser.add_argument("--suite", default=suites, help="comma-separated suites")
    parser.add_argument("--fit", type=index_range, default=index_range("0-14"),
                        help="training scene indices of every suite (A-B)")  # fmt: skip
    parser.add_argument("--held-out", type=index_range, default=index_range("35-49"),
                        help="held-out scene indices of every suite (A-B)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="processes sampling scenes")
    parser.add_argument("--cache", type=Path, default=Path("out/calibration-cache"))
    parser.add_argument("--calibration", type=Path, default=CALIBRATION_FILE,
                        help="the calibration file to write")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("reports/poses-realism"))
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Collect the records, fit on the training scenes, write the file and the report."""
    from rebartie.pose_sampler.calibration_report import write_calibration_report

    if set(args.fit) & set(args.held_out):
        raise SystemExit("--fit and --held-out scenes must not overlap")
    suites = [s.strip() for s in args.suite.split(",")]
    train = collect(suites, args.fit, args.seed, args.cache, args.workers)
    held_out = collect(suites, args.held_out, args.seed, args.cache, args.workers)
    fitted_on = {
        "suites": suites, "scenes": f"{args.fit.start}-{args.fit.stop - 1}",
        "seed": args.seed, "poses": len(train), "wrong": int(len(train) - outcomes(train).sum()),
        "command": calibrate_command(args),
    }  # fmt: skip
    calibration = fit_calibration(train, fitted_on)
    args.calibration.write_text(json.dumps(calibration.to_dict(), indent=2) + "\n")
    print(f"calibration: {args.calibration} (review below {calibration.review_below:.3f})")
    write_calibration_report(calibration, train, held_out, args)
    print(f"report: {args.out / 'calibration.md'}")
    return 0


def calibrate_command(args: argparse.Namespace) -> str:
    """The command line that regenerates the calibration."""
    return (
        f"rebartie eval calibrate --suite {args.suite} "
        f"--fit {args.fit.start}-{args.fit.stop - 1} "
        f"--held-out {args.held_out.start}-{args.held_out.stop - 1} --seed {args.seed}"
    )
