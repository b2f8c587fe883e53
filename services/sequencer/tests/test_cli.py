"""The command-line side: settings from the environment and options, job params, output."""

from __future__ import annotations

import argparse
import json

import pytest

from rebartie.sequencer.cli import (
    describe_event,
    format_plan,
    job_params,
    register_sequencer,
    register_submit,
    settings_from,
)
from rebartie.shared.errors import RebartieError


def parse(register, argv):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    return parser.parse_args(argv)


def test_options_override_the_environment_which_overrides_the_defaults(monkeypatch, tmp_path):
    monkeypatch.setenv("REBARTIE_PORT", "9001")
    monkeypatch.setenv("REBARTIE_CONCURRENCY", "3")
    monkeypatch.setenv("REBARTIE_BUS__MODE", "client")
    monkeypatch.setenv("REBARTIE_BUS__CONNECT", '["tcp/10.0.0.2:7447"]')
    args = parse(register_sequencer, ["sequencer", "--port", "9002", "--data-dir", str(tmp_path)])
    settings = settings_from(args)
    assert (settings.port, settings.concurrency, settings.data_dir) == (9002, 3, tmp_path)
    assert settings.bus.mode == "client" and settings.bus.connect == ["tcp/10.0.0.2:7447"]
    args = parse(register_sequencer, ["sequencer", "--bus-listen", "tcp/127.0.0.1:7500"])
    assert settings_from(args).bus.listen == ["tcp/127.0.0.1:7500"]
    assert settings_from(args).bus.mode == "client"  # the rest of the bus settings stay


def test_job_params_merge_the_json_and_the_single_options():
    pose = '{"position": [1, 2, 3], "quat_xyzw": [0, 0, 0, 1]}'
    argv = ["submit", "s.ply", "--params", '{"seed": 1, "order": "paper"}', "--seed", "5"]
    args = parse(register_submit, [*argv, "--camera-to-robot", pose])
    assert job_params(args) == {
        "seed": 5,
        "order": "paper",
        "camera_to_robot": {"position": [1, 2, 3], "quat_xyzw": [0, 0, 0, 1]},
    }
    with pytest.raises(RebartieError, match="bad JSON"):
        job_params(parse(register_submit, ["submit", "s.ply", "--params", "{seed"]))


def test_submit_passes_the_scan_units_on():
    args = parse(register_submit, ["submit", "s.ply", "--units", "mm"])
    assert job_params(args) == {"units": "mm"}
    assert "units" not in job_params(parse(register_submit, ["submit", "s.ply"]))
    with pytest.raises(SystemExit):
        parse(register_submit, ["submit", "s.ply", "--units", "inch"])


def test_events_and_plans_read_as_one_line_each():
    assert describe_event({"kind": "stage", "stage": "perception", "state": "started"}) == (
        "perception: started"
    )
    flagged = [{"index": 2, "reasons": ["partial node (one arm hidden)"]}]
    review = {"kind": "review", "flagged": 1, "nodes": 4, "needs_review": flagged}
    assert describe_event(review) == (
        "review: 1 of 4 poses to check (node 2: partial node (one arm hidden))"
    )
    failed = {
        "kind": "status",
        "status": "failed",
        "error": {"code": "service_timeout", "message": "no answer"},
    }
    assert describe_event(failed) == "job failed: service_timeout: no answer"
    job = {"status": "failed", "error": {"stage": "sampling", "message": "no answer"}}
    assert format_plan(job) == "job failed in sampling: no answer"
    node = {
        "index": 0,
        "center": [0.1, 0.6, 0.2],
        "pose": {"position": [0.1, 0.6, 0.2], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]},
        "confidence": 0.5,
    }
    result = {"nodes": [node], "frame_id": "robot", "path_length_m": 0.0}
    plan = format_plan({"status": "succeeded", "result": result, "timings": {"stages_ms": {}}})
    assert "1 nodes in tying order, robot frame" in plan and "0.6000" in plan
    assert "0 of 1 poses need review" in plan  # a job from before the review: no flag
    assert json.dumps(node)  # the table reads the API's own JSON
    node.update(needs_review=True, review_reasons=["partial node (one arm hidden)"])
    plan = format_plan({"status": "succeeded", "result": result, "timings": {"stages_ms": {}}})
    assert "0.50  partial node (one arm hidden)" in plan and "1 of 1 poses need review" in plan


def test_submit_passes_the_bag_and_e57_picks_on_as_scan_options():
    argv = ["submit", "cell.mcap", "--topic", "/cam/points", "--message", "3"]
    assert job_params(parse(register_submit, argv)) == {
        "scan_options": {"topic": "/cam/points", "message": 3}
    }
    e57 = job_params(parse(register_submit, ["submit", "site.e57", "--scan", "1"]))
    assert e57 == {"scan_options": {"scan": 1}}
    assert "scan_options" not in job_params(parse(register_submit, ["submit", "s.ply"]))


def test_the_client_sends_a_depth_image_with_its_intrinsics_file(tmp_path):
    # a stand-in API inside this unit test of the client: it records the multipart fields
    import httpx

    from rebartie.sequencer.client import ApiError, SequencerClient

    sent = {}

    def answer(request: httpx.Request) -> httpx.Response:
        body = request.read()
        sent["fields"] = [
            name for name in (b"scan", b"intrinsics") if b'name="' + name + b'"' in body
        ]
        return httpx.Response(202, json={"id": "j1", "status": "queued"})

    depth, camera = tmp_path / "depth.png", tmp_path / "camera.yaml"
    depth.write_bytes(b"png"), camera.write_text("fx: 1")
    client = SequencerClient("http://api")
    client._http = httpx.Client(base_url="http://api", transport=httpx.MockTransport(answer))
    assert client.submit(depth, intrinsics=camera)["id"] == "j1"
    assert sent["fields"] == [b"scan", b"intrinsics"]
    with pytest.raises(ApiError, match="no such file"):
        client.submit(depth, intrinsics=tmp_path / "missing.yaml")
