"""The PostgreSQL job store against a real PostgreSQL server (Debian's `postgresql`
package, started here with initdb + pg_ctl in a temporary folder, Unix socket only):
the same transitions as the SQLite store, and what several sequencers sharing it need."""

from __future__ import annotations

import getpass
import glob
import os
import pwd
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from rebartie.sequencer.decisions import JobDecisions
from rebartie.sequencer.jobs import JobError, JobParams, JobStatus, JobTimings, new_job_id
from rebartie.sequencer.settings import SequencerSettings
from rebartie.sequencer.store import IdempotencyConflictError

psycopg = pytest.importorskip("psycopg", reason="the postgres extra (psycopg) is not installed")

from rebartie.sequencer.runtime import open_store  # noqa: E402
from rebartie.sequencer.store_postgres import SCHEMA, PostgresJobStore  # noqa: E402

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


@pytest.fixture
def store(url: str) -> Iterator[PostgresJobStore]:
    store = PostgresJobStore(url)
    yield store
    store.close()


def add(store, key: str | None = None, request_hash: str | None = None):
    job_id = new_job_id()
    return store.create(
        job_id, JobParams(seed=7), "scan.ply", f"/scans/{job_id}.ply", 100, key, request_hash
    )


def test_the_settings_url_selects_postgres_and_sqlite_stays_the_default(url, tmp_path):
    chosen = open_store(SequencerSettings(data_dir=tmp_path, database_url=url))
    default = open_store(SequencerSettings(data_dir=tmp_path))
    assert isinstance(chosen, PostgresJobStore)
    assert type(default).__name__ == "JobStore" and default.path == tmp_path / "jobs.sqlite3"
    chosen.close()
    default.close()


def test_a_job_moves_from_queued_to_running_to_succeeded(store):
    job, created = add(store)
    assert created and job.status == JobStatus.QUEUED and job.params.seed == 7
    running = store.claim(job.id)
    assert running.status == JobStatus.RUNNING and running.attempts == 1
    assert store.claim(job.id) is None
    done = store.finish(job.id, JobStatus.SUCCEEDED, JobTimings(stages_ms={"perception": 12.5}))
    assert done.status == JobStatus.SUCCEEDED and done.finished_at >= done.started_at
    assert done.timings.stages_ms == {"perception": 12.5}
    with pytest.raises(KeyError):
        store.finish(job.id, JobStatus.FAILED, JobTimings())
    with pytest.raises(ValueError):
        store.finish(job.id, JobStatus.RUNNING, JobTimings())


def test_an_idempotency_key_returns_the_first_job_or_refuses_another_request(url, store):
    other_sequencer = PostgresJobStore(url)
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
    running, total = store.list_jobs(JobStatus.RUNNING)
    assert total == 1 and running[0].id == jobs[0].id
    assert store.queued_ids() == [j.id for j in jobs[1:]]
    assert store.count(JobStatus.QUEUED) == 4


def test_cancel_ends_a_queued_job_and_flags_a_running_one(store):
    queued, running = add(store)[0], add(store)[0]
    store.claim(running.id)
    cancelled = store.request_cancel(queued.id)
    assert cancelled.status == JobStatus.CANCELLED and cancelled.error.code == "cancelled"
    assert store.claim(queued.id) is None
    flagged = store.request_cancel(running.id)
    assert flagged.status == JobStatus.RUNNING and flagged.cancel_requested
    assert store.cancel_requested(running.id)
    assert store.request_cancel(new_job_id()) is None


def test_a_clean_requeue_does_not_count_as_an_attempt(store):
    job = add(store)[0]
    store.claim(job.id)
    requeued = store.requeue(job.id)
    assert requeued.status == JobStatus.QUEUED and requeued.attempts == 0


def test_recovery_requeues_own_interrupted_jobs_until_they_used_their_attempts(store):
    once, twice = add(store)[0], add(store)[0]
    store.claim(once.id)
    store.claim(twice.id)
    first = store.recover(max_attempts=2)
    assert sorted(first.requeued) == sorted([once.id, twice.id]) and first.failed == []
    store.claim(twice.id)
    recovery = store.recover(max_attempts=2)
    assert recovery.requeued == [] and recovery.failed == [twice.id]
    assert store.get(twice.id).error.code == "interrupted"
    assert store.get(once.id).status == JobStatus.QUEUED


def test_a_restarting_sequencer_leaves_a_live_ones_jobs_and_takes_a_dead_ones(url):
    alive, dying = PostgresJobStore(url), PostgresJobStore(url)
    mine, orphan = add(alive)[0], add(dying)[0]
    assert alive.claim(mine.id) is not None and dying.claim(orphan.id) is not None
    dying.close()  # the sequencer died: its connection is gone
    restarted = PostgresJobStore(url)
    recovery = restarted.recover(max_attempts=2)
    assert recovery.requeued == [orphan.id] and recovery.failed == []
    assert restarted.get(mine.id).status == JobStatus.RUNNING  # still being run by `alive`
    assert restarted.claim(orphan.id).attempts == 2
    alive.finish(mine.id, JobStatus.SUCCEEDED, JobTimings())
    alive.close()
    restarted.close()


def test_two_sequencers_claiming_the_same_queue_run_each_job_once(url):
    stores = [PostgresJobStore(url) for _ in range(2)]
    jobs = [add(stores[0])[0] for _ in range(30)]
    claimed: list[str] = []
    lock = threading.Lock()

    def sequencer(store: PostgresJobStore) -> None:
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


def test_a_store_reconnects_after_its_connection_breaks(url, store):
    job = add(store)[0]
    with psycopg.connect(url, autocommit=True) as admin:
        admin.execute(
            "SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
            " WHERE datname = current_database() AND pid <> pg_backend_pid()"
        )
    with pytest.raises(psycopg.OperationalError):
        store.get(job.id)  # the call that finds the connection dead fails ...
    assert store.get(job.id).id == job.id  # ... the next one opens a new one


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


def test_a_database_from_before_decisions_gets_their_column(url):
    with psycopg.connect(url, autocommit=True) as db:
        db.execute(SCHEMA.split("ALTER TABLE")[0].replace(",\n    decisions TEXT", ""))
    store = PostgresJobStore(url)
    job, _ = add(store)
    assert store.decisions(job.id) == JobDecisions()
    store.close()
