"""The job API (DESIGN.md): one short function per endpoint, schemas `JobCreate`,
`JobPublic`, `JobsPublic`, dependencies as `Annotated` aliases.

Errors are JSON `{"detail": ...}` with a 4xx status: 401 a missing or wrong API key (when
keys are configured, see security.py), 404 unknown job, 409 a conflicting state or
idempotency key, 413 too large an upload, 422 a bad scan, params or id, 429 a full queue or
intake (with `Retry-After`); `/readyz` answers 503 while services are missing; `/bus` counts
the queries sent to each service instance (bus_queries.py).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Sequence
from datetime import UTC, datetime
from pathlib import Path as FilePath
from typing import Annotated, Any

from fastapi import (
    APIRouter,
    Depends,
    File,
    Form,
    Header,
    HTTPException,
    Path,
    Query,
    Request,
    Response,
    UploadFile,
)
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, ValidationError

from rebartie.sequencer.admission import IntakeBusyError, IntakeGate
from rebartie.sequencer.bus_queries import BusQueries, bus_queries, read_counts
from rebartie.sequencer.decisions import (
    DecisionError,
    DecisionsUpdate,
    JobDecisions,
    apply_decisions,
    check_decisions,
)
from rebartie.sequencer.jobs import (
    JOB_ID_PATTERN,
    JobError,
    JobParams,
    JobResult,
    JobStatus,
    JobTimings,
)
from rebartie.sequencer.pipeline import ServiceError
from rebartie.sequencer.review_recording import record_review
from rebartie.sequencer.runtime import QueueFullError, Runtime
from rebartie.sequencer.scan_intake import (
    INTRINSICS_EXTENSIONS,
    IntrinsicsUpload,
    job_reader_options,
)
from rebartie.sequencer.security import ApiKeys
from rebartie.sequencer.store import IdempotencyConflictError, Job
from rebartie.shared import se3
from rebartie.shared.errors import ScanError
from rebartie.shared.plan_export import PLAN_FORMATS, PlanExportError, export_plan
from rebartie.shared.scan_io import SCAN_EXTENSIONS, read_scan
from rebartie.shared.schemas import ModelInfo

log = logging.getLogger(__name__)
router = APIRouter()


# ----------------------------------------------------------------------------- schemas


class JobCreate(JobParams):
    """The optional `params` form field of `POST /jobs`, as JSON (every field optional)."""


SCAN_FIELD = (
    f"the scan: {', '.join(SCAN_EXTENSIONS)} (a point cloud, a ROS bag's PointCloud2, an E57 "
    "or LAS/LAZ laser scan, or a depth image in mm with `intrinsics`); "
    "params.scan_options picks the bag topic and message or the E57 scan"
)
INTRINSICS_FIELD = (
    "a depth image's camera: Open3D or fx/fy/cx/cy JSON, or a ROS camera_info YAML "
    f"({', '.join(INTRINSICS_EXTENSIONS)})"
)


class ScanInfo(BaseModel):
    """The uploaded scan: its file name and how many points it holds."""

    name: str
    points: int


class JobLinks(BaseModel):
    """Where to follow a job."""

    self: str
    events: str
    recording: str
    cancel: str


class JobPublic(BaseModel):
    """A job as the API shows it."""

    id: str
    status: JobStatus
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    attempts: int
    cancel_requested: bool
    scan: ScanInfo
    params: JobParams
    timings: JobTimings
    result: JobResult | None
    error: JobError | None
    links: JobLinks

    @classmethod
    def of(cls, job: Job) -> JobPublic:
        """The public view of a stored job."""
        base = f"/jobs/{job.id}"
        return cls(
            id=job.id,
            status=job.status,
            created_at=_time(job.created_at),
            started_at=_time(job.started_at),
            finished_at=_time(job.finished_at),
            attempts=job.attempts,
            cancel_requested=job.cancel_requested,
            scan=ScanInfo(name=job.scan_name, points=job.scan_points),
            params=job.params,
            timings=job.timings,
            result=job.result,
            error=job.error,
            links=JobLinks(
                self=base,
                events=f"{base}/events",
                recording=f"{base}/recording",
                cancel=f"{base}/cancel",
            ),
        )


def _time(stamp: float | None) -> datetime | None:
    """A Unix time as an aware UTC datetime."""
    return None if stamp is None else datetime.fromtimestamp(stamp, UTC)


class JobsPublic(BaseModel):
    """A page of jobs, newest first, and how many match in all."""

    data: list[JobPublic]
    count: int
    limit: int
    offset: int


class Problem(BaseModel):
    """A refused request: what was wrong, in words for the operator."""

    detail: str


_REFUSALS = {
    400: "a request body that is not valid JSON",
    401: "no API key, or a wrong one (only when keys are configured)",
    404: "no such job",
    409: "the job's state or the idempotency key conflicts with the request",
    413: "the upload exceeds the size limit",
    422: "a bad scan, bad params, or a malformed id, header or query",
    429: "the queue or the upload intake is full: retry after `Retry-After` seconds",
    503: "a service the call needs is not running or did not answer",
}
_RETRY_AFTER = {"Retry-After": {"description": "seconds", "schema": {"type": "integer"}}}


def refusals(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for the 4xx `codes`, each a JSON `Problem` (inline, so that it
    stays JSON on the event-stream and file endpoints too)."""
    content = {"application/json": {"schema": Problem.model_json_schema()}}
    return {
        code: {"description": _REFUSALS[code], "content": content}
        | ({"headers": _RETRY_AFTER} if code == 429 else {})
        for code in codes
    }


class Health(BaseModel):
    """The process answers."""

    status: str = "ok"


class Readiness(BaseModel):
    """Whether every service the jobs need has a live instance on the bus."""

    ready: bool
    services: dict[str, list[str]]
    missing: list[str]


# ----------------------------------------------------------------------------- dependencies


def get_runtime(request: Request) -> Runtime:
    """The runtime the app was started with."""
    return request.app.state.runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]


def get_intake(request: Request) -> IntakeGate:
    """The gate on uploads being checked."""
    return request.app.state.intake


IntakeDep = Annotated[IntakeGate, Depends(get_intake)]
JobId = Annotated[str, Path(pattern=JOB_ID_PATTERN, description="32 lower-case hex digits")]


def get_job(job_id: JobId, runtime: RuntimeDep) -> Job:
    """The job of the path, or 404."""
    job = runtime.store.get(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id}")
    return job


JobDep = Annotated[Job, Depends(get_job)]


_bearer = HTTPBearer(auto_error=False, description="an API key (REBARTIE_API_KEYS)")


def require_api_key(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the request carries an accepted API key (or none is configured)."""
    keys: ApiKeys = request.app.state.api_keys
    refusal = keys.refusal(None if credentials is None else credentials.credentials)
    if refusal is not None:
        raise HTTPException(401, refusal, {"WWW-Authenticate": "Bearer"})


jobs_router = APIRouter(
    tags=["jobs"], dependencies=[Depends(require_api_key)], responses=refusals(401, 422)
)


# ----------------------------------------------------------------------------- endpoints


@jobs_router.post(
    "/jobs", status_code=202, response_model=JobPublic, responses=refusals(409, 413, 429)
)
def create_job(
    scan: Annotated[UploadFile, File(description=SCAN_FIELD)],
    runtime: RuntimeDep,
    intake: IntakeDep,
    response: Response,
    params: Annotated[str | None, Form(description="JobCreate as JSON")] = None,
    intrinsics: Annotated[UploadFile | None, File(description=INTRINSICS_FIELD)] = None,
    idempotency_key: Annotated[str | None, Header(min_length=1, max_length=255)] = None,
) -> JobPublic:
    """Queue a job for an uploaded scan; 202 with the job and its `Location`."""
    job_params = _parse_params(params)
    retry = {"Retry-After": str(runtime.settings.retry_after_s)}
    limit = runtime.settings.max_upload_bytes
    try:
        with intake.slot():
            data = _read_upload(scan, limit)
            camera = None if intrinsics is None else _read_intrinsics(intrinsics, limit)
            job, created = runtime.submit(
                scan.filename or "", data, job_params, idempotency_key, camera
            )
    except ScanError as error:
        raise HTTPException(422, str(error)) from None
    except IdempotencyConflictError as error:
        raise HTTPException(409, str(error)) from None
    except (QueueFullError, IntakeBusyError) as error:
        raise HTTPException(429, f"{error}; retry later", retry) from None
    response.headers["Location"] = f"/jobs/{job.id}"
    if not created:
        response.headers["Idempotent-Replayed"] = "true"
    return JobPublic.of(job)


def _parse_params(text: str | None) -> JobParams:
    """The job's params from the form field; 422 naming the bad field."""
    if text is None or not text.strip():
        return JobParams()
    try:
        return JobCreate.model_validate_json(text)
    except ValidationError as error:
        problems = validation_message(error.errors(include_url=False), "params")
        raise HTTPException(422, f"bad params: {problems}") from None


def validation_message(errors: Sequence[Any], whole: str = "request") -> str:
    """Pydantic's or FastAPI's validation errors as one line: `where: what; ...` (first 5)."""
    return "; ".join(
        f"{'.'.join(str(p) for p in item['loc']) or whole}: {item['msg']}" for item in errors[:5]
    )


def _read_upload(upload: UploadFile, limit: int, what: str = "the scan") -> bytes:
    """The uploaded file's bytes; 413 past `limit`."""
    data = upload.file.read(limit + 1)
    if len(data) > limit:
        raise HTTPException(413, f"{what} exceeds the upload limit of {limit} bytes")
    return data


def _read_intrinsics(upload: UploadFile, limit: int) -> IntrinsicsUpload:
    """The uploaded camera intrinsics file (a few hundred bytes; 413 past `limit`)."""
    data = _read_upload(upload, limit, "the intrinsics file")
    return IntrinsicsUpload(upload.filename or "", data)


@jobs_router.get("/jobs", response_model=JobsPublic)
def list_jobs(
    runtime: RuntimeDep,
    status: JobStatus | None = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> JobsPublic:
    """A page of jobs, newest first, optionally of one status."""
    jobs, count = runtime.store.list_jobs(status, limit, offset)
    return JobsPublic(data=[JobPublic.of(j) for j in jobs], count=count, limit=limit, offset=offset)


@jobs_router.get("/jobs/{job_id}", response_model=JobPublic, responses=refusals(404))
def read_job(job: JobDep) -> JobPublic:
    """A job: status, timings, result (nodes in tying order) or error."""
    return JobPublic.of(job)


@jobs_router.post(
    "/jobs/{job_id}/cancel", status_code=202, response_model=JobPublic, responses=refusals(404, 409)
)
def cancel_job(job: JobDep, runtime: RuntimeDep) -> JobPublic:
    """Cancel a queued job now, a running one before its next stage; 409 if it has ended."""
    if job.status in (JobStatus.SUCCEEDED, JobStatus.FAILED):
        raise HTTPException(409, f"job {job.id} has already {job.status.value}")
    return JobPublic.of(runtime.runner.cancel(job.id) or job)


@jobs_router.get(
    "/jobs/{job_id}/events", response_class=EventSourceResponse, responses=refusals(404)
)
async def job_events(
    job: JobDep,
    runtime: RuntimeDep,
    last_event_id: Annotated[int | None, Header(ge=0)] = None,
) -> AsyncIterator[ServerSentEvent]:
    """The job's events as server-sent events (one per stage start and end, one per
    status change), from the first (or after `Last-Event-ID`) until the job ends."""
    after, ended = last_event_id or 0, False
    while True:
        events = await run_in_threadpool(runtime.events.since, job.id, after)
        for event in events:
            yield ServerSentEvent(data=event, event=event["kind"], id=str(event["seq"]))
            after = event["seq"]
            if event["kind"] == "status" and JobStatus(event["status"]).final:
                return
        if ended:  # final for a whole poll and still no final event: none will come
            return
        ended = await run_in_threadpool(_has_ended, runtime, job.id)
        await asyncio.sleep(runtime.settings.sse_poll_s)


def _has_ended(runtime: Runtime, job_id: str) -> bool:
    """Whether the job is in a final state."""
    job = runtime.store.get(job_id)
    return job is None or job.status.final


@jobs_router.get(
    "/jobs/{job_id}/recording",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}} | refusals(404, 409),
)
def job_recording(job: JobDep, runtime: RuntimeDep) -> FileResponse:
    """The job's Rerun recording (`rerun <id>.rrd` replays it); 409 until the job ends."""
    if not job.status.final:
        raise HTTPException(409, f"job {job.id} is {job.status.value}: its recording is not done")
    path = runtime.settings.recording_path(job.id)
    if not path.is_file():
        raise HTTPException(404, f"job {job.id} has no recording")
    return FileResponse(path, media_type="application/octet-stream", filename=f"{job.id}.rrd")


@jobs_router.get(
    "/jobs/{job_id}/recording/live",
    response_class=StreamingResponse,
    responses={200: {"content": {"application/octet-stream": {}}}} | refusals(404),
)
def job_recording_live(job: JobDep, runtime: RuntimeDep) -> StreamingResponse:
    """The job's Rerun recording as it is written: the bytes so far, then the rest as the
    job runs, until it has ended and its file is closed (a viewer decodes it as a stream)."""
    path = runtime.settings.recording_path(job.id)
    if not path.is_file() and (job.status.final or not runtime.settings.record):
        raise HTTPException(404, f"job {job.id} has no recording")
    return StreamingResponse(
        _follow_recording(path, job.id, runtime), media_type="application/octet-stream"
    )


RECORDING_SETTLE_S = 1.0  # a recording is closed just after its job's final status


async def _follow_recording(path, job_id: str, runtime: Runtime) -> AsyncIterator[bytes]:
    """The bytes of `path` as they are appended, until the job has ended and nothing came
    for RECORDING_SETTLE_S."""
    poll_s = runtime.settings.sse_poll_s
    offset, quiet_s = 0, 0.0
    while quiet_s < RECORDING_SETTLE_S:
        chunk = await run_in_threadpool(_bytes_after, path, offset)
        offset += len(chunk)
        if chunk:
            yield chunk
        ended = await run_in_threadpool(_has_ended, runtime, job_id)
        quiet_s = quiet_s + poll_s if ended and not chunk else 0.0
        await asyncio.sleep(poll_s)


def _bytes_after(path, offset: int) -> bytes:
    """What `path` holds past `offset` (nothing while it does not exist)."""
    try:
        with open(path, "rb") as file:
            file.seek(offset)
            return file.read()
    except FileNotFoundError:
        return b""


@jobs_router.get("/jobs/{job_id}/decisions", response_model=JobDecisions, responses=refusals(404))
def read_decisions(job: JobDep, runtime: RuntimeDep) -> JobDecisions:
    """The operator's review decisions of a job (an empty set until some are made)."""
    return runtime.store.decisions(job.id)


@jobs_router.put(
    "/jobs/{job_id}/decisions", response_model=JobDecisions, responses=refusals(400, 404, 409)
)
def write_decisions(update: DecisionsUpdate, job: JobDep, runtime: RuntimeDep) -> JobDecisions:
    """Replace a succeeded job's review decisions, by node index:
    `{"nodes": {"3": {"action": "skip", "note": "bar bent"}, "5": {"action": "approve"}}}`
    (`{"nodes": {}}` clears them). `GET /jobs/{id}/plan` applies them, the recording shows
    them (its `review/decisions` layer, see review_recording.py). 409 unless the job
    succeeded; 422 for a node not in the plan or an approval of a pose needing no review."""
    try:
        check_decisions(_plan_of(job), update)
    except DecisionError as error:
        raise HTTPException(422, str(error)) from None
    decisions = JobDecisions(nodes=update.nodes, updated_at=datetime.now(UTC))
    if not runtime.store.put_decisions(job.id, decisions):
        raise HTTPException(409, f"job {job.id} has no plan to review")
    _record_decisions(job, decisions, runtime)
    return decisions


def _record_decisions(job: Job, decisions: JobDecisions, runtime: Runtime) -> None:
    """The decisions as the review layer of the job's recording, where it has one (they
    are stored whatever happens here: the recording is the operator's aid, not the plan)."""
    path = runtime.settings.recording_path(job.id)
    if not path.is_file():
        return
    camera_to_robot = job.params.camera_to_robot
    robot_to_scan = None if camera_to_robot is None else se3.invert(camera_to_robot.to_matrix())
    try:
        record_review(path, job.id, job.result, decisions, robot_to_scan)
    except Exception:
        log.warning("job %s: review not recorded", job.id, exc_info=True)


def _plan_of(job: Job) -> JobResult:
    """A succeeded job's result; 409 for any other job."""
    if job.status is not JobStatus.SUCCEEDED or job.result is None:
        raise HTTPException(409, f"job {job.id} is {job.status.value}: it has no plan")
    return job.result


PlanFormatName = Annotated[
    str, Query(alias="format", description=f"one of {', '.join(PLAN_FORMATS)}")
]


@jobs_router.get(
    "/jobs/{job_id}/plan",
    response_class=Response,
    responses={200: {"content": {f.media_type: {} for f in PLAN_FORMATS.values()}}}
    | refusals(404, 409),
)
def job_plan(job: JobDep, runtime: RuntimeDep, plan_format: PlanFormatName = "json") -> Response:
    """The plan to tie with the review decisions applied: skipped nodes left out (listed
    under `skipped`), the rest in tying order, approvals marked; as a file in `format`.
    409 unless the job succeeded; 422 for an unknown format."""
    if plan_format not in PLAN_FORMATS:
        known = ", ".join(PLAN_FORMATS)
        raise HTTPException(422, f"unknown plan format '{plan_format}' (one of {known})")
    decisions = runtime.store.decisions(job.id)
    plan = {"job_id": job.id, **apply_decisions(_plan_of(job), decisions)}
    try:
        body = export_plan(plan, plan_format, **_plan_geometry(job, plan_format))
    except (PlanExportError, ScanError) as error:
        raise HTTPException(422, str(error)) from None
    served = PLAN_FORMATS[plan_format]
    filename = f"{job.id}-plan{served.extension}"
    headers = {"Content-Disposition": f'attachment; filename="{filename}"'}
    return Response(body, media_type=served.media_type, headers=headers)


def _plan_geometry(job: Job, plan_format: str) -> dict[str, Any]:
    """`export_plan`'s scan cloud (metres, only for mcap: the one format that carries it)
    and the camera-to-robot transform the job ran with."""
    params = job.params
    geometry: dict[str, Any] = {
        "camera_to_robot": None
        if params.camera_to_robot is None
        else params.camera_to_robot.to_matrix()
    }
    if plan_format == "mcap" and FilePath(job.scan_path).is_file():
        units = job.result.units
        scale = 1.0 if units is None else units.scale_to_m
        options = job_reader_options(params, job.scan_path)
        geometry["scan_points"] = read_scan(job.scan_path, options=options).points * scale
    return geometry


@router.get("/healthz", response_model=Health, tags=["health"])
def healthz() -> Health:
    """The process is up."""
    return Health()


@router.get(
    "/readyz", response_model=Readiness, responses={503: {"model": Readiness}}, tags=["health"]
)
def readyz(runtime: RuntimeDep) -> Readiness | JSONResponse:
    """Ready (200) when every service has a liveliness token on the bus, else 503."""
    required = runtime.settings.services
    missing = runtime.readiness.missing(required)
    body = Readiness(ready=not missing, services=runtime.readiness.alive(), missing=missing)
    return body if not missing else JSONResponse(body.model_dump(), status_code=503)


@router.get("/bus", response_model=BusQueries, tags=["health"])
def bus(runtime: RuntimeDep) -> BusQueries:
    """The queries this sequencer sent each live (or counted) service instance: answered,
    outstanding, and answered on the shared key."""
    alive = runtime.readiness.alive()
    services = [*runtime.settings.services, *alive]
    dispatcher = getattr(runtime.services, "dispatcher", None)  # None: services in process
    counts = None if dispatcher is None else read_counts(dispatcher, services)
    return bus_queries(services, alive, counts)


class ModelsPublic(BaseModel):
    """The pose sampler's taught node models: a job's `params.model` names one."""

    models: list[ModelInfo]


@jobs_router.get("/models", response_model=ModelsPublic, responses=refusals(503))
def list_models(runtime: RuntimeDep) -> ModelsPublic:
    """The sampler's taught models with their demonstration count and training date."""
    listing = getattr(runtime.services, "models", None)
    if listing is None:  # services without a model folder hold no taught models
        return ModelsPublic(models=[])
    try:
        reply = listing()
    except ServiceError as error:
        raise HTTPException(503, str(error)) from None
    return ModelsPublic(models=reply.models)


router.include_router(jobs_router)
