"""The orchestration of one job (DESIGN.md data flow), free of the bus and of HTTP.

    units: the scan file's length unit (`params.units`, or recognised) -> the scan in metres
    predetect: the whole scene to the sampler's `predetect` model -> T_prev
    perception: the scene and T_prev -> ordered nodes with their crops
    sampling: all crops in one batch to the sampler's `node` model -> one pose per node
    result: nodes in tying order with center, frame and pose (in the robot frame when the
            job gives `camera_to_robot`)

The services are reached through `PipelineServices` (bus or in-process); each stage is
timed, reported to an observer (recording, events), and the job stops between stages when
`should_stop()` says so.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar

import numpy as np

from rebartie.sequencer.jobs import (
    JobError,
    JobParams,
    JobResult,
    JobTimings,
    NodePlan,
    UnitsAssumed,
)
from rebartie.shared.errors import RebartieError
from rebartie.shared.scan_io.units import ScanUnits, UnitsError, resolve_units, to_metres
from rebartie.shared.schemas import (
    Message,
    PerceptionReply,
    PerceptionRequest,
    Pose,
    SampledPose,
    SampleReply,
    SampleRequest,
)
from rebartie.shared.se3 import matrix_to_pose, transform_points

log = logging.getLogger(__name__)

STAGES = ("predetect", "perception", "sampling", "result")
MODEL_UNAVAILABLE = "model_unavailable"  # a sampler without that model's checkpoint
MAX_CLOUDS_PER_REQUEST = 1024  # SampleRequest.clouds' limit; more crops go in several batches

R = TypeVar("R", bound=Message)


class ServiceError(RebartieError):
    """A service could not answer: a snake_case `code`, the `service`, and the message."""

    def __init__(self, code: str, message: str, service: str) -> None:
        super().__init__(message)
        self.code = code
        self.service = service


class PipelineServices(Protocol):
    """The three calls a job makes; each raises `ServiceError` when a service fails."""

    def predetect(self, request: SampleRequest) -> SampleReply:
        """A tying pose near some node of the whole scene (`request.model == "predetect"`)."""
        ...

    def perceive(self, request: PerceptionRequest) -> PerceptionReply:
        """The ordered nodes of a scene with their crops and debug layers."""
        ...

    def sample(self, request: SampleRequest) -> SampleReply:
        """One tying pose per node crop (`request.model == "node"`)."""
        ...


@dataclass(frozen=True)
class ScanInput:
    """The scan of a job: `points (N, 3)` float64 in the file's units (metres once `units`,
    the unit they were read in, is set), `colors (N, 3)` in [0, 1] or None."""

    points: np.ndarray
    colors: np.ndarray | None
    name: str
    units: ScanUnits | None = None


class PipelineObserver:
    """Told about each stage of a job as it happens; every method does nothing here."""

    def stage_started(self, stage: str) -> None:
        """`stage` is about to run."""

    def stage_finished(self, stage: str, elapsed_ms: float) -> None:
        """`stage` ended after `elapsed_ms`."""

    def scan_loaded(self, scan: ScanInput) -> None:
        """The job's scan, before any stage."""

    def predetected(self, reply: SampleReply) -> None:
        """The predetect model's answer: T_prev and its candidates."""

    def perceived(self, reply: PerceptionReply) -> None:
        """Perception's nodes and debug layers."""

    def sampled(self, perception: PerceptionReply, poses: list[SampledPose]) -> None:
        """The chosen pose and the candidates of every node, in tying order."""

    def planned(self, result: JobResult) -> None:
        """The job's result."""


class ObserverFanout(PipelineObserver):
    """Passes every call on to several observers; a failing observer is logged, not fatal
    (a lost replay must not cost the operator the tying plan)."""

    def __init__(self, observers: Sequence[PipelineObserver]) -> None:
        self._observers = list(observers)

    def _each(self, method: str, *args) -> None:
        for observer in self._observers:
            try:
                getattr(observer, method)(*args)
            except Exception:
                log.warning("%s.%s failed", type(observer).__name__, method, exc_info=True)

    def stage_started(self, stage: str) -> None:
        self._each("stage_started", stage)

    def stage_finished(self, stage: str, elapsed_ms: float) -> None:
        self._each("stage_finished", stage, elapsed_ms)

    def scan_loaded(self, scan: ScanInput) -> None:
        self._each("scan_loaded", scan)

    def predetected(self, reply: SampleReply) -> None:
        self._each("predetected", reply)

    def perceived(self, reply: PerceptionReply) -> None:
        self._each("perceived", reply)

    def sampled(self, perception: PerceptionReply, poses: list[SampledPose]) -> None:
        self._each("sampled", perception, poses)

    def planned(self, result: JobResult) -> None:
        self._each("planned", result)


class JobFailedError(RebartieError):
    """A job cannot go on: its structured `error` and the `timings` measured so far."""

    def __init__(self, error: JobError, timings: JobTimings) -> None:
        super().__init__(error.message)
        self.error = error
        self.timings = timings


class JobStoppedError(RebartieError):
    """`should_stop()` said stop before `stage`; `timings` measured so far."""

    def __init__(self, stage: str, timings: JobTimings) -> None:
        super().__init__(f"stopped before {stage}")
        self.stage = stage
        self.timings = timings


def plan_job(
    job_id: str,
    scan: ScanInput,
    params: JobParams,
    services: PipelineServices,
    observer: PipelineObserver | None = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> tuple[JobResult, JobTimings]:
    """Run one job through the services; its result and timings.

    Raises `JobFailedError` (with the stage and the service) or `JobStoppedError`.
    """
    run = _JobRun(job_id, params, services, observer or PipelineObserver(), should_stop)
    start = time.perf_counter()
    scan = run.in_metres(scan)
    run.observer.scan_loaded(scan)
    t_prev = run.predetect(scan)
    perception = run.perceive(scan, t_prev)
    poses = run.sample(perception, scan)
    result = run.stage(
        "result",
        lambda: assemble_result(
            perception, poses, t_prev, params, len(scan.points), scan.units, run.tool
        ),
    )
    run.observer.planned(result)
    run.timings.stages_ms["total"] = (time.perf_counter() - start) * 1e3
    return result, run.timings


class _JobRun:
    """The state of one `plan_job` call: its inputs, timings and observer."""

    def __init__(self, job_id, params, services, observer, should_stop) -> None:
        self.job_id: str = job_id
        self.params: JobParams = params
        self.services: PipelineServices = services
        self.observer: PipelineObserver = observer
        self.should_stop: Callable[[], bool] = should_stop
        self.timings = JobTimings()
        self.tool: str | None = None  # the tool the sampler judged the clearance with

    def fail(
        self,
        code: str,
        message: str,
        stage: str,
        service: str | None = None,
        details: dict | None = None,
    ) -> JobFailedError:
        """A `JobFailedError` for this run."""
        error = JobError(code=code, message=message, stage=stage, service=service, details=details)
        return JobFailedError(error, self.timings)

    def in_metres(self, scan: ScanInput) -> ScanInput:
        """The scan in metres, in the unit `params.units` names or recognises; a scan no
        unit makes a rebar scene fails the job (stage `units`), naming its extent."""
        start = time.perf_counter()
        try:
            units = resolve_units(scan.points, self.params.units)
        except UnitsError as error:
            code = "ambiguous_units" if error.ambiguous else "implausible_units"
            raise self.fail(code, f"{scan.name}: {error}", "units") from error
        self.timings.stages_ms["units"] = (time.perf_counter() - start) * 1e3
        return ScanInput(to_metres(scan.points, units), scan.colors, scan.name, units)

    def stage(self, name: str, call: Callable[[], R]) -> R:
        """Run one stage: stop check, timing, observer calls; failures as JobFailedError."""
        if self.should_stop():
            raise JobStoppedError(name, self.timings)
        self.observer.stage_started(name)
        start = time.perf_counter()
        try:
            reply = call()
        except ServiceError as error:
            raise self.fail(error.code, str(error), name, error.service) from error
        except JobFailedError:
            raise
        except Exception as error:  # a bug, but the job must still end with its stage named
            log.exception("stage %s of job %s failed", name, self.job_id)
            message = f"{type(error).__name__}: {error}"
            raise self.fail("internal_error", message, name) from error
        elapsed_ms = (time.perf_counter() - start) * 1e3
        self.timings.stages_ms[name] = elapsed_ms
        reported = getattr(reply, "timings_ms", None)
        if reported:
            self.timings.services_ms[name] = dict(reported)
        self.observer.stage_finished(name, elapsed_ms)
        return reply

    def check_reply(self, reply: Message, stage: str, service: str) -> None:
        """Refuse an answer meant for another job."""
        if reply.job_id != self.job_id:
            message = f"{service} answered for job {reply.job_id}, not {self.job_id}"
            raise self.fail("bad_reply", message, stage, service)

    def predetect(self, scan: ScanInput) -> Pose | None:
        """Stage 1: T_prev from the whole scene; None when the sampler has no predetect
        model, and perception then falls back on its own choice (its reply says which)."""
        request = SampleRequest(
            job_id=self.job_id,
            model="predetect",
            clouds=[scan.points],
            n_samples=self.params.n_samples,
            seed=self.params.seed,
        )
        reply = self.stage("predetect", lambda: self._predetect_or_none(request))
        if reply is None:
            return None
        self.check_reply(reply, "predetect", "pose_sampler")
        if len(reply.poses) != 1:
            message = f"pose_sampler gave {len(reply.poses)} predetect poses for one scene"
            raise self.fail("bad_reply", message, "predetect", "pose_sampler")
        self.observer.predetected(reply)
        return reply.poses[0].pose

    def _predetect_or_none(self, request: SampleRequest) -> SampleReply | None:
        """The predetect reply, or None if the sampler has no predetect model."""
        try:
            return self.services.predetect(request)
        except ServiceError as error:
            if error.code != MODEL_UNAVAILABLE:
                raise
            log.warning("job %s: %s; perception picks the rebar alone", self.job_id, error)
            return None

    def perceive(self, scan: ScanInput, t_prev: Pose | None) -> PerceptionReply:
        """Stage 2: the ordered nodes, starting from T_prev."""
        request = PerceptionRequest(
            job_id=self.job_id,
            points=scan.points,
            colors=scan.colors,
            t_prev=t_prev,
            up=self.params.up,
            order=self.params.order,
            params=self.params.perception,
        )
        reply = self.stage("perception", lambda: self.services.perceive(request))
        self.check_reply(reply, "perception", "perception")
        self.observer.perceived(reply)
        if not reply.nodes:
            message = "perception found no rebar crossing in the scan"
            details = None
            if reply.diagnosis is not None:
                message += f": {reply.diagnosis.summary()}"
                details = reply.diagnosis.model_dump(mode="json")
            raise self.fail("no_nodes", message, "perception", "perception", details)
        return reply

    def sample(self, perception: PerceptionReply, scan: ScanInput) -> list[SampledPose]:
        """Stage 3: every crop to the node model, in as few batches as the schema allows;
        the gun's clearance is checked against the whole scan."""
        crops = [node.crop for node in perception.nodes]
        reply = self.stage("sampling", lambda: self._sample_batches(perception, scan.points))
        poses = reply.poses
        if len(poses) != len(crops):
            message = f"pose_sampler gave {len(poses)} poses for {len(crops)} node crops"
            raise self.fail("bad_reply", message, "sampling", "pose_sampler")
        self.observer.sampled(perception, poses)
        self.tool = reply.tool
        return poses

    def _sample_batches(self, perception: PerceptionReply, scene: np.ndarray) -> SampleReply:
        """Poses of all node crops, anchored on their centers and reviewed against their
        frames and flags (one request per MAX_CLOUDS_PER_REQUEST), as one reply with the
        batches' summed timings."""
        poses, timings = [], {}
        for first in range(0, len(perception.nodes), MAX_CLOUDS_PER_REQUEST):
            nodes = perception.nodes[first : first + MAX_CLOUDS_PER_REQUEST]
            request = SampleRequest(
                job_id=self.job_id,
                model="node",
                clouds=[node.crop for node in nodes],
                clearance_cloud=scene,
                anchors=np.array([node.center for node in nodes], dtype=np.float64),
                frames=np.stack([node.frame.to_matrix() for node in nodes]),
                node_flags=[list(node.flags) for node in nodes],
                n_samples=self.params.n_samples,
                seed=self.params.seed + first,
                checkpoint=self.params.model,
            )
            reply = self.services.sample(request)
            self.check_reply(reply, "sampling", "pose_sampler")
            poses.extend(reply.poses)
            for name, ms in reply.timings_ms.items():
                timings[name] = timings.get(name, 0.0) + ms
        return SampleReply(
            job_id=self.job_id, model="node", poses=poses, timings_ms=timings, tool=reply.tool
        )


def assemble_result(
    perception: PerceptionReply,
    poses: list[SampledPose],
    t_prev: Pose | None,
    params: JobParams,
    scan_points: int,
    units: ScanUnits | None = None,
    tool: str | None = None,
) -> JobResult:
    """The job result: nodes in tying order, moved to the robot frame if asked, the unit
    the scan was read in and the `tool` the sampler judged the clearance with."""
    to_output = np.eye(4) if params.camera_to_robot is None else params.camera_to_robot.to_matrix()
    centers = transform_points(to_output, np.array([n.center for n in perception.nodes]))
    frames = to_output @ np.stack([n.frame.to_matrix() for n in perception.nodes])
    tying = to_output @ np.stack([p.pose.to_matrix() for p in poses])
    nodes = [
        NodePlan(
            index=node.index,
            center=tuple(center.tolist()),
            frame=_pose(frame),
            pose=_pose(pose),
            confidence=sampled.confidence,
            clearance_m=sampled.clearance_m,
            collides=sampled.collides,
            refined=sampled.refined,
            anchored=sampled.anchored,
            needs_review=sampled.needs_review,
            review_reasons=list(sampled.review_reasons),
            checks=list(sampled.checks),
            flags=list(node.flags),
            crop_points=len(node.crop),
        )
        for node, sampled, center, frame, pose in zip(
            perception.nodes, poses, centers, frames, tying, strict=True
        )
    ]
    return JobResult(
        frame_id="scan" if params.camera_to_robot is None else "robot",
        nodes=nodes,
        t_prev=None if t_prev is None else _pose(to_output @ t_prev.to_matrix()),
        t_prev_source=perception.t_prev_source,
        path_length_m=float(np.linalg.norm(np.diff(centers, axis=0), axis=1).sum()),
        scan_points=scan_points,
        units=None if units is None else UnitsAssumed(**units.to_dict()),
        node_model=params.model or "node",
        tool=tool,
    )


def _pose(transform: np.ndarray) -> Pose:
    """A wire pose of a rigid transform `(4, 4)`."""
    position, quat = matrix_to_pose(transform)
    return Pose(position=tuple(position.tolist()), quat_xyzw=tuple(quat.tolist()))
