"""Models as a choice: `GET /models` lists the sampler's taught models, a job's `model`
param reaches the sampler and names the model in the result."""

from __future__ import annotations

import json
import shutil

import pytest
from fastapi.testclient import TestClient

from rebartie.sequencer.in_process import InProcessServices
from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.shared.scan_io import write_scan


def client_over(settings, services) -> TestClient:
    app = create_app(settings, lambda s: Runtime(s, services, AlwaysReady(s.services)))
    return TestClient(app)


def test_models_lists_the_sampler_model_folder(settings, tmp_path):
    from rebartie.pose_sampler.checkpoint import committed_checkpoint

    models = tmp_path / "models"
    shutil.copytree(committed_checkpoint("node"), models / "site-a")
    (models / "notes").mkdir()  # not a checkpoint: left out
    with client_over(settings, InProcessServices(models_dir=str(models))) as client:
        response = client.get("/models")
    assert response.status_code == 200
    (listed,) = response.json()["models"]
    assert listed["name"] == "site-a" and listed["demonstrations"] == 10
    assert listed["taught"] is False  # the committed model keeps the bisector habit
    assert listed["tool"] == "bisector-gun"  # no tool named: the shipped gun


def test_models_name_the_tool_each_model_is_checked_with(settings, tmp_path):
    from rebartie.pose_sampler.checkpoint import committed_checkpoint
    from rebartie.shared.tool import BUILT_IN_TOOLS

    folder = tmp_path / "models" / "saddle-site"
    shutil.copytree(committed_checkpoint("node"), folder)
    document = json.loads((folder / "config.json").read_text())
    document["config"]["sampling"]["tool"] = BUILT_IN_TOOLS["saddle-gun"].to_dict()
    (folder / "config.json").write_text(json.dumps(document))
    services = InProcessServices(models_dir=str(folder.parent))
    with client_over(settings, services) as client:
        (listed,) = client.get("/models").json()["models"]
    assert listed["name"] == "saddle-site" and listed["tool"] == "saddle-gun"


def test_models_of_services_without_a_model_folder_is_empty(settings, scripted):
    with client_over(settings, scripted) as client:
        response = client.get("/models")
    assert response.status_code == 200 and response.json() == {"models": []}


def test_job_model_param_reaches_the_sampler_and_the_result(
    settings, scripted, scan_grid, tmp_path, until
):
    points, _ = scan_grid(rows=2, columns=2)
    scan = write_scan(tmp_path / "grid.npz", points).read_bytes()
    with client_over(settings, scripted) as client:
        form = {"params": json.dumps({"model": "site-a"})}
        job = client.post("/jobs", files={"scan": ("grid.npz", scan)}, data=form).json()
        body = until(
            lambda: (
                (b := client.get(f"/jobs/{job['id']}").json())["status"] != "queued"
                and b["status"] != "running"
                and b
            )
        )
        assert body["status"] == "succeeded" and body["params"]["model"] == "site-a"
        assert body["result"]["node_model"] == "site-a"
        assert scripted.requests["sampling"].checkpoint == "site-a"
        assert scripted.requests["predetect"].checkpoint is None  # pre-detection: its own
        for bad in ("../etc", "a/b", ""):
            form = {"params": json.dumps({"model": bad})}
            refused = client.post("/jobs", files={"scan": ("grid.npz", scan)}, data=form)
            assert refused.status_code == 422, bad


def test_unknown_model_fails_the_job_naming_the_models(tmp_path):
    from rebartie.sequencer.jobs import JobParams
    from rebartie.sequencer.pipeline import JobFailedError, ScanInput, plan_job
    from rebartie.shared.scene import generate_scene
    from rebartie.shared.scene.suites import suite_specs

    scene = generate_scene(suite_specs("test-1", 1)[0])
    services = InProcessServices(models_dir=str(tmp_path / "empty"))
    with pytest.raises(JobFailedError) as failure:
        plan_job("j1", ScanInput(scene.points, None, "s"), JobParams(model="tied"), services)
    error = failure.value.error
    assert error.code == "unknown_model" and error.stage == "sampling"
    assert "no model 'tied'" in error.message and "models: none" in error.message
