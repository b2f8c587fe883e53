"""The job runner: a queue of job ids, `concurrency` worker threads, cancellation, restart.

The store is the truth; the in-memory queue only holds ids to look at. A worker claims a
queued job (so a job cancelled meanwhile is skipped), reads its scan, runs `plan_job` with
the job's recording and stage events as observers, and stores the outcome. Cancellation
and shutdown take effect between stages: a cancelled job ends `cancelled`; a job cut off by
a clean shutdown goes back to the queue (that run is not counted as an attempt). At start,
`JobStore.recover` deals with the jobs a dead sequencer left running (see store.py).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

from rebartie.sequencer.events import JobEvents, StageEvents
from rebartie.sequencer.jobs import JobError, JobResult, JobStatus, JobTimings
from rebartie.sequencer.pipeline import (
    JobFailedError,
    JobStoppedError,
    ObserverFanout,
    PipelineObserver,
    PipelineServices,
    ScanInput,
    plan_job,
)
from rebartie.sequencer.recording import JobRecording
from rebartie.sequencer.scan_intake import job_reader_options
from rebartie.sequencer.settings import SequencerSettings
from rebartie.sequencer.store import Job, JobStore, Recovery
from rebartie.shared.errors import ScanError
from rebartie.shared.scan_io import read_scan

log = logging.getLogger(__name__)

RecordingFactory = Callable[[str], JobRecording | None]


def recording_factory(settings: SequencerSettings) -> RecordingFactory:
    """Opens a job's recording as the settings say (file, live viewer, or none)."""

    def open_recording(job_id: str) -> JobRecording | None:
        path = settings.recording_path(job_id) if settings.record else None
        if path is None and not settings.rerun_connect:
            return None
        return JobRecording(job_id, path, settings.rerun_connect, settings.max_recorded_points)

    return open_recording


class JobRunner:
    """Runs the store's queued jobs on worker threads (see the module docstring)."""

    def __init__(
        self,
        store: JobStore,
        services: PipelineServices,
        events: JobEvents,
        settings: SequencerSettings,
        open_recording: RecordingFactory | None = None,
    ) -> None:
        self.store = store
        self.services = services
        self.events = events
        self.settings = settings
        self._open_recording = open_recording or recording_factory(settings)
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._stopping = threading.Event()
        self._workers: list[threading.Thread] = []

    def start(self) -> Recovery:
        """Recover from the last run, queue the waiting jobs, start the workers."""
        recovery = self.store.recover(self.settings.max_attempts)
        for job_id in recovery.requeued:
            self.events.emit(
                job_id, "status", status="queued", message="requeued after a sequencer restart"
            )
        for job_id in recovery.failed:
            job = self.store.get(job_id)
            error = None if job is None or job.error is None else job.error.model_dump()
            self.events.emit(job_id, "status", status="failed", error=error)
        for job_id in self.store.queued_ids():
            self._queue.put(job_id)
        for number in range(self.settings.concurrency):
            worker = threading.Thread(target=self._work, name=f"job-worker-{number}", daemon=True)
            worker.start()
            self._workers.append(worker)
        return recovery

    def enqueue(self, job_id: str) -> None:
        """Queue a job the store holds as queued."""
        self._queue.put(job_id)

    def cancel(self, job_id: str) -> Job | None:
        """Cancel a queued job now or a running one before its next stage; None if unknown."""
        before = self.store.get(job_id)
        job = self.store.request_cancel(job_id)
        if before is None or job is None:
            return None
        if before.status == JobStatus.QUEUED and job.status == JobStatus.CANCELLED:
            self.events.emit(job_id, "status", status="cancelled", error=job.error.model_dump())
        elif job.status == JobStatus.RUNNING and not before.cancel_requested:
            self.events.emit(job_id, "cancel_requested")
        return job

    def stop(self, timeout_s: float | None = None) -> None:
        """Stop taking jobs; wait up to `timeout_s` for running ones to reach a stage end.

        A job still inside a stage then stays `running` in the store: the next start
        requeues it.
        """
        self._stopping.set()
        for _ in self._workers:
            self._queue.put(None)  # wakes an idle worker at once
        deadline = time.monotonic() + (timeout_s or self.settings.shutdown_timeout_s)
        for worker in self._workers:
            worker.join(max(0.0, deadline - time.monotonic()))

    # ------------------------------------------------------------------ one job

    def _work(self) -> None:
        """A worker's loop: take ids until the runner stops."""
        while not self._stopping.is_set():
            job_id = self._queue.get()
            if job_id is None or self._stopping.is_set():
                break
            try:
                self.run_job(job_id)
            except Exception:  # a worker must survive anything one job does
                log.exception("job %s: the runner failed", job_id)

    def run_job(self, job_id: str) -> Job | None:
        """Claim and run one job to its end; the stored job, or None if it was not queued."""
        job = self.store.claim(job_id)
        if job is None:
            return None
        self.events.emit(job_id, "status", status="running", attempt=job.attempts)
        recording = self._recording(job_id)
        observers: list[PipelineObserver] = [StageEvents(self.events, job_id)]
        observers += [recording] if recording is not None else []
        try:
            return self._execute(job, ObserverFanout(observers), recording)
        finally:
            if recording is not None:
                recording.close()

    def _recording(self, job_id: str) -> JobRecording | None:
        """The job's recording, or None if it cannot be opened (the job runs anyway)."""
        try:
            return self._open_recording(job_id)
        except Exception:
            log.warning("job %s: cannot open its recording", job_id, exc_info=True)
            return None

    def _execute(self, job: Job, observer: PipelineObserver, recording: JobRecording | None) -> Job:
        """Read the scan, plan, and store the outcome, whatever it is."""
        timings = JobTimings()
        try:
            scan = self._read_scan(job, timings)
            result, plan_timings = plan_job(
                job.id, scan, job.params, self.services, observer, lambda: self._stop(job.id)
            )
            timings.stages_ms.update(plan_timings.stages_ms)
            timings.services_ms.update(plan_timings.services_ms)
            return self._finish(job.id, JobStatus.SUCCEEDED, timings, recording, result=result)
        except JobFailedError as failure:
            _log_text(recording, failure.error.stage or "result", failure.error.message, "ERROR")
            timings = _merged(timings, failure.timings)
            return self._finish(job.id, JobStatus.FAILED, timings, recording, error=failure.error)
        except JobStoppedError as stop:
            return self._stopped(job, stop, _merged(timings, stop.timings), recording)
        except Exception as error:  # a bug: the job fails with its name, the worker lives
            log.exception("job %s failed", job.id)
            failure = JobError(code="internal_error", message=f"{type(error).__name__}: {error}")
            return self._finish(job.id, JobStatus.FAILED, timings, recording, error=failure)

    def _read_scan(self, job: Job, timings: JobTimings) -> ScanInput:
        """The job's saved scan; JobFailedError if it is gone or unreadable."""
        start = time.perf_counter()
        try:
            options = job_reader_options(job.params, job.scan_path)
            scan = read_scan(job.scan_path, max_points=self.settings.max_points, options=options)
        except ScanError as error:
            failure = JobError(code="bad_scan", message=str(error), stage="read_scan")
            raise JobFailedError(failure, timings) from error
        timings.stages_ms["read_scan"] = (time.perf_counter() - start) * 1e3
        return ScanInput(scan.points, scan.colors, job.scan_name)

    def _stop(self, job_id: str) -> bool:
        """Whether the job must stop before its next stage."""
        return self._stopping.is_set() or self.store.cancel_requested(job_id)

    def _stopped(
        self, job: Job, stop: JobStoppedError, timings: JobTimings, recording: JobRecording | None
    ) -> Job:
        """A job stopped between stages: requeued on shutdown, else cancelled."""
        if self._stopping.is_set() and not self.store.cancel_requested(job.id):
            requeued = self.store.requeue(job.id)
            message = f"requeued before {stop.stage}: the sequencer is stopping"
            self.events.emit(job.id, "status", status="queued", message=message)
            _log_text(recording, stop.stage, message, "WARN")
            return requeued
        error = JobError(
            code="cancelled", message=f"cancelled before {stop.stage}", stage=stop.stage
        )
        _log_text(recording, stop.stage, error.message, "WARN")
        return self._finish(job.id, JobStatus.CANCELLED, timings, recording, error=error)

    def _finish(
        self,
        job_id: str,
        status: JobStatus,
        timings: JobTimings,
        recording: JobRecording | None,
        result: JobResult | None = None,
        error: JobError | None = None,
    ) -> Job:
        """Close the job's recording, then store its final state and announce it: a client
        that sees the job end can download the whole `.rrd`."""
        if recording is not None:
            recording.close()
        job = self.store.finish(job_id, status, timings, result=result, error=error)
        fields = {"status": status.value}
        if error is not None:
            fields["error"] = error.model_dump()
        if result is not None:
            fields["message"] = f"{len(result.nodes)} nodes planned"
        self.events.emit(job_id, "status", **fields)
        return job


def _merged(first: JobTimings, second: JobTimings) -> JobTimings:
    """The timings of `first` updated with those of `second`."""
    return JobTimings(
        stages_ms={**first.stages_ms, **second.stages_ms},
        services_ms={**first.services_ms, **second.services_ms},
    )


def _log_text(recording: JobRecording | None, stage: str, message: str, level: str) -> None:
    """A line in the job's recording log, if it has a recording."""
    if recording is not None:
        try:
            recording.text(stage, message, level)
        except Exception:
            log.warning("cannot log to the recording", exc_info=True)
