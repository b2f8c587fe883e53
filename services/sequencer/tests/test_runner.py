"""The job runner over scripted services: a job to its end with its events and recording,
cancellation (queued and running), failures, clean shutdown and restart (no job lost)."""

from __future__ import annotations

import pytest

from rebartie.sequencer.events import JobEvents
from rebartie.sequencer.jobs import JobParams, JobStatus, new_job_id
from rebartie.sequencer.pipeline import ServiceError
from rebartie.sequencer.runner import JobRunner
from rebartie.sequencer.store import JobStore
from rebartie.shared.scan_io import write_scan


@pytest.fixture
def store(settings):
    store = JobStore(settings.database_path)
    yield store
    store.close()


@pytest.fixture
def make_runner(store, settings, scripted):
    runners: list[JobRunner] = []

    def make(services=scripted, **changes) -> JobRunner:
        runner = JobRunner(store, services, JobEvents(store), settings.model_copy(update=changes))
        runner.start()
        runners.append(runner)
        return runner

    yield make
    for runner in runners:
        runner.stop(timeout_s=5.0)


@pytest.fixture
def submit(store, settings, scan_grid):
    """Save a scan and queue a job for it, as the API does; the job id."""

    def submit(runner: JobRunner | None = None, content: bytes | None = None) -> str:
        job_id = new_job_id()
        path = settings.scans_dir / f"{job_id}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        if content is None:
            write_scan(path, scan_grid(rows=2, columns=2)[0])
        else:
            path.write_bytes(content)
        store.create(job_id, JobParams(), "grid.npz", str(path), 800)
        if runner is not None:
            runner.enqueue(job_id)
        return job_id

    return submit


def final(store, job_id, until):
    """The job once it has ended and its end is announced: the runner stores the end, then
    emits its status event (a busy machine read the events in between)."""

    def ended():
        job = store.get(job_id)
        if job is None or not job.status.final:
            return None
        announced = any(
            e["kind"] == "status" and e.get("status") == job.status.value
            for e in store.events(job_id)
        )
        return job if announced else None

    return until(ended)


def test_a_job_runs_to_success_with_events_and_a_recording(
    make_runner, submit, store, settings, until
):
    runner = make_runner()
    job_id = submit(runner)
    job = final(store, job_id, until)
    assert job.status == JobStatus.SUCCEEDED and len(job.result.nodes) == 4
    assert {
        "read_scan",
        "predetect",
        "perception",
        "sampling",
        "total",
    } <= job.timings.stages_ms.keys()
    events = store.events(job_id)
    kinds = [e["kind"] for e in events]
    # the review comes once the poses are in, before the sampling stage ends
    assert kinds == ["status"] + ["stage"] * 6 + ["review"] + ["stage"] * 2 + ["status"]
    review = next(e for e in events if e["kind"] == "review")
    assert review["nodes"] == 4 and review["flagged"] == len(review["needs_review"])
    assert [e["status"] for e in events if e["kind"] == "status"] == ["running", "succeeded"]
    stages = [(e["stage"], e["state"]) for e in events if e["kind"] == "stage"]
    assert stages[:2] == [("predetect", "started"), ("predetect", "finished")]
    assert settings.recording_path(job_id).stat().st_size > 0


def test_cancelling_a_running_job_stops_it_before_the_next_stage(
    make_runner, submit, store, scripted, until
):
    scripted.delay_s["predetect"] = 2.0  # the cancel lands inside it, even when busy
    runner = make_runner()
    job_id = submit(runner)
    assert scripted.entered.wait(5.0)
    assert runner.cancel(job_id).cancel_requested
    job = final(store, job_id, until)
    assert job.status == JobStatus.CANCELLED
    assert (job.error.code, job.error.stage) == ("cancelled", "perception")
    assert scripted.calls == ["predetect"]
    kinds = [e["kind"] for e in store.events(job_id)]
    assert "cancel_requested" in kinds and store.events(job_id)[-1]["status"] == "cancelled"


def test_cancelling_a_queued_job_means_it_never_runs(make_runner, submit, store, scripted, until):
    scripted.delay_s["predetect"] = 0.3
    runner = make_runner()
    first, second = submit(runner), submit(runner)
    assert runner.cancel(second).status == JobStatus.CANCELLED
    assert final(store, first, until).status == JobStatus.SUCCEEDED
    assert scripted.calls.count("predetect") == 1
    assert store.get(second).started_at is None


def test_a_failing_service_fails_the_job_with_a_structured_error(
    make_runner, submit, store, scripted, until
):
    scripted.fail["sampling"] = ServiceError(
        "model_missing", "pose_sampler: no checkpoint", "pose_sampler"
    )
    job_id = submit(make_runner())
    job = final(store, job_id, until)
    assert job.status == JobStatus.FAILED
    assert job.error.model_dump() == {
        "code": "model_missing",
        "message": "pose_sampler: no checkpoint",
        "stage": "sampling",
        "service": "pose_sampler",
    }
    assert store.events(job_id)[-1]["error"]["code"] == "model_missing"


def test_a_scan_that_cannot_be_read_fails_at_read_scan(make_runner, submit, store, until):
    job_id = submit(make_runner(), content=b"not a zip archive")
    job = final(store, job_id, until)
    assert (job.status, job.error.code, job.error.stage) == (
        JobStatus.FAILED,
        "bad_scan",
        "read_scan",
    )


def test_a_clean_shutdown_requeues_a_running_job_and_the_next_start_runs_it(
    make_runner, submit, store, scripted, until
):
    scripted.delay_s["predetect"] = 0.5
    runner = make_runner()
    job_id = submit(runner)
    assert scripted.entered.wait(5.0)
    runner.stop(timeout_s=5.0)
    requeued = store.get(job_id)
    assert requeued.status == JobStatus.QUEUED and requeued.attempts == 0
    scripted.delay_s.clear()
    make_runner()  # the sequencer comes back
    job = final(store, job_id, until)
    assert job.status == JobStatus.SUCCEEDED and job.attempts == 1


def test_a_job_left_running_by_a_dead_sequencer_is_requeued_and_run(
    make_runner, submit, store, until
):
    job_id = submit()
    store.claim(job_id)  # a sequencer took it, then died without a word
    make_runner()
    job = final(store, job_id, until)
    assert job.status == JobStatus.SUCCEEDED and job.attempts == 2
    messages = [e.get("message", "") for e in store.events(job_id)]
    assert any("requeued after a sequencer restart" in m for m in messages)


def test_jobs_run_concurrently_up_to_the_limit(make_runner, submit, store, scripted, until):
    scripted.delay_s["perception"] = 0.3
    runner = make_runner(concurrency=2)
    jobs = [submit(runner) for _ in range(3)]
    until(lambda: store.count(JobStatus.RUNNING) == 2, timeout_s=5.0)
    assert store.count(JobStatus.QUEUED) == 1
    assert all(final(store, j, until).status == JobStatus.SUCCEEDED for j in jobs)


def test_the_recording_is_complete_before_the_job_ends(make_runner, submit, store, until):
    runner = make_runner()
    opened, closed_at_finish = [], []
    open_recording = runner._open_recording

    def recording_spy(job_id):
        opened.append(open_recording(job_id))
        return opened[-1]

    finish = store.finish

    def finish_spy(job_id, *args, **kwargs):
        closed_at_finish.append(opened[-1]._closed)
        return finish(job_id, *args, **kwargs)

    runner._open_recording, store.finish = recording_spy, finish_spy
    job = final(store, submit(runner), until)
    assert job.status == JobStatus.SUCCEEDED
    assert closed_at_finish == [True]  # a client told "succeeded" gets the whole .rrd
