"""Fixtures of the sequencer's tests: a synthetic scan and scripted services.

`ScriptedServices` stands in for perception and the pose sampler in these tests only (the
product always uses the real ones): it answers from the request itself, so a test can check
the wiring (node i's pose comes from crop i) rather than canned numbers. Each stage can be
told to fail with a `ServiceError` or to take some time.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from rebartie.sequencer.bus_services import SAMPLE_KEY
from rebartie.sequencer.pipeline import ServiceError
from rebartie.sequencer.settings import SequencerSettings
from rebartie.shared.bus import BusSettings
from rebartie.shared.codec import decode, encode
from rebartie.shared.schemas import (
    DebugLayers,
    PerceivedNode,
    PerceptionReply,
    PerceptionRequest,
    Pose,
    SampledPose,
    SampleReply,
    SampleRequest,
)
from rebartie.shared.se3 import make_transform, random_rotation
from rebartie.shared.service import ServiceSettings, serve

GRID_SPACING_M = 0.2
CROP_RADIUS_M = 0.06


def grid_scan(rows: int = 2, columns: int = 2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A fake scan: `points (N, 3)` in balls around a vertical grid of node centers
    `(rows * columns, 3)` (x right, z up, y = 1 m in front of the camera)."""
    rng = np.random.default_rng(seed)
    x, z = np.meshgrid(np.arange(columns) * GRID_SPACING_M, np.arange(rows) * GRID_SPACING_M)
    centers = np.stack([x.ravel(), np.ones(x.size), z.ravel()], axis=1)
    offsets = rng.normal(scale=0.02, size=(len(centers), 200, 3))
    return (centers[:, None] + offsets).reshape(-1, 3), centers


class ScriptedServices:
    """`PipelineServices` for tests: perception crops the points around a grid of centers
    found by rounding, the sampler puts a pose at each crop's mean (rotation from the seed).

    `fail[stage]` a ServiceError to raise; `delay_s[stage]` seconds to wait first;
    `calls` the stages called, in order.
    """

    def __init__(self) -> None:
        self.fail: dict[str, ServiceError] = {}
        self.delay_s: dict[str, float] = {}
        self.calls: list[str] = []
        self.requests: dict[str, object] = {}
        self.entered = threading.Event()  # set when any stage starts

    def _enter(self, stage: str, request) -> None:
        self.calls.append(stage)
        self.requests[stage] = request
        self.entered.set()
        time.sleep(self.delay_s.get(stage, 0.0))
        if stage in self.fail:
            raise self.fail[stage]

    def predetect(self, request: SampleRequest) -> SampleReply:
        self._enter("predetect", request)
        return self._poses(request, [request.clouds[0][:200]])

    def sample(self, request: SampleRequest) -> SampleReply:
        self._enter("sampling", request)
        return self._poses(request, request.clouds)

    def perceive(self, request: PerceptionRequest) -> PerceptionReply:
        self._enter("perception", request)
        points = np.asarray(request.points)
        cells = np.round(points / GRID_SPACING_M).astype(int)
        keys, labels = np.unique(cells, axis=0, return_inverse=True)
        nodes = []
        for index, key in enumerate(keys):
            center = key * GRID_SPACING_M
            crop = points[np.linalg.norm(points - center, axis=1) < CROP_RADIUS_M]
            nodes.append(
                PerceivedNode(
                    index=index,
                    center=tuple(center.tolist()),
                    frame=Pose(position=tuple(center.tolist()), quat_xyzw=(0.0, 0.0, 0.0, 1.0)),
                    crop=crop,
                )
            )
        debug = DebugLayers(
            points=points,
            cluster_labels=np.zeros(len(points), np.int32),
            rebar_mask=np.ones(len(points), bool),
            filter_mask=labels % 2 == 0,
            node_labels=labels.astype(np.int32),
            global_frame=Pose(position=(0.0, 0.0, 0.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0)),
        )
        return PerceptionReply(
            job_id=request.job_id, nodes=nodes, debug=debug, timings_ms={"clusters": 1.5}
        )

    @staticmethod
    def _poses(request: SampleRequest, clouds: list[np.ndarray]) -> SampleReply:
        rng = np.random.default_rng(request.seed)
        poses = []
        for cloud in clouds:
            pose = make_transform(random_rotation(rng), np.mean(cloud, axis=0))
            samples = np.repeat(pose[None], 4, axis=0)
            poses.append(
                SampledPose(
                    pose=Pose.from_matrix(pose),
                    samples=samples,
                    scores=np.arange(4.0),
                    confidence=0.75,
                    clearance_m=0.02,
                )
            )
        return SampleReply(
            job_id=request.job_id, model=request.model, poses=poses, timings_ms={"langevin": 2.0}
        )


@pytest.fixture
def scripted() -> ScriptedServices:
    return ScriptedServices()


@pytest.fixture
def scan_grid() -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    return grid_scan


@pytest.fixture
def settings(tmp_path) -> SequencerSettings:
    """Settings on a temporary data dir, with no live viewer."""
    return SequencerSettings(data_dir=tmp_path, rerun_connect=None, sse_poll_s=0.05)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def new_port() -> Callable[[], int]:
    """Gives a free loopback port each call."""
    return free_port


def wait_until(condition: Callable[[], object], timeout_s: float = 10.0) -> object:
    """`condition()`'s first truthy value within `timeout_s`; AssertionError otherwise."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"condition not met within {timeout_s} s")


@pytest.fixture
def until() -> Callable[..., object]:
    return wait_until


@pytest.fixture
def samplers(request, port, scripted):
    """Pose sampler instances (`serve()` in threads) dialling a caller's endpoint: the
    endpoint, and the crop count of each query each instance answered. Two, `sampler-a` and
    `sampler-b`, unless parametrized indirectly with the instance names."""
    endpoint = f"tcp/127.0.0.1:{port}"
    names = getattr(request, "param", ("sampler-a", "sampler-b"))
    served: dict[str, list[int]] = {name: [] for name in names}
    stops, threads = [], []
    for instance, counts in served.items():

        def answer(payload: bytes, counts=counts) -> bytes:
            request = decode(payload, SampleRequest)
            counts.append(len(request.clouds))
            return encode(scripted.sample(request))

        settings = ServiceSettings(bus=BusSettings(connect=[endpoint]), instance=instance)
        stops.append(threading.Event())
        thread = threading.Thread(
            target=serve, args=(settings, "pose_sampler", SAMPLE_KEY, answer, stops[-1])
        )
        thread.start()
        threads.append(thread)
    yield endpoint, served
    for stop in stops:
        stop.set()
    for thread in threads:
        thread.join(10)
