"""What the API stands on: the store, the runner, the events and the services' readiness,
started and closed together; and the intake of a new job (checks, scan file, queue).

`Runtime.connect(settings)` is the product: a Zenoh session (opened here, in the serving
process, after any fork), `BusServices`, liveliness for readiness, events on the bus.
Tests and `rebartie plan` build a `Runtime` around other `PipelineServices`.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from rebartie.sequencer.bus_services import BusServices, LivenessWatch, StageTimeouts
from rebartie.sequencer.events import JobEvents
from rebartie.sequencer.jobs import JobParams, JobStatus, new_job_id
from rebartie.sequencer.pipeline import PipelineServices
from rebartie.sequencer.runner import JobRunner
from rebartie.sequencer.scan_intake import (
    IntrinsicsUpload,
    check_fit,
    discard_scan,
    intake_options,
    keep_intrinsics,
)
from rebartie.sequencer.settings import SequencerSettings
from rebartie.sequencer.store import IdempotencyConflictError, Job, JobStore
from rebartie.shared.bus import EventPublisher, open_session
from rebartie.shared.errors import RebartieError
from rebartie.shared.scan_io import read_scan_bytes

log = logging.getLogger(__name__)


class QueueFullError(RebartieError):
    """The queue already holds as many jobs as the settings allow."""


class Readiness(Protocol):
    """Which services are up."""

    def alive(self) -> dict[str, list[str]]:
        """Every live service with its instances."""
        ...

    def missing(self, services: tuple[str, ...] | list[str]) -> list[str]:
        """Those of `services` with no live instance."""
        ...


class AlwaysReady:
    """Readiness of services that live in this process: always there."""

    def __init__(self, services: tuple[str, ...]) -> None:
        self._services = services

    def alive(self) -> dict[str, list[str]]:
        return {name: ["in-process"] for name in self._services}

    def missing(self, services: tuple[str, ...] | list[str]) -> list[str]:
        return []


class Runtime:
    """The store, events and runner of one sequencer process, over `services`."""

    def __init__(
        self,
        settings: SequencerSettings,
        services: PipelineServices,
        readiness: Readiness,
        publisher: EventPublisher | None = None,
        on_close: list[Callable[[], None]] | None = None,
    ) -> None:
        self.settings = settings
        self.services = services
        self.readiness = readiness
        self._publisher = publisher
        self._on_close = on_close or []
        self.store: JobStore | None = None
        self.events: JobEvents | None = None
        self.runner: JobRunner | None = None
        self._queue_lock = threading.Lock()  # the queue bound holds under concurrent submits

    @classmethod
    def connect(cls, settings: SequencerSettings) -> Runtime:
        """The runtime of the product: services reached over the Zenoh bus."""
        session = open_session(settings.bus)
        watch = LivenessWatch(session)
        timeouts = StageTimeouts(
            predetect_s=settings.predetect_timeout_s,
            perception_s=settings.perception_timeout_s,
            sampling_s=settings.sampling_timeout_s,
            alive_wait_s=settings.service_wait_s,
        )
        services = BusServices(session, timeouts, watch)
        closers = [services.close, watch.close, session.close]
        return cls(settings, services, watch, EventPublisher(session), closers)

    def start(self) -> None:
        """Open the store, recover from the last run, start the workers."""
        self.settings.scans_dir.mkdir(parents=True, exist_ok=True)
        self.store = open_store(self.settings)
        self.events = JobEvents(self.store, self._publisher)
        self.runner = JobRunner(self.store, self.services, self.events, self.settings)
        recovery = self.runner.start()
        if recovery.requeued or recovery.failed:
            log.info(
                "restart: %d jobs requeued, %d failed", len(recovery.requeued), len(recovery.failed)
            )

    def close(self) -> None:
        """Stop the workers (running jobs requeue at their next stage), close everything."""
        if self.runner is not None:
            self.runner.stop()
        if self.store is not None:
            self.store.close()
        for close in self._on_close:
            try:
                close()
            except Exception:
                log.warning("closing the runtime: %s failed", close, exc_info=True)

    def submit(
        self,
        filename: str,
        data: bytes,
        params: JobParams,
        idempotency_key: str | None = None,
        intrinsics: IntrinsicsUpload | None = None,
    ) -> tuple[Job, bool]:
        """Check and queue a new job for the scan file `data` named `filename`, read with
        the params' `scan_options` and, for a depth image, the camera `intrinsics`.

        (the job, True), or (the earlier job, False) for a repeated idempotency key.
        Raises ScanError (unusable file or options), IdempotencyConflictError, QueueFullError.
        """
        check_fit(filename, params.scan_options, intrinsics)
        with intake_options(params, intrinsics) as options:
            scan = read_scan_bytes(
                data, filename, max_points=self.settings.max_points, options=options
            )
        request_hash = _request_hash(data, params, intrinsics)
        earlier = self._earlier(idempotency_key, request_hash)
        if earlier is not None:
            return earlier, False
        self._check_room()
        job_id = new_job_id()
        path = self.settings.scans_dir / f"{job_id}{Path(filename).suffix.lower()}"
        path.write_bytes(data)
        keep_intrinsics(path, intrinsics)
        name = Path(filename).name[:255]
        with self._queue_lock:
            try:
                self._check_room()
            except QueueFullError:
                discard_scan(path)
                raise
            job, created = self.store.create(
                job_id, params, name, str(path), len(scan), idempotency_key, request_hash
            )
        if not created:  # the same key won a race with this request
            discard_scan(path)
            return job, False
        self.events.emit(job.id, "status", status="queued", message=f"{len(scan)} points")
        self.runner.enqueue(job.id)
        return job, True

    def _check_room(self) -> None:
        """QueueFullError when the queue holds `queue_size` jobs."""
        if self.store.count(JobStatus.QUEUED) >= self.settings.queue_size:
            raise QueueFullError(f"{self.settings.queue_size} jobs are already queued")

    def _earlier(self, idempotency_key: str | None, request_hash: str) -> Job | None:
        """The job `idempotency_key` already made for this same request, if any."""
        if idempotency_key is None:
            return None
        earlier = self.store.find_by_idempotency_key(idempotency_key)
        if earlier is not None and earlier.request_hash != request_hash:
            raise IdempotencyConflictError(earlier)
        return earlier


def open_store(settings: SequencerSettings) -> JobStore:
    """The job store the settings name: PostgreSQL at `database_url` (for several
    sequencers, same interface; needs the `postgres` extra), else SQLite in `data_dir`."""
    if settings.database_url is None:
        return JobStore(settings.database_path)
    from rebartie.sequencer.store_postgres import PostgresJobStore

    return PostgresJobStore(settings.database_url.get_secret_value())


def _request_hash(data: bytes, params: JobParams, intrinsics: IntrinsicsUpload | None) -> str:
    """A digest of the scan bytes, the parameters and any intrinsics: what an idempotency
    key stands for."""
    digest = hashlib.sha256(data)
    digest.update(params.model_dump_json().encode())
    if intrinsics is not None:
        digest.update(hashlib.sha256(intrinsics.data).digest())
    return digest.hexdigest()
