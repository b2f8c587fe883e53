"""What a job is: its status, its parameters, its result and its structured error.

These models are stored as JSON in the job store and served by the API as they are.
Units: metres; poses `{"position", "quat_xyzw"}` (DESIGN.md).
"""

from __future__ import annotations

import re
import uuid
from enum import StrEnum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue, field_validator, model_validator

from rebartie.shared.schemas import MODEL_NAME_PATTERN, Pose, Vector3

JOB_ID_PATTERN = r"^[0-9a-f]{32}$"
_JOB_ID = re.compile(JOB_ID_PATTERN)


def new_job_id() -> str:
    """A fresh job id: 32 lower-case hex digits (safe in file names and Zenoh keys)."""
    return uuid.uuid4().hex


def is_job_id(text: str) -> bool:
    """Whether `text` has the form of a job id."""
    return bool(_JOB_ID.match(text))


class JobStatus(StrEnum):
    """Where a job is in its life: queued -> running -> one of the three final states."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def final(self) -> bool:
        """Whether the job will not change any more."""
        return self in (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED)


class ScanSelection(BaseModel):
    """Which cloud of a file holding several to plan (the CLI's --topic, --message, --time,
    --scan): the ROS bag `topic` (None: its only PointCloud2 topic), the `message` index on
    it (default 0) or the first message at or after `time_s` (seconds from the bag's start,
    or epoch seconds above 1e9), the `scan` index of an E57 file (default 0)."""

    model_config = ConfigDict(extra="forbid")

    topic: str | None = Field(None, min_length=1, max_length=256)
    message: int | None = Field(None, ge=0)
    time_s: float | None = Field(None, ge=0, allow_inf_nan=False)
    scan: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _one_pick(self) -> ScanSelection:
        if self.message is not None and self.time_s is not None:
            raise ValueError("give a message index or a time_s, not both")
        return self


class JobParams(BaseModel):
    """The optional `params` of a job (JSON in `POST /jobs`).

    `order` the tying order's name (perception's orders, "paper" by default);
    `camera_to_robot` the scan (camera) frame's pose in the robot frame: when given, every
    returned center, frame and pose is expressed in the robot frame; `n_samples` candidate
    poses the sampler draws per node (None: each model's own default); `seed` makes a job
    repeatable; `up` the scan's up direction; `perception` perception parameters by name
    (e.g. `bar_diameter_m`); `units` the scan file's length unit: `auto` (recognised from
    its extent and bars, see `rebartie.shared.scan_io.units`), `m`, `cm` or `mm`;
    `scan_options` which cloud of a bag or E57 file (None: the defaults); `model` the
    node model by name, one of the sampler's taught models (None: the committed one).
    """

    model_config = ConfigDict(extra="forbid")

    order: str = Field("paper", min_length=1, max_length=64)
    camera_to_robot: Pose | None = None
    n_samples: int | None = Field(None, ge=1, le=4096)
    seed: int = Field(0, ge=0, lt=2**63)
    up: Vector3 = (0.0, 0.0, 1.0)
    perception: dict[str, JsonValue] = Field(default_factory=dict)
    units: Literal["auto", "m", "cm", "mm"] = "auto"
    # left out of the JSON when unset, so earlier jobs' params (and idempotency keys) stay
    scan_options: ScanSelection | None = Field(None, exclude_if=lambda value: value is None)
    # a taught node model of the sampler's model folder (`GET /models`); None: the default
    model: str | None = Field(
        None, pattern=MODEL_NAME_PATTERN, exclude_if=lambda value: value is None
    )

    @field_validator("up")
    @classmethod
    def _nonzero_up(cls, up: tuple[float, float, float]) -> tuple[float, float, float]:
        if sum(u * u for u in up) < 1e-18:
            raise ValueError("up vector of zero length")
        return up


class JobError(BaseModel):
    """Why a job failed or stopped: a snake_case `code`, a `message` for the operator, the
    `stage` it happened in and the `service` that failed, if one did; `details` the facts
    behind the message (for `no_nodes`, perception's diagnosis of each stage)."""

    code: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    message: str
    stage: str | None = None
    service: str | None = None
    details: dict[str, JsonValue] | None = Field(None, exclude_if=lambda value: value is None)


class UnitsAssumed(BaseModel):
    """The length unit the scan file was read in (`unit`: m, cm or mm), what the job asked
    for (`requested`: auto or a unit), metres per unit (`scale_to_m`), the scan's robust
    extent in metres (`extent_m`) and the `reason` in words."""

    unit: Literal["m", "cm", "mm"]
    requested: Literal["auto", "m", "cm", "mm"]
    scale_to_m: float
    extent_m: float
    reason: str


class NodePlan(BaseModel):
    """One node of the tying sequence: its `index` in tying order, `center` (3,) metres,
    perception's PCA `frame`, the tying `pose` (z: the gun's approach), and the evidence:
    sampler `confidence`, gun `clearance_m`, whether the gun `collides`, whether the pose
    was `refined` on the node's bars, whether its position is perception's `center`
    (`anchored`; else the model's own tying point), perception `flags`; `needs_review`
    with its `review_reasons` where the pose is not corroborated (samples, geometry,
    clearance or perception disagree): an operator should look before the robot ties;
    `checks` the sampler's review of the pose, also where the calibrated confidence trusts
    it (empty in jobs stored before it was kept)."""

    index: int
    center: Vector3
    frame: Pose
    pose: Pose
    confidence: float
    clearance_m: float | None = None
    collides: bool = False
    refined: bool = False
    anchored: bool = False
    needs_review: bool = False
    review_reasons: list[str] = Field(default_factory=list)
    checks: list[str] = Field(default_factory=list)
    flags: list[str] = Field(default_factory=list)
    crop_points: int


class JobTimings(BaseModel):
    """Wall times of a job in milliseconds: `stages_ms` as the sequencer measured each
    stage (plus "total"), `services_ms` as each service reported its own steps (with
    "bus_*" entries for encoding, transport and decoding when the stage went over the bus)."""

    stages_ms: dict[str, float] = Field(default_factory=dict)
    services_ms: dict[str, dict[str, float]] = Field(default_factory=dict)


class JobResult(BaseModel):
    """The tying plan of a scan: `nodes` in tying order, all in `frame_id` ("scan" or,
    with `camera_to_robot`, "robot"); `t_prev` the pre-detected pose perception started
    from (None without a predetect model), and where it came from; `path_length_m` the
    tool path through the centers; `units` the unit the scan file was read in, and why
    (every length here is in metres)."""

    frame_id: Literal["scan", "robot"]
    nodes: list[NodePlan]
    t_prev: Pose | None
    t_prev_source: str
    path_length_m: float
    scan_points: int
    units: UnitsAssumed | None = None
    node_model: str = "node"  # the node model that gave the poses: "node" or a taught one
    # the tool the poses' clearance was judged with (None: a sampler that did not say)
    tool: str | None = Field(None, exclude_if=lambda value: value is None)
