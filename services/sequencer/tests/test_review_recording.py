"""Review decisions in the job's Rerun recording: `PUT /jobs/{id}/decisions` rewrites the
job's `.rrd` with a review layer (red X for a skip, green ball for an approval, the notes
as a table), and a second save replaces it; read back with Rerun's own reader."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from rerun.chunk import RrdReader

from rebartie.sequencer.main import create_app
from rebartie.sequencer.review_recording import REVIEW_STEP
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.shared import se3
from rebartie.shared.scan_io import write_scan
from rebartie.shared.schemas import Pose

FLAGGED = 1  # the node whose pose is flagged, so that it can be approved


@pytest.fixture
def client(settings, scripted):
    sample = scripted.sample

    def flag(request):
        reply = sample(request)
        update = {"needs_review": True, "review_reasons": ["samples disagree"]}
        reply.poses[FLAGGED] = reply.poses[FLAGGED].model_copy(update=update)
        return reply

    scripted.sample = flag
    app = create_app(settings, lambda s: Runtime(s, scripted, AlwaysReady(s.services)))
    with TestClient(app) as test_client:
        yield test_client


def _finished_job(client, tmp_path, scan_grid, until, params: str = "{}") -> str:
    """The id of a succeeded 4-node job on a 2 x 2 grid scan."""
    scan = write_scan(tmp_path / "grid.ply", scan_grid(rows=2, columns=2)[0])
    files = {"scan": ("grid.ply", scan.read_bytes())}
    job_id = client.post("/jobs", files=files, data={"params": params}).json()["id"]
    until(lambda: client.get(f"/jobs/{job_id}").json()["status"] == "succeeded")
    return job_id


def _review_layer(path: Path) -> dict[str, dict]:
    """Entity -> its review-step rows (labels, text, positions) in the `.rrd` at `path`."""
    layer: dict[str, dict] = {}
    for chunk in RrdReader(str(path)).stream():
        if not chunk.entity_path.startswith("/review/decisions"):
            continue
        batch = chunk.to_record_batch()
        assert batch.column("stage").to_pylist() == [REVIEW_STEP] * batch.num_rows
        row = layer.setdefault(chunk.entity_path, {})
        for name in batch.column_names:
            if name.endswith((":labels", ":text", ":positions", ":strips")):
                row[name] = batch.column(name).to_pylist()
    return layer


def _recording(client, job_id: str, tmp_path) -> Path:
    """The job's recording as `GET /jobs/{id}/recording` serves it, saved to a file."""
    response = client.get(f"/jobs/{job_id}/recording")
    assert response.status_code == 200
    path = tmp_path / f"served-{job_id}.rrd"
    path.write_bytes(response.content)
    return path


def test_saved_decisions_appear_in_the_recording_and_a_new_save_replaces_them(
    client, tmp_path, scan_grid, until
):
    job_id = _finished_job(client, tmp_path, scan_grid, until)
    body = {"nodes": {"2": {"action": "skip", "note": "bar bent"}, "1": {"action": "approve"}}}
    assert client.put(f"/jobs/{job_id}/decisions", json=body).status_code == 200
    path = _recording(client, job_id, tmp_path)
    [entry] = RrdReader(str(path)).recordings()
    assert (entry.application_id, entry.recording_id) == ("rebartie", job_id)
    assert RrdReader(str(path)).blueprints(), "the rewritten file keeps a blueprint"
    layer = _review_layer(path)
    assert set(layer) == {"/review/decisions/1", "/review/decisions/2", "/review/decisions/notes"}
    assert layer["/review/decisions/2"]["LineStrips3D:labels"] == [["2 skipped: bar bent"]]
    assert layer["/review/decisions/1"]["Points3D:labels"] == [["1 approved"]]
    [[notes]] = layer["/review/decisions/notes"]["TextDocument:text"]
    assert "| 2 | skip | bar bent |" in notes and "| 1 | approve | - |" in notes
    kept = {chunk.entity_path for chunk in RrdReader(str(path)).stream()}
    assert {"/scan", "/poses/0", "/review/1", "/summary", "/log"} <= kept, "the job's layers stay"

    client.put(f"/jobs/{job_id}/decisions", json={"nodes": {"3": {"action": "skip"}}})
    layer = _review_layer(_recording(client, job_id, tmp_path))
    assert set(layer) == {"/review/decisions/3", "/review/decisions/notes"}
    assert layer["/review/decisions/3"]["LineStrips3D:labels"] == [["3 skipped"]]


def test_the_skip_cross_is_on_the_node_in_the_scan_frame_when_the_plan_is_in_the_robot_s(
    client, tmp_path, scan_grid, until
):
    camera_to_robot = se3.random_transform(np.random.default_rng(5))
    job_id = _finished_job(client, tmp_path, scan_grid, until, _params_with(camera_to_robot))
    client.put(f"/jobs/{job_id}/decisions", json={"nodes": {"0": {"action": "skip"}}})
    result = client.get(f"/jobs/{job_id}").json()["result"]
    assert result["frame_id"] == "robot"
    robot_center = np.array(result["nodes"][0]["center"])
    scan_center = se3.transform_points(se3.invert(camera_to_robot), robot_center[None])[0]
    layer = _review_layer(_recording(client, job_id, tmp_path))
    [strips] = layer["/review/decisions/0"]["LineStrips3D:strips"]
    midpoints = np.asarray(strips).mean(axis=1)  # (2 strips, 3): both diagonals meet there
    np.testing.assert_allclose(midpoints, [scan_center, scan_center], atol=1e-5)


def _params_with(camera_to_robot: np.ndarray) -> str:
    """The `params` form field with `camera_to_robot`."""
    return '{"camera_to_robot": ' + Pose.from_matrix(camera_to_robot).model_dump_json() + "}"


def test_the_rerun_cli_verifies_the_reviewed_file(client, tmp_path, scan_grid, until):
    job_id = _finished_job(client, tmp_path, scan_grid, until)
    client.put(f"/jobs/{job_id}/decisions", json={"nodes": {"0": {"action": "skip"}}})
    rerun = Path(sys.executable).parent / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun command is not installed beside this Python")
    path = _recording(client, job_id, tmp_path)
    verified = subprocess.run(
        [str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert verified.returncode == 0, verified.stderr[-2000:]
