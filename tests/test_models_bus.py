"""The sampler's model listing on a real Zenoh bus (peers on loopback): `serve()` with the
models key beside the sample key, asked by the sequencer's `BusServices.models`."""

from __future__ import annotations

import shutil
import socket
import threading

from rebartie.pose_sampler.checkpoint import committed_checkpoint
from rebartie.pose_sampler.node import KEY, MODELS_KEY, SERVICE, SampleService
from rebartie.sequencer.bus_services import BusServices, StageTimeouts
from rebartie.sequencer.pipeline import ServiceError
from rebartie.shared.bus import BusSettings, alive_services, open_session
from rebartie.shared.service import ServiceSettings, serve


def free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def test_models_are_listed_over_the_bus(tmp_path):
    shutil.copytree(committed_checkpoint("node"), tmp_path / "crew-b")
    service = SampleService(models_dir=tmp_path)
    endpoint, stop = free_endpoint(), threading.Event()
    settings = ServiceSettings(bus=BusSettings(listen=[endpoint]), instance="models-test")
    thread = threading.Thread(
        target=serve,
        args=(settings, SERVICE, KEY, service.answer),
        kwargs={"stop": stop, "extra": {MODELS_KEY: service.answer_models}},
        daemon=True,
    )
    thread.start()
    client = open_session(BusSettings(connect=[endpoint]))
    try:
        for _ in range(40):
            if SERVICE in alive_services(client, timeout_s=0.5):
                break
        services = BusServices(client, StageTimeouts(alive_wait_s=30.0))
        for attempt in range(3):  # the queryable may lag its token on a loaded machine
            try:
                reply = services.models()
                break
            except ServiceError:
                if attempt == 2:
                    raise
        assert [(m.name, m.demonstrations, m.taught) for m in reply.models] == [
            ("crew-b", 10, False)
        ]
    finally:
        client.close()
        stop.set()
        thread.join(timeout=10)
