"""A job's Rerun recording: saved as `<id>.rrd`, recording id = job id, every stage's
entities on the `stage` and `wall` timelines, a blueprint; checked by reading the file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from rebartie.sequencer.jobs import JobParams
from rebartie.sequencer.pipeline import ScanInput, plan_job
from rebartie.sequencer.recording import STAGE_STEPS, JobRecording

JOB = "fedcba9876543210fedcba9876543210"


def _record(tmp_path: Path, scripted, scan_grid) -> tuple[Path, int]:
    points, _ = scan_grid(rows=2, columns=2)
    colors = np.random.default_rng(0).uniform(size=points.shape).astype(np.float32)
    path = tmp_path / "recordings" / f"{JOB}.rrd"
    recording = JobRecording(JOB, path)
    result, _ = plan_job(
        JOB, ScanInput(points, colors, "grid.ply"), JobParams(), scripted, recording
    )
    recording.text("result", "job succeeded")
    recording.close()
    return path, len(result.nodes)


def _entities(path: Path) -> dict[str, set[str]]:
    """Entity path -> timelines of the recording store of an `.rrd` file."""
    entities: dict[str, set[str]] = {}
    for chunk in RrdReader(str(path)).store().stream():
        entities.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
    return entities


def test_the_recording_holds_every_stage_on_the_stage_and_wall_timelines(
    tmp_path, scripted, scan_grid
):
    path, count = _record(tmp_path, scripted, scan_grid)
    reader = RrdReader(str(path))
    [entry] = reader.recordings()
    assert (entry.application_id, entry.recording_id) == ("rebartie", JOB)
    assert reader.blueprints(), "the file carries a default blueprint"
    entities = _entities(path)
    expected = {
        "/scan",
        "/predetect/candidates",
        "/predetect/t_prev",
        "/predetect/t_prev/gun",
        "/perception/clusters",
        "/perception/reference",
        "/perception/reference_cluster",
        "/perception/rebar",
        "/perception/filter",
        "/perception/node_clusters",
        "/perception/global_frame",
        "/nodes/centers",
        "/sequence/path",
        "/sequence/order",
        "/summary",
        "/log",
    }
    expected |= {f"/crops/{i}" for i in range(count)}
    expected |= {f"/sampling/{i}" for i in range(count)}
    expected |= {f"/poses/{i}" for i in range(count)} | {f"/poses/{i}/gun" for i in range(count)}
    missing = expected - entities.keys()
    assert not missing, f"entities missing from the recording: {sorted(missing)}"
    for entity in expected:
        assert {"stage", "wall"} <= entities[entity], entity
    assert count == 4


def test_the_stage_steps_follow_the_pipeline_order():
    order = ["scan", "predetect", "perception", "sampling", "result"]
    assert [STAGE_STEPS[name] for name in order] == sorted(STAGE_STEPS.values())


def test_the_rerun_cli_verifies_the_saved_file(tmp_path, scripted, scan_grid):
    path, _ = _record(tmp_path, scripted, scan_grid)
    rerun = Path(sys.executable).parent / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun command is not installed beside this Python")
    verified = subprocess.run(
        [str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert verified.returncode == 0, verified.stderr[-2000:]


def test_an_unusable_viewer_url_still_saves_the_file(tmp_path):
    path = tmp_path / f"{JOB}.rrd"
    recording = JobRecording(JOB, path, connect_url="not-a-viewer-url")
    recording.text("scan", "hello")
    recording.close()
    assert RrdReader(str(path)).recordings()[0].recording_id == JOB
