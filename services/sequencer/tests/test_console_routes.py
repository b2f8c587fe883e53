"""The console's routes through FastAPI's TestClient: the page and its files open (no
secret in them), the web viewer's files from the installed rerun-sdk, and the live
recording stream, which needs a key like every job call."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr

from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.shared.scan_io import write_scan

API_KEY = "console-routes-key-0123456789"
BEARER = {"Authorization": f"Bearer {API_KEY}"}


@pytest.fixture
def client(settings, scripted):
    keyed = settings.model_copy(update={"api_keys": (SecretStr(API_KEY),)})
    app = create_app(keyed, lambda s: Runtime(s, scripted, AlwaysReady(s.services)))
    with TestClient(app) as client:
        yield client


def test_the_page_and_its_files_are_served_without_a_key_and_hold_none(client):
    page = client.get("/")
    assert page.status_code == 200 and 'src="/console/app.js"' in page.text
    assert "default-src 'self'" in page.headers["content-security-policy"]
    for name in ("app.js", "api.js", "jobs.js", "job.js", "viewer.html", "console.css"):
        served = client.get(f"/console/{name}")
        assert served.status_code == 200, name
        assert API_KEY not in served.text
    assert client.get("/jobs").status_code == 401  # the API behind it still asks


def test_the_web_viewer_comes_from_the_installed_rerun_sdk(client):
    script = client.get("/console/viewer/re_viewer.js")
    assert script.status_code == 200 and "class WebHandle" in script.text
    wasm = client.get("/console/viewer/re_viewer_bg.wasm", headers={"Accept-Encoding": "gzip"})
    assert wasm.headers["content-type"] == "application/wasm"
    assert wasm.content[:4] == b"\0asm"  # decoded from gzip by the client, as a browser does
    assert client.get("/console/viewer/index.html").status_code == 404


def test_the_live_recording_of_a_finished_job_is_its_whole_file(client, tmp_path, scan_grid, until):
    scan = write_scan(tmp_path / "grid.ply", scan_grid(rows=2, columns=2)[0])
    files = {"scan": ("grid.ply", scan.read_bytes())}
    job_id = client.post("/jobs", files=files, headers=BEARER).json()["id"]
    until(lambda: client.get(f"/jobs/{job_id}", headers=BEARER).json()["status"] == "succeeded")
    whole = client.get(f"/jobs/{job_id}/recording", headers=BEARER).content
    live = client.get(f"/jobs/{job_id}/recording/live", headers=BEARER)
    assert live.status_code == 200 and live.content == whole and whole[:4] == b"RRF2"
    assert client.get(f"/jobs/{job_id}/recording/live").status_code == 401
    missing = client.get(f"/jobs/{'0' * 32}/recording/live", headers=BEARER)
    assert missing.status_code == 404
