"""The Zenoh bus helpers over a real Zenoh session pair on loopback."""

from __future__ import annotations

import socket
import time

import pytest

from rebartie.shared.bus import (
    BusError,
    BusSettings,
    Queryable,
    alive_services,
    declare_alive,
    open_session,
    request,
)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def sessions():
    """A listening peer and a peer that dials it, on a free loopback port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = open_session(BusSettings(listen=[endpoint]))
    client = open_session(BusSettings(connect=[endpoint]))
    yield server, client
    client.close()
    server.close()


def wait_for(condition, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


def test_a_query_gets_the_handlers_answer_for_a_large_payload(sessions):
    server, client = sessions
    queryable = Queryable(server, "rebartie/test/echo", lambda data: data[::-1], lambda e: b"")
    payload = bytes(range(256)) * 40_000  # 10 MB: fragmented by Zenoh
    try:
        assert wait_for(lambda: _answers(client, "rebartie/test/echo"))
        assert request(client, "rebartie/test/echo", payload, timeout_s=10.0) == payload[::-1]
    finally:
        queryable.close()


def _answers(client, key: str) -> bool:
    try:
        request(client, key, b"ping", timeout_s=0.5)
    except BusError:
        return False
    return True


def test_a_failing_handler_answers_an_error_reply(sessions):
    server, client = sessions

    def broken(_: bytes) -> bytes:
        raise ValueError("bad scan")

    queryable = Queryable(server, "rebartie/test/broken", broken, lambda e: str(e).encode())
    try:
        deadline = time.monotonic() + 5
        while True:
            with pytest.raises(BusError) as caught:
                request(client, "rebartie/test/broken", b"x", timeout_s=1.0)
            if getattr(caught.value, "payload", None) or time.monotonic() > deadline:
                break
        assert caught.value.payload == b"bad scan"
    finally:
        queryable.close()


def test_a_query_nobody_serves_fails_within_its_timeout(sessions):
    _, client = sessions
    start = time.monotonic()
    with pytest.raises(BusError, match="no answer"):
        request(client, "rebartie/test/nobody", b"x", timeout_s=0.5)
    assert time.monotonic() - start < 3.0


def test_liveliness_tokens_show_which_services_are_up(sessions):
    server, client = sessions
    token = declare_alive(server, "perception", "p1")
    assert wait_for(lambda: alive_services(client).get("perception") == ["p1"])
    token.undeclare()
    assert wait_for(lambda: "perception" not in alive_services(client))
