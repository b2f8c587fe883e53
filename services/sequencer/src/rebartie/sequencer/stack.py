"""`rebartie serve`: the whole system on one machine, each service its own process.

The sequencer listens for Zenoh peers on a free loopback port and the services connect to
it (peer mode, no router, no multicast); every process reads the endpoint from its
environment (`REBARTIE_BUS__LISTEN` / `REBARTIE_BUS__CONNECT`, JSON lists). The stack is
up when `/readyz` says every service is; Ctrl-C or SIGTERM stops the sequencer first (its
running jobs go back to the queue), then the services; a process that dies stops the rest.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib.metadata import entry_points

import httpx

from rebartie.shared.errors import RebartieError

SERVICE_COMMANDS = ("perception", "pose-sampler")  # `rebartie <command>` of each service


class StackError(RebartieError):
    """The local stack could not start, or one of its processes died."""


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the stack: its `name`, command line and extra environment."""

    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def rebartie_command(*args: str) -> list[str]:
    """The command line of `rebartie ARGS...` with this Python."""
    return [sys.executable, "-m", "rebartie.shared.cli", *args]


def default_processes(sequencer_args: list[str], bus_port: int) -> list[ProcessSpec]:
    """The services, then the sequencer (last: it serves HTTP once the bus is set up)."""
    installed = {entry.name for entry in entry_points(group="rebartie.commands")}
    absent = [name for name in SERVICE_COMMANDS if name not in installed]
    if absent:
        raise StackError(
            f"the service commands {', '.join(absent)} are not installed "
            "(install the rebartie-perception and rebartie-pose-sampler packages)"
        )
    endpoint = json.dumps([f"tcp/127.0.0.1:{bus_port}"])
    services = [
        ProcessSpec(
            name, rebartie_command(name), {"REBARTIE_BUS__CONNECT": endpoint, **one_thread()}
        )
        for name in SERVICE_COMMANDS
    ]
    sequencer_env = {"REBARTIE_BUS__LISTEN": endpoint, "REBARTIE_BUS__CONNECT": "[]"}
    sequencer = ProcessSpec(
        "sequencer", rebartie_command("sequencer", *sequencer_args), sequencer_env
    )
    return [*services, sequencer]


SINGLE_THREADED = ("OMP_NUM_THREADS", "REBARTIE_TORCH_THREADS")


def one_thread() -> dict[str, str]:
    """One OpenMP and torch thread per service unless the caller set them: the processes
    of one machine share its cores, and threads waiting for busy ones made the pose
    sampler far slower (a 16-node batch: 1.6-1.7 s on one thread, 32-71 s with torch's
    default, on a loaded 2-core machine)."""
    return {name: os.environ.get(name, "1") for name in SINGLE_THREADED}


class LocalStack:
    """Starts, watches and stops the processes of `specs`; the API answers at `url`."""

    def __init__(self, specs: list[ProcessSpec], url: str, stop_timeout_s: float = 20.0) -> None:
        self.specs = specs
        self.url = url.rstrip("/")
        self.stop_timeout_s = stop_timeout_s
        self.processes: dict[str, subprocess.Popen] = {}
        self._stop = threading.Event()

    def start(self) -> None:
        """Start every process (each in its own process group, so that a Ctrl-C in the
        terminal reaches the stack, which stops them in order)."""
        for spec in self.specs:
            env = {**os.environ, **spec.env}
            self.processes[spec.name] = subprocess.Popen(spec.argv, env=env, start_new_session=True)

    def dead(self) -> list[tuple[str, int]]:
        """Processes that have exited, with their exit codes."""
        return [(n, p.returncode) for n, p in self.processes.items() if p.poll() is not None]

    def wait_ready(self, timeout_s: float, on_wait=None) -> dict:
        """Poll `/readyz` until every service is ready; StackError if a process dies or
        the time runs out. `on_wait(report)` is told what is still missing."""
        deadline = time.monotonic() + timeout_s
        report: dict = {}
        while time.monotonic() < deadline and not self._stop.is_set():
            self._check_alive()
            try:
                response = httpx.get(f"{self.url}/readyz", timeout=2.0)
                report = response.json()
                if response.status_code == 200:
                    return report
            except (httpx.HTTPError, ValueError):
                report = {"missing": ["sequencer"]}
            if on_wait is not None:
                on_wait(report)
            self._stop.wait(0.5)
        raise StackError(f"the stack was not ready within {timeout_s:g} s: {report}")

    def _check_alive(self) -> None:
        """StackError if any process has exited."""
        dead = self.dead()
        if dead:
            names = ", ".join(f"{name} (exit code {code})" for name, code in dead)
            raise StackError(f"stopped: {names}")

    def wait(self) -> None:
        """Block until `request_stop()` or until a process dies (StackError)."""
        while not self._stop.wait(0.5):
            self._check_alive()

    def request_stop(self) -> None:
        """Make `wait` return (from a signal handler)."""
        self._stop.set()

    def stop(self) -> dict[str, int]:
        """Stop the sequencer, then the services: SIGTERM, then SIGKILL after the timeout.
        The exit code of each process."""
        codes = {}
        for spec in reversed(self.specs):
            process = self.processes.get(spec.name)
            if process is None:
                continue
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
            try:
                codes[spec.name] = process.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                codes[spec.name] = process.wait()
        return codes


def run_stack(stack: LocalStack, ready_timeout_s: float, say=print) -> int:
    """Start the stack, report when it is ready, run until a signal, stop it; exit code."""
    previous = {
        sig: signal.signal(sig, lambda *_: stack.request_stop())
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    code = 0
    try:
        stack.start()
        say(f"rebartie serve: starting {', '.join(spec.name for spec in stack.specs)}")
        stack.wait_ready(ready_timeout_s)
        say(f"rebartie serve: ready at {stack.url} (API docs at {stack.url}/docs); Ctrl-C stops")
        stack.wait()
    except StackError as error:
        say(f"rebartie serve: {error}")
        code = 1
    finally:
        codes = stack.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    say("rebartie serve: stopped (" + ", ".join(f"{n} {c}" for n, c in codes.items()) + ")")
    return code
