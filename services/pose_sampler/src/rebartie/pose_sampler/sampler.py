"""The inference API: a batch of clouds in, one ranked tying pose per cloud out.

`load_sampler("node")` loads the committed checkpoint; `PoseSampler.sample(crops)` runs
annealed Langevin dynamics for `n_samples` seeds per cloud in one batch, ranks the
samples by agreement, turns the chosen pose onto the crop's bars, puts its tying point
on the node's measured center when one is given and the model agrees with it, skips
poses whose gun would cut through the scene, checks the pose against perception's node
frame when one is given (`review`: the camera side, a bisector of the bars, reasons for an
operator to look), turns the evidence into a calibrated confidence (`confidence`: the
probability that the pose is within 5 mm and 10 degrees, which sets `needs_review`) and
returns a `PoseEstimate` per cloud. All poses are `(4, 4)` float64
in the clouds' frame, metres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from rebartie.pose_sampler.bar_refinement import refine_on_bars
from rebartie.pose_sampler.checkpoint import committed_checkpoint, load_checkpoint
from rebartie.pose_sampler.clearance import GunClearance, ToolClearance, clearance_for
from rebartie.pose_sampler.confidence import (
    CALIBRATION_FILE,
    ConfidenceCalibration,
    SampleEvidence,
    crop_texture,
    load_calibration,
    needs_review,
    pose_features,
)
from rebartie.pose_sampler.configuration import SamplerModelConfig
from rebartie.pose_sampler.graph import pad_clouds
from rebartie.pose_sampler.langevin import annealed_langevin, random_rotations
from rebartie.pose_sampler.preprocess import checked_cloud, crop_ball, model_input
from rebartie.pose_sampler.ranking import (
    agreeing_fraction,
    agreement_scores,
    consensus_pose,
    symmetric_angles,
)
from rebartie.pose_sampler.review import (
    GeometryCheck,
    PoseEvidence,
    PoseReview,
    ReviewBounds,
    camera_side_fraction,
    facing_camera_side,
    held_to_frame,
    review_pose,
    settle_on_geometry,
    within_bounds,
)
from rebartie.pose_sampler.score_model import ScoreModel
from rebartie.pose_sampler.taught import (
    quarter_turns,
    relative_rotation,
    snap_to_taught,
    taught_rotations,
)
from rebartie.shared import se3
from rebartie.shared.tool import ToolGeometry, tool_from

# a taught pose that leans this far off the normal may lean further to clear, by these
MIN_LEAN_RAD = np.radians(5.0)
LEAN_STEPS_RAD = np.radians(np.arange(2.5, 20.1, 2.5))
MIN_CONTEXT_POINTS = 10  # fewer scene points round a node: the model sees its crop


@dataclass(frozen=True)
class PoseEstimate:
    """The chosen tying pose of one cloud and the evidence for it.

    `pose (4, 4)`; `samples (K, 4, 4)` every Langevin sample; `scores (K,)` their agreement
    (soft count of agreeing samples); `confidence` the calibrated probability that the
    pose is within 5 mm and 10 degrees (module `confidence`; without a calibration,
    `agreement`: the fraction of samples that agree with the chosen one); `clearance_m`
    of the gun at the chosen pose; `collides` when every sample's gun cuts through the
    scene (the best one is returned anyway, flagged); `model_pose` the samples' consensus
    before the refinement on the bars, `refined` whether that refinement was accepted
    (`pose` is `model_pose` when not); `anchored`
    whether the tying point was moved onto the given node center (else it is the model's);
    `flipped` whether the pose was half-turned to the camera side of the node's frame,
    `needs_review` with its `review_reasons` when the confidence is below the calibration's
    `review_below`, the gun collides or the node is partial (`confidence.needs_review`);
    `checks` the review's own reasons (`review`: they are the reasons when flagged, and
    alone set the flag without a calibration), `features` the confidence's evidence.
    """

    pose: np.ndarray
    samples: np.ndarray
    scores: np.ndarray
    confidence: float
    clearance_m: float
    collides: bool
    model_pose: np.ndarray | None = None
    refined: bool = False
    anchored: bool = False
    flipped: bool = False
    review_reasons: tuple[str, ...] = ()
    agreement: float = 1.0
    checks: tuple[str, ...] = ()
    features: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def needs_review(self) -> bool:
        return bool(self.review_reasons)

    def to_dict(self) -> dict:
        """JSON-ready summary: the pose as position and xyzw quaternion, and the checks."""
        position, quat = se3.matrix_to_pose(self.pose)
        return {
            "pose": {"position": position.tolist(), "quat_xyzw": quat.tolist()},
            "confidence": round(self.confidence, 4),
            "clearance_m": round(self.clearance_m, 5),
            "collides": self.collides,
            "refined": self.refined,
            "anchored": self.anchored,
            "flipped": self.flipped,
            "needs_review": self.needs_review,
            "review_reasons": list(self.review_reasons),
        }


@dataclass
class _Inputs:
    """Model inputs: one local cloud (model units) per view of each cloud, cloud-major, and
    the motions `(B*V, 4, 4)` (metres) that took each cloud into its view's frame."""

    clouds: list[np.ndarray]
    motions: np.ndarray
    views: int


class PoseSampler:
    """Samples tying poses with a trained score model (see `sample`)."""

    def __init__(
        self,
        model: ScoreModel,
        config: SamplerModelConfig,
        device: str | torch.device = "cpu",
        calibration: ConfidenceCalibration | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.config = config
        self.calibration = calibration
        self.dtype = next(model.parameters()).dtype
        self.clearance = clearance_for(config.sampling.tool)  # the model's tool

    @property
    def tool(self) -> ToolGeometry:
        """The tool the gun's clearance is judged with (the bisector gun unless taught)."""
        return tool_from(self.config.sampling.tool)

    @property
    def name(self) -> str:
        """The model's name (`node` or `predetect`)."""
        return self.config.name

    def sample(
        self,
        clouds: list[np.ndarray],
        n_samples: int | None = None,
        seed: int = 0,
        scenes: list[np.ndarray] | None = None,
        anchors: np.ndarray | None = None,
        frames: np.ndarray | None = None,
        node_flags: list[tuple[str, ...]] | None = None,
    ) -> list[PoseEstimate]:
        """One `PoseEstimate` per cloud `(N_i, 3)` (metres); deterministic for a seed.

        `scenes[i]` `(M_i, 3)` are the points the gun must clear at cloud i's pose (default:
        the cloud itself); pass the whole scan to check the gun against everything.
        `anchors (B, 3)`: each cloud's node center as measured by perception; the tying
        point moves there when the model's lies within `sampling.anchor_m` of it.
        `frames (B, 4, 4)`: perception's node frames (z away from the camera, x a bisector
        of the bars) the poses are checked against, `node_flags[i]` its doubts about node
        i (e.g. "partial"); both feed `needs_review` (see `review`).
        """
        if not clouds:
            return []
        clouds = [checked_cloud(c, f"cloud {i}") for i, c in enumerate(clouds)]
        centers = checked_anchors(anchors, len(clouds))
        geometry = checked_frames(frames, len(clouds))
        flags = [()] * len(clouds) if node_flags is None else [tuple(f) for f in node_flags]
        if len(flags) != len(clouds):
            raise ValueError(f"node_flags: {len(flags)} for {len(clouds)} clouds")
        sampling = self.config.sampling
        if n_samples is not None:
            sampling = dataclasses.replace(sampling, n_samples=n_samples)
        samples = self._langevin(self._context(clouds, scenes, centers), sampling, seed)
        trees = scene_trees(clouds if scenes is None else scenes)
        nodes = zip(samples, clouds, trees, centers, geometry, flags, strict=True)
        return [self._estimate(*node, sampling) for node in nodes]

    def _context(
        self,
        clouds: list[np.ndarray],
        scenes: list[np.ndarray] | None,
        centers: list[np.ndarray | None],
    ) -> list[np.ndarray]:
        """What the model sees of each node: its cloud, or (`data.context == "scene"`) the
        scene's points within the crop radius of its center, obstacles included."""
        data = self.config.data
        if data.context != "scene" or scenes is None or data.crop_radius_m is None:
            return clouds
        out = []
        for cloud, scene, center in zip(clouds, scenes, centers, strict=True):
            around = cloud.mean(0) if center is None else center
            local = crop_ball(checked_cloud(scene, "scene"), around, data.crop_radius_m)
            out.append(local if len(local) >= MIN_CONTEXT_POINTS else cloud)
        return out

    def _inputs(self, clouds: list[np.ndarray], views: int, seed: int) -> _Inputs:
        """Each cloud seen from `views` random rotations about its mean, downsampled.

        The model is equivariant but the voxel grid is not: samples drawn on differently
        turned copies see different voxel artefacts, which the consensus then averages.
        """
        unit, rng = self.config.model.length_unit_m, np.random.default_rng(seed)
        local, motions = [], []
        for cloud in clouds:
            mean = cloud.mean(0)
            for view in range(views):
                rotation = np.eye(3) if view == 0 else se3.random_rotation(rng)
                motion = se3.make_transform(rotation, -rotation @ mean)
                prepared = model_input(se3.transform_points(motion, cloud), self.config.data)
                centre = prepared.mean(0)  # keeps float32 coordinates small
                motions.append(se3.make_transform(np.eye(3), -centre) @ motion)
                local.append((prepared - centre) / unit)
        return _Inputs(local, np.stack(motions), views)

    def _seeds(self, inputs: _Inputs, count: int, generator: torch.Generator) -> torch.Tensor:
        """Seed poses `(B, K, 4, 4)` (model units): uniform rotations, positions per config."""
        shape = (len(inputs.clouds), count)
        seeds = torch.eye(4, dtype=torch.float64).repeat(*shape, 1, 1)
        seeds[..., :3, :3] = random_rotations(shape, generator)
        unit = self.config.model.length_unit_m
        if self.config.sampling.seed_region == "box":
            low = torch.tensor(np.stack([c.min(0) for c in inputs.clouds]))[:, None]
            high = torch.tensor(np.stack([c.max(0) for c in inputs.clouds]))[:, None]
            uniform = torch.rand(*shape, 3, generator=generator, dtype=torch.float64)
            seeds[..., :3, 3] = low + uniform * (high - low)
        else:
            spread = self.config.diffusion.linear_scale_m / unit
            normal = torch.randn(*shape, 3, generator=generator, dtype=torch.float64)
            seeds[..., :3, 3] = spread * normal
        return seeds

    @torch.no_grad()
    def _langevin(self, clouds: list[np.ndarray], sampling, seed: int) -> list[np.ndarray]:
        """Langevin samples `[(K, 4, 4)]` per cloud, in the clouds' frame (metres)."""
        views = max(1, min(sampling.views, sampling.n_samples))
        per_view = -(-sampling.n_samples // views)
        inputs = self._inputs(clouds, views, seed)
        generator = torch.Generator().manual_seed(seed)
        scene = self.model.encode(pad_clouds(inputs.clouds, self.dtype, self.device))

        def score(poses: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.model(scene, poses.to(self.dtype), t.to(self.dtype))

        seeds = self._seeds(inputs, per_view, generator).to(self.device)
        unit = self.config.model.length_unit_m
        poses, _ = annealed_langevin(score, seeds, self.config.diffusion, sampling, generator, unit)
        poses = poses.cpu().numpy()
        poses[..., :3, 3] *= unit
        poses = se3.invert(inputs.motions)[:, None] @ poses  # back to each cloud's frame
        poses = poses.reshape(len(clouds), views * per_view, 4, 4)[:, : sampling.n_samples]
        if sampling.face_away_from_origin:
            poses = facing_away_from_origin(poses)
        return list(poses)

    def _estimate(
        self,
        samples: np.ndarray,
        cloud: np.ndarray,
        scene: cKDTree,
        anchor: np.ndarray | None,
        frame: np.ndarray | None,
        flags: tuple[str, ...],
        sampling,
    ) -> PoseEstimate:
        """Rank one cloud's samples; return the best consensus pose, refined on the cloud's
        bars when the refinement is accepted, anchored on the node center when the model
        agrees with it and settled on the node's frame when given, whose gun clears the
        scene. A consensus that ties elsewhere than a given center gives way to the next
        one that ties there. The review then says whether an operator should look."""
        scores = agreement_scores(samples, *_agreement(sampling))
        ranked = [int(i) for i in np.argsort(-scores, kind="stable")]
        if sampling.taught_quats_xyzw and frame is not None:
            candidates = [
                self._candidate(samples, i, cloud, scene, anchor, frame, sampling) for i in ranked
            ]
            chosen = self._leaned(taught_choice(candidates), frame, scene, sampling)
        else:
            chosen = self._first_clearing(samples, ranked, cloud, scene, anchor, frame, sampling)
            chosen = self._held_to_frame(chosen, frame, scene)
        own_point = chosen.model_pose[:3, 3]  # the refinement turns about it
        evidence = PoseEvidence(
            agreement=agreeing_fraction(samples, chosen.index, *_agreement(sampling)),
            clearance_m=chosen.clearance_m,
            collides=chosen.collides,
            anchored=chosen.anchored,
            anchor_distance_m=None if anchor is None else float(np.linalg.norm(own_point - anchor)),
        )
        review = review_pose(chosen.pose, evidence, frame, flags, samples, check=chosen.check)
        features = pose_features(
            _sample_evidence(chosen, evidence, review, samples, frame, cloud, flags, sampling),
            review.reasons,
        )
        confidence, reasons = self._confidence(features, evidence, review.reasons)
        return PoseEstimate(
            pose=review.pose,
            samples=samples,
            scores=scores,
            confidence=confidence,
            clearance_m=chosen.clearance_m,
            collides=chosen.collides,
            model_pose=chosen.model_pose,
            refined=chosen.refined,
            anchored=chosen.anchored,
            flipped=chosen.check is not None and chosen.check.flipped,
            review_reasons=reasons,
            agreement=evidence.agreement,
            checks=review.reasons,
            features=features,
        )

    def _first_clearing(self, samples, ranked, cloud, scene, anchor, frame, sampling) -> _Candidate:
        """The first candidate by agreement whose gun clears and that ties at the given
        center; else the first that clears; else the first."""
        first = clearing = None
        for index in ranked:  # usually the first one will do
            candidate = self._candidate(samples, index, cloud, scene, anchor, frame, sampling)
            first = first or candidate  # kept, flagged, if none clears
            if candidate.collides:
                continue
            if anchor is None or candidate.anchored:  # clears, and ties at the given center
                return candidate
            clearing = clearing or candidate
        return clearing or first

    def _held_to_frame(self, chosen: _Candidate, frame, scene) -> _Candidate:
        """The chosen candidate, or perception's frame at its tying point where its final
        pose ended farther from the frame than the review allows (`review.held_to_frame`),
        with the gun's clearance there; the model's pose and its review stay as they were."""
        held = None if frame is None else held_to_frame(chosen.pose, frame)
        if held is None:
            return chosen
        check = dataclasses.replace(chosen.check, pose=held, corrected=True, refined=False)
        return self._scored(chosen.index, chosen.model_pose, held, check, scene,
                            chosen.refined, chosen.anchored, chosen.refine_turn_rad)  # fmt: skip

    def _leaned(self, chosen: _Candidate, frame, scene, sampling) -> _Candidate:
        """The chosen taught candidate, leaned further where its tool still collides
        (`leaned_to_clear`; after the choice, so that no sample leaning the wrong way is
        chosen for clearing once leaned), with the clearance there."""
        if not chosen.collides:
            return chosen
        pose = leaned_to_clear(chosen.pose, frame, scene, self.clearance, sampling.symmetry_order)
        if pose is chosen.pose:
            return chosen
        check = dataclasses.replace(chosen.check, pose=pose)
        return self._scored(chosen.index, chosen.model_pose, pose, check, scene,
                            chosen.refined, chosen.anchored, chosen.refine_turn_rad)  # fmt: skip

    def _confidence(
        self, features: dict[str, float], evidence: PoseEvidence, checks: tuple[str, ...]
    ) -> tuple[float, tuple[str, ...]]:
        """The pose's confidence and its review reasons: none when it needs no review,
        else the low confidence and the review's `checks` (without a calibration: the
        fraction of agreeing samples, and the checks)."""
        if self.calibration is None:
            return evidence.agreement, checks
        probability = self.calibration.probability(features)
        if not needs_review(probability, self.calibration.review_below, features):
            return probability, ()
        if probability >= self.calibration.review_below:  # a collision, a partial node
            return probability, checks
        low = f"low confidence: {probability:.0%} likely within 5 mm and 10 deg"
        return probability, (low, *checks)

    def _candidate(self, samples, index, cloud, scene, anchor, frame, sampling) -> _Candidate:
        """The consensus of sample `index`, refined on the bars, anchored, settled on the
        node's frame, with the gun's clearance at that pose."""
        model_pose = consensus_pose(samples, index, *_agreement(sampling))
        if sampling.taught_quats_xyzw and frame is not None:
            return self._taught_candidate(index, model_pose, cloud, scene, anchor, frame, sampling)
        refined = refine_on_bars(model_pose, cloud) if sampling.refine_on_bars else None
        turned = model_pose if refined is None else refined
        turn = symmetric_angles(turned[:3, :3], model_pose[:3, :3], sampling.symmetry_order)
        pose = anchored_pose(turned, anchor, sampling.anchor_m)
        anchored = pose is not turned
        if frame is not None and anchor is not None and not anchored:
            # the model tied elsewhere: perception's node frame is the pose (still flagged
            # 'not anchored'), not a tying point centimetres off the crossing
            pose = np.array(frame, dtype=np.float64)
            pose[:3, 3] = anchor
        check = None
        if frame is not None:
            check = settle_on_geometry(
                pose, frame, cloud=cloud if sampling.refine_on_bars else None
            )
        final = pose if check is None else check.pose
        return self._scored(
            index, model_pose, final, check, scene, refined is not None, anchored, turn
        )

    def _scored(self, index, model_pose, final, check, scene, refined, anchored, turn,
                clearance=None):  # fmt: skip
        """A candidate at its final pose, with the gun's clearance there (m; measured
        here unless given)."""
        if clearance is None:
            clearance = float(self.clearance.clearance_m(scene, final[None])[0])
        return _Candidate(
            index=index,
            model_pose=model_pose,
            pose=final,
            check=check,
            clearance_m=clearance,
            collides=bool(self.clearance.collides(clearance)),
            refined=bool(refined),
            anchored=bool(anchored),
            refine_turn_rad=float(turn),
        )

    def _taught_candidate(self, index, model_pose, cloud, scene, anchor, frame, sampling):
        """The model's pose relative to the node's bar frame (perception's frame refined on
        the crop's bars), snapped onto the taught relative poses near it, applied in that
        frame at the node center (module `taught`), turned about its approach where its
        tool collides and a turn clears (`clearing_turn`); clearance at that pose."""
        bars = _bar_frame(frame, cloud) if sampling.refine_on_bars else None
        node_frame = frame if bars is None else bars
        sided, flipped = facing_camera_side(model_pose, frame)
        relative = relative_rotation(node_frame, sided)
        taught = taught_rotations(sampling.taught_quats_xyzw)
        applied, offset = snap_to_taught(
            relative, taught, sampling.snap_rad, sampling.symmetry_order
        )
        anchored = anchor is not None and (
            sampling.anchor_m is None
            or np.linalg.norm(model_pose[:3, 3] - anchor) <= sampling.anchor_m
        )
        position = anchor if anchor is not None else model_pose[:3, 3]
        final, clearance_m = clearing_turn(
            se3.make_transform(node_frame[:3, :3] @ applied, position),
            scene, self.clearance, sampling.symmetry_order,
        )  # fmt: skip
        check = GeometryCheck(
            final,
            flipped,
            offset_rad=offset,
            tilt_rad=0.0,
            corrected=offset <= sampling.snap_rad,
            refined=bars is not None,
        )
        return self._scored(
            index, model_pose, final, check, scene, bars is not None, anchored, offset,
            clearance_m,
        )  # fmt: skip


def turned_about_approach(pose: np.ndarray, order: int) -> np.ndarray:
    """`pose (4, 4)` turned about its own z by each multiple of 2 pi / `order`: `(order, 4, 4)`,
    the first `pose` itself."""
    turns = np.tile(np.eye(4), (order, 1, 1))
    turns[:, :3, :3] = quarter_turns(order)
    return pose[None] @ turns


def clearing_turn(
    pose: np.ndarray, scene: cKDTree, clearance: GunClearance | ToolClearance, order: int
) -> tuple[np.ndarray, float]:
    """`pose (4, 4)`, or where its tool collides with the `scene` (k-d tree), its turn about
    the approach by a multiple of 2 pi / `order` whose tool clears most: the same tie (the
    node and the scores do not tell the turns apart) with the jaws round the other way,
    as a demonstrator holds the gun where something stands beside the node; and the
    tool's clearance (m) there."""
    first = float(clearance.clearance_m(scene, pose[None])[0])
    if not clearance.collides(first):
        return pose, first
    turns = turned_about_approach(pose, order)
    clearances = np.concatenate([[first], clearance.clearance_m(scene, turns[1:])])
    best = int(np.argmax(clearances))
    return turns[best], float(clearances[best])


def leaned_to_clear(
    pose: np.ndarray,
    frame: np.ndarray,
    scene: cKDTree,
    clearance: GunClearance | ToolClearance,
    order: int,
) -> np.ndarray:
    """`pose (4, 4)` whose tool collides, where it leans off the node `frame`'s normal by
    MIN_LEAN_RAD or more, leaned further by the least of LEAN_STEPS_RAD (about the tying
    point, the way it leans) whose `clearing_turn` clears: as a demonstrator tilts further
    from a lip that stands closer than the last one did. `pose` itself where none clears."""
    axis = np.cross(frame[:3, 2], pose[:3, 2])
    if np.linalg.norm(axis) < np.sin(MIN_LEAN_RAD):
        return pose
    axis /= np.linalg.norm(axis)
    for extra in LEAN_STEPS_RAD:
        leaned = pose.copy()
        leaned[:3, :3] = se3.so3_exp(axis * extra) @ pose[:3, :3]
        leaned, clearance_m = clearing_turn(leaned, scene, clearance, order)
        if not clearance.collides(clearance_m):
            return leaned
    return pose


def taught_choice(
    candidates: list[_Candidate], comfortable_m: float = ReviewBounds().min_clearance_m
) -> _Candidate:
    """The first candidate (by agreement) of a taught model that snaps onto a taught pose,
    ties at the node center and clears the scene by `comfortable_m` (closer, the review
    flags it); failing that, the first that snaps, ties there and clears at all, then the
    first that snaps and ties there (a habit may graze, a saddle tie's jaws lie along a
    bar), then the first that ties there and clears, then the first. A few samples in ten
    land on another turn than the taught one, or lean towards the wrong side of a post
    beside the node, where the gun only just clears it; the others still agree on the
    taught one."""
    rules = (
        lambda c: c.check.corrected and c.anchored and c.clearance_m >= comfortable_m,
        lambda c: c.check.corrected and c.anchored and not c.collides,
        lambda c: c.check.corrected and c.anchored,
        lambda c: c.anchored and not c.collides,
    )
    for rule in rules:
        for candidate in candidates:
            if rule(candidate):
                return candidate
    return candidates[0]


def _bar_frame(frame: np.ndarray, cloud: np.ndarray) -> np.ndarray | None:
    """Perception's node `frame (4, 4)` refined on the bars of `cloud (N, 3)`, when that
    stays on the same pair of bars near the frame's normal (else None)."""
    refined = refine_on_bars(frame, cloud)
    if refined is None or not within_bounds(refined, frame, ReviewBounds()):
        return None
    return refined


@dataclass(frozen=True)
class _Candidate:
    """One ranked consensus on its way to the chosen pose: the sample `index` it gathers,
    the `model_pose` (the consensus), the `pose` after refinement, anchoring and the
    frame's check, the gun's clearance there and how far the refinement on the bars
    turned the consensus (rad, over the symmetries)."""

    index: int
    model_pose: np.ndarray
    pose: np.ndarray
    check: GeometryCheck | None
    clearance_m: float
    collides: bool
    refined: bool
    anchored: bool
    refine_turn_rad: float = 0.0


def _sample_evidence(
    chosen: _Candidate,
    evidence: PoseEvidence,
    review: PoseReview,
    samples: np.ndarray,
    frame: np.ndarray | None,
    cloud: np.ndarray,
    flags: tuple[str, ...],
    sampling,
) -> SampleEvidence:
    """The evidence of the chosen candidate that the confidence is computed from."""
    check = review.geometry
    roughness, spacing = crop_texture(cloud)
    return SampleEvidence(
        samples=samples,
        model_pose=chosen.model_pose,
        pose=review.pose,
        agreement=evidence.agreement,
        symmetry_order=sampling.symmetry_order,
        refine_turn_rad=chosen.refine_turn_rad,
        clearance_m=chosen.clearance_m,
        collides=chosen.collides,
        anchored=chosen.anchored,
        anchor_distance_m=evidence.anchor_distance_m,
        crop_points=len(cloud),
        flags=flags,
        roughness_m=roughness,
        spacing_m=spacing,
        side_fraction=1.0 if frame is None else camera_side_fraction(samples, frame),
        frame=frame,
        offset_rad=0.0 if check is None else check.offset_rad,
        tilt_rad=0.0 if check is None else check.tilt_rad,
        corrected=check is not None and check.corrected,
        flipped=check is not None and check.flipped,
    )


def _agreement(sampling) -> tuple[int, float, float]:
    """The ranking's symmetry order and agreement distances (m, rad)."""
    return sampling.symmetry_order, sampling.agree_m, sampling.agree_rad


def anchored_pose(pose: np.ndarray, anchor: np.ndarray | None, gate_m: float | None) -> np.ndarray:
    """`pose (4, 4)` with its tying point on `anchor (3,)` when it lies within `gate_m`;
    the same object when not (no anchor, anchoring off, or the model tied elsewhere).

    Perception fits the two bars' axes and finds a crossing's center to a tenth of a
    millimetre; the model's tying point scatters by millimetres about it. A model farther
    than the gate is on another node or no node: its pose is kept, not dragged over.
    """
    if anchor is None or gate_m is None or np.linalg.norm(pose[:3, 3] - anchor) > gate_m:
        return pose
    moved = pose.copy()
    moved[:3, 3] = anchor
    return moved


def checked_anchors(anchors: np.ndarray | None, count: int) -> list[np.ndarray | None]:
    """One anchor `(3,)` or None per cloud; ValueError naming the problem."""
    if anchors is None:
        return [None] * count
    anchors = np.asarray(anchors, dtype=np.float64)
    if anchors.shape != (count, 3):
        raise ValueError(f"anchors: expected ({count}, 3), one per cloud, got {anchors.shape}")
    if not np.isfinite(anchors).all():
        raise ValueError("anchors: every coordinate must be finite")
    return list(anchors)


def checked_frames(frames: np.ndarray | None, count: int) -> list[np.ndarray | None]:
    """One node frame `(4, 4)` or None per cloud; ValueError naming the problem."""
    if frames is None:
        return [None] * count
    frames = np.asarray(frames, dtype=np.float64)
    if frames.shape != (count, 4, 4):
        raise ValueError(f"frames: expected ({count}, 4, 4), one per cloud, got {frames.shape}")
    if not np.isfinite(frames).all():
        raise ValueError("frames: every entry must be finite")
    return list(frames)


def facing_away_from_origin(poses: np.ndarray) -> np.ndarray:
    """Poses `(..., 4, 4)`, each half-turned about its x axis if its z points at the origin.

    The pre-detection model on a whole scan finds a node's position more reliably than the
    sign of its approach axis, and perception orients its frames by T_prev's z.
    """
    towards = np.einsum("...i,...i->...", poses[..., :3, 2], poses[..., :3, 3]) < 0
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # a half turn about x: y and z change sign
    return np.where(towards[..., None, None], poses @ flip, poses)


def scene_trees(scenes: list[np.ndarray]) -> list[cKDTree]:
    """A k-d tree per scene `(M_i, 3)`, built once for scenes passed several times."""
    built: dict[int, cKDTree] = {}
    for i, points in enumerate(scenes):
        if id(points) not in built:
            built[id(points)] = cKDTree(checked_cloud(points, f"scene {i}"))
    return [built[id(points)] for points in scenes]


def load_sampler(
    model: str = "node", device: str = "cpu", checkpoint: str | Path | None = None
) -> PoseSampler:
    """A `PoseSampler` for the committed checkpoint of `model`, or the one in `checkpoint`."""
    folder = committed_checkpoint(model) if checkpoint is None else Path(checkpoint)
    score_model, config = load_checkpoint(folder, device)
    # the calibration was fitted on the default habit's evidence: a taught model has none
    calibration = None if config.sampling.taught_quats_xyzw else node_calibration(model)
    return PoseSampler(score_model, config, device, calibration)


def node_calibration(model: str) -> ConfidenceCalibration | None:
    """The shipped confidence calibration for the `node` model (fitted on its poses at
    perception's nodes); None for another model or before one was fitted."""
    if model != "node" or not CALIBRATION_FILE.exists():
        return None
    return load_calibration(CALIBRATION_FILE)
