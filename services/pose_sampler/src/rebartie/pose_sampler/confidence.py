"""Confidence as a calibrated probability that a tying pose is right (NumPy).

Right means within `metrics.STRICT_MM` and the larger of `metrics.STRICT_DEG` of the true
pose. Each chosen pose comes with evidence features known at run time (how its samples
agree, how far the model was from perception's node frame and center, how much the bar
refinement turned it, the gun's clearance, the crop's size and perception's flags); a
logistic regression over a few of them, fitted on training scenes (`rebartie eval
calibrate`) and shipped as a small versioned JSON file, turns them into the probability.

    p = 1 / (1 + exp(-(intercept + sum_i coef_i * (f_i - mean_i) / scale_i)))

The file also holds `review_below`: a pose whose probability is lower needs review, as
does one whose gun collides with the scene or that ties a partial node (one arm hidden:
the jaws may close on nothing), whatever its probability (`needs_review`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CALIBRATION_FILE = Path(__file__).with_name("confidence_calibration.json")
FORMAT = "rebartie-confidence-calibration"
VERSION = 1
PERCEPTION_FLAGS = ("partial", "sparse", "noisy", "cluttered", "corner")
# every feature the sampler records of a pose (`pose_features`)
SAMPLE_FEATURES = (
    "agreement",  # fraction of samples agreeing with the chosen one
    "spread_deg",  # median symmetric angle of the samples from the model's pose
    "spread_mm",  # median distance of the samples' tying points from the model's
    "refine_turn_deg",  # how far the refinement on the bars turned the model's pose
    "offset_deg",  # the model's x from the nearest bisector of perception's frame
    "tilt_deg",  # the model's z from perception's frame z
    "corrected",  # the pose was settled onto perception's frame
    "flipped",  # the pose was half-turned to the camera side
    "side_split",  # minority fraction of samples on either side of the mesh
    "frame_deg",  # the final pose's symmetric angle from perception's frame
    "anchor_log_mm",  # log(1 + model's tying point distance from the node center, mm)
    "not_anchored",  # the model tied beyond the anchoring gate
    "clearance_mm",  # gun clearance at the pose, clipped at 20 mm
    "collides",
    "log_points",  # log10 of the crop's point count
    "roughness_mm",  # median off-plane scatter of the crop's points round each (sensor noise)
    "spacing_mm",  # median distance from a crop point to its nearest neighbour (resolution)
    *(f"flag_{name}" for name in PERCEPTION_FLAGS),
)
# features computed from those above (`derived_features`): logs of the crop's texture and
# of the samples' spread, where a millimetre means more at 0.2 mm than at 3 mm
DERIVED_FEATURES = ("roughness_log_mm", "spacing_log_mm", "spread_log_mm")
# and the number of the review's own reasons; a calibration uses a subset of all these
FEATURES = (*SAMPLE_FEATURES, *DERIVED_FEATURES, "review_checks")


class CalibrationError(ValueError):
    """A calibration file that cannot be used, with what is wrong with it."""


@dataclass(frozen=True)
class ConfidenceCalibration:
    """A fitted logistic regression over named evidence features (see the module).

    `mean`, `scale` and `coef` are per feature; `review_below` the probability under which
    a pose needs review; `fitted_on` describes the training data (suites, scenes, counts).
    """

    features: tuple[str, ...]
    mean: tuple[float, ...]
    scale: tuple[float, ...]
    coef: tuple[float, ...]
    intercept: float
    review_below: float
    fitted_on: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = [name for name in self.features if name not in FEATURES]
        if unknown:
            raise CalibrationError(f"unknown features {unknown}; known: {list(FEATURES)}")
        sizes = {len(self.features), len(self.mean), len(self.scale), len(self.coef)}
        if len(sizes) != 1:
            raise CalibrationError(
                f"features, mean, scale and coef must have one entry per feature, got "
                f"{len(self.features)}, {len(self.mean)}, {len(self.scale)}, {len(self.coef)}"
            )
        numbers = (*self.mean, *self.scale, *self.coef, self.intercept, self.review_below)
        if not all(math.isfinite(v) for v in numbers):
            raise CalibrationError("every number of a calibration must be finite")
        if min(self.scale, default=1.0) <= 0.0:
            raise CalibrationError(f"scales must be positive, got {self.scale}")
        if not 0.0 <= self.review_below <= 1.0:
            raise CalibrationError(f"review_below must be in [0, 1], got {self.review_below}")

    def logit(self, features: dict[str, float]) -> float:
        """The linear score of one pose's `features` (every name of `self.features`)."""
        missing = [name for name in self.features if name not in features]
        if missing:
            raise CalibrationError(f"features missing from the evidence: {missing}")
        values = np.array([features[name] for name in self.features], dtype=np.float64)
        standard = (values - np.array(self.mean)) / np.array(self.scale)
        return float(self.intercept + standard @ np.array(self.coef))

    def probability(self, features: dict[str, float]) -> float:
        """Probability in [0, 1] that the pose is within the strict bounds."""
        return sigmoid(self.logit(features))

    def to_dict(self) -> dict:
        """The JSON file's content."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "model": "logistic",
            "features": list(self.features),
            "mean": list(self.mean),
            "scale": list(self.scale),
            "coef": list(self.coef),
            "intercept": self.intercept,
            "review_below": self.review_below,
            "fitted_on": self.fitted_on,
        }


def sigmoid(value: float) -> float:
    """The logistic function, without overflow for large |value|."""
    if value >= 0:
        return 1.0 / (1.0 + math.exp(-value))
    exp = math.exp(value)
    return exp / (1.0 + exp)


def load_calibration(path: str | Path = CALIBRATION_FILE) -> ConfidenceCalibration:
    """The calibration in `path` (default: the shipped one); CalibrationError if malformed."""
    try:
        content = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CalibrationError(f"cannot read calibration {path}: {error}") from None
    if not isinstance(content, dict) or content.get("format") != FORMAT:
        raise CalibrationError(f"{path} is not a {FORMAT} file")
    if content.get("version") != VERSION or content.get("model") != "logistic":
        raise CalibrationError(
            f"{path}: version {content.get('version')} model {content.get('model')!r}; "
            f"this sampler reads version {VERSION}, model 'logistic'"
        )
    try:
        return ConfidenceCalibration(
            features=tuple(content["features"]),
            mean=tuple(float(v) for v in content["mean"]),
            scale=tuple(float(v) for v in content["scale"]),
            coef=tuple(float(v) for v in content["coef"]),
            intercept=float(content["intercept"]),
            review_below=float(content["review_below"]),
            fitted_on=dict(content.get("fitted_on", {})),
        )
    except (KeyError, TypeError, ValueError) as error:
        if isinstance(error, CalibrationError):
            raise
        raise CalibrationError(f"{path}: malformed calibration ({error!r})") from None


def fit_logistic(
    features: np.ndarray, outcomes: np.ndarray, l2: float = 1.0, steps: int = 50
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Mean, scale, coefficients `(F,)` and intercept of an L2-penalised logistic
    regression of `outcomes (N,)` (1: right) on `features (N, F)`, by Newton's method on
    the standardised features (the intercept is not penalised)."""
    mean = features.mean(0)
    scale = features.std(0)
    scale[scale < 1e-9] = 1.0
    design = np.column_stack([np.ones(len(features)), (features - mean) / scale])
    penalty = l2 * np.diag([0.0, *np.ones(features.shape[1])])
    weights = np.zeros(design.shape[1])
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-design @ weights))
        gradient = design.T @ (p - outcomes) + penalty @ weights
        hessian = design.T @ (design * (p * (1 - p))[:, None]) + penalty
        step = np.linalg.solve(hessian + 1e-9 * np.eye(len(weights)), gradient)
        weights -= step
        if np.abs(step).max() < 1e-8:
            break
    return mean, scale, weights[1:], float(weights[0])


@dataclass(frozen=True)
class SampleEvidence:
    """What the sampler saw of one chosen pose, for `pose_features`: the Langevin
    `samples (K, 4, 4)`, the `model_pose (4, 4)` (their consensus), the final `pose`,
    perception's `frame (4, 4)` (None: not given), the bar refinement's turn (rad), the
    review's geometry check, the crop's point count and perception's node flags."""

    samples: np.ndarray
    model_pose: np.ndarray
    pose: np.ndarray
    agreement: float
    symmetry_order: int
    refine_turn_rad: float
    clearance_m: float
    collides: bool
    anchored: bool
    anchor_distance_m: float | None
    crop_points: int
    flags: tuple[str, ...]
    roughness_m: float = 0.0
    spacing_m: float = 0.0
    side_fraction: float = 1.0
    frame: np.ndarray | None = None
    offset_rad: float = 0.0
    tilt_rad: float = 0.0
    corrected: bool = False
    flipped: bool = False


ROUGHNESS_NEIGHBOURS = 12  # a bar's surface is flat to ~0.1 mm over 12 points at 1-3 mm pitch
ROUGHNESS_QUERIES = 256  # crop points whose neighbourhoods are measured (evenly spread)


def crop_texture(cloud: np.ndarray) -> tuple[float, float]:
    """The crop's `(N, 3)` noise and resolution (metres): the median off-plane scatter
    (smallest principal standard deviation) of each point's nearest neighbours, and the
    median distance to a point's nearest neighbour, over at most `ROUGHNESS_QUERIES`
    points. What tells one sensor (ToF, stereo, structured light, its range) from another
    at run time; (0, 0) for a crop too small to say."""
    from scipy.spatial import cKDTree

    if len(cloud) <= ROUGHNESS_NEIGHBOURS:
        return 0.0, 0.0
    queries = cloud[:: max(1, len(cloud) // ROUGHNESS_QUERIES)]
    distances, neighbours = cKDTree(cloud).query(queries, k=ROUGHNESS_NEIGHBOURS)
    local = cloud[neighbours]  # (Q, k, 3)
    local = local - local.mean(axis=1, keepdims=True)
    smallest = np.linalg.eigvalsh(local.transpose(0, 2, 1) @ local / len(local[0]))[:, 0]
    roughness = float(np.median(np.sqrt(np.clip(smallest, 0.0, None))))
    return roughness, float(np.median(distances[:, 1]))


def needs_review(probability: float, review_below: float, features: dict[str, float]) -> bool:
    """Whether an operator should look at a pose before the robot ties it, from its
    probability and its `features` (`pose_features`)."""
    always = features["collides"] > 0 or features["flag_partial"] > 0
    return always or probability < review_below


def pose_features(evidence: SampleEvidence, checks: tuple[str, ...] = ()) -> dict[str, float]:
    """Every feature of `FEATURES` for one pose (degrees, millimetres, 0/1 flags), given
    the review's `checks` (its reasons)."""
    from rebartie.pose_sampler.ranking import symmetric_angles

    order = evidence.symmetry_order
    model = evidence.model_pose
    angles = symmetric_angles(evidence.samples[:, :3, :3], model[None, :3, :3], order)
    offsets = np.linalg.norm(evidence.samples[:, :3, 3] - model[:3, 3], axis=1)
    frame_rad = 0.0
    if evidence.frame is not None:
        frame_rad = float(
            symmetric_angles(evidence.pose[None, :3, :3], evidence.frame[None, :3, :3], order)[0]
        )
    anchor_mm = 0.0 if evidence.anchor_distance_m is None else 1000 * evidence.anchor_distance_m
    clearance_mm = 1000 * evidence.clearance_m if math.isfinite(evidence.clearance_m) else 20.0
    features = {
        "agreement": evidence.agreement,
        "spread_deg": math.degrees(float(np.median(angles))),
        "spread_mm": 1000 * float(np.median(offsets)),
        "refine_turn_deg": math.degrees(evidence.refine_turn_rad),
        "offset_deg": math.degrees(evidence.offset_rad),
        "tilt_deg": math.degrees(evidence.tilt_rad),
        "corrected": float(evidence.corrected),
        "flipped": float(evidence.flipped),
        "side_split": min(evidence.side_fraction, 1.0 - evidence.side_fraction),
        "frame_deg": math.degrees(frame_rad),
        "anchor_log_mm": math.log1p(anchor_mm),
        "not_anchored": float(evidence.anchor_distance_m is not None and not evidence.anchored),
        "clearance_mm": float(np.clip(clearance_mm, 0.0, 20.0)),
        "collides": float(evidence.collides),
        "log_points": math.log10(max(evidence.crop_points, 1)),
        "roughness_mm": 1000 * evidence.roughness_m,
        "spacing_mm": 1000 * evidence.spacing_m,
    }
    features.update({f"flag_{f}": float(f in evidence.flags) for f in PERCEPTION_FLAGS})
    features.update(derived_features(features))
    features["review_checks"] = float(len(checks))
    return features


def derived_features(features: dict[str, float]) -> dict[str, float]:
    """`DERIVED_FEATURES` from a pose's `SAMPLE_FEATURES` (log(1 + millimetres))."""
    return {
        "roughness_log_mm": math.log1p(features["roughness_mm"]),
        "spacing_log_mm": math.log1p(features["spacing_mm"]),
        "spread_log_mm": math.log1p(features["spread_mm"]),
    }
