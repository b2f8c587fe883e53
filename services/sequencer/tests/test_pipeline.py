"""The orchestration of one job over scripted services: order of the calls, wiring of
the messages, the robot frame, stage errors, stopping between stages."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.sequencer import pipeline
from rebartie.sequencer.jobs import JobParams
from rebartie.sequencer.pipeline import (
    JobFailedError,
    JobStoppedError,
    ObserverFanout,
    PipelineObserver,
    ScanInput,
    ServiceError,
    plan_job,
)
from rebartie.shared.schemas import Pose
from rebartie.shared.se3 import random_transform

JOB = "0123456789abcdef0123456789abcdef"


@pytest.fixture
def scan(scan_grid) -> ScanInput:
    points, _ = scan_grid(rows=2, columns=3)
    return ScanInput(points, None, "grid.npz")


class Recorder(PipelineObserver):
    """Remembers which observer calls it got, in order."""

    def __init__(self) -> None:
        self.seen: list[str] = []

    def stage_started(self, stage):
        self.seen.append(f"start:{stage}")

    def stage_finished(self, stage, elapsed_ms):
        self.seen.append(f"end:{stage}")

    def scan_loaded(self, scan):
        self.seen.append("scan")

    def predetected(self, reply):
        self.seen.append("predetected")

    def perceived(self, reply):
        self.seen.append("perceived")

    def sampled(self, perception, poses):
        self.seen.append("sampled")

    def planned(self, result):
        self.seen.append("planned")


def test_a_job_flows_predetect_perception_sampling_with_the_right_messages(scripted, scan):
    observer = Recorder()
    result, timings = plan_job(JOB, scan, JobParams(seed=3, n_samples=8), scripted, observer)
    assert scripted.calls == ["predetect", "perception", "sampling"]
    predetect = scripted.requests["predetect"]
    assert predetect.model == "predetect" and len(predetect.clouds) == 1
    np.testing.assert_array_equal(predetect.clouds[0], scan.points)  # the whole scene
    perception = scripted.requests["perception"]
    # T_prev from predetect, passed on to perception; in the result too (scan frame here)
    np.testing.assert_allclose(perception.t_prev.to_matrix(), result.t_prev.to_matrix(), atol=1e-12)
    sampling = scripted.requests["sampling"]
    assert sampling.model == "node" and len(sampling.clouds) == 6  # all crops, one batch
    assert sampling.n_samples == 8 and sampling.seed == 3
    # each crop goes with its node's center (the result's centers are perception's here)
    np.testing.assert_allclose(sampling.anchors, [node.center for node in result.nodes])
    assert [node.index for node in result.nodes] == list(range(6))
    for node, crop in zip(result.nodes, sampling.clouds, strict=True):
        np.testing.assert_allclose(node.pose.position, crop.mean(axis=0), atol=1e-12)
    assert result.frame_id == "scan" and result.scan_points == len(scan.points)
    assert set(timings.stages_ms) == {"predetect", "perception", "sampling", "result", "total"}
    assert timings.services_ms["perception"] == {"clusters": 1.5}
    assert observer.seen == [
        "scan",
        *("start:predetect", "end:predetect", "predetected"),
        *("start:perception", "end:perception", "perceived"),
        *("start:sampling", "end:sampling", "sampled"),
        *("start:result", "end:result", "planned"),
    ]


def test_camera_to_robot_moves_every_center_frame_and_pose(scripted, scan):
    rng = np.random.default_rng(11)
    camera_to_robot = random_transform(rng, translation_scale=2.0)
    in_scan, _ = plan_job(JOB, scan, JobParams(), scripted)
    params = JobParams(camera_to_robot=Pose.from_matrix(camera_to_robot))
    in_robot, _ = plan_job(JOB, scan, params, scripted)
    assert in_robot.frame_id == "robot"
    for a, b in zip(in_scan.nodes, in_robot.nodes, strict=True):
        np.testing.assert_allclose(
            camera_to_robot @ a.pose.to_matrix(), b.pose.to_matrix(), atol=1e-9
        )
        np.testing.assert_allclose(
            camera_to_robot @ a.frame.to_matrix(), b.frame.to_matrix(), atol=1e-9
        )
        expected_center = camera_to_robot[:3, :3] @ a.center + camera_to_robot[:3, 3]
        np.testing.assert_allclose(b.center, expected_center, atol=1e-9)
    assert in_robot.path_length_m == pytest.approx(in_scan.path_length_m, abs=1e-9)


def test_a_service_error_fails_the_job_naming_the_stage_and_the_service(scripted, scan):
    scripted.fail["perception"] = ServiceError(
        "bad_scan", "perception: too few points", "perception"
    )
    with pytest.raises(JobFailedError) as failure:
        plan_job(JOB, scan, JobParams(), scripted)
    error = failure.value.error
    assert (error.code, error.stage, error.service) == ("bad_scan", "perception", "perception")
    assert "too few points" in error.message
    assert scripted.calls == ["predetect", "perception"]  # sampling never asked
    assert "predetect" in failure.value.timings.stages_ms


def test_a_scene_without_nodes_fails_with_no_nodes(scripted):
    far_away = ScanInput(np.zeros((0, 3)), None, "empty.npz")
    with pytest.raises(JobFailedError) as failure:
        plan_job(JOB, far_away, JobParams(), _NoNodes(scripted))
    assert failure.value.error.code == "no_nodes"


class _NoNodes:
    """Scripted services whose perception finds nothing."""

    def __init__(self, inner) -> None:
        self._inner = inner

    def predetect(self, request):
        from rebartie.shared.schemas import SampleRequest

        return self._inner.predetect(
            SampleRequest(job_id=request.job_id, model="predetect", clouds=[np.ones((5, 3))])
        )

    def perceive(self, request):
        from rebartie.shared.schemas import PerceptionReply

        return PerceptionReply(job_id=request.job_id, nodes=[])

    def sample(self, request):
        raise AssertionError("no crops: the sampler must not be called")


def test_should_stop_ends_the_job_between_stages(scripted, scan):
    with pytest.raises(JobStoppedError) as stopped:
        plan_job(JOB, scan, JobParams(), scripted, should_stop=lambda: bool(scripted.calls))
    assert stopped.value.stage == "perception"
    assert scripted.calls == ["predetect"]


def test_a_reply_for_another_job_is_refused(scripted, scan):
    with pytest.raises(JobFailedError) as failure:
        plan_job(JOB, scan, JobParams(), _OtherJob(scripted))
    assert failure.value.error.code == "bad_reply"
    assert failure.value.error.stage == "predetect"


class _OtherJob:
    def __init__(self, inner) -> None:
        self._inner = inner

    def predetect(self, request):
        return self._inner.predetect(request.model_copy(update={"job_id": "someone-else"}))

    perceive = sample = predetect


def test_an_unexpected_exception_fails_the_stage_as_an_internal_error(scripted, scan):
    scripted.fail["sampling"] = RuntimeError("segfault-ish")
    with pytest.raises(JobFailedError) as failure:
        plan_job(JOB, scan, JobParams(), scripted)
    assert failure.value.error.code == "internal_error"
    assert failure.value.error.stage == "sampling"


def test_many_crops_go_in_batches_and_come_back_in_order(scripted, scan, monkeypatch):
    monkeypatch.setattr(pipeline, "MAX_CLOUDS_PER_REQUEST", 4)
    result, timings = plan_job(JOB, scan, JobParams(), scripted)
    assert scripted.calls.count("sampling") == 2  # 6 crops: 4 + 2
    assert len(result.nodes) == 6
    assert timings.services_ms["sampling"]["langevin"] == pytest.approx(4.0)  # summed
    perception = plan_job(JOB, scan, JobParams(), scripted)[0]
    for a, b in zip(result.nodes[:4], perception.nodes[:4], strict=True):
        assert a.pose == b.pose  # same seed for the first batch


def test_a_failing_observer_does_not_fail_the_job(scripted, scan):
    class Broken(PipelineObserver):
        def perceived(self, reply):
            raise OSError("disk full")

    recorder = Recorder()
    result, _ = plan_job(JOB, scan, JobParams(), scripted, ObserverFanout([Broken(), recorder]))
    assert len(result.nodes) == 6 and "planned" in recorder.seen


def test_without_a_predetect_model_perception_starts_without_t_prev(scripted, scan):
    scripted.fail["predetect"] = ServiceError(
        pipeline.MODEL_UNAVAILABLE, "pose_sampler: no usable predetect model", "pose_sampler"
    )
    result, _ = plan_job(JOB, scan, JobParams(), scripted)
    assert scripted.calls == ["predetect", "perception", "sampling"]
    assert scripted.requests["perception"].t_prev is None
    assert result.t_prev is None and len(result.nodes) > 0


def test_the_gun_clearance_is_checked_against_the_whole_scan(scripted, scan):
    plan_job(JOB, scan, JobParams(), scripted)
    np.testing.assert_array_equal(scripted.requests["sampling"].clearance_cloud, scan.points)
