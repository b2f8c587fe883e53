"""`GET /bus`: the queries this sequencer sent each service instance. The shaping alone
(`bus_queries`), then the product's app (`Runtime.connect`, a real Zenoh session) with two
pose sampler instances served by `serve()` on the bus (conftest's `samplers`): the counts it
serves add up to the queries sent and match what each instance says it answered."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from fastapi.testclient import TestClient

from rebartie.sequencer.bus_queries import ServiceCounts, bus_queries
from rebartie.sequencer.bus_services import SAMPLE_KEY
from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.shared.bus import BusSettings
from rebartie.shared.schemas import SampleRequest


def test_each_instance_alive_or_counted_is_listed_with_its_counts():
    alive = {"pose_sampler": ["b", "a"], "perception": ["p"]}
    counts = {
        "pose_sampler": ServiceCounts(answered={"a": 3, "gone": 2}, outstanding={"b": 1}),
        "perception": ServiceCounts(answered_shared=4),
    }
    shaped = bus_queries(["perception", "pose_sampler", "extra"], alive, counts).model_dump()
    assert shaped["dispatched"] is True
    assert shaped["services"]["pose_sampler"] == {
        "instances": [
            {"instance": "a", "alive": True, "answered": 3, "outstanding": 0},
            {"instance": "b", "alive": True, "answered": 0, "outstanding": 1},
            {"instance": "gone", "alive": False, "answered": 2, "outstanding": 0},
        ],
        "answered_shared": 0,
    }
    assert shaped["services"]["perception"] == {
        "instances": [{"instance": "p", "alive": True, "answered": 0, "outstanding": 0}],
        "answered_shared": 4,
    }
    assert shaped["services"]["extra"] == {"instances": [], "answered_shared": 0}


def test_services_in_process_are_listed_undispatched(settings, scripted):
    ready = AlwaysReady(settings.services)
    app = create_app(settings, lambda s: Runtime(s, scripted, ready))
    with TestClient(app) as client:
        body = client.get("/bus").json()
    assert body["dispatched"] is False
    assert body["services"]["pose_sampler"]["instances"] == [
        {"instance": "in-process", "alive": True, "answered": 0, "outstanding": 0}
    ]


def sample_request(crops: int) -> SampleRequest:
    """`crops` clouds of 20 points around x = crop index (m)."""
    rng = np.random.default_rng(0)
    clouds = [rng.normal(scale=0.01, size=(20, 3)) + np.array([i, 0.0, 0.0]) for i in range(crops)]
    return SampleRequest(job_id="b" * 32, model="node", clouds=clouds, seed=0)


def test_the_counts_served_add_up_to_the_queries_each_sampler_answered(settings, samplers, until):
    endpoint, served = samplers
    app = create_app(settings.model_copy(update={"bus": BusSettings(listen=[endpoint])}))
    with TestClient(app) as client:
        services = client.app.state.runtime.services
        until(lambda: len(services.dispatcher.idle("pose_sampler", SAMPLE_KEY)) == 2)
        services.sample(sample_request(8))  # split in two: one query each
        with ThreadPoolExecutor(2) as pool:  # 4 more, one crop each
            list(pool.map(services.sample, [sample_request(1)] * 4))
        body = client.get("/bus").json()
    sampler = body["services"]["pose_sampler"]
    answered = {entry["instance"]: entry["answered"] for entry in sampler["instances"]}
    assert body["dispatched"] is True
    assert answered == {name: len(queries) for name, queries in served.items()}
    assert sum(answered.values()) == 6 and min(answered.values()) >= 1
    assert sampler["answered_shared"] == 0
    assert all(entry["alive"] and entry["outstanding"] == 0 for entry in sampler["instances"])
    assert body["services"]["perception"] == {"instances": [], "answered_shared": 0}


@pytest.mark.parametrize("samplers", [("sampler-solo",)], indirect=True)
def test_a_single_sampler_answers_on_the_shared_key_and_is_counted_there(settings, samplers, until):
    endpoint, served = samplers
    app = create_app(settings.model_copy(update={"bus": BusSettings(listen=[endpoint])}))
    with TestClient(app) as client:
        runtime = client.app.state.runtime
        until(lambda: runtime.readiness.instances("pose_sampler") == ["sampler-solo"])
        for _ in range(3):
            runtime.services.sample(sample_request(2))
        sampler = client.get("/bus").json()["services"]["pose_sampler"]
    assert served == {"sampler-solo": [2, 2, 2]}
    assert sampler == {
        "instances": [{"instance": "sampler-solo", "alive": True, "answered": 0, "outstanding": 0}],
        "answered_shared": 3,
    }
