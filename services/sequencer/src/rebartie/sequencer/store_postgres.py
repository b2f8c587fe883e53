"""The job store in PostgreSQL, for more than one sequencer over the same jobs.

Same interface and transitions as the SQLite `JobStore` (store.py): every move is one
conditional UPDATE, so of several sequencers only one can claim a job, and a cancelled job
is never started. What changes with several sequencers is recovery: a job left `running`
may belong to a sequencer that is still alive. Each claim records its owner, the claiming
connection's backend (`pid@backend_start`); `recover` only touches running jobs whose
owner's connection is gone from `pg_stat_activity` (its sequencer died) or is this store's
own connection. The sequencers must then use one database role (PostgreSQL shows a
session's `backend_start` only to its role's members) or a role with `pg_read_all_stats`.

Selected by `REBARTIE_DATABASE_URL=postgresql://user:password@host:5432/db`; needs the
`postgres` extra (`pip install 'rebartie-sequencer[postgres]'`, psycopg 3).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import psycopg
from psycopg.rows import dict_row

from rebartie.sequencer.decisions import JobDecisions
from rebartie.sequencer.jobs import JobError, JobParams, JobResult, JobStatus, JobTimings
from rebartie.sequencer.store import IdempotencyConflictError, Job, Recovery

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    status TEXT NOT NULL,
    created_at DOUBLE PRECISION NOT NULL,
    started_at DOUBLE PRECISION,
    finished_at DOUBLE PRECISION,
    params TEXT NOT NULL,
    scan_name TEXT NOT NULL,
    scan_path TEXT NOT NULL,
    scan_points BIGINT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    cancel_requested BOOLEAN NOT NULL DEFAULT FALSE,
    timings TEXT NOT NULL DEFAULT '{}',
    result TEXT,
    error TEXT,
    idempotency_key TEXT UNIQUE,
    request_hash TEXT,
    owner TEXT,
    decisions TEXT
);
ALTER TABLE jobs ADD COLUMN IF NOT EXISTS decisions TEXT;
CREATE INDEX IF NOT EXISTS jobs_by_status ON jobs (status, created_at);
CREATE TABLE IF NOT EXISTS events (
    job_id TEXT NOT NULL REFERENCES jobs (id),
    seq INTEGER NOT NULL,
    event TEXT NOT NULL,
    PRIMARY KEY (job_id, seq)
);
"""

# a backend's identity: pids are reused, a pid with its start time is not
BACKEND_ID = "pid::text || '@' || extract(epoch FROM backend_start)::text"
OWN_BACKEND = f"(SELECT {BACKEND_ID} FROM pg_stat_activity WHERE pid = pg_backend_pid())"
SCHEMA_LOCK = 7_304_112  # pg_advisory_xact_lock key: one sequencer creates the tables at once


class PostgresJobStore:
    """Jobs and their events in the PostgreSQL database at `url` (tables made if absent)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._lock = threading.RLock()
        self._db = self._connect()
        with self._transaction() as db:
            db.execute("SELECT pg_advisory_xact_lock(%s)", (SCHEMA_LOCK,))
            db.execute(SCHEMA)

    def _connect(self) -> psycopg.Connection:
        """A new autocommit connection returning rows as dictionaries."""
        return psycopg.connect(self.url, autocommit=True, row_factory=dict_row)

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._db.close()

    @contextmanager
    def _connection(self) -> Iterator[psycopg.Connection]:
        """The connection under the lock, opened again if the last one broke."""
        with self._lock:
            if self._db.broken:
                self._db = self._connect()
            yield self._db

    @contextmanager
    def _transaction(self) -> Iterator[psycopg.Connection]:
        """The connection inside one transaction (rolled back on error)."""
        with self._connection() as db, db.transaction():
            yield db

    def _one(self, query: str, args: tuple | list = ()) -> dict[str, Any] | None:
        """The first row of `query`, or None."""
        with self._connection() as db:
            return db.execute(query, args).fetchone()

    def _rowcount(self, query: str, args: tuple | list) -> int:
        """How many rows the statement `query` changed."""
        with self._connection() as db:
            return db.execute(query, args).rowcount

    # ------------------------------------------------------------------------- reading

    def get(self, job_id: str) -> Job | None:
        """The job `job_id`, or None if there is none."""
        row = self._one("SELECT * FROM jobs WHERE id = %s", (job_id,))
        return None if row is None else Job.from_row(row)

    def list_jobs(
        self, status: JobStatus | None = None, limit: int = 50, offset: int = 0
    ) -> tuple[list[Job], int]:
        """A page of jobs, newest first, optionally of one status, and how many there are."""
        where, args = ("WHERE status = %s", [status.value]) if status else ("", [])
        with self._connection() as db:
            rows = db.execute(
                f"SELECT * FROM jobs {where} ORDER BY created_at DESC, id LIMIT %s OFFSET %s",
                [*args, limit, offset],
            ).fetchall()
            total = db.execute(f"SELECT COUNT(*) AS n FROM jobs {where}", args).fetchone()["n"]
        return [Job.from_row(row) for row in rows], total

    def find_by_idempotency_key(self, key: str) -> Job | None:
        """The job made with idempotency key `key`, or None."""
        row = self._one("SELECT * FROM jobs WHERE idempotency_key = %s", (key,))
        return None if row is None else Job.from_row(row)

    def count(self, status: JobStatus) -> int:
        """How many jobs have `status`."""
        return self._one("SELECT COUNT(*) AS n FROM jobs WHERE status = %s", (status.value,))["n"]

    def queued_ids(self) -> list[str]:
        """Ids of the queued jobs, oldest first."""
        with self._connection() as db:
            rows = db.execute(
                "SELECT id FROM jobs WHERE status = 'queued' ORDER BY created_at, id"
            ).fetchall()
        return [row["id"] for row in rows]

    def cancel_requested(self, job_id: str) -> bool:
        """Whether someone asked to cancel the (running) job `job_id`."""
        row = self._one("SELECT cancel_requested FROM jobs WHERE id = %s", (job_id,))
        return bool(row and row["cancel_requested"])

    # ------------------------------------------------------------------------- writing

    def create(
        self,
        job_id: str,
        params: JobParams,
        scan_name: str,
        scan_path: str,
        scan_points: int,
        idempotency_key: str | None = None,
        request_hash: str | None = None,
    ) -> tuple[Job, bool]:
        """Insert a queued job; (the job, True), or (the earlier job, False) when
        `idempotency_key` was already used for the same `request_hash`, by any sequencer.

        Raises `IdempotencyConflictError` when the key was used for another request.
        """
        with self._connection() as db:
            inserted = db.execute(
                "INSERT INTO jobs (id, status, created_at, params, scan_name, scan_path,"
                " scan_points, idempotency_key, request_hash)"
                " VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s)"
                " ON CONFLICT (idempotency_key) DO NOTHING RETURNING id",
                (
                    job_id,
                    JobStatus.QUEUED.value,
                    time.time(),
                    params.model_dump_json(),
                    scan_name,
                    scan_path,
                    scan_points,
                    idempotency_key,
                    request_hash,
                ),
            ).fetchone()
        if inserted is not None:
            return self._existing(job_id), True
        earlier = self.find_by_idempotency_key(idempotency_key)
        if earlier.request_hash != request_hash:
            raise IdempotencyConflictError(earlier)
        return earlier, False

    def claim(self, job_id: str) -> Job | None:
        """Move a queued job to running (one more attempt, owned by this connection); None
        if it is not queued (another worker or sequencer took it, or it was cancelled)."""
        changed = self._rowcount(
            "UPDATE jobs SET status = 'running', started_at = %s, attempts = attempts + 1,"
            f" owner = {OWN_BACKEND} WHERE id = %s AND status = 'queued'",
            (time.time(), job_id),
        )
        return self.get(job_id) if changed == 1 else None

    def finish(
        self,
        job_id: str,
        status: JobStatus,
        timings: JobTimings,
        result: JobResult | None = None,
        error: JobError | None = None,
    ) -> Job:
        """Give a running job its final `status`, timings, result or error."""
        if not status.final:
            raise ValueError(f"{status} is not a final status")
        self._update_running(
            job_id,
            status=status.value,
            finished_at=time.time(),
            timings=timings.model_dump_json(),
            result=None if result is None else result.model_dump_json(),
            error=None if error is None else error.model_dump_json(),
        )
        return self._existing(job_id)

    def requeue(self, job_id: str) -> Job:
        """Put a running job back in the queue (handed back cleanly at a stage end): that
        run does not count as an attempt."""
        changed = self._rowcount(
            "UPDATE jobs SET status = 'queued', started_at = NULL, owner = NULL,"
            " attempts = attempts - 1 WHERE id = %s AND status = 'running'",
            (job_id,),
        )
        if changed != 1:
            raise KeyError(f"job {job_id} is not running")
        return self._existing(job_id)

    def _update_running(self, job_id: str, **columns: Any) -> None:
        """Set `columns` of `job_id` if it is running; KeyError if it is not."""
        assignments = ", ".join(f"{name} = %s" for name in columns)
        changed = self._rowcount(
            f"UPDATE jobs SET {assignments} WHERE id = %s AND status = 'running'",
            [*columns.values(), job_id],
        )
        if changed != 1:
            raise KeyError(f"job {job_id} is not running")

    def request_cancel(self, job_id: str) -> Job | None:
        """Cancel a queued job at once, flag a running one; None if there is no such job.

        A job that has already ended is returned unchanged.
        """
        error = JobError(code="cancelled", message="cancelled before it started", stage="queue")
        with self._transaction() as db:
            db.execute(
                "UPDATE jobs SET status = 'cancelled', finished_at = %s, error = %s"
                " WHERE id = %s AND status = 'queued'",
                (time.time(), error.model_dump_json(), job_id),
            )
            db.execute(
                "UPDATE jobs SET cancel_requested = TRUE WHERE id = %s AND status = 'running'",
                (job_id,),
            )
        return self.get(job_id)

    def recover(self, max_attempts: int) -> Recovery:
        """After a restart: requeue the jobs that dead sequencers (or this store's own
        connection) left running, or fail those tried too often; other live sequencers'
        jobs are left alone."""
        error = JobError(
            code="interrupted",
            message=f"the sequencer stopped while this job ran, {max_attempts} times",
            stage="runner",
        )
        with self._transaction() as db:
            rows = db.execute(
                "SELECT id, attempts FROM jobs WHERE status = 'running' AND (owner IS NULL"
                f" OR owner = {OWN_BACKEND}"
                f" OR owner NOT IN (SELECT {BACKEND_ID} FROM pg_stat_activity"
                "  WHERE backend_start IS NOT NULL)) ORDER BY created_at, id FOR UPDATE"
            ).fetchall()
            failed = [row["id"] for row in rows if row["attempts"] >= max_attempts]
            requeued = [row["id"] for row in rows if row["attempts"] < max_attempts]
            with db.cursor() as cursor:
                cursor.executemany(
                    "UPDATE jobs SET status = 'failed', finished_at = %s, error = %s,"
                    " owner = NULL WHERE id = %s",
                    [(time.time(), error.model_dump_json(), job_id) for job_id in failed],
                )
                cursor.executemany(
                    "UPDATE jobs SET status = 'queued', started_at = NULL, owner = NULL,"
                    " cancel_requested = FALSE WHERE id = %s",
                    [(job_id,) for job_id in requeued],
                )
        return Recovery(requeued=requeued, failed=failed)

    def _existing(self, job_id: str) -> Job:
        """The job `job_id`, which must exist."""
        job = self.get(job_id)
        if job is None:
            raise KeyError(f"no job {job_id}")
        return job

    # ------------------------------------------------------------------------- events

    def add_event(self, job_id: str, event: dict[str, Any]) -> dict[str, Any]:
        """Append an event to a job's log; the event with its `seq` (1, 2, ...) and `time`.

        The job's row is locked meanwhile, so sequencers adding events to one job at once
        still number them 1, 2, 3 without a gap or a clash.
        """
        with self._transaction() as db:
            db.execute("SELECT id FROM jobs WHERE id = %s FOR UPDATE", (job_id,))
            seq = db.execute(
                "SELECT COALESCE(MAX(seq), 0) + 1 AS seq FROM events WHERE job_id = %s",
                (job_id,),
            ).fetchone()["seq"]
            stored = {"job_id": job_id, "seq": seq, "time": time.time(), **event}
            db.execute(
                "INSERT INTO events (job_id, seq, event) VALUES (%s, %s, %s)",
                (job_id, seq, json.dumps(stored)),
            )
        return stored

    def events(self, job_id: str, after: int = 0) -> list[dict[str, Any]]:
        """A job's events with `seq` above `after`, in order."""
        with self._connection() as db:
            rows = db.execute(
                "SELECT event FROM events WHERE job_id = %s AND seq > %s ORDER BY seq",
                (job_id, after),
            ).fetchall()
        return [json.loads(row["event"]) for row in rows]

    # ------------------------------------------------------------------------- decisions

    def put_decisions(self, job_id: str, decisions: JobDecisions) -> bool:
        """Store the operator's review decisions of a succeeded job (replacing any earlier
        ones); False if the job does not exist or has not succeeded."""
        changed = self._rowcount(
            "UPDATE jobs SET decisions = %s WHERE id = %s AND status = 'succeeded'",
            (decisions.model_dump_json(), job_id),
        )
        return changed == 1

    def decisions(self, job_id: str) -> JobDecisions:
        """The review decisions of `job_id` (none made: an empty set)."""
        row = self._one("SELECT decisions FROM jobs WHERE id = %s", (job_id,))
        if row is None or row["decisions"] is None:
            return JobDecisions()
        return JobDecisions.model_validate_json(row["decisions"])
