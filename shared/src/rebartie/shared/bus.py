"""Thin helpers over the Eclipse Zenoh bus: sessions, queryables, queries, liveliness.

Keys (DESIGN.md): `rebartie/<service>/<verb>` for queryables, each instance also serving
its instance key `rebartie/<service>/<verb>/<instance>` (dispatch.py addresses replicas by
it), `rebartie/jobs/<id>/events` for progress, `rebartie/alive/<service>/<instance>` for
liveliness. Payloads are opaque bytes here; the codec gives them meaning.

Zenoh runs callbacks on its own threads, which must not block: a queryable hands each
query to a small worker pool, which computes and replies, then drops the query.
"""

from __future__ import annotations

import json
import logging
import re
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Literal

import zenoh
from pydantic import BaseModel, Field

from rebartie.shared.errors import RebartieError

log = logging.getLogger(__name__)

ALIVE_PREFIX = "rebartie/alive"
# an instance name is one key chunk: no `/`, no wildcard or reserved character
INSTANCE_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.:=+-]{0,127}$"


class BusError(RebartieError):
    """A query got no answer in time, an error answer, or the bus could not be opened.

    `payload` holds the error reply's bytes when a service answered with an error.
    """

    def __init__(self, message: str, payload: bytes | None = None) -> None:
        super().__init__(message)
        self.payload = payload


class BusSettings(BaseModel):
    """How a process joins the bus: peer on loopback by default, client of a router by choice."""

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(
        default_factory=list, description="endpoints, e.g. tcp/127.0.0.1:7447"
    )
    connect: list[str] = Field(default_factory=list, description="endpoints to dial")
    multicast_scouting: bool = False
    connect_timeout_ms: int = -1  # -1: keep retrying a router that is not up yet
    config_file: Path | None = Field(
        default=None,
        description="a Zenoh JSON5 config (credentials, TLS); the fields above override it",
    )

    def zenoh_config(self) -> zenoh.Config:
        """The Zenoh configuration these settings describe (on top of `config_file`)."""
        config = self._base_config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(self.connect))
            config.insert_json5("connect/timeout_ms", json.dumps(self.connect_timeout_ms))
            config.insert_json5("connect/exit_on_failure", json.dumps(False))
        return config

    def _base_config(self) -> zenoh.Config:
        """The config file's configuration, or Zenoh's defaults; BusError if unreadable."""
        if self.config_file is None:
            return zenoh.Config()
        try:
            return zenoh.Config.from_file(str(self.config_file))
        except (zenoh.ZError, OSError) as error:
            raise BusError(f"cannot load the Zenoh config {self.config_file}: {error}") from None


def open_session(settings: BusSettings) -> zenoh.Session:
    """Open a Zenoh session (after any fork, never before)."""
    try:
        return zenoh.open(settings.zenoh_config())
    except zenoh.ZError as error:
        raise BusError(f"cannot open the Zenoh session ({settings.mode}): {error}") from error


def instance_key(key: str, instance: str) -> str:
    """The key only `instance` of the service serving `key` answers: `<key>/<instance>`."""
    if not re.match(INSTANCE_PATTERN, instance):
        raise BusError(f"bad instance name {instance!r}: one key chunk ({INSTANCE_PATTERN})")
    return f"{key}/{instance}"


Handler = Callable[[bytes], bytes]
ErrorEncoder = Callable[[Exception], bytes]


class Queryable:
    """Serves one key: each query's payload goes to `handler` on a worker thread.

    With `instance`, the instance key of `key` too (`instance_key`), on the same workers.
    A handler's exception becomes an error reply made by `encode_error`, so every query
    gets an answer, never silence.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        handler: Handler,
        encode_error: ErrorEncoder,
        workers: int = 1,
        instance: str | None = None,
    ) -> None:
        self._handler = handler
        self._encode_error = encode_error
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=f"q:{key}")
        keys = [key] if instance is None else [key, instance_key(key, instance)]
        # complete: it answers all of `key`, so a BEST_MATCHING query goes to one replica of
        # a service; an incomplete one gets every query sent to every replica (all compute)
        self._queryables = [
            session.declare_queryable(each, self._on_query, complete=True) for each in keys
        ]
        self.key = key

    def _on_query(self, query: zenoh.Query) -> None:
        self._pool.submit(self._answer, query)

    def _answer(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            reply = self._handler(payload)
        except Exception as error:  # every failure is answered, see class docstring
            log.warning("query on %s failed: %s", self.key, error, exc_info=True)
            query.reply_err(self._encode_error(error))
        else:
            query.reply(query.key_expr, reply)
        finally:
            query.drop()

    def close(self) -> None:
        """Stop taking queries, then let the running ones finish."""
        for queryable in self._queryables:
            queryable.undeclare()
        self._pool.shutdown(wait=True)


def request(session: zenoh.Session, key: str, payload: bytes, timeout_s: float) -> bytes:
    """Send one query and return the first reply's payload.

    Raises `BusError` when no queryable answers within `timeout_s`; an error reply is
    returned as `BusError` too, carrying the error payload in `error.payload`.
    """
    replies = session.get(
        key,
        payload=payload,
        timeout=timeout_s,
        target=zenoh.QueryTarget.BEST_MATCHING,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )
    for reply in replies:
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        error_payload = reply.err.payload.to_bytes() if reply.err is not None else b""
        raise BusError(f"{key} answered with an error", payload=error_payload)
    raise BusError(f"no answer from {key} within {timeout_s:g} s (is the service running?)")


def declare_alive(session: zenoh.Session, service: str, instance: str) -> zenoh.LivelinessToken:
    """Announce that `service` instance `instance` is up until the token is undeclared."""
    return session.liveliness().declare_token(f"{ALIVE_PREFIX}/{service}/{instance}")


def alive_services(session: zenoh.Session, timeout_s: float = 1.0) -> dict[str, list[str]]:
    """Every live service with its instances, from the liveliness tokens on the bus."""
    alive: dict[str, list[str]] = {}
    for reply in session.liveliness().get(f"{ALIVE_PREFIX}/**", timeout=timeout_s):
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")
        if len(parts) >= 4:
            alive.setdefault(parts[2], []).append("/".join(parts[3:]))
    return alive


class EventPublisher:
    """Publishes job progress on `rebartie/jobs/<id>/events` (small JSON messages)."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._lock = threading.Lock()

    def publish(self, job_id: str, event: dict) -> None:
        """Put one event; never blocks the job on a slow subscriber."""
        with self._lock:
            self._session.put(f"rebartie/jobs/{job_id}/events", json.dumps(event).encode())
