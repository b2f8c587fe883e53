"""What every bus service shares: error replies, settings, and the serve-until-stopped loop.

A service is one queryable key bound to a pure handler `bytes -> bytes` (decode the request,
run the core, encode the reply). Failures become `ErrorReply` messages sent as Zenoh error
replies, so a caller always gets an answer it can show a user.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
from collections.abc import Callable

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from rebartie.shared.bus import (
    INSTANCE_PATTERN,
    BusSettings,
    Queryable,
    declare_alive,
    open_session,
)
from rebartie.shared.codec import encode
from rebartie.shared.errors import CodecError, RebartieError
from rebartie.shared.schemas import ErrorReply

log = logging.getLogger(__name__)

UNKNOWN_JOB = "unknown"


class ServiceSettings(BaseSettings):
    """Settings of one bus service, from `REBARTIE_<FIELD>` (bus fields: `REBARTIE_BUS__MODE`)."""

    model_config = SettingsConfigDict(
        env_prefix="REBARTIE_", env_nested_delimiter="__", extra="ignore"
    )

    bus: BusSettings = Field(default_factory=BusSettings)
    instance: str = Field(
        default_factory=lambda: f"{socket.gethostname()}-{os.getpid()}",
        pattern=INSTANCE_PATTERN,
        description="this instance's name: its liveliness token and its instance key",
    )
    workers: int = Field(1, ge=1, le=16, description="queries served at once")


class ServiceRefusal(RebartieError):  # noqa: N818 (a refusal, not a bug)
    """A request a service refuses or cannot serve, with a snake_case `code` for callers."""

    def __init__(self, code: str, message: str, job_id: str = UNKNOWN_JOB) -> None:
        super().__init__(message)
        self.code = code
        self.job_id = job_id


def error_reply(service: str, error: Exception) -> bytes:
    """The encoded `ErrorReply` for `error`: its own code if it has one, else by its kind."""
    if isinstance(error, ServiceRefusal):
        code, job_id, message = error.code, error.job_id, str(error)
    elif isinstance(error, CodecError):
        code, job_id, message = "bad_request", UNKNOWN_JOB, str(error)
    elif isinstance(error, RebartieError):
        code, job_id, message = "bad_input", UNKNOWN_JOB, str(error)
    else:
        code, job_id = "internal_error", UNKNOWN_JOB
        message = f"internal error in {service}: {type(error).__name__}: {error}"
    reply = ErrorReply(job_id=job_id, code=code, message=message[:4096], service=service)
    return encode(reply)


def serve(
    settings: ServiceSettings,
    service: str,
    key: str,
    handler: Callable[[bytes], bytes],
    stop: threading.Event | None = None,
    extra: dict[str, Callable[[bytes], bytes]] | None = None,
) -> None:
    """Serve `key` and this instance's key beside it (`bus.instance_key`, for callers that
    spread work over replicas) with `handler`, and `extra` keys with their handlers, and
    announce `service` alive until SIGINT/SIGTERM or `stop`; the token comes after the
    queryables, so a caller that sees it finds them."""
    stop = stop or _stop_on_signals()
    session = open_session(settings.bus)
    queryable = Queryable(
        session,
        key,
        handler,
        lambda error: error_reply(service, error),
        settings.workers,
        instance=settings.instance,
    )
    others = [
        Queryable(session, other, answer, lambda error: error_reply(service, error))
        for other, answer in (extra or {}).items()
    ]
    token = declare_alive(session, service, settings.instance)
    log.info("%s %s serving %s", service, settings.instance, key)
    try:
        stop.wait()
    finally:
        token.undeclare()
        queryable.close()
        for other in others:
            other.close()
        session.close()
        log.info("%s %s stopped", service, settings.instance)


def _stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (call from the main thread)."""
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    return stop
