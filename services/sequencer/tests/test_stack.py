"""`rebartie serve`'s process supervision: the processes it starts and how they meet on
the bus, readiness, a dying process, and a clean stop of a real sequencer process."""

from __future__ import annotations

import json
import sys
from types import SimpleNamespace

import pytest

from rebartie.sequencer import stack
from rebartie.sequencer.client import ApiError, SequencerClient
from rebartie.sequencer.stack import LocalStack, ProcessSpec, StackError, default_processes
from rebartie.shared.bus import BusSettings, declare_alive, open_session


def test_serve_refuses_to_start_without_the_service_commands(monkeypatch):
    monkeypatch.setattr(stack, "entry_points", lambda group: [SimpleNamespace(name="generate")])
    with pytest.raises(StackError, match="perception, pose-sampler"):
        default_processes([], 7447)


@pytest.mark.parametrize(("given", "expected"), [(None, "1"), ("2", "2")])
def test_the_services_run_one_thread_unless_the_caller_says(monkeypatch, given, expected):
    installed = [SimpleNamespace(name=n) for n in ("perception", "pose-sampler", "sequencer")]
    monkeypatch.setattr(stack, "entry_points", lambda group: installed)
    for name in ("OMP_NUM_THREADS", "REBARTIE_TORCH_THREADS"):
        if given is None:
            monkeypatch.delenv(name, raising=False)
        else:
            monkeypatch.setenv(name, given)
    for spec in default_processes([], 7447)[:2]:
        assert spec.env["OMP_NUM_THREADS"] == expected
        assert spec.env["REBARTIE_TORCH_THREADS"] == expected


def test_the_services_dial_the_sequencers_loopback_endpoint(monkeypatch):
    installed = [SimpleNamespace(name=n) for n in ("perception", "pose-sampler", "sequencer")]
    monkeypatch.setattr(stack, "entry_points", lambda group: installed)
    specs = default_processes(["--port", "8123"], 7447)
    assert [spec.name for spec in specs] == ["perception", "pose-sampler", "sequencer"]
    endpoint = ["tcp/127.0.0.1:7447"]
    for spec in specs[:2]:
        assert json.loads(spec.env["REBARTIE_BUS__CONNECT"]) == endpoint
        assert spec.argv[-1] == spec.name
    sequencer = specs[-1]
    assert json.loads(sequencer.env["REBARTIE_BUS__LISTEN"]) == endpoint
    assert sequencer.argv[-3:] == ["sequencer", "--port", "8123"]


def test_a_process_that_dies_stops_the_stack_with_its_exit_code(new_port):
    dying = ProcessSpec("broken", [sys.executable, "-c", "import sys; sys.exit(3)"])
    local = LocalStack([dying], f"http://127.0.0.1:{new_port()}", stop_timeout_s=5.0)
    local.start()
    try:
        with pytest.raises(StackError, match=r"broken \(exit code 3\)"):
            local.wait_ready(timeout_s=10.0)
    finally:
        assert local.stop() == {"broken": 3}


def test_a_stack_with_a_sequencer_process_gets_ready_and_stops_cleanly(new_port, tmp_path):
    endpoint = f"tcp/127.0.0.1:{new_port()}"
    services = open_session(BusSettings(listen=[endpoint]))
    tokens = [declare_alive(services, name, "0") for name in ("perception", "pose_sampler")]
    http_port = new_port()
    argv = [sys.executable, "-m", "rebartie.sequencer", "sequencer", "--port", str(http_port)]
    argv += ["--data-dir", str(tmp_path), "--bus-connect", endpoint]
    local = LocalStack([ProcessSpec("sequencer", argv)], f"http://127.0.0.1:{http_port}")
    local.start()
    try:
        report = local.wait_ready(timeout_s=30.0)
        assert report["ready"] and set(report["services"]) == {"perception", "pose_sampler"}
        with pytest.raises(ApiError, match="404"):
            SequencerClient(local.url).job("0" * 32)
    finally:
        codes = local.stop()
        for token in tokens:
            token.undeclare()
        services.close()
    assert codes["sequencer"] in (0, -15)  # uvicorn re-raises SIGTERM after shutting down
    assert (tmp_path / "jobs.sqlite3").exists()
