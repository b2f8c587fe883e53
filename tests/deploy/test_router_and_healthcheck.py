"""The local router (deploy/local/zenohd/router.py) routes queries between Zenoh clients as
zenohd does, and the containers' healthcheck (deploy/healthcheck.py) tells a service on the
bus from one that is not. Real Zenoh, real processes, loopback only."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rebartie.shared.bus import BusSettings, Queryable, declare_alive, open_session, request

ROOT = Path(__file__).resolve().parents[2]
ROUTER = ROOT / "deploy" / "local" / "zenohd" / "router.py"
HEALTHCHECK = ROOT / "deploy" / "healthcheck.py"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def router(tmp_path_factory) -> Iterator[str]:
    """The local router, configured by deploy/zenoh/zenohd.json5 on a free port."""
    port = free_port()
    text = (ROOT / "deploy" / "zenoh" / "zenohd.json5").read_text()
    config = tmp_path_factory.mktemp("router") / "zenohd.json5"
    config.write_text(text.replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{port}"))
    process = subprocess.Popen([sys.executable, str(ROUTER), "-c", str(config)])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            time.sleep(0.1)
    else:
        process.kill()
        pytest.fail("the router did not open its port within 20 s")
    yield f"tcp/127.0.0.1:{port}"
    process.terminate()
    assert process.wait(timeout=10) == 0  # SIGTERM stops it cleanly


def client(endpoint: str) -> BusSettings:
    return BusSettings(mode="client", connect=[endpoint])


def test_two_clients_reach_each_other_only_through_the_router(router):
    server, caller = open_session(client(router)), open_session(client(router))
    queryable = Queryable(server, "rebartie/test/echo", lambda data: data[::-1], lambda e: b"")
    time.sleep(0.3)  # the declaration reaches the caller through the router
    assert request(caller, "rebartie/test/echo", b"abc", timeout_s=5) == b"cba"
    queryable.close()
    server.close()
    caller.close()


def test_each_query_is_computed_by_one_of_two_replicas(router):
    sessions = [open_session(client(router)) for _ in range(3)]
    handled: list[int] = []

    def replica(number: int):
        def handle(data: bytes) -> bytes:
            handled.append(number)
            return str(number).encode()

        return handle

    replicas = [
        Queryable(session, "rebartie/test/sample", replica(n), lambda e: b"")
        for n, session in enumerate(sessions[:2])
    ]
    time.sleep(0.3)
    answers = [request(sessions[2], "rebartie/test/sample", b"", timeout_s=5) for _ in range(10)]
    time.sleep(0.3)  # a second replica's late work would show up here
    for queryable in replicas:
        queryable.close()
    for session in sessions:
        session.close()
    assert len(handled) == 10 and {a.decode() for a in answers} <= {"0", "1"}


def run_healthcheck(router: str, *args: str) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "REBARTIE_BUS__MODE": "client",
        "REBARTIE_BUS__CONNECT": f'["{router}"]',
    }
    command = [sys.executable, str(HEALTHCHECK), *args]
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)


def test_the_healthcheck_finds_this_hosts_service_on_the_bus_and_no_other(router):
    session = open_session(client(router))
    token = declare_alive(session, "pose_sampler", f"{socket.gethostname()}-4242")
    other = declare_alive(session, "perception", "another-machine-7")
    healthy = run_healthcheck(router, "bus", "pose_sampler")
    elsewhere = run_healthcheck(router, "bus", "perception")
    token.undeclare()
    gone = run_healthcheck(router, "bus", "pose_sampler")
    other.undeclare()
    session.close()
    assert healthy.returncode == 0, healthy.stderr
    assert elsewhere.returncode == 1  # alive, but not in this container
    assert gone.returncode == 1 and "unhealthy" in gone.stdout


def test_the_healthcheck_is_unhealthy_without_a_router():
    done = run_healthcheck(f"tcp/127.0.0.1:{free_port()}", "bus", "perception")
    assert done.returncode == 1


def test_the_router_check_tells_whether_its_port_is_open(router):
    def check(port: int) -> int:
        command = [sys.executable, str(ROUTER), "--check", "--port", str(port)]
        return subprocess.run(command, capture_output=True, timeout=30).returncode

    assert check(int(router.rsplit(":", 1)[1])) == 0
    assert check(free_port()) == 1
