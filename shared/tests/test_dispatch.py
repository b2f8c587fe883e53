"""Replica-aware dispatch through a real Zenoh router (deploy/local/zenohd/router.py) with
real service processes (dispatch_echo_service.py, served by the product's `serve()`): load
spread by outstanding queries, failover when an instance is killed mid-batch, a single
instance asked on the shared key as before, a replica without an instance key left alone."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from rebartie.shared.bus import BusError, BusSettings, Queryable, declare_alive, open_session
from rebartie.shared.dispatch import Dispatcher, LivenessWatch

ROOT = Path(__file__).resolve().parents[2]
ROUTER = ROOT / "deploy" / "local" / "zenohd" / "router.py"
ECHO = Path(__file__).with_name("dispatch_echo_service.py")
KEY = "rebartie/echo/work"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for(condition, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture(scope="module")
def router(tmp_path_factory) -> Iterator[str]:
    """The local router on a free loopback port."""
    port = free_port()
    text = (ROOT / "deploy" / "zenoh" / "zenohd.json5").read_text()
    config = tmp_path_factory.mktemp("router") / "zenohd.json5"
    config.write_text(text.replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{port}"))
    process = subprocess.Popen([sys.executable, str(ROUTER), "-c", str(config)])
    if not wait_for(lambda: _port_open(port)):
        process.kill()
        pytest.fail("the router did not open its port within 20 s")
    yield f"tcp/127.0.0.1:{port}"
    process.terminate()
    process.wait(timeout=10)


def _port_open(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    except OSError:
        return False
    return True


def client(endpoint: str) -> BusSettings:
    return BusSettings(mode="client", connect=[endpoint])


@pytest.fixture
def caller(router) -> Iterator[tuple[Dispatcher, LivenessWatch]]:
    session = open_session(client(router))
    watch = LivenessWatch(session)
    dispatcher = Dispatcher(session, watch)
    yield dispatcher, watch
    dispatcher.close()
    watch.close()
    session.close()


@pytest.fixture
def echo_services(router, tmp_path) -> Iterator:
    """Starts echo service processes by instance name; each one's log of started ids."""
    processes: list[subprocess.Popen] = []

    def start(instance: str) -> tuple[subprocess.Popen, Path]:
        started = tmp_path / f"{instance}.started"
        started.touch()
        env = {
            **os.environ,
            "REBARTIE_INSTANCE": instance,
            "REBARTIE_BUS__MODE": "client",
            "REBARTIE_BUS__CONNECT": json.dumps([router]),
            "ECHO_STARTED": str(started),
        }
        processes.append(subprocess.Popen([sys.executable, str(ECHO)], env=env))
        return processes[-1], started

    yield start
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=10)


def ask_all(dispatcher: Dispatcher, count: int, sleep_s: float) -> list[dict]:
    """`count` requests sent at once, each answered: their decoded answers, in order."""

    def ask(number: int) -> dict:
        payload = json.dumps({"id": number, "sleep_s": sleep_s}).encode()
        return json.loads(dispatcher.request("echo", KEY, payload, timeout_s=30.0))

    with ThreadPoolExecutor(count) as pool:
        return list(pool.map(ask, range(count)))


def test_queries_spread_evenly_over_two_instances_by_outstanding_count(caller, echo_services):
    dispatcher, _ = caller
    echo_services("echo-a")
    echo_services("echo-b")
    assert wait_for(lambda: len(dispatcher.idle("echo", KEY)) == 2)
    start = time.monotonic()
    answers = ask_all(dispatcher, 8, sleep_s=0.4)
    elapsed = time.monotonic() - start
    assert [answer["id"] for answer in answers] == list(range(8))
    assert Counter(answer["instance"] for answer in answers) == {"echo-a": 4, "echo-b": 4}
    assert dispatcher.answered("echo") == {"echo-a": 4, "echo-b": 4}
    assert dispatcher.answered_shared("echo") == 0 and dispatcher.outstanding("echo") == {}
    assert elapsed < 8 * 0.4  # both worked at once: 4 rounds, not 8


def test_work_of_an_instance_killed_mid_batch_is_answered_by_the_other_once(caller, echo_services):
    dispatcher, _ = caller
    echo_services("echo-a")
    victim, victim_started = echo_services("echo-b")
    assert wait_for(lambda: len(dispatcher.idle("echo", KEY)) == 2)
    with ThreadPoolExecutor(1) as pool:
        batch = pool.submit(ask_all, dispatcher, 6, 0.6)
        assert wait_for(lambda: victim_started.read_text().strip() != "", 10.0)
        victim.kill()  # SIGKILL mid-query: no reply, no undeclaration
        answers = batch.result(timeout=30)
    assert [answer["id"] for answer in answers] == list(range(6))
    assert {answer["instance"] for answer in answers} == {"echo-a"}  # b never finished one
    assert sum(dispatcher.answered("echo").values()) == 6


def test_a_single_instance_is_asked_on_the_shared_key_as_before(caller, echo_services):
    dispatcher, watch = caller
    echo_services("echo-solo")
    assert wait_for(lambda: watch.instances("echo") == ["echo-solo"])
    assert dispatcher.idle("echo", KEY) == []
    answers = ask_all(dispatcher, 2, sleep_s=0.0)
    assert [answer["instance"] for answer in answers] == ["echo-solo", "echo-solo"]
    assert dispatcher.answered("echo") == {}  # none went to an instance key
    assert dispatcher.answered_shared("echo") == 2  # both counted on the shared key


def test_a_replica_without_an_instance_key_is_never_addressed_directly(
    router, caller, echo_services
):
    dispatcher, watch = caller
    echo_services("echo-new")
    older = open_session(client(router))  # a replica of a version before instance keys
    queryable = Queryable(older, KEY, lambda _: b'{"id": 0, "instance": "old"}', lambda e: b"")
    token = declare_alive(older, "echo", "echo-old")
    try:
        assert wait_for(lambda: len(watch.instances("echo")) == 2)
        assert dispatcher.idle("echo", KEY) == []  # only one serves an instance key
        answer = json.loads(dispatcher.request("echo", KEY, b'{"id": 0, "sleep_s": 0}', 10.0))
        assert answer["instance"] in ("echo-new", "old")
    finally:
        token.undeclare()
        queryable.close()
        older.close()


def test_a_query_nobody_serves_still_fails_within_its_timeout(caller):
    dispatcher, _ = caller
    with pytest.raises(BusError, match="no answer"):
        dispatcher.request("echo", "rebartie/echo/nobody", b"{}", timeout_s=0.5)
