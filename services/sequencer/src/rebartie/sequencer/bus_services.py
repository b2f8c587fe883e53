"""The pipeline's services over the Zenoh bus, and which services are alive on it.

Calls (DESIGN.md): `rebartie/pose_sampler/sample` (predetect and node models) and
`rebartie/perception/nodes`, each with its own explicit timeout, payloads from the shared
codec. A job waits up to `alive_wait_s` for a service without a liveliness token (one that
is restarting, or the whole stack after a sequencer restart), then fails with
`service_unavailable` instead of waiting for the query timeout. A query that ends with no
answer before its timeout means the instance went away mid-query (killed): it is sent once
more when an instance is back (the stages only read, so this is safe), else the job fails
with `service_lost`. An error reply becomes a `ServiceError` naming the service and its code.
Queries go through the shared `Dispatcher`: with several instances of a service, each query
goes to the least busy one and moves to another if its instance goes; a batch of node crops
is split into as many parts as there are idle pose samplers, sampled at once (part i's seed
is the job's seed plus its first crop's index, as for MAX_CLOUDS_PER_REQUEST batches).
Each reply's `timings_ms` gains `bus_encode`, `bus_round_trip` and `bus_decode` (ms), the
sequencer's side of the bus cost.
"""

from __future__ import annotations

import itertools
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

import zenoh

from rebartie.sequencer.pipeline import ServiceError
from rebartie.shared.bus import ALIVE_PREFIX, BusError, request
from rebartie.shared.codec import decode, encode
from rebartie.shared.dispatch import Dispatcher, LivenessWatch
from rebartie.shared.errors import CodecError
from rebartie.shared.schemas import (
    ErrorReply,
    Message,
    ModelsReply,
    ModelsRequest,
    PerceptionReply,
    PerceptionRequest,
    SampleReply,
    SampleRequest,
)
from rebartie.shared.service import UNKNOWN_JOB

log = logging.getLogger(__name__)

PERCEPTION_KEY = "rebartie/perception/nodes"
SAMPLE_KEY = "rebartie/pose_sampler/sample"
MODELS_KEY = "rebartie/pose_sampler/models"
MODELS_TIMEOUT_S = 10.0

M = TypeVar("M", bound=Message)
# a dead instance's liveliness token may go a moment after its query ends: a retry sent at
# once can be routed to the dead instance and hang for its whole timeout
LOST_SETTLE_S = 1.0


@dataclass(frozen=True)
class StageTimeouts:
    """Query timeouts in seconds, per stage, and how long to wait for a missing service."""

    predetect_s: float = 30.0
    perception_s: float = 60.0
    sampling_s: float = 600.0
    alive_wait_s: float = 30.0


class BusServices:
    """`PipelineServices` as queries on a Zenoh session (thread-safe: one query per call)."""

    def __init__(
        self,
        session: zenoh.Session,
        timeouts: StageTimeouts = StageTimeouts(),
        watch: LivenessWatch | None = None,
    ) -> None:
        self._session = session
        self._timeouts = timeouts
        self._watch = watch
        self.dispatcher = None if watch is None else Dispatcher(session, watch)

    def predetect(self, request: SampleRequest) -> SampleReply:
        """The predetect model's pose for the whole scene."""
        timeout = self._timeouts.predetect_s
        return self._call("pose_sampler", SAMPLE_KEY, request, SampleReply, timeout)

    def perceive(self, request: PerceptionRequest) -> PerceptionReply:
        """Perception's ordered nodes."""
        timeout = self._timeouts.perception_s
        return self._call("perception", PERCEPTION_KEY, request, PerceptionReply, timeout)

    def sample(self, request: SampleRequest) -> SampleReply:
        """The node model's pose for every crop, split over the idle samplers if several."""
        timeout = self._timeouts.sampling_s
        idle = [] if self.dispatcher is None else self.dispatcher.idle("pose_sampler", SAMPLE_KEY)
        parts = split_crops(request, len(idle))
        if len(parts) == 1:
            return self._call("pose_sampler", SAMPLE_KEY, request, SampleReply, timeout)

        def sample_part(part: SampleRequest) -> SampleReply:
            return self._call("pose_sampler", SAMPLE_KEY, part, SampleReply, timeout)

        with ThreadPoolExecutor(len(parts), thread_name_prefix="sample-part") as pool:
            replies = list(pool.map(sample_part, parts))
        return merge_replies(request, parts, replies)

    def models(self) -> ModelsReply:
        """The pose sampler's taught models (`rebartie/pose_sampler/models`)."""
        self._check_alive("pose_sampler")
        payload = encode(ModelsRequest(job_id=UNKNOWN_JOB))
        try:  # any instance: they share the model folder
            answer = request(self._session, MODELS_KEY, payload, MODELS_TIMEOUT_S)
        except BusError as error:
            raise _service_error(error, "pose_sampler", MODELS_KEY, MODELS_TIMEOUT_S, 0.0) from None
        return _decoded(answer, ModelsReply, "pose_sampler")

    def close(self) -> None:
        """Let go of the dispatcher's queriers (the session stays open)."""
        if self.dispatcher is not None:
            self.dispatcher.close()

    def _call(
        self, service: str, key: str, message: Message, expected: type[M], timeout_s: float
    ) -> M:
        """Send `message` to `key`, return the reply; ServiceError on any failure."""
        self._check_alive(service)
        start = time.perf_counter()
        payload = encode(message)
        sent = time.perf_counter()
        try:
            answer = self._ask(service, key, payload, timeout_s)
        except BusError as error:
            elapsed = time.perf_counter() - sent
            raise _service_error(error, service, key, timeout_s, elapsed) from None
        received = time.perf_counter()
        reply = _decoded(answer, expected, service)
        reply.timings_ms.update(
            bus_encode=(sent - start) * 1e3,
            bus_round_trip=(received - sent) * 1e3,
            bus_decode=(time.perf_counter() - received) * 1e3,
        )
        return reply

    def _send(self, service: str, key: str, payload: bytes, timeout_s: float) -> bytes:
        """One query, through the dispatcher when liveliness is watched."""
        if self.dispatcher is None:
            return request(self._session, key, payload, timeout_s)
        return self.dispatcher.request(service, key, payload, timeout_s)

    def _ask(self, service: str, key: str, payload: bytes, timeout_s: float) -> bytes:
        """The answer to one query, sent again once if every instance it went to went away
        mid-query."""
        start = time.perf_counter()
        try:
            return self._send(service, key, payload, timeout_s)
        except BusError as error:
            elapsed = time.perf_counter() - start
            if not _lost(error, elapsed, timeout_s) or self._watch is None:
                raise
            log.warning("%s went away after %.1f s of a query; asking again", service, elapsed)
        time.sleep(LOST_SETTLE_S)
        if not self._watch.wait_alive(service, self._timeouts.alive_wait_s):
            raise BusError(f"{service} went away mid-query and did not come back")
        return self._send(service, key, payload, max(timeout_s - elapsed, 1.0))

    def _check_alive(self, service: str) -> None:
        """Wait up to `alive_wait_s` for an instance of `service` with a liveliness token."""
        if self._watch is None or self._watch.wait_alive(service, self._timeouts.alive_wait_s):
            return
        raise ServiceError(
            "service_unavailable",
            f"the {service} service is not running (no liveliness token under "
            f"{ALIVE_PREFIX}/{service}/ for {self._timeouts.alive_wait_s:g} s)",
            service,
        )


def split_crops(request: SampleRequest, parts: int) -> list[SampleRequest]:
    """`request` as up to `parts` requests of consecutive crops (sizes differing by one at
    most), each with its own slice of anchors, frames and flags and the seed moved on by its
    first crop's index; `[request]` itself for one part or one crop."""
    count = len(request.clouds)
    parts = max(1, min(parts, count))
    if parts == 1:
        return [request]
    bounds = [round(i * count / parts) for i in range(parts + 1)]
    return [_crop_slice(request, first, stop) for first, stop in itertools.pairwise(bounds)]


def _crop_slice(request: SampleRequest, first: int, stop: int) -> SampleRequest:
    """The part of `request` for crops `first:stop`."""

    def cut(values):
        return None if values is None else values[first:stop]

    seed = None if request.seed is None else request.seed + first
    return request.model_copy(
        update={
            "clouds": request.clouds[first:stop],
            "anchors": cut(request.anchors),
            "frames": cut(request.frames),
            "node_flags": cut(request.node_flags),
            "seed": seed,
        }
    )


def merge_replies(
    request: SampleRequest, parts: list[SampleRequest], replies: list[SampleReply]
) -> SampleReply:
    """One reply for `request` from its parts' replies, poses in crop order; timings are
    the slowest part's (the parts ran at once). ServiceError `bad_reply` for a part
    answered for another job or with a pose count unlike its crops'."""
    poses, timings = [], {}
    for part, reply in zip(parts, replies, strict=True):
        if reply.job_id != request.job_id or len(reply.poses) != len(part.clouds):
            message = (
                f"pose_sampler answered {len(reply.poses)} poses for job {reply.job_id} to a "
                f"part of {len(part.clouds)} crops of job {request.job_id}"
            )
            raise ServiceError("bad_reply", message, "pose_sampler")
        poses.extend(reply.poses)
        for name, ms in reply.timings_ms.items():
            timings[name] = max(timings.get(name, 0.0), ms)
    tool = replies[0].tool if replies else None
    return SampleReply(
        job_id=request.job_id, model=request.model, poses=poses, timings_ms=timings, tool=tool
    )


def _lost(error: BusError, elapsed_s: float, timeout_s: float) -> bool:
    """Whether a failed query ended early with no answer: its instance went away."""
    return error.payload is None and elapsed_s < 0.9 * timeout_s


def _decoded(answer: bytes, expected: type[M], service: str) -> M:
    """The reply in `answer`; ServiceError for an ErrorReply or an unreadable payload."""
    try:
        reply = decode(answer, (expected, ErrorReply))
    except CodecError as error:
        message = f"{service} answered an unreadable reply: {error}"
        raise ServiceError("bad_reply", message, service) from None
    if isinstance(reply, ErrorReply):
        raise _from_error_reply(reply)
    return reply


def _from_error_reply(reply: ErrorReply) -> ServiceError:
    """A ServiceError carrying a service's ErrorReply."""
    return ServiceError(reply.code, f"{reply.service}: {reply.message}", reply.service)


def _service_error(
    error: BusError, service: str, key: str, timeout_s: float, elapsed_s: float
) -> ServiceError:
    """The ServiceError of a failed query: the service's error reply, a timeout (Zenoh
    ends a timed-out query with an error reply of its own), or the instance gone."""
    payload = error.payload
    if payload is not None:
        try:
            return _from_error_reply(decode(payload, ErrorReply))
        except CodecError:
            pass
    if elapsed_s >= 0.9 * timeout_s:
        message = f"no answer from the {service} service on {key} within {timeout_s:g} s"
        return ServiceError("service_timeout", message, service)
    if payload is None:
        message = (
            f"the {service} service gave no answer on {key}: the query ended after "
            f"{elapsed_s:.1f} s, before its {timeout_s:g} s timeout (no instance serves the "
            f"key, or the one that did died mid-query)"
        )
        return ServiceError("service_lost", message, service)
    text = bytes(payload[:200]).decode("utf-8", "replace")
    return ServiceError("service_error", f"{service} failed: {text}", service)
