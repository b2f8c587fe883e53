"""A job's node crops split over idle pose samplers: two instances served by the product's
`serve()` on a real Zenoh bus (peers on loopback), each answering as the scripted sampler
of conftest.py (a pose at each crop's mean; conftest's `samplers`), so that a pose is
checked against its crop."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.sequencer.bus_services import (
    SAMPLE_KEY,
    BusServices,
    LivenessWatch,
    merge_replies,
    split_crops,
)
from rebartie.sequencer.pipeline import ServiceError
from rebartie.shared.bus import BusSettings, open_session
from rebartie.shared.schemas import SampleReply, SampleRequest


def crop_request(count: int, seed: int | None = 7) -> SampleRequest:
    """`count` crops of 50 points around x = crop index (m), with anchors, frames, flags."""
    rng = np.random.default_rng(0)
    clouds = [rng.normal(scale=0.01, size=(50, 3)) + np.array([i, 0.0, 0.0]) for i in range(count)]
    return SampleRequest(
        job_id="a" * 32,
        model="node",
        clouds=clouds,
        anchors=np.array([[i, 0.0, 0.0] for i in range(count)]),
        frames=np.repeat(np.eye(4)[None], count, axis=0),
        node_flags=[[f"flag-{i}"] for i in range(count)],
        seed=seed,
    )


def test_crops_split_into_near_equal_consecutive_parts_with_their_seeds():
    request = crop_request(5)
    parts = split_crops(request, 2)
    assert [len(part.clouds) for part in parts] == [2, 3]
    assert [part.seed for part in parts] == [7, 9]
    assert parts[1].node_flags == [["flag-2"], ["flag-3"], ["flag-4"]]
    np.testing.assert_array_equal(parts[1].anchors[:, 0], [2.0, 3.0, 4.0])
    assert split_crops(request, 1) == [request]
    assert len(split_crops(crop_request(1), 4)) == 1  # never an empty part
    assert [part.seed for part in split_crops(crop_request(4, seed=None), 2)] == [None, None]


def test_a_part_answered_with_too_few_poses_is_a_bad_reply(scripted):
    request = crop_request(4)
    parts = split_crops(request, 2)
    replies = [scripted.sample(part) for part in parts]
    replies[1].poses.pop()
    with pytest.raises(ServiceError) as caught:
        merge_replies(request, parts, replies)
    assert caught.value.code == "bad_reply"


def test_a_36_crop_batch_runs_as_two_halves_one_per_sampler(samplers, until):
    endpoint, served = samplers
    session = open_session(BusSettings(listen=[endpoint]))
    watch = LivenessWatch(session)
    services = BusServices(session, watch=watch)
    try:
        until(lambda: len(services.dispatcher.idle("pose_sampler", SAMPLE_KEY)) == 2)
        request = crop_request(36)
        reply = services.sample(request)
    finally:
        services.close()
        watch.close()
        session.close()
    assert served == {"sampler-a": [18], "sampler-b": [18]}
    assert isinstance(reply, SampleReply) and reply.job_id == request.job_id
    positions = np.array([pose.pose.position for pose in reply.poses])
    means = np.array([np.mean(cloud, axis=0) for cloud in request.clouds])
    np.testing.assert_allclose(positions, means, atol=1e-9)  # pose i is crop i's, in order
