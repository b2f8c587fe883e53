"""The job store: jobs and their events in SQLite (one file, WAL) or PostgreSQL
(store_postgres.py, for several sequencers), safe to share by threads.

A job moves queued -> running -> succeeded | failed | cancelled; every move is one
conditional UPDATE, so two workers can never both claim a job and a cancelled job is never
started. Restart policy (`recover`): a job left `running` by a sequencer that died was cut
off between two stages or inside one; the pipeline only reads and queries, so running it
again is safe: it is requeued, unless it has already been started `max_attempts` times (it
may be what killed the sequencer), then it fails with code `interrupted`. Queued jobs
stay queued and are picked up again in creation order.

One implementation serves both databases: the statements are written once (`?`
placeholders, SQL both accept), and a `Database` is the seam: how to connect, run a
transaction and make the tables, and three fragments of SQL (who owns a claim, which
running jobs this store may recover, how to lock a job's row).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rebartie.sequencer.decisions import JobDecisions
from rebartie.sequencer.jobs import JobError, JobParams, JobResult, JobStatus, JobTimings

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
CREATE INDEX IF NOT EXISTS jobs_by_status ON jobs (status, created_at);
CREATE TABLE IF NOT EXISTS events (
    job_id TEXT NOT NULL REFERENCES jobs (id),
    seq INTEGER NOT NULL,
    event TEXT NOT NULL,
    PRIMARY KEY (job_id, seq)
);
"""
# columns added after the first release: a store made before them gets them on opening
LATER_COLUMNS = ("owner", "decisions")


class IdempotencyConflictError(Exception):
    """An idempotency key is reused with a different request; `job` is its first job."""

    def __init__(self, job: Job) -> None:
        super().__init__(f"idempotency key already used for job {job.id} with another request")
        self.job = job


@dataclass(frozen=True)
class Job:
    """One row of the job store, with its JSON columns parsed. Times: Unix seconds."""

    id: str
    status: JobStatus
    created_at: float
    started_at: float | None
    finished_at: float | None
    params: JobParams
    scan_name: str
    scan_path: str
    scan_points: int
    attempts: int
    cancel_requested: bool
    timings: JobTimings
    result: JobResult | None
    error: JobError | None
    idempotency_key: str | None
    request_hash: str | None

    @classmethod
    def from_row(cls, row: sqlite3.Row | dict[str, Any]) -> Job:
        """A job from a `jobs` row (SQLite's or PostgreSQL's)."""
        return cls(
            id=row["id"],
            status=JobStatus(row["status"]),
            created_at=row["created_at"],
            started_at=row["started_at"],
            finished_at=row["finished_at"],
            params=JobParams.model_validate_json(row["params"]),
            scan_name=row["scan_name"],
            scan_path=row["scan_path"],
            scan_points=row["scan_points"],
            attempts=row["attempts"],
            cancel_requested=bool(row["cancel_requested"]),
            timings=JobTimings.model_validate_json(row["timings"]),
            result=_parsed(JobResult, row["result"]),
            error=_parsed(JobError, row["error"]),
            idempotency_key=row["idempotency_key"],
            request_hash=row["request_hash"],
        )


def _parsed(model, text: str | None):
    """`model` parsed from JSON text, or None."""
    return None if text is None else model.model_validate_json(text)


@dataclass(frozen=True)
class Recovery:
    """What `recover` did: ids of the jobs put back in the queue and of those failed."""

    requeued: list[str]
    failed: list[str]


class Statements:
    """A database connection that takes `?` placeholders whatever its driver's style."""

    def __init__(self, connection: Any, placeholder: str) -> None:
        self._connection = connection
        self._placeholder = placeholder

    def execute(self, query: str, args: tuple | list = ()) -> Any:
        """The cursor of one statement (with no `args`, sent as it is: several statements
        may then go at once)."""
        query = query.replace("?", self._placeholder)
        return self._connection.execute(query, args) if args else self._connection.execute(query)

    def executemany(self, query: str, rows: list[tuple]) -> None:
        """One statement for each of `rows`."""
        self._connection.cursor().executemany(query.replace("?", self._placeholder), rows)


class Database:
    """What differs between the job store's databases (the seam; SQLite here).

    `own_backend`: the SQL value a claim records as its owner; `recoverable`: the SQL
    condition on a running job that this store may recover after a restart; `row_lock`:
    the clause that locks the rows a SELECT reads until the transaction ends.
    """

    own_backend = "NULL"
    recoverable = "TRUE"
    row_lock = ""

    def connection(self) -> AbstractContextManager[Statements]:
        """The connection (autocommit), held by this thread meanwhile."""
        raise NotImplementedError

    def transaction(self) -> AbstractContextManager[Statements]:
        """The connection inside one transaction (rolled back on error)."""
        raise NotImplementedError

    def create_schema(self) -> None:
        """Make the tables if absent, and the `LATER_COLUMNS` an older store lacks."""
        raise NotImplementedError

    def close(self) -> None:
        """Close the connection."""
        raise NotImplementedError


class SqliteDatabase(Database):
    """One connection to the SQLite file `path` (WAL), behind a lock: SQLite serialises
    writers anyway, and WAL lets other processes (a second sequencer, sqlite3 on the
    command line) read meanwhile."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._lock = threading.RLock()
        for pragma in ("journal_mode=WAL", "synchronous=NORMAL", "busy_timeout=5000"):
            self._db.execute(f"PRAGMA {pragma}")

    @contextmanager
    def connection(self) -> Iterator[Statements]:
        with self._lock:
            yield Statements(self._db, "?")

    @contextmanager
    def transaction(self) -> Iterator[Statements]:
        """BEGIN IMMEDIATE ... COMMIT: the write lock from the start, no upgrade deadlock."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield Statements(self._db, "?")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def create_schema(self) -> None:
        with self._lock:
            self._db.executescript(SCHEMA)
            columns = {row["name"] for row in self._db.execute("PRAGMA table_info(jobs)")}
            for name in LATER_COLUMNS:
                if name not in columns:
                    self._db.execute(f"ALTER TABLE jobs ADD COLUMN {name} TEXT")

    def close(self) -> None:
        with self._lock:
            self._db.close()


class JobStore:
    """Jobs and their events in the SQLite file `path` (created with its folder if absent);
    `PostgresJobStore` is the same store in PostgreSQL."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._open(SqliteDatabase(self.path))

    def _open(self, database: Database) -> None:
        """Use `database`, its tables made if absent."""
        self._database = database
        database.create_schema()

    def close(self) -> None:
        """Close the database connection."""
        self._database.close()

    def _one(self, query: str, args: tuple | list = ()) -> Any:
        """The first row of `query`, or None."""
        with self._database.connection() as db:
            return db.execute(query, args).fetchone()

    def _rowcount(self, query: str, args: tuple | list) -> int:
        """How many rows the statement `query` changed."""
        with self._database.connection() as db:
            return db.execute(query, args).rowcount

    # ------------------------------------------------------------------------- reading

    def get(self, job_id: str) -> Job | None:
        """The job `job_id`, or None if there is none."""
        row = self._one("SELECT * FROM jobs WHERE id = ?", (job_id,))
        return None if row is None else Job.from_row(row)

    def list_jobs(
        self, status: JobStatus | None = None, limit: int = 50, offset: int = 0
    ) -> tuple[list[Job], int]:
        """A page of jobs, newest first, optionally of one status, and how many there are."""
        where, args = ("WHERE status = ?", [status.value]) if status else ("", [])
        with self._database.connection() as db:
            rows = db.execute(
                f"SELECT * FROM jobs {where} ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
                [*args, limit, offset],
            ).fetchall()
            total = db.execute(f"SELECT COUNT(*) AS n FROM jobs {where}", args).fetchone()["n"]
        return [Job.from_row(row) for row in rows], total

    def find_by_idempotency_key(self, key: str) -> Job | None:
        """The job made with idempotency key `key`, or None."""
        row = self._one("SELECT * FROM jobs WHERE idempotency_key = ?", (key,))
        return None if row is None else Job.from_row(row)

    def count(self, status: JobStatus) -> int:
        """How many jobs have `status`."""
        return self._one("SELECT COUNT(*) AS n FROM jobs WHERE status = ?", (status.value,))["n"]

    def queued_ids(self) -> list[str]:
        """Ids of the queued jobs, oldest first."""
        with self._database.connection() as db:
            rows = db.execute(
                "SELECT id FROM jobs WHERE status = 'queued' ORDER BY created_at, id"
            ).fetchall()
        return [row["id"] for row in rows]

    def cancel_requested(self, job_id: str) -> bool:
        """Whether someone asked to cancel the (running) job `job_id`."""
        row = self._one("SELECT cancel_requested FROM jobs WHERE id = ?", (job_id,))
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
        with self._database.connection() as db:
            inserted = db.execute(
                "INSERT INTO jobs (id, status, created_at, params, scan_name, scan_path,"
                " scan_points, idempotency_key, request_hash) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)"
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
            ).fetchall()  # all: SQLite ends the statement (and its write) once read out
        if inserted:
            return self._existing(job_id), True
        earlier = self._existing_key(idempotency_key)
        if earlier.request_hash != request_hash:
            raise IdempotencyConflictError(earlier)
        return earlier, False

    def claim(self, job_id: str) -> Job | None:
        """Move a queued job to running (one more attempt, owned by this store's
        connection); None if it is not queued (another worker or sequencer took it, or it
        was cancelled)."""
        changed = self._rowcount(
            "UPDATE jobs SET status = 'running', started_at = ?, attempts = attempts + 1,"
            f" owner = {self._database.own_backend} WHERE id = ? AND status = 'queued'",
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
        """Put a running job back in the queue, handed back cleanly at a stage end (the
        sequencer is stopping): that run does not count as an attempt."""
        changed = self._rowcount(
            "UPDATE jobs SET status = 'queued', started_at = NULL, owner = NULL,"
            " attempts = attempts - 1 WHERE id = ? AND status = 'running'",
            (job_id,),
        )
        if changed != 1:
            raise KeyError(f"job {job_id} is not running")
        return self._existing(job_id)

    def _update_running(self, job_id: str, **columns: Any) -> None:
        """Set `columns` of `job_id` if it is running; KeyError if it is not."""
        assignments = ", ".join(f"{name} = ?" for name in columns)
        changed = self._rowcount(
            f"UPDATE jobs SET {assignments} WHERE id = ? AND status = 'running'",
            [*columns.values(), job_id],
        )
        if changed != 1:
            raise KeyError(f"job {job_id} is not running")

    def request_cancel(self, job_id: str) -> Job | None:
        """Cancel a queued job at once, flag a running one; None if there is no such job.

        A job that has already ended is returned unchanged.
        """
        error = JobError(code="cancelled", message="cancelled before it started", stage="queue")
        with self._database.transaction() as db:
            db.execute(
                "UPDATE jobs SET status = 'cancelled', finished_at = ?, error = ?"
                " WHERE id = ? AND status = 'queued'",
                (time.time(), error.model_dump_json(), job_id),
            )
            db.execute(
                "UPDATE jobs SET cancel_requested = TRUE WHERE id = ? AND status = 'running'",
                (job_id,),
            )
        return self.get(job_id)

    def recover(self, max_attempts: int) -> Recovery:
        """After a restart: requeue the jobs left running (by a dead sequencer, or by this
        store's own connection; a live sequencer's are left alone), or fail those tried
        too often."""
        error = JobError(
            code="interrupted",
            message=f"the sequencer stopped while this job ran, {max_attempts} times",
            stage="runner",
        )
        with self._database.transaction() as db:
            rows = db.execute(
                "SELECT id, attempts FROM jobs WHERE status = 'running'"
                f" AND ({self._database.recoverable})"
                f" ORDER BY created_at, id{self._database.row_lock}"
            ).fetchall()
            failed = [row["id"] for row in rows if row["attempts"] >= max_attempts]
            requeued = [row["id"] for row in rows if row["attempts"] < max_attempts]
            db.executemany(
                "UPDATE jobs SET status = 'failed', finished_at = ?, error = ?, owner = NULL"
                " WHERE id = ?",
                [(time.time(), error.model_dump_json(), job_id) for job_id in failed],
            )
            db.executemany(
                "UPDATE jobs SET status = 'queued', started_at = NULL, owner = NULL,"
                " cancel_requested = FALSE WHERE id = ?",
                [(job_id,) for job_id in requeued],
            )
        return Recovery(requeued=requeued, failed=failed)

    def _existing(self, job_id: str) -> Job:
        """The job `job_id`, which must exist."""
        job = self.get(job_id)
        if job is None:
            raise KeyError(f"no job {job_id}")
        return job

    def _existing_key(self, key: str | None) -> Job:
        """The job of idempotency key `key`, which must exist."""
        job = None if key is None else self.find_by_idempotency_key(key)
        if job is None:
            raise KeyError(f"no job with idempotency key {key}")
        return job

    # ------------------------------------------------------------------------- events

    def add_event(self, job_id: str, event: dict[str, Any]) -> dict[str, Any]:
        """Append an event to a job's log; the event with its `seq` (1, 2, ...) and `time`.

        The job's row is locked meanwhile (SQLite: the whole file), so sequencers adding
        events to one job at once still number them 1, 2, 3 without a gap or a clash.
        """
        with self._database.transaction() as db:
            db.execute(f"SELECT id FROM jobs WHERE id = ?{self._database.row_lock}", (job_id,))
            seq = db.execute(
                "SELECT COALESCE(MAX(seq), 0) + 1 AS seq FROM events WHERE job_id = ?",
                (job_id,),
            ).fetchone()["seq"]
            stored = {"job_id": job_id, "seq": seq, "time": time.time(), **event}
            db.execute(
                "INSERT INTO events (job_id, seq, event) VALUES (?, ?, ?)",
                (job_id, seq, json.dumps(stored)),
            )
        return stored

    def events(self, job_id: str, after: int = 0) -> list[dict[str, Any]]:
        """A job's events with `seq` above `after`, in order."""
        with self._database.connection() as db:
            rows = db.execute(
                "SELECT event FROM events WHERE job_id = ? AND seq > ? ORDER BY seq",
                (job_id, after),
            ).fetchall()
        return [json.loads(row["event"]) for row in rows]

    # ------------------------------------------------------------------------- decisions

    def put_decisions(self, job_id: str, decisions: JobDecisions) -> bool:
        """Store the operator's review decisions of a succeeded job (replacing any earlier
        ones); False if the job does not exist or has not succeeded."""
        changed = self._rowcount(
            "UPDATE jobs SET decisions = ? WHERE id = ? AND status = 'succeeded'",
            (decisions.model_dump_json(), job_id),
        )
        return changed == 1

    def decisions(self, job_id: str) -> JobDecisions:
        """The review decisions of `job_id` (none made: an empty set)."""
        row = self._one("SELECT decisions FROM jobs WHERE id = ?", (job_id,))
        if row is None or row["decisions"] is None:
            return JobDecisions()
        return JobDecisions.model_validate_json(row["decisions"])
