"""A service that answers garbage on the bus is refused by the codec, not trusted: the job
fails naming the service, the sequencer lives on. The real sequencer (uvicorn, real Zenoh)
talks to a rogue peer serving both keys with liveliness tokens and lying replies.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import uvicorn

from rebartie.sequencer.bus_services import PERCEPTION_KEY, SAMPLE_KEY
from rebartie.sequencer.client import SequencerClient
from rebartie.sequencer.main import create_app
from rebartie.sequencer.settings import SequencerSettings
from rebartie.shared.bus import BusSettings, Queryable, declare_alive, open_session
from rebartie.shared.codec import decode, encode
from rebartie.shared.scan_io import write_scan
from rebartie.shared.schemas import (
    ErrorReply,
    PerceptionReply,
    PerceptionRequest,
    Pose,
    SampledPose,
    SampleReply,
    SampleRequest,
)

pytestmark = pytest.mark.reliability

IDENTITY = Pose(position=(0.0, 0.0, 0.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0))


def _sample_reply(job_id: str, count: int) -> bytes:
    pose = SampledPose(pose=IDENTITY, samples=np.eye(4)[None], scores=np.ones(1), confidence=1)
    return encode(SampleReply(job_id=job_id, model="node", poses=[pose] * count))


LIES = {
    "random bytes": lambda job_id: np.random.default_rng(0).bytes(4096),
    "a truncated reply": lambda job_id: _sample_reply(job_id, 1)[:-9],
    "a reply of another kind": lambda job_id: _sample_reply(job_id, 1),  # for perception
    "a reply for another job": lambda job_id: encode(
        PerceptionReply(job_id="0" * 32, nodes=[], debug=None)
    ),
    "a bad magic number": lambda job_id: b"XXXX" + _sample_reply(job_id, 1)[4:],
}


class RogueHost:
    """Serves perception and the sampler with `lie(job_id)` for every query."""

    def __init__(self, endpoint: str, lie) -> None:
        self.session = open_session(BusSettings(connect=[endpoint]))
        self.closers = []
        for service, key in (("perception", PERCEPTION_KEY), ("pose_sampler", SAMPLE_KEY)):
            queryable = Queryable(self.session, key, self._answer(lie), self._error)
            self.closers += [queryable.close, declare_alive(self.session, service, "r").undeclare]

    @staticmethod
    def _answer(lie):
        def answer(payload: bytes) -> bytes:
            return lie(decode(payload, (PerceptionRequest, SampleRequest)).job_id)

        return answer

    @staticmethod
    def _error(error: Exception) -> bytes:
        return encode(ErrorReply(job_id="unknown", code="rogue", message=str(error), service="r"))

    def close(self) -> None:
        for close in reversed(self.closers):
            close()
        self.session.close()


@pytest.fixture
def sequencer(tmp_path, new_port):
    """The real sequencer app listening for peers; (client, bus endpoint)."""
    endpoint = f"tcp/127.0.0.1:{new_port()}"
    port = new_port()
    settings = SequencerSettings(
        bus=BusSettings(listen=[endpoint]),
        data_dir=tmp_path,
        port=port,
        record=False,
        rerun_connect=None,
        service_wait_s=5.0,
        predetect_timeout_s=5.0,
        perception_timeout_s=5.0,
        sampling_timeout_s=5.0,
    )
    server = uvicorn.Server(uvicorn.Config(create_app(settings), port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    client = SequencerClient(f"http://127.0.0.1:{port}")
    yield client, endpoint
    client.close()
    server.should_exit = True
    thread.join(15.0)


@pytest.mark.parametrize("lie", list(LIES))
def test_a_lying_service_fails_the_job_and_nothing_else(
    sequencer, lie, make_grid, tmp_path, record_property
):
    client, endpoint = sequencer
    rogue = RogueHost(endpoint, LIES[lie])
    try:
        _wait(lambda: client.ready()["ready"])
        scan = write_scan(tmp_path / "g.ply", make_grid(rows=1, columns=2, points=4000)[0])
        job_id = client.submit(scan, {"n_samples": 2})["id"]
        body = _wait(lambda: (job := client.job(job_id))["status"] == "failed" and job)
    finally:
        rogue.close()
    error = body["error"]
    stage_service = {"predetect": "pose_sampler", "perception": "perception"}
    assert body["status"] == "failed" and error["code"] == "bad_reply", error
    assert stage_service[error["stage"]] == error["service"] and error["message"], error
    assert client._send("GET", "/healthz").json() == {"status": "ok"}
    record_property("rogue_reply_refused", f"{lie}: {error['code']}: {error['message'][:120]}")


def _wait(condition, timeout_s: float = 30.0):
    """`condition()`'s first truthy value (errors count as not yet) within `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if value := condition():
                return value
        except Exception:  # not up yet
            pass
        time.sleep(0.1)
    raise AssertionError(f"not within {timeout_s:g} s")
