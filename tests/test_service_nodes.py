"""The perception service as a real bus service: real Zenoh on loopback, real perception."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from rebartie.perception import node as perception_node
from rebartie.shared.bus import BusError, BusSettings, alive_services, open_session, request
from rebartie.shared.codec import decode, encode
from rebartie.shared.metrics import match_nodes
from rebartie.shared.scene import generate_scene, suite_specs
from rebartie.shared.schemas import ErrorReply, PerceptionReply, PerceptionRequest
from rebartie.shared.service import ServiceSettings, serve


def free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


@pytest.fixture(scope="module")
def perception_service():
    """The perception service serving on a free port, and a client session dialling it."""
    endpoint = free_endpoint()
    stop = threading.Event()
    settings = ServiceSettings(bus=BusSettings(listen=[endpoint]), instance="test")
    thread = threading.Thread(
        target=serve,
        args=(settings, perception_node.SERVICE, perception_node.KEY, perception_node.answer),
        kwargs={"stop": stop},
        daemon=True,
    )
    thread.start()
    client = open_session(BusSettings(connect=[endpoint]))
    yield client
    client.close()
    stop.set()
    thread.join(timeout=10)


def ask(client, payload: bytes) -> bytes:
    """Query perception, retrying briefly while the service comes up."""
    for _ in range(40):
        if "perception" in alive_services(client, timeout_s=0.5):
            break
    return request(client, perception_node.KEY, payload, timeout_s=60.0)


def test_perception_answers_the_ordered_nodes_of_a_scene(perception_service):
    scene = generate_scene(suite_specs("test-1", count=1)[0])
    message = PerceptionRequest(job_id="job-1", points=scene.points)
    reply = decode(ask(perception_service, encode(message)), PerceptionReply)
    truth = np.array([n.center for n in scene.nodes])
    found = np.array([n.center for n in reply.nodes])
    match = match_nodes(truth, found)
    assert reply.job_id == "job-1"
    assert match.recall == 1.0 and match.precision == 1.0
    assert match.order_exact
    assert reply.debug is not None and len(reply.debug.rebar_mask) == len(scene.points)


def test_a_garbage_payload_gets_an_error_reply_not_silence(perception_service):
    with pytest.raises(BusError) as failure:
        ask(perception_service, b"not a rebartie message")
    error = decode(failure.value.payload, ErrorReply)
    assert error.code == "bad_request" and error.service == "perception"


def test_bad_parameters_are_refused_with_the_job_id(perception_service):
    scene = generate_scene(suite_specs("test-1", count=1)[0])
    message = PerceptionRequest(job_id="job-2", points=scene.points, params={"no_such": 1})
    with pytest.raises(BusError) as failure:
        ask(perception_service, encode(message))
    error = decode(failure.value.payload, ErrorReply)
    assert (error.code, error.job_id) == ("bad_params", "job-2")
    assert "no_such" in error.message
