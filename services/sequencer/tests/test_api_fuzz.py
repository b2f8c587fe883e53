"""The job API fuzzed from its own OpenAPI document (schemathesis, seeded): whatever the
requests, no server error, and every answer is one the document promises.

The API runs under uvicorn on a loopback port, with an API key and the scripted services of
conftest.py; the fuzzer sends the key, so it reaches past the 401 into every endpoint.
"""

from __future__ import annotations

import threading

import pytest
import schemathesis
import uvicorn
from hypothesis import HealthCheck, settings

from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.sequencer.settings import SequencerSettings

KEY = "fuzzing-key-0123456789abcdef"
CHECKS = [
    schemathesis.checks.not_a_server_error,
    schemathesis.checks.status_code_conformance,
    schemathesis.checks.content_type_conformance,
    schemathesis.checks.response_schema_conformance,
]


@pytest.fixture
def api_url(tmp_path, scripted, port, until):
    """The API under uvicorn with a key (fast SSE polls, no recordings); its URL."""
    job_settings = SequencerSettings(
        data_dir=tmp_path,
        port=port,
        api_keys=(KEY,),
        record=False,
        rerun_connect=None,
        sse_poll_s=0.01,
        queue_size=8,
    )
    app = create_app(job_settings, lambda s: Runtime(s, scripted, AlwaysReady(s.services)))
    server = uvicorn.Server(uvicorn.Config(app, port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    until(lambda: server.started)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(15.0)


def _document() -> dict:
    """The OpenAPI document of the app with a key (building it starts nothing)."""
    return create_app(SequencerSettings(api_keys=(KEY,), rerun_connect=None)).openapi()


schema = schemathesis.openapi.from_dict(_document())


@schema.parametrize()
@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
def test_fuzzed_requests_never_get_a_server_error(case, api_url):
    case.call_and_validate(
        base_url=api_url, headers={"Authorization": f"Bearer {KEY}"}, checks=CHECKS, timeout=10
    )
