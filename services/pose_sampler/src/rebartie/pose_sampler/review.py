"""Review of a chosen tying pose against the node's geometry: the final pose, and whether
an operator should look at it before the robot ties (NumPy, a few operations per node).

Perception fits a node's two bars and gives its frame (4, 4): z the mesh normal away from
the camera (the side the gun must come from), x a bisector of the two bars and y the other
one. The gun holds a crossing between its jaws along its diagonals, so a right pose has
its x on a bisector, either sign, and, as a crossing looks the same after a quarter turn
(the metrics' symmetry), on either bisector; a 60-degree crossing is tied from its acute
or its obtuse side alike. The model's pose is checked against that frame:

    side        z against the frame's z (dot < 0): half a turn about x, to the camera side
    geometry    x (in the plane normal to the frame's z) more than `bisector_rad` off
                every bisector, or z more than `tilt_rad` off the frame's z: the pose
                becomes the frame turned onto the nearest bisector (z from the frame),
                refined on the bars again from there when a crop is given; flagged when
                x was more than `disagree_rad` off, or z more than `tilt_rad`

so that no refinement leaves a pose on the wrong pair of bars or behind the mesh.
Then the sampler's evidence and perception's flags add their reasons (samples that do not
agree, a gun close to the scene, a model that tied away from the node center, a partial
or noisy node). A pose with any reason `needs_review`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rebartie.pose_sampler.bar_refinement import refine_on_bars
from rebartie.shared import se3

HALF_TURN_ABOUT_X = np.diag([1.0, -1.0, -1.0, 1.0])  # y and z change sign, x is kept
FLAG_REASONS = {"partial": "partial node (one arm hidden)", "noisy": "noisy crop"}


@dataclass(frozen=True)
class ReviewBounds:
    """Where the review corrects or flags (radians, metres, fractions).

    `bisector_rad`: x this close to a bisector is kept as the model put it, farther is
    corrected; `disagree_rad`: a correction larger than this (of x or of z) is flagged;
    `tilt_rad`: z farther than this from the frame's z is corrected; `min_agreement`: a
    smaller fraction of agreeing samples is flagged;
    `min_clearance_m`: a gun closer to the scene is flagged; `side_split`: a flipped pose
    is flagged when at least this fraction of its samples faced each side (the model did
    not know the side); `review_flags`: perception flags that need a look.
    """

    bisector_rad: float = math.radians(10.0)
    disagree_rad: float = math.radians(20.0)
    tilt_rad: float = math.radians(10.0)
    # with the node model's 4 samples, one agreeing with itself alone (0.25) was as often
    # right as the others on clean scans (2 of 23 wrong on test-2/5/8 before the review):
    # flagging it would flag 16% of clean nodes; with 8 samples, 1 of 8 is flagged
    min_agreement: float = 0.25
    # a right pose keeps the gun's jaws about 10 mm clear; under 3 mm, 8 of 44 realism
    # nodes were wrong after the review
    min_clearance_m: float = 0.003
    # of 15 realism nodes flagged for a split flip alone, 3 were still wrong after it
    side_split: float = 0.25
    review_flags: tuple[str, ...] = ("partial", "noisy")

    def __post_init__(self) -> None:
        for name in ("bisector_rad", "disagree_rad", "tilt_rad"):
            if not 0.0 < getattr(self, name) < math.pi / 2:
                raise ValueError(
                    f"ReviewBounds.{name} must be in (0, pi/2), got {getattr(self, name)}"
                )
        if self.disagree_rad < self.bisector_rad:
            raise ValueError(
                f"ReviewBounds.disagree_rad {self.disagree_rad} is below bisector_rad "
                f"{self.bisector_rad}: a kept pose could not be flagged consistently"
            )
        if not (0.0 <= self.min_agreement <= 1.0 and 0.0 < self.side_split <= 0.5):
            raise ValueError(
                f"ReviewBounds: min_agreement {self.min_agreement} must be in [0, 1] and "
                f"side_split {self.side_split} in (0, 0.5]"
            )


@dataclass(frozen=True)
class PoseEvidence:
    """What the sampler knows of its chosen pose: the fraction of samples `(K, 4, 4)`
    agreeing with it, the gun's `clearance_m` and whether it `collides`, and, when a node
    center was given, whether the tying point was `anchored` there and the model's own
    tying point's `anchor_distance_m` from it (None: no center given)."""

    agreement: float
    clearance_m: float
    collides: bool = False
    anchored: bool = False
    anchor_distance_m: float | None = None


@dataclass(frozen=True)
class GeometryCheck:
    """A pose `(4, 4)` settled on its node's frame, and what the model's pose was: whether
    it was `flipped` to the camera side, its x's `offset_rad` from the nearest bisector and
    its z's `tilt_rad` from the frame's z (both after the flip), and whether it was
    `corrected` onto the frame (then `refined` again on the bars, when that held)."""

    pose: np.ndarray
    flipped: bool = False
    offset_rad: float = 0.0
    tilt_rad: float = 0.0
    corrected: bool = False
    refined: bool = False


@dataclass(frozen=True)
class PoseReview:
    """The final `pose (4, 4)`, its `geometry` check (None without a frame) and the
    `reasons` an operator should look at it (empty: corroborated)."""

    pose: np.ndarray
    geometry: GeometryCheck | None
    reasons: tuple[str, ...]

    @property
    def needs_review(self) -> bool:
        return bool(self.reasons)


def facing_camera_side(pose: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, bool]:
    """`pose (4, 4)` half-turned about its x when its z points against the frame's z, and
    whether it was: the gun never comes at the mesh from behind."""
    if pose[:3, 2] @ frame[:3, 2] >= 0.0:
        return pose, False
    return pose @ HALF_TURN_ABOUT_X, True


def bisector_offset(pose: np.ndarray, frame: np.ndarray) -> tuple[float, int]:
    """Signed angle (rad, in [-pi/4, pi/4]) of the pose's x, in the plane normal to the
    frame's z, from the nearest bisector, and that bisector's quarter turn k (0..3) from the
    frame's x about its z. A pose whose x lies along the frame's z is pi/4 off bisector 0."""
    x_f, y_f, z_f = frame[:3, 0], frame[:3, 1], frame[:3, 2]
    x = pose[:3, 0] - (pose[:3, 0] @ z_f) * z_f
    if np.linalg.norm(x) < 1e-9:
        return math.pi / 4, 0
    angle = math.atan2(x @ y_f, x @ x_f)
    k = round(angle / (math.pi / 2))
    return angle - k * math.pi / 2, k % 4


def quarter_turned(frame: np.ndarray, k: int, position: np.ndarray) -> np.ndarray:
    """The frame's rotation turned k quarter turns about its z, at `position (3,)`."""
    rotation = frame[:3, :3] @ se3.so3_exp(np.array([0.0, 0.0, k * math.pi / 2]))
    return se3.make_transform(rotation, position)


def settle_on_geometry(
    pose: np.ndarray,
    frame: np.ndarray,
    bounds: ReviewBounds | None = None,
    cloud: np.ndarray | None = None,
) -> GeometryCheck:
    """The pose `(4, 4)` on the camera side of `frame (4, 4)`; when its x is more than
    `bounds.bisector_rad` off every bisector or its z more than `bounds.tilt_rad` off the
    frame's, the frame turned onto the nearest bisector at the pose's position instead.

    The frame's z is a fit of the node's normal, a few degrees off where the bars are seen
    obliquely; a corrected pose is therefore refined on the bars of `cloud (N, 3)` again,
    starting on the right pair, and that is kept when it stays within the bounds
    (`within_bounds`). The position is never moved.
    """
    bounds = bounds or ReviewBounds()
    sided, flipped = facing_camera_side(pose, frame)
    offset, k = bisector_offset(sided, frame)
    tilt = tilt_from(sided, frame)
    if abs(offset) <= bounds.bisector_rad and tilt <= bounds.tilt_rad:
        return GeometryCheck(sided, flipped, abs(offset), tilt)
    corrected = quarter_turned(frame, k, sided[:3, 3])
    again = None if cloud is None else refine_on_bars(corrected, cloud)
    if again is not None and not within_bounds(again, frame, bounds):
        again = None
    final = corrected if again is None else again
    return GeometryCheck(final, flipped, abs(offset), tilt, True, again is not None)


def held_to_frame(
    pose: np.ndarray, frame: np.ndarray, bounds: ReviewBounds | None = None
) -> np.ndarray | None:
    """The frame `(4, 4)` turned onto its bisector nearest the pose `(4, 4)`, at the pose's
    position, when the pose's rotation ended farther than `bounds.tilt_rad` from it; None
    when the pose stays within it.

    Applied to the chosen pose after its refinement: x and z each within their bounds can
    still add up to more, and a corrected pose's refinement may tilt z up to
    `disagree_rad`; on the calibration's training scenes (0-9 of its 11 suites) perception's
    frame was within 10 degrees of the truth for 12 of the 16 poses that ended over 10
    degrees from it, which were themselves within 10 degrees for 4."""
    bounds = bounds or ReviewBounds()
    _, k = bisector_offset(pose, frame)
    nearest = quarter_turned(frame, k, pose[:3, 3])
    if se3.rotation_angle(pose[:3, :3], nearest[:3, :3]) <= bounds.tilt_rad:
        return None
    return nearest


def tilt_from(pose: np.ndarray, frame: np.ndarray) -> float:
    """Angle (rad) between the pose's z and the frame's z."""
    return math.acos(float(np.clip(pose[:3, 2] @ frame[:3, 2], -1.0, 1.0)))


def within_bounds(pose: np.ndarray, frame: np.ndarray, bounds: ReviewBounds) -> bool:
    """Whether a pose refined from the frame kept its x near a bisector (the right pair of
    bars) and its z within `disagree_rad` of the frame's: the frame's normal is the less
    precise of the two fits where the bars curve (on 43 cage nodes, 2 more poses right
    than with `tilt_rad` here, none fewer elsewhere)."""
    offset, _ = bisector_offset(pose, frame)
    return tilt_from(pose, frame) <= bounds.disagree_rad and abs(offset) <= bounds.bisector_rad


def camera_side_fraction(samples: np.ndarray, frame: np.ndarray) -> float:
    """Fraction of samples `(K, 4, 4)` whose z lies on the frame's (camera) side."""
    return float(np.mean(samples[:, :3, 2] @ frame[:3, 2] >= 0.0)) if len(samples) else 1.0


def geometry_reasons(check: GeometryCheck, side_fraction: float, bounds: ReviewBounds) -> list[str]:
    """Reasons from the pose's geometry: a large correction, a tilt, a side the samples
    split on (a flip alone is a symmetry the model may confuse, not a doubt)."""
    reasons = []
    if check.flipped and min(side_fraction, 1.0 - side_fraction) >= bounds.side_split:
        reasons.append(
            f"approach side flipped to the camera side; {side_fraction:.0%} of the samples "
            "came from it"
        )
    if check.offset_rad > bounds.disagree_rad:
        reasons.append(f"model and geometry disagree by {math.degrees(check.offset_rad):.0f} deg")
    if check.tilt_rad > bounds.disagree_rad:  # corrected past tilt_rad, flagged past this
        reasons.append(
            f"approach tilted {math.degrees(check.tilt_rad):.0f} deg from the node normal"
        )
    return reasons


def evidence_reasons(
    evidence: PoseEvidence, flags: tuple[str, ...], bounds: ReviewBounds
) -> list[str]:
    """Reasons from the sampler's evidence and perception's node flags."""
    reasons = []
    if evidence.agreement < bounds.min_agreement:
        reasons.append(f"samples disagree: {evidence.agreement:.0%} agree with the pose")
    if evidence.collides:
        reasons.append("gun collides with the scene")
    elif evidence.clearance_m < bounds.min_clearance_m:
        reasons.append(f"small gun clearance: {evidence.clearance_m * 1000:.1f} mm")
    if evidence.anchor_distance_m is not None and not evidence.anchored:
        reasons.append(
            f"not anchored: model tied {evidence.anchor_distance_m * 1000:.0f} mm from the "
            "node center"
        )
    reasons.extend(
        FLAG_REASONS.get(flag, f"{flag} node") for flag in flags if flag in bounds.review_flags
    )
    return reasons


def review_pose(
    pose: np.ndarray,
    evidence: PoseEvidence,
    frame: np.ndarray | None = None,
    flags: tuple[str, ...] = (),
    samples: np.ndarray | None = None,
    bounds: ReviewBounds | None = None,
    check: GeometryCheck | None = None,
) -> PoseReview:
    """The final pose `(4, 4)` and the reasons to look at it.

    `frame (4, 4)`: perception's node frame (None: only the evidence and flags are
    judged); `samples (K, 4, 4)`: the Langevin samples, for the side they came from;
    `check`: the pose already settled on `frame` (`settle_on_geometry`, e.g. with the
    crop to refine on), when the caller needed it earlier (for the gun's clearance).
    """
    bounds = bounds or ReviewBounds()
    reasons = []
    if frame is not None:
        check = check or settle_on_geometry(pose, frame, bounds)
        side = 1.0 if samples is None else camera_side_fraction(samples, frame)
        reasons = geometry_reasons(check, side, bounds)
        pose = check.pose
    reasons += evidence_reasons(evidence, tuple(flags), bounds)
    return PoseReview(pose, check if frame is not None else None, tuple(reasons))
