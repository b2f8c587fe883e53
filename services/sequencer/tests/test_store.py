"""The SQLite job store: transitions, idempotency, paging, recovery, events, threads."""

from __future__ import annotations

import sqlite3
import threading

import pytest

from rebartie.sequencer.decisions import JobDecisions
from rebartie.sequencer.jobs import JobError, JobParams, JobStatus, JobTimings, new_job_id
from rebartie.sequencer.store import SCHEMA, IdempotencyConflictError, JobStore


@pytest.fixture
def store(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    yield store
    store.close()


def add(store: JobStore, key: str | None = None, request_hash: str | None = None):
    job_id = new_job_id()
    job, created = store.create(
        job_id, JobParams(seed=7), "scan.ply", f"/scans/{job_id}.ply", 100, key, request_hash
    )
    return job, created


def test_a_job_moves_from_queued_to_running_to_succeeded(store):
    job, created = add(store)
    assert created and job.status == JobStatus.QUEUED and job.params.seed == 7
    running = store.claim(job.id)
    assert running.status == JobStatus.RUNNING and running.attempts == 1
    assert store.claim(job.id) is None  # a second worker cannot take it
    timings = JobTimings(stages_ms={"perception": 12.5})
    done = store.finish(job.id, JobStatus.SUCCEEDED, timings)
    assert done.status == JobStatus.SUCCEEDED and done.finished_at >= done.started_at
    assert done.timings.stages_ms == {"perception": 12.5}
    with pytest.raises(KeyError):
        store.finish(job.id, JobStatus.FAILED, timings)  # a final job stays final


def test_the_store_is_in_wal_mode_and_survives_reopening(tmp_path):
    path = tmp_path / "jobs.sqlite3"
    store = JobStore(path)
    job, _ = add(store)
    store.close()
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    reopened = JobStore(path)
    assert reopened.get(job.id).scan_name == "scan.ply"
    reopened.close()


def test_an_idempotency_key_returns_the_first_job_or_refuses_another_request(store):
    first, created = add(store, key="k-1", request_hash="aaa")
    again, created_again = add(store, key="k-1", request_hash="aaa")
    assert created and not created_again and again.id == first.id
    with pytest.raises(IdempotencyConflictError) as conflict:
        add(store, key="k-1", request_hash="bbb")
    assert conflict.value.job.id == first.id
    assert store.list_jobs()[1] == 1


def test_listing_pages_newest_first_and_filters_by_status(store):
    jobs = [add(store)[0] for _ in range(5)]
    store.claim(jobs[0].id)
    page, total = store.list_jobs(limit=2, offset=0)
    assert total == 5 and [j.id for j in page] == [jobs[4].id, jobs[3].id]
    page, _ = store.list_jobs(limit=2, offset=4)
    assert [j.id for j in page] == [jobs[0].id]
    running, total = store.list_jobs(JobStatus.RUNNING)
    assert total == 1 and running[0].id == jobs[0].id
    assert store.queued_ids() == [j.id for j in jobs[1:]]
    assert store.count(JobStatus.QUEUED) == 4


def test_cancel_ends_a_queued_job_and_flags_a_running_one(store):
    queued, running = add(store)[0], add(store)[0]
    store.claim(running.id)
    cancelled = store.request_cancel(queued.id)
    assert cancelled.status == JobStatus.CANCELLED and cancelled.error.code == "cancelled"
    assert store.claim(queued.id) is None  # never started
    flagged = store.request_cancel(running.id)
    assert flagged.status == JobStatus.RUNNING and flagged.cancel_requested
    assert store.cancel_requested(running.id)
    assert store.request_cancel(new_job_id()) is None


def test_recovery_requeues_interrupted_jobs_until_they_used_their_attempts(store):
    once, twice, waiting = add(store)[0], add(store)[0], add(store)[0]
    store.claim(once.id)
    store.claim(twice.id)
    first = store.recover(max_attempts=2)  # the sequencer died: both go back
    assert sorted(first.requeued) == sorted([once.id, twice.id]) and first.failed == []
    store.claim(twice.id)  # second run of `twice`, and the sequencer dies again
    recovery = store.recover(max_attempts=2)
    assert recovery.requeued == [] and recovery.failed == [twice.id]
    failed = store.get(twice.id)
    assert failed.status == JobStatus.FAILED and failed.error.code == "interrupted"
    assert store.get(once.id).status == JobStatus.QUEUED
    assert store.get(waiting.id).status == JobStatus.QUEUED


def test_a_clean_requeue_does_not_count_as_an_attempt(store):
    job = add(store)[0]
    store.claim(job.id)
    requeued = store.requeue(job.id)
    assert requeued.status == JobStatus.QUEUED and requeued.attempts == 0


def test_events_are_numbered_per_job_and_read_after_a_sequence_number(store):
    a, b = add(store)[0], add(store)[0]
    for n in range(3):
        store.add_event(a.id, {"kind": "stage", "n": n})
    store.add_event(b.id, {"kind": "status"})
    assert [e["seq"] for e in store.events(a.id)] == [1, 2, 3]
    assert [e["n"] for e in store.events(a.id, after=1)] == [1, 2]
    assert store.events(b.id)[0]["job_id"] == b.id


def test_concurrent_claims_and_events_from_threads_are_consistent(store):
    jobs = [add(store)[0] for _ in range(20)]
    claimed: list[str] = []
    lock = threading.Lock()

    def worker() -> None:
        for job in jobs:
            if store.claim(job.id) is not None:
                with lock:
                    claimed.append(job.id)
                store.add_event(job.id, {"kind": "status"})
                error = JobError(code="x", message="m")
                store.finish(job.id, JobStatus.FAILED, JobTimings(), error=error)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(claimed) == sorted(j.id for j in jobs)  # each job claimed exactly once
    assert store.count(JobStatus.FAILED) == 20
    assert all(len(store.events(j.id)) == 1 for j in jobs)


def test_review_decisions_are_kept_for_succeeded_jobs_only(store):
    done, queued = add(store)[0], add(store)[0]
    store.claim(done.id)
    store.finish(done.id, JobStatus.SUCCEEDED, JobTimings())
    assert store.decisions(done.id) == JobDecisions()
    decisions = JobDecisions.model_validate({"nodes": {"2": {"action": "skip", "note": "bent"}}})
    assert store.put_decisions(done.id, decisions)
    assert store.decisions(done.id) == decisions
    assert not store.put_decisions(queued.id, decisions)  # no plan to review yet
    assert not store.put_decisions(new_job_id(), decisions)
    assert store.decisions(queued.id) == JobDecisions()


def test_a_job_file_from_before_decisions_gets_their_column(tmp_path):
    path = tmp_path / "old.sqlite3"
    with sqlite3.connect(path) as db:
        db.executescript(SCHEMA.replace(",\n    decisions TEXT", ""))
    store = JobStore(path)
    job, _ = add(store)
    assert store.decisions(job.id) == JobDecisions()
    store.close()
