"""The job store in PostgreSQL, for more than one sequencer over the same jobs.

The same `JobStore` (store.py), statements and transitions as with SQLite, over a
PostgreSQL `Database`: every move is one conditional UPDATE, so of several sequencers only
one can claim a job, and a cancelled job is never started. What changes with several
sequencers is recovery: a job left `running` may belong to a sequencer that is still alive.
Each claim records its owner, the claiming connection's backend (`pid@backend_start`);
`recover` only touches running jobs whose owner's connection is gone from
`pg_stat_activity` (its sequencer died) or is this store's own connection. The sequencers
must then use one database role (PostgreSQL shows a session's `backend_start` only to its
role's members) or a role with `pg_read_all_stats`.

Selected by `REBARTIE_DATABASE_URL=postgresql://user:password@host:5432/db`; needs the
`postgres` extra (`pip install 'rebartie-sequencer[postgres]'`, psycopg 3).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import psycopg
from psycopg.rows import dict_row

from rebartie.sequencer.store import LATER_COLUMNS, SCHEMA, Database, JobStore, Statements

__all__ = ["SCHEMA", "PostgresDatabase", "PostgresJobStore"]

# a backend's identity: pids are reused, a pid with its start time is not
BACKEND_ID = "pid::text || '@' || extract(epoch FROM backend_start)::text"
OWN_BACKEND = f"(SELECT {BACKEND_ID} FROM pg_stat_activity WHERE pid = pg_backend_pid())"
SCHEMA_LOCK = 7_304_112  # pg_advisory_xact_lock key: one sequencer creates the tables at once


class PostgresDatabase(Database):
    """One autocommit connection to the database at `url`, behind a lock, opened again
    when the last one broke (the call that finds it broken fails, the next one works)."""

    own_backend = OWN_BACKEND
    recoverable = (
        f"owner IS NULL OR owner = {OWN_BACKEND} OR owner NOT IN"
        f" (SELECT {BACKEND_ID} FROM pg_stat_activity WHERE backend_start IS NOT NULL)"
    )
    row_lock = " FOR UPDATE"

    def __init__(self, url: str) -> None:
        self.url = url
        self._lock = threading.RLock()
        self._db = self._connect()

    def _connect(self) -> psycopg.Connection[dict[str, Any]]:
        """A new autocommit connection returning rows as dictionaries."""
        return psycopg.connect(self.url, autocommit=True, row_factory=dict_row)

    @contextmanager
    def connection(self) -> Iterator[Statements]:
        with self._lock:
            if self._db.broken:
                self._db = self._connect()
            yield Statements(self._db, "%s")

    @contextmanager
    def transaction(self) -> Iterator[Statements]:
        with self.connection() as statements, self._db.transaction():
            yield statements

    def create_schema(self) -> None:
        """The tables and later columns, under an advisory lock: sequencers starting at
        once would otherwise race to create them."""
        with self.transaction() as db:
            db.execute("SELECT pg_advisory_xact_lock(?)", (SCHEMA_LOCK,))
            db.execute(SCHEMA)
            for name in LATER_COLUMNS:
                db.execute(f"ALTER TABLE jobs ADD COLUMN IF NOT EXISTS {name} TEXT")

    def close(self) -> None:
        with self._lock:
            self._db.close()


class PostgresJobStore(JobStore):
    """Jobs and their events in the PostgreSQL database at `url` (tables made if absent)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._open(PostgresDatabase(url))
