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
from rebartie.shared.schemas import PerceptionDiagnosis, Pose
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
    stages = {"units", "predetect", "perception", "sampling", "result", "total"}
    assert set(timings.stages_ms) == stages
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


def test_a_scene_without_nodes_fails_with_no_nodes(scripted, scan):
    with pytest.raises(JobFailedError) as failure:
        plan_job(JOB, scan, JobParams(), _NoNodes(scripted))
    assert failure.value.error.code == "no_nodes"


class _NoNodes:
    """Scripted services whose perception finds nothing (with `diagnosis`, if given)."""

    def __init__(self, inner, diagnosis: PerceptionDiagnosis | None = None) -> None:
        self._inner = inner
        self._diagnosis = diagnosis

    def predetect(self, request):
        from rebartie.shared.schemas import SampleRequest

        return self._inner.predetect(
            SampleRequest(job_id=request.job_id, model="predetect", clouds=[np.ones((5, 3))])
        )

    def perceive(self, request):
        from rebartie.shared.schemas import PerceptionReply

        return PerceptionReply(job_id=request.job_id, nodes=[], diagnosis=self._diagnosis)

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


def test_a_scan_in_millimetres_is_planned_in_metres(scripted, scan):
    in_mm = ScanInput(scan.points * 1000.0, None, "grid-mm.pcd")
    result, timings = plan_job(JOB, in_mm, JobParams(), scripted)
    np.testing.assert_allclose(scripted.requests["perception"].points, scan.points, rtol=1e-12)
    np.testing.assert_allclose(scripted.requests["predetect"].clouds[0], scan.points, rtol=1e-12)
    assert result.units.unit == "mm" and result.units.requested == "auto"
    assert "in mm" in result.units.reason and len(result.nodes) == 6  # balls: by camera range
    assert "units" in timings.stages_ms
    reference, _ = plan_job(JOB, scan, JobParams(), scripted)
    assert reference.units.unit == "m"
    for a, b in zip(result.nodes, reference.nodes, strict=True):
        np.testing.assert_allclose(a.center, b.center, atol=1e-9)


def test_named_units_override_the_recognised_ones(scripted, scan):
    result, _ = plan_job(JOB, scan, JobParams(units="m"), scripted)
    assert result.units.requested == "m" and result.units.reason.startswith("given")
    with pytest.raises(ValueError, match="units"):
        JobParams(units="inch")


@pytest.mark.parametrize(("scale", "units"), [(1e7, "auto"), (1.0, "mm")])
def test_a_scan_no_unit_fits_fails_before_any_service_naming_its_extent(
    scripted, scan, scale, units
):
    """1e7 times a 0.5 m grid: 5 km even in millimetres; or metres declared millimetres."""
    with pytest.raises(JobFailedError) as failure:
        plan_job(
            JOB, ScanInput(scan.points * scale, None, "huge.ply"), JobParams(units=units), scripted
        )
    error = failure.value.error
    assert (error.code, error.stage, error.service) == ("implausible_units", "units", None)
    assert error.message.startswith("huge.ply: the scan spans") and "units" in error.message
    assert scripted.calls == []


def test_no_nodes_fails_with_perception_s_diagnosis(scripted, scan):
    diagnosis = PerceptionDiagnosis(
        points_in=1200, points_kept=1200, extent_m=0.5, clusters=1, clustered_voxels=900,
        bar_diameter_m=0.016, searched_diameter_m=0.016, filter_candidates=300,
        cause="filter kept nothing: bars not crossing?",
    )  # fmt: skip
    with pytest.raises(JobFailedError) as failure:
        plan_job(JOB, scan, JobParams(), _NoNodes(scripted, diagnosis))
    error = failure.value.error
    assert error.code == "no_nodes"
    assert "found no rebar crossing in the scan: filter kept nothing" in error.message
    assert "1200 of 1200 points kept" in error.message
    assert error.details["cause"] == diagnosis.cause and error.details["filter_candidates"] == 300


def test_node_frames_and_flags_go_with_the_crops_and_the_review_comes_back(scripted, scan):
    perceive, sample = scripted.perceive, scripted.sample

    def flagged_perception(request):
        reply = perceive(request)
        reply.nodes[2] = reply.nodes[2].model_copy(update={"flags": ["partial"]})
        return reply

    def reviewing_sampler(request):
        reply = sample(request)
        for pose, flags in zip(reply.poses, request.node_flags, strict=True):
            pose.needs_review, pose.review_reasons = bool(flags), [f"{f} node" for f in flags]
            pose.checks = [*pose.review_reasons, "small gun clearance: 2.5 mm"]  # trusted
        return reply

    scripted.perceive, scripted.sample = flagged_perception, reviewing_sampler
    result, _ = plan_job(JOB, scan, JobParams(), scripted)
    sampling = scripted.requests["sampling"]
    frames = np.stack([node.frame.to_matrix() for node in result.nodes])
    np.testing.assert_allclose(sampling.frames, frames, atol=1e-12)  # scan frame here
    assert sampling.node_flags == [[], [], ["partial"], [], [], []]
    assert [node.needs_review for node in result.nodes] == [False, False, True, False, False, False]
    assert result.nodes[2].review_reasons == ["partial node"]
    assert result.nodes[0].checks == ["small gun clearance: 2.5 mm"]  # kept, though unflagged
