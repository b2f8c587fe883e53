"""API keys on the job endpoints: open without keys, 401 with a message for a missing or
wrong key, keys from the environment or a file; the client and `rebartie submit` send them.
The services are the scripted ones of conftest.py; the API is real (TestClient or uvicorn).
"""

from __future__ import annotations

import threading

import pytest
import uvicorn
from fastapi.testclient import TestClient
from pydantic import ValidationError

from rebartie.sequencer.client import ApiError, SequencerClient
from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.sequencer.security import ApiKeyFileError, ApiKeys, read_key_file
from rebartie.sequencer.settings import SequencerSettings
from rebartie.shared.scan_io import write_scan

KEY = "site-7-tablet-0123456789abcdef"
OTHER_KEY = "crane-cab-fedcba9876543210"
UNKNOWN_ID = "0" * 32
JOB_CALLS = [
    ("GET", "/jobs"),
    ("POST", "/jobs"),
    ("GET", f"/jobs/{UNKNOWN_ID}"),
    ("GET", f"/jobs/{UNKNOWN_ID}/events"),
    ("GET", f"/jobs/{UNKNOWN_ID}/recording"),
    ("POST", f"/jobs/{UNKNOWN_ID}/cancel"),
]


@pytest.fixture
def app_with(settings, scripted):
    clients = []

    def make(**changes) -> TestClient:
        job_settings = _validated(settings, **changes)
        ready = AlwaysReady(job_settings.services)
        client = TestClient(create_app(job_settings, lambda s: Runtime(s, scripted, ready)))
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def scan_file(tmp_path, scan_grid):
    return write_scan(tmp_path / "grid.npz", scan_grid(rows=1, columns=2)[0])


def _validated(settings: SequencerSettings, **changes) -> SequencerSettings:
    """`settings` with `changes`, checked (model_copy would skip the checks)."""
    return SequencerSettings.model_validate({**settings.model_dump(), **changes})


def _bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.mark.parametrize(("method", "path"), JOB_CALLS)
@pytest.mark.parametrize(
    ("headers", "needle"),
    [
        ({}, "an API key is required"),
        (_bearer("not-the-key-0123456789"), "not valid"),
        ({"Authorization": f"Basic {KEY}"}, "an API key is required"),
    ],
)
def test_job_calls_without_a_valid_key_are_401_with_a_message(
    app_with, method, path, headers, needle
):
    client = app_with(api_keys=(KEY,))
    response = client.request(method, path, headers=headers)
    assert response.status_code == 401, response.text  # before any 404: ids are not probed
    assert needle in response.json()["detail"]
    assert response.headers["www-authenticate"] == "Bearer"


def test_any_configured_key_opens_the_job_calls(app_with, scan_file, until):
    client = app_with(api_keys=(KEY, OTHER_KEY))
    for key in (KEY, OTHER_KEY):
        with scan_file.open("rb") as scan:
            response = client.post("/jobs", files={"scan": scan}, headers=_bearer(key))
        assert response.status_code == 202
    assert client.get("/jobs", headers=_bearer(OTHER_KEY)).json()["count"] == 2


def test_health_readiness_and_the_openapi_document_stay_open(app_with):
    client = app_with(api_keys=(KEY,))
    assert client.get("/healthz").status_code == 200
    assert client.get("/readyz").status_code == 200
    document = client.get("/openapi.json").json()
    assert document["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert "security" in document["paths"]["/jobs"]["post"]
    assert "security" not in document["paths"]["/healthz"]["get"]


def test_without_keys_the_api_is_open(app_with):
    assert not ApiKeys().required
    assert app_with().get("/jobs").status_code == 200


def test_keys_come_from_the_environment_and_a_file(monkeypatch, tmp_path):
    key_file = tmp_path / "api-keys"
    key_file.write_text(f"# one key a line\n\n{OTHER_KEY}\n")
    monkeypatch.setenv("REBARTIE_API_KEYS", f'["{KEY}"]')
    monkeypatch.setenv("REBARTIE_API_KEYS_FILE", str(key_file))
    keys = ApiKeys.from_settings(SequencerSettings())
    assert keys.required and keys.accepts(KEY) and keys.accepts(OTHER_KEY)
    assert not keys.accepts(KEY[:-1]) and not keys.accepts(None) and not keys.accepts("")
    assert KEY not in repr(SequencerSettings())  # secrets stay out of logs


def test_short_or_spaced_keys_are_refused_naming_where(tmp_path):
    with pytest.raises(ValidationError, match=r"api_keys\[1\]: an API key needs at least 16"):
        SequencerSettings(api_keys=(KEY, "short"))
    key_file = tmp_path / "keys"
    key_file.write_text(f"{KEY}\nhas white space in it\n")
    with pytest.raises(ApiKeyFileError, match="keys: key 2: an API key must not contain white"):
        read_key_file(key_file)
    with pytest.raises(ApiKeyFileError, match="cannot read the API key file"):
        read_key_file(tmp_path / "absent")


@pytest.fixture
def served(settings, scripted, new_port, until):
    """The API with a key, under uvicorn on a loopback port; its URL."""
    port = new_port()
    job_settings = _validated(settings, api_keys=(KEY,), port=port)
    app = create_app(job_settings, lambda s: Runtime(s, scripted, AlwaysReady(s.services)))
    server = uvicorn.Server(uvicorn.Config(app, port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    until(lambda: server.started)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(15.0)


def test_the_client_and_submit_send_the_key(served, scan_file, capsys, monkeypatch):
    from rebartie.sequencer.__main__ import main

    with pytest.raises(ApiError, match="401 an API key is required"):
        SequencerClient(served).submit(scan_file)
    job = SequencerClient(served, api_key=KEY).submit(scan_file)
    assert job["status"] == "queued"
    assert main(["submit", str(scan_file), "--url", served]) == 2
    assert "401" in capsys.readouterr().err
    monkeypatch.setenv("REBARTIE_API_KEY", KEY)
    assert main(["submit", str(scan_file), "--url", served, "--wait"]) == 0
    assert "job succeeded" in capsys.readouterr().out
