"""The pose sampler's bus handler: every request's torch work runs on one thread."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from rebartie.pose_sampler.node import SampleService
from rebartie.pose_sampler.sampler import PoseEstimate
from rebartie.shared.schemas import SampleRequest
from rebartie.shared.tool import BUILT_IN_TOOLS, DEFAULT_TOOL


class ThreadRecordingSampler:
    """Stands in for a PoseSampler: an identity pose per cloud, and the threads it ran on."""

    tool = BUILT_IN_TOOLS[DEFAULT_TOOL]

    def __init__(self) -> None:
        self.threads: list[str] = []
        self.review: dict = {}

    def sample(self, clouds, n_samples=None, seed=0, scenes=None, anchors=None, **review):
        self.threads.append(threading.current_thread().name)
        self.review = review
        pose = np.eye(4)
        reasons = ("partial node (one arm hidden)",)
        checks = (*reasons, "noisy crop")  # the review's own; the confidence trusted one
        return [PoseEstimate(pose, pose[None], np.ones(1), 1.0, 0.05, False,
                             review_reasons=reasons, checks=checks)
                for _ in clouds]  # fmt: skip


def test_requests_from_several_bus_threads_sample_on_one_torch_thread():
    service = SampleService()
    fake = ThreadRecordingSampler()
    service._samplers["node"] = fake
    request = SampleRequest(job_id="j", model="node", clouds=[np.zeros((3, 3))])
    with ThreadPoolExecutor(4, thread_name_prefix="bus") as bus:
        replies = list(bus.map(lambda _: service.respond(request), range(8)))
    assert all(len(reply.poses) == 1 for reply in replies)
    assert len(fake.threads) == 8 and len(set(fake.threads)) == 1
    assert fake.threads[0].startswith("torch")


def test_node_frames_and_flags_reach_the_sampler_and_the_review_comes_back():
    service = SampleService()
    fake = ThreadRecordingSampler()
    service._samplers["node"] = fake
    request = SampleRequest(
        job_id="j", model="node", clouds=[np.zeros((3, 3))], frames=np.eye(4)[None],
        node_flags=[["partial"]],
    )  # fmt: skip
    pose = service.respond(request).poses[0]
    np.testing.assert_array_equal(fake.review["frames"], np.eye(4)[None])
    assert fake.review["node_flags"] == [["partial"]]
    assert pose.needs_review and pose.review_reasons == ["partial node (one arm hidden)"]
    assert pose.checks == ["partial node (one arm hidden)", "noisy crop"]
