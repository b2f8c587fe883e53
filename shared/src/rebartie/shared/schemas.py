"""The bus messages (pydantic v2) and the small models inside them; arrays stay NumPy.

Every message carries `schema_version` (`rebartie.shared.SCHEMA_VERSION`) and `job_id`.
Array fields are typed with `ArraySpec` (dtype, shape, finiteness, bounds), so a message
holds NumPy arrays in Python, lists in `model_dump(mode="json")` (for the HTTP API) and raw
buffers on the bus (`rebartie.shared.codec`). Arrays decoded from the bus are read-only
views of the payload: copy one before changing it in place.

Keys served and called (DESIGN.md): `rebartie/perception/nodes` takes a `PerceptionRequest`
and answers a `PerceptionReply`; `rebartie/pose_sampler/sample` takes a `SampleRequest` and
answers a `SampleReply`; either may answer an `ErrorReply`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    GetCoreSchemaHandler,
    JsonValue,
    NonNegativeFloat,
    field_validator,
    model_validator,
)
from pydantic_core import core_schema

from rebartie.shared import SCHEMA_VERSION, se3

# Under this key of a dump or validation context the codec passes its table of buffers: an
# object whose put(array) returns a reference for the header and take(reference) the array.
ARRAY_CONTEXT_KEY = "rebartie.arrays"
_UNIT_TOLERANCE = 1e-3  # a quaternion or rotation this far from unit/orthonormal is refused


@dataclass(frozen=True)
class ArraySpec:
    """Pydantic metadata for a NumPy array field: `dtype`, `shape` (None = any length),
    whether values must be `finite`, and optional inclusive `bounds`.

    Inputs of another dtype of the same kind are cast (float32 -> float64); other kinds
    (float -> int, int -> bool) are refused.
    """

    dtype: str
    shape: tuple[int | None, ...]
    finite: bool = False
    bounds: tuple[float, float] | None = None

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> core_schema.CoreSchema:
        serializer = core_schema.plain_serializer_function_ser_schema(
            self._serialize, info_arg=True
        )
        return core_schema.with_info_plain_validator_function(
            self._validate, serialization=serializer
        )

    def _validate(self, value: Any, info: core_schema.ValidationInfo) -> np.ndarray:
        """An array of this spec from an array, a list, or a codec buffer reference."""
        arrays = info.context.get(ARRAY_CONTEXT_KEY) if isinstance(info.context, dict) else None
        if arrays is not None:
            value = arrays.take(value)
        return self.check(value)

    def check(self, value: Any) -> np.ndarray:
        """`value` as an array of this spec; ValueError naming what is wrong."""
        array = np.asarray(value)
        target = np.dtype(self.dtype)
        if array.dtype != target:
            if array.size and not np.can_cast(array.dtype, target, casting="same_kind"):
                raise ValueError(f"dtype {array.dtype} cannot stand for {target}")
            array = array.astype(target)
        expected = "(" + ", ".join("N" if n is None else str(n) for n in self.shape) + ")"
        if array.ndim != len(self.shape) or any(
            n is not None and n != size for n, size in zip(self.shape, array.shape, strict=True)
        ):
            raise ValueError(f"shape {array.shape}, expected {expected}")
        if self.finite and not np.isfinite(array).all():
            raise ValueError("holds NaN or Inf")
        if self.bounds and array.size:
            low, high = self.bounds
            if not (array.min() >= low and array.max() <= high):
                raise ValueError(f"values outside [{low:g}, {high:g}]")
        return array

    @staticmethod
    def _serialize(value: np.ndarray, info: core_schema.SerializationInfo) -> Any:
        """A buffer reference when the codec dumps, a list for JSON, else the array itself."""
        arrays = info.context.get(ARRAY_CONTEXT_KEY) if isinstance(info.context, dict) else None
        if arrays is not None:
            return arrays.put(value)
        return value.tolist() if info.mode == "json" else value


Points = Annotated[np.ndarray, ArraySpec("float64", (None, 3), finite=True)]
Colors = Annotated[np.ndarray, ArraySpec("float32", (None, 3), finite=True, bounds=(0.0, 1.0))]
Labels = Annotated[np.ndarray, ArraySpec("int32", (None,))]
Mask = Annotated[np.ndarray, ArraySpec("bool", (None,))]
Scores = Annotated[np.ndarray, ArraySpec("float64", (None,), finite=True)]
Transforms = Annotated[np.ndarray, ArraySpec("float64", (None, 4, 4), finite=True)]
Vector3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
JobId = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9._:-]+$")]
SamplerModel = Literal["predetect", "node"]
# a model of the sampler's model folder, by name (a folder name: no path, no dots first)
MODEL_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"


class Pose(BaseModel):
    """A rigid pose: `position` [x, y, z] metres and unit quaternion `quat_xyzw`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    position: Vector3
    quat_xyzw: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]

    @field_validator("quat_xyzw")
    @classmethod
    def _unit_quaternion(cls, quat: tuple[float, ...]) -> tuple[float, ...]:
        """Normalise a nearly unit quaternion (rounded input); refuse anything else."""
        norm = math.sqrt(sum(q * q for q in quat))
        if abs(norm - 1.0) > _UNIT_TOLERANCE:
            raise ValueError(f"quaternion of norm {norm:.6g} is not a unit quaternion")
        return tuple(q / norm for q in quat)

    def to_matrix(self) -> np.ndarray:
        """The pose as a rigid transform `(4, 4)` float64."""
        return se3.pose_to_matrix(np.array(self.position), np.array(self.quat_xyzw))

    @classmethod
    def from_matrix(cls, transform: np.ndarray) -> Pose:
        """The pose of a rigid transform `(4, 4)`; ValueError if it is not one."""
        transform = np.asarray(transform, dtype=np.float64)
        check_rigid(transform[None])
        position, quat = se3.matrix_to_pose(transform)
        return cls(position=tuple(position.tolist()), quat_xyzw=tuple(quat.tolist()))


def check_rigid(transforms: np.ndarray) -> np.ndarray:
    """`transforms (K, 4, 4)` unchanged if each is rigid (within 1e-3); ValueError otherwise."""
    if transforms.ndim != 3 or transforms.shape[1:] != (4, 4):
        raise ValueError(f"transforms have shape {transforms.shape}, expected (K, 4, 4)")
    rotation = transforms[:, :3, :3]
    gram_error = np.abs(np.swapaxes(rotation, 1, 2) @ rotation - np.eye(3)).max(initial=0.0)
    bottom_error = np.abs(transforms[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(initial=0.0)
    if not (gram_error <= _UNIT_TOLERANCE and bottom_error <= _UNIT_TOLERANCE):
        raise ValueError("not a rigid transform (rotation not orthonormal or bad last row)")
    if np.any(np.linalg.det(rotation) <= 0):
        raise ValueError("not a rigid transform (a reflection)")
    return transforms


class Message(BaseModel):
    """Base of every bus message: the schema version and the job it belongs to."""

    model_config = ConfigDict(extra="forbid")

    schema_version: Literal[SCHEMA_VERSION] = SCHEMA_VERSION  # type: ignore[valid-type]
    job_id: JobId


class PerceptionRequest(Message):
    """Find and order the nodes of a scene (`rebartie/perception/nodes`).

    `points (N, 3)` metres, `colors (N, 3)` in [0, 1] or None, `t_prev` a tying pose near
    some node (None: perception falls back on its own guess), `up` the scan's up direction,
    `order` the tying order's name, `params` perception parameters by name.
    """

    points: Points
    colors: Colors | None = None
    t_prev: Pose | None = None
    up: Vector3 = (0.0, 0.0, 1.0)
    order: str = Field("paper", min_length=1, max_length=64)
    params: dict[str, JsonValue] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> PerceptionRequest:
        if self.colors is not None and self.colors.shape != self.points.shape:
            raise ValueError(f"colors {self.colors.shape} do not match points {self.points.shape}")
        if math.hypot(*self.up) < 1e-9:
            raise ValueError("up vector of zero length")
        return self


class PerceivedNode(BaseModel):
    """One detected node: tying-order `index`, `center` metres, PCA `frame`, its `crop`
    `(M, 3)` (the ball of NODE_CROP_RADIUS_M around the center), `flags` (names of doubts,
    e.g. "few_points") and a `quality` in [0, 1] when perception rates it."""

    model_config = ConfigDict(extra="forbid")

    index: int = Field(ge=0)
    center: Vector3
    frame: Pose
    crop: Points
    flags: list[str] = Field(default_factory=list)
    quality: float | None = Field(None, ge=0.0, le=1.0)


class DebugLayers(BaseModel):
    """Perception's intermediate results for logging, one value per point of `points`.

    `points (N, 3)` is the cloud the layers index (the downsampled scene), `cluster_labels`
    DBSCAN labels (-1 noise), `rebar_mask` the selected rebar cluster, `filter_mask` the
    points the orthogonal-feature filter kept, `node_labels` each point's node index (-1
    none); `global_frame` the PCA frame of the rebar cloud.
    """

    model_config = ConfigDict(extra="forbid")

    points: Points
    cluster_labels: Labels | None = None
    rebar_mask: Mask | None = None
    filter_mask: Mask | None = None
    node_labels: Labels | None = None
    global_frame: Pose | None = None

    @model_validator(mode="after")
    def _one_value_per_point(self) -> DebugLayers:
        for name in ("cluster_labels", "rebar_mask", "filter_mask", "node_labels"):
            layer = getattr(self, name)
            if layer is not None and len(layer) != len(self.points):
                raise ValueError(f"{name} has {len(layer)} values for {len(self.points)} points")
        return self


class PerceptionDiagnosis(BaseModel):
    """What perception saw, stage by stage, and, when it found no node, the likely `cause`.

    `points_in` the points given, `points_kept` those used (far stray returns set aside),
    `intake_voxel_m` the grid a very dense scan was averaged on first (None: none),
    `extent_m` the robust extent (1st-99th percentile, largest axis); `clusters` DBSCAN
    clusters and `clustered_voxels` the fine voxels in them; `bar_diameter_m` the bars'
    diameter (measured at the nodes, else estimated from straight bar pieces; None: none
    seen) and `searched_diameter_m` the one the node search used; `filter_candidates` the
    points the orthogonal filter judged and `filter_kept` those it kept; `node_candidates`
    the candidates their clusters gave, `nodes_accepted` those whose two-bar fit held,
    `rejections` the others counted by reason; `nodes` the nodes returned.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    points_in: int = Field(ge=0)
    points_kept: int = Field(ge=0)
    intake_voxel_m: float | None = None
    extent_m: NonNegativeFloat
    clusters: int = Field(0, ge=0)
    clustered_voxels: int = Field(0, ge=0)
    bar_diameter_m: NonNegativeFloat | None = None
    searched_diameter_m: NonNegativeFloat | None = None
    filter_candidates: int = Field(0, ge=0)
    filter_kept: int = Field(0, ge=0)
    node_candidates: int = Field(0, ge=0)
    nodes_accepted: int = Field(0, ge=0)
    rejections: dict[str, int] = Field(default_factory=dict)
    nodes: int = Field(0, ge=0)
    cause: str | None = Field(None, max_length=1000)

    def summary(self) -> str:
        """One line for an operator: the cause (if any), then the counts of each stage."""
        intake = (
            f", averaged on a {self.intake_voxel_m * 1000:g} mm grid" if self.intake_voxel_m else ""
        )
        bars = "no straight bar seen"
        if self.bar_diameter_m is not None:
            bars = f"bars {self.bar_diameter_m * 1000:.1f} mm"
        rejected = ", ".join(f"{reason} {n}" for reason, n in self.rejections.items())
        counts = (
            f"{self.points_kept} of {self.points_in} points kept{intake}, spanning "
            f"{self.extent_m:.3g} m; {self.clusters} cluster{'' if self.clusters == 1 else 's'}; "
            f"{bars}; filter kept "
            f"{self.filter_kept} of {self.filter_candidates}; {self.node_candidates} node "
            f"candidates, {self.nodes_accepted} accepted"
            + (f" (rejected: {rejected})" if rejected else "")
            + f"; {self.nodes} nodes"
        )
        return f"{self.cause} ({counts})" if self.cause else counts


class PerceptionReply(Message):
    """The nodes of a scene in tying order, with debug layers, per-stage timings (ms) and
    the `diagnosis` (None from a perception that predates it)."""

    nodes: list[PerceivedNode]
    debug: DebugLayers | None = None
    t_prev_source: str = "given"
    timings_ms: dict[str, NonNegativeFloat] = Field(default_factory=dict)
    diagnosis: PerceptionDiagnosis | None = None

    @model_validator(mode="after")
    def _ordered(self) -> PerceptionReply:
        if [node.index for node in self.nodes] != list(range(len(self.nodes))):
            raise ValueError("node indices must be 0, 1, ... in tying order")
        return self


class SampleRequest(Message):
    """Sample tying poses (`rebartie/pose_sampler/sample`): one per cloud of `clouds`.

    `model` "predetect" (the whole scene, for T_prev) or "node" (node crops in one batch);
    `n_samples` candidate poses per cloud (None: the model's own default); `seed` for a
    repeatable run; `clearance_cloud` the points the gun must clear at every pose (None:
    each cloud itself); `anchors (B, 3)` each cloud's node center as perception measured it
    (the tying point moves there when the model agrees; None: the model's own); `frames
    (B, 4, 4)` each node's frame from perception (z away from the camera, x a bisector of
    its bars) and `node_flags` perception's doubts about each node: the poses are checked
    against them and flagged for review (None: not checked).
    """

    model: SamplerModel
    clouds: list[Points] = Field(min_length=1, max_length=1024)
    clearance_cloud: Points | None = None
    anchors: Points | None = None
    frames: Transforms | None = None
    node_flags: list[list[str]] | None = None
    n_samples: int | None = Field(None, ge=1, le=4096)
    seed: int | None = Field(None, ge=0, lt=2**63)
    # a taught model of the sampler's model folder in place of `model`'s own (None)
    checkpoint: str | None = Field(None, pattern=MODEL_NAME_PATTERN)

    @model_validator(mode="after")
    def _one_per_cloud(self) -> SampleRequest:
        for name in ("anchors", "frames", "node_flags"):
            given = getattr(self, name)
            if given is not None and len(given) != len(self.clouds):
                raise ValueError(f"{len(given)} {name} for {len(self.clouds)} clouds")
        if self.frames is not None:
            check_rigid(self.frames)
        return self


class SampledPose(BaseModel):
    """The chosen tying `pose` of one cloud, its candidate `samples (K, 4, 4)` with `scores
    (K,)`, a `confidence` in [0, 1], the gun's `clearance_m`, whether it `collides`,
    whether the pose was `refined` on the cloud's two bars after sampling, whether its
    tying point was `anchored` on the given node center, whether it was `flipped` to the
    camera side of the node's frame, and `needs_review` with the `review_reasons` when the
    pose is not corroborated (samples, geometry, clearance or perception disagree);
    `checks` the review's own reasons whether or not the pose was flagged (a calibrated
    confidence may trust a pose they doubt)."""

    model_config = ConfigDict(extra="forbid")

    pose: Pose
    samples: Transforms
    scores: Scores
    confidence: float = Field(ge=0.0, le=1.0)
    clearance_m: FiniteFloat | None = None
    collides: bool = False
    refined: bool = False
    anchored: bool = False
    flipped: bool = False
    needs_review: bool = False
    review_reasons: list[str] = Field(default_factory=list)
    checks: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _consistent(self) -> SampledPose:
        check_rigid(self.samples)
        if len(self.scores) != len(self.samples):
            raise ValueError(f"{len(self.scores)} scores for {len(self.samples)} samples")
        return self


class SampleReply(Message):
    """One `SampledPose` per requested cloud, in order, and per-stage timings (ms)."""

    model: SamplerModel
    poses: list[SampledPose]
    timings_ms: dict[str, NonNegativeFloat] = Field(default_factory=dict)
    checkpoint: str | None = Field(None, pattern=MODEL_NAME_PATTERN)  # the model that answered
    # the tool the poses' clearance was judged with (`rebartie.shared.tool`)
    tool: str | None = Field(None, pattern=MODEL_NAME_PATTERN)


class ErrorReply(Message):
    """A service's answer when it cannot serve a query: a `code` (snake_case), a message for
    the user, and the `service` that failed."""

    code: str = Field(pattern=r"^[a-z][a-z0-9_]*$", max_length=64)
    message: str = Field(max_length=4096)
    service: str = Field(min_length=1, max_length=64)


class ModelInfo(BaseModel):
    """One taught node model of a sampler's model folder: its `name` (a job's `model`),
    how many `demonstrations` taught it, when it was trained (`trained_at`, ISO 8601 UTC),
    the folder of demonstrations (`demos_dir`), whether it holds a taught habit and the
    `tool` its gun clearance is judged with (a demonstrations folder's tool.json)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=MODEL_NAME_PATTERN)
    demonstrations: int | None = None
    trained_at: str | None = None
    demos_dir: str | None = None
    taught: bool = False
    tool: str = "bisector-gun"


class ModelsRequest(Message):
    """List the sampler's taught models (`rebartie/pose_sampler/models`)."""


class ModelsReply(Message):
    """The sampler's taught models, by name."""

    models: list[ModelInfo]


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        PerceptionRequest,
        PerceptionReply,
        SampleRequest,
        SampleReply,
        ErrorReply,
        ModelsRequest,
        ModelsReply,
    )
}
