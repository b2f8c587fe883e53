"""The real stack for the reliability tests: perception, pose sampler and sequencer as
separate processes (`rebartie perception`, `rebartie pose-sampler`, `rebartie sequencer`)
meeting on a real Zenoh bus on loopback, the job API under uvicorn, real files.

One stack serves the whole session (the sampler takes a while to load its model); a test
that kills a process restarts it, and `stack` hands every test a ready stack with every
process alive. Figures for `make reliability` go through `record_property` (junit XML).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from rebartie.sequencer.client import ApiError, SequencerClient
from rebartie.shared.scan_io import write_scan
from rebartie.shared.scene import SceneSpec, generate_scene

API_KEY = "reliability-key-0123456789abcdef"
MAX_UPLOAD_BYTES = 4 << 20
MAX_POINTS = 100_000
FINAL = ("succeeded", "failed", "cancelled")
# few samples keep a 4-node job at a few seconds on a busy 2-core CPU
FAST = {"n_samples": 2, "seed": 1}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_until(condition: Callable[[], object], timeout_s: float, what: str) -> object:
    """`condition()`'s first truthy value within `timeout_s`; AssertionError naming `what`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {timeout_s:g} s")


@dataclass
class StackProcess:
    """One process of the stack, restartable; its output goes to `log`."""

    name: str
    argv: list[str]
    env: dict[str, str]
    log: Path
    process: subprocess.Popen | None = None

    def start(self) -> None:
        with self.log.open("a") as log:
            env = {**os.environ, **self.env}
            self.process = subprocess.Popen(self.argv, env=env, stdout=log, stderr=log)

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill(self, number: int = signal.SIGKILL) -> int:
        """Send `number`; the exit code once it has gone."""
        self.process.send_signal(number)
        return self.process.wait(30)


class RealStack:
    """The three processes, the API's URL, a client with the API key, and the data dir."""

    api_key = API_KEY
    max_upload_bytes = MAX_UPLOAD_BYTES
    max_points = MAX_POINTS
    sampling_timeout_s = 90.0
    service_wait_s = 30.0

    def __init__(self, root: Path, **sequencer_env: str) -> None:
        self.root = root
        self.data_dir = root / "data"
        self.http_port = free_port()
        self.url = f"http://127.0.0.1:{self.http_port}"
        endpoint = json.dumps([f"tcp/127.0.0.1:{free_port()}"])
        base = [sys.executable, "-m", "rebartie.shared.cli"]
        sequencer_env = {
            "REBARTIE_BUS__LISTEN": endpoint,
            "REBARTIE_BUS__CONNECT": "[]",
            "REBARTIE_API_KEYS": json.dumps([API_KEY]),
            "REBARTIE_MAX_UPLOAD_BYTES": str(MAX_UPLOAD_BYTES),
            "REBARTIE_MAX_POINTS": str(MAX_POINTS),
            "REBARTIE_SAMPLING_TIMEOUT_S": str(self.sampling_timeout_s),
            "REBARTIE_SERVICE_WAIT_S": str(self.service_wait_s),
            **sequencer_env,
        }
        port_args = ["--port", str(self.http_port), "--data-dir", str(self.data_dir)]
        service_env = {"REBARTIE_BUS__CONNECT": endpoint}
        self.processes = {
            name: StackProcess(name, [*base, name], service_env, root / f"{name}.log")
            for name in ("perception", "pose-sampler")
        }
        self.processes["sequencer"] = StackProcess(
            "sequencer", [*base, "sequencer", *port_args], sequencer_env, root / "sequencer.log"
        )
        self.client = SequencerClient(self.url, timeout_s=30.0, api_key=API_KEY)

    def start(self, timeout_s: float = 240.0) -> RealStack:
        for process in self.processes.values():
            process.start()
        return self.wait_ready(timeout_s)

    def ready(self) -> bool:
        try:
            return self.client.ready()["ready"]
        except ApiError:
            return False

    def wait_ready(self, timeout_s: float = 240.0) -> RealStack:
        def up() -> bool:
            dead = [p.name for p in self.processes.values() if not p.alive]
            assert not dead, f"{dead} exited; see the logs in {self.root}"
            return self.ready()

        wait_until(up, timeout_s, "the stack ready")
        return self

    def restart(self, name: str) -> None:
        """Start `name` again (after a kill) and wait for readiness."""
        self.processes[name].start()
        if name == "sequencer":
            self.client.close()
            self.client = SequencerClient(self.url, timeout_s=30.0, api_key=API_KEY)
        self.wait_ready()

    def final(self, job_id: str, timeout_s: float = 180.0) -> dict:
        """The job once it has ended."""
        return wait_until(
            lambda: (job := self.client.job(job_id))["status"] in FINAL and job,
            timeout_s,
            f"job {job_id} final",
        )

    def submit(self, scan: Path, params: dict | None = None) -> dict:
        return self.client.submit(scan, FAST if params is None else params)

    def stop(self) -> None:
        self.client.close()
        for name in ("sequencer", "pose-sampler", "perception"):
            process = self.processes[name]
            if process.alive:
                process.kill(signal.SIGTERM)


@pytest.fixture
def new_port() -> Callable[[], int]:
    """A free loopback port each call."""
    return free_port


@pytest.fixture(scope="session")
def stack_factory() -> type[RealStack]:
    """`RealStack(root, **sequencer_env)` for a test that needs a stack of its own."""
    return RealStack


@pytest.fixture(scope="session")
def real_stack(tmp_path_factory):
    stack = RealStack(tmp_path_factory.mktemp("stack")).start()
    yield stack
    stack.stop()


@pytest.fixture
def stack(real_stack) -> RealStack:
    """The session's stack, every process alive and every service ready."""
    for name, process in real_stack.processes.items():
        if not process.alive:
            real_stack.restart(name)
    return real_stack.wait_ready()


def grid_points(rows: int = 2, columns: int = 2, seed: int = 0, points: int = 20_000):
    """A simulated scan of a rows x columns mesh: `points (N, 3)`, `colors (N, 3)`."""
    spec = SceneSpec(name="grid", seed=seed, rows=rows, columns=columns, target_points=points)
    scene = generate_scene(spec)
    return scene.points, scene.colors


@pytest.fixture(scope="session")
def make_grid() -> Callable[..., tuple]:
    """`grid_points` for the tests."""
    return grid_points


@pytest.fixture(scope="session")
def good_scan(tmp_path_factory) -> Path:
    """A 2 x 2 mesh (4 nodes) as a binary PLY."""
    points, colors = grid_points()
    return write_scan(tmp_path_factory.mktemp("scans") / "grid4.ply", points, colors)
