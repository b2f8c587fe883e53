"""The job store, the same tests against SQLite and a real PostgreSQL server (Debian's
`postgresql` package, started here with initdb + pg_ctl in a temporary folder, Unix socket
only): transitions, idempotency, paging, recovery, events, threads, review decisions; then
what only one of them has (SQLite's WAL file, several sequencers on PostgreSQL)."""

from __future__ import annotations

import getpass
import glob
import os
import pwd
import shutil
import sqlite3
import subprocess
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from rebartie.sequencer.decisions import JobDecisions
from rebartie.sequencer.jobs import JobError, JobParams, JobStatus, JobTimings, new_job_id
from rebartie.sequencer.runtime import open_store
from rebartie.sequencer.settings import SequencerSettings
from rebartie.sequencer.store import SCHEMA, IdempotencyConflictError, JobStore

try:
    import psycopg
except ImportError:  # the postgres extra is optional: its tests skip
    psycopg = None

SERVER_USER = "postgres"  # PostgreSQL refuses to run as root


def _server_binaries() -> Path | None:
    """The folder of initdb and pg_ctl (Debian keeps them out of PATH), or None."""
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    folders = sorted(glob.glob("/usr/lib/postgresql/*/bin"))
    return Path(folders[-1]) if folders else None


def _as_server_user(command: list[str]) -> list[str]:
    """`command` run as the server's user when this test runs as root."""
    if os.geteuid() != 0:
        return command
    return ["runuser", "-u", SERVER_USER, "--", *command]


@pytest.fixture(scope="module")
def server() -> Iterator[str]:
    """A fresh PostgreSQL server for this module; yields the URL of its database."""
    if psycopg is None:
        pytest.skip("the postgres extra (psycopg) is not installed")
    binaries = _server_binaries()
    if binaries is None:
        pytest.skip("no PostgreSQL server installed (apt-get install postgresql)")
    if os.geteuid() == 0:
        try:
            owner = pwd.getpwnam(SERVER_USER)
        except KeyError:
            pytest.skip(f"running as root and there is no {SERVER_USER} user to run the server")
    folder = Path(tempfile.mkdtemp(prefix="rebartie-pg-"))
    if os.geteuid() == 0:
        os.chown(folder, owner.pw_uid, owner.pw_gid)
    data, log = folder / "data", folder / "server.log"
    user = SERVER_USER if os.geteuid() == 0 else getpass.getuser()
    run = lambda *args: subprocess.run(_as_server_user(list(args)), check=True, capture_output=True)  # noqa: E731
    run(str(binaries / "initdb"), "-D", str(data), "-U", user, "--auth=trust", "-E", "UTF8")
    options = f"-c listen_addresses='' -k {folder} -c fsync=off"
    run(str(binaries / "pg_ctl"), "-D", str(data), "-l", str(log), "-o", options, "-w", "start")
    try:
        run(str(binaries / "createdb"), "-h", str(folder), "-U", user, "rebartie")
        yield f"postgresql://{user}@/rebartie?host={folder}"
    finally:
        run(str(binaries / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop")
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def url(server: str) -> str:
    """The server's database, emptied for each test."""
    with psycopg.connect(server, autocommit=True) as db:
        db.execute("DROP TABLE IF EXISTS events, jobs")
    return server


def postgres_store(url: str) -> JobStore:
    """A PostgreSQL job store (imported here: psycopg is an optional extra)."""
    from rebartie.sequencer.store_postgres import PostgresJobStore

    return PostgresJobStore(url)


@pytest.fixture(params=["sqlite", "postgresql"])
def same_database(request, tmp_path) -> Iterator[Callable[[], JobStore]]:
    """Opens stores on one fresh database of each kind (several sequencers' stores)."""
    if request.param == "sqlite":
        path = tmp_path / "jobs.sqlite3"
        opened = lambda: JobStore(path)  # noqa: E731
    else:
        url = request.getfixturevalue("url")
        opened = lambda: postgres_store(url)  # noqa: E731
    stores: list[JobStore] = []

    def open_one() -> JobStore:
        stores.append(opened())
        return stores[-1]

    yield open_one
    for store in stores:
        store.close()


@pytest.fixture
def store(same_database) -> JobStore:
    return same_database()


def add(store: JobStore, key: str | None = None, request_hash: str | None = None):
    job_id = new_job_id()
    return store.create(
        job_id, JobParams(seed=7), "scan.ply", f"/scans/{job_id}.ply", 100, key, request_hash
    )


# ----------------------------------------------------------------------- both databases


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
    with pytest.raises(ValueError):
        store.finish(job.id, JobStatus.RUNNING, timings)


def test_an_idempotency_key_returns_the_first_job_or_refuses_another_request(store, same_database):
    other_sequencer = same_database()
    first, created = add(store, key="k-1", request_hash="aaa")
    again, created_again = add(other_sequencer, key="k-1", request_hash="aaa")
    assert created and not created_again and again.id == first.id
    with pytest.raises(IdempotencyConflictError) as conflict:
        add(other_sequencer, key="k-1", request_hash="bbb")
    assert conflict.value.job.id == first.id
    assert store.list_jobs()[1] == 1
    other_sequencer.close()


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


# ----------------------------------------------------------------------- SQLite only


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


def test_a_job_file_from_before_decisions_gets_their_column(tmp_path):
    path = tmp_path / "old.sqlite3"
    with sqlite3.connect(path) as db:
        db.executescript(SCHEMA.replace(",\n    decisions TEXT", ""))
    store = JobStore(path)
    job, _ = add(store)
    assert store.decisions(job.id) == JobDecisions()
    store.close()


def test_a_job_file_from_before_claim_owners_runs_and_recovers_jobs(tmp_path):
    path = tmp_path / "first.sqlite3"
    first_release = SCHEMA.replace(",\n    owner TEXT", "").replace(",\n    decisions TEXT", "")
    with sqlite3.connect(path) as db:
        db.executescript(first_release)
    store = JobStore(path)
    job, _ = add(store)
    assert store.claim(job.id).attempts == 1
    assert store.recover(max_attempts=2).requeued == [job.id]
    store.close()


# ----------------------------------------------------------------------- PostgreSQL only


def test_the_settings_url_selects_postgres_and_sqlite_stays_the_default(url, tmp_path):
    chosen = open_store(SequencerSettings(data_dir=tmp_path, database_url=url))
    default = open_store(SequencerSettings(data_dir=tmp_path))
    assert type(chosen).__name__ == "PostgresJobStore" and chosen.url == url
    assert type(default).__name__ == "JobStore" and default.path == tmp_path / "jobs.sqlite3"
    chosen.close()
    default.close()


def test_a_restarting_sequencer_leaves_a_live_ones_jobs_and_takes_a_dead_ones(url):
    alive, dying = postgres_store(url), postgres_store(url)
    mine, orphan = add(alive)[0], add(dying)[0]
    assert alive.claim(mine.id) is not None and dying.claim(orphan.id) is not None
    dying.close()  # the sequencer died: its connection is gone
    restarted = postgres_store(url)
    recovery = restarted.recover(max_attempts=2)
    assert recovery.requeued == [orphan.id] and recovery.failed == []
    assert restarted.get(mine.id).status == JobStatus.RUNNING  # still being run by `alive`
    assert restarted.claim(orphan.id).attempts == 2
    alive.finish(mine.id, JobStatus.SUCCEEDED, JobTimings())
    alive.close()
    restarted.close()


def test_two_sequencers_claiming_the_same_queue_run_each_job_once(url):
    stores = [postgres_store(url) for _ in range(2)]
    jobs = [add(stores[0])[0] for _ in range(30)]
    claimed: list[str] = []
    lock = threading.Lock()

    def sequencer(store: JobStore) -> None:
        for job in jobs:
            if store.claim(job.id) is not None:
                with lock:
                    claimed.append(job.id)
                for other in stores:  # both sequencers log events on the job at once
                    other.add_event(job.id, {"kind": "status"})
                error = JobError(code="x", message="m")
                store.finish(job.id, JobStatus.FAILED, JobTimings(), error=error)

    threads = [threading.Thread(target=sequencer, args=(s,)) for s in stores for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(claimed) == sorted(j.id for j in jobs)  # each job claimed exactly once
    assert stores[1].count(JobStatus.FAILED) == 30
    assert all([e["seq"] for e in stores[1].events(j.id)] == [1, 2] for j in jobs)
    assert [e["seq"] for e in stores[0].events(jobs[0].id, after=1)] == [2]
    for store in stores:
        store.close()


def test_a_store_reconnects_after_its_connection_breaks(url):
    store = postgres_store(url)
    job = add(store)[0]
    with psycopg.connect(url, autocommit=True) as admin:
        admin.execute(
            "SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
            " WHERE datname = current_database() AND pid <> pg_backend_pid()"
        )
    with pytest.raises(psycopg.OperationalError):
        store.get(job.id)  # the call that finds the connection dead fails ...
    assert store.get(job.id).id == job.id  # ... the next one opens a new one
    store.close()


def test_a_database_from_before_decisions_gets_their_column(url):
    with psycopg.connect(url, autocommit=True) as db:
        db.execute(SCHEMA.replace(",\n    decisions TEXT", ""))
    store = postgres_store(url)
    job, _ = add(store)
    assert store.decisions(job.id) == JobDecisions()
    store.close()
