"""The committed node checkpoint on crops of simulated scenes: accuracy and rigid motions.

Tolerances: the acceptance targets are medians of 2 mm and 2 degrees over many nodes (see
reports/poses.md); three nodes with 4 samples each are checked here against medians of
3 mm and 3 degrees, and a moved crop against the moved pose within 3 mm and 3 degrees.
"""

import dataclasses

import numpy as np
import pytest

from rebartie.pose_sampler import PoseEstimate, PoseSampler, load_sampler
from rebartie.pose_sampler.preprocess import CloudError
from rebartie.pose_sampler.sampler import anchored_pose, scene_trees
from rebartie.shared import NODE_CROP_RADIUS_M, metrics, se3
from rebartie.shared.scene import LABEL_REBAR, generate_scene
from rebartie.shared.scene.suites import suite_specs


@pytest.fixture(scope="module")
def sampler():
    return load_sampler("node")


@pytest.fixture(scope="module")
def scene_crops():
    scene = generate_scene(suite_specs("test-5", 1)[0])
    rebar = scene.points[scene.labels == LABEL_REBAR]
    rng = np.random.default_rng(0)
    crops, truth = [], []
    for node in scene.nodes[:3]:
        center = node.center + rng.normal(0, 0.003, 3)  # perception's centers are a few mm off
        crops.append(rebar[np.linalg.norm(rebar - center, axis=1) <= NODE_CROP_RADIUS_M])
        truth.append(node.pose)
    return crops, np.stack(truth), scene.points


def test_poses_on_crops_of_a_multi_node_scene_are_accurate(sampler, scene_crops):
    crops, truth, points = scene_crops
    estimates = sampler.sample(crops, n_samples=4, seed=0, scenes=[points] * len(crops))
    assert all(isinstance(e, PoseEstimate) for e in estimates)
    scores = metrics.score_poses(np.stack([e.pose for e in estimates]), truth)
    assert np.median(scores.position_mm) <= 3.0
    assert np.median(scores.angle_deg) <= 1.0  # refined on the bars
    assert all(0 < e.confidence <= 1 and not e.collides for e in estimates)
    assert all(e.refined for e in estimates)
    model = metrics.score_poses(np.stack([e.model_pose for e in estimates]), truth)
    np.testing.assert_allclose(scores.position_mm, model.position_mm)  # turned, not moved


def test_a_rigidly_moved_crop_gives_the_moved_pose(sampler, scene_crops):
    crops = scene_crops[0]
    rng = np.random.default_rng(4)
    motion = se3.random_transform(rng, translation_scale=0.5)
    crop = crops[0]
    moved_crop = se3.transform_points(motion, crop)
    before, after = (e.pose for e in sampler.sample([crop, moved_crop], n_samples=4, seed=0))
    # voxel grids do not turn with the crop, so this holds to the model's accuracy only
    moved = motion @ before
    assert metrics.position_error_m(after, moved) <= 0.003
    assert np.degrees(metrics.rotation_error(after, moved)) <= 3.0


def test_pose_estimate_serialises_as_the_wire_pose(sampler, scene_crops):
    estimate = sampler.sample(scene_crops[0][:1], n_samples=2, seed=1)[0]  # two views
    data = estimate.to_dict()
    assert set(data) == {
        "pose", "confidence", "clearance_m", "collides", "refined", "anchored", "flipped",
        "needs_review", "review_reasons",
    }  # fmt: skip
    assert len(data["pose"]["position"]) == 3 and len(data["pose"]["quat_xyzw"]) == 4
    assert data["pose"]["quat_xyzw"][3] >= 0
    assert estimate.samples.shape == (2, 4, 4) and estimate.scores.shape == (2,)


def test_bad_clouds_are_refused(sampler):
    with pytest.raises(CloudError, match="cloud 0"):
        sampler.sample([np.zeros((5, 2))])
    with pytest.raises(CloudError, match="no finite points"):
        sampler.sample([np.full((4, 3), np.nan)])
    assert sampler.sample([]) == []


def test_given_node_centers_become_the_tying_points(sampler, scene_crops):
    crops, truth, points = scene_crops
    centers = truth[:, :3, 3] + 0.0001  # perception's centers: a tenth of a millimetre off
    estimates = sampler.sample(crops, seed=0, scenes=[points] * len(crops), anchors=centers)
    assert all(e.anchored for e in estimates)
    np.testing.assert_allclose(np.stack([e.pose[:3, 3] for e in estimates]), centers)
    free = sampler.sample(crops, seed=0, scenes=[points] * len(crops))
    assert not any(e.anchored for e in free)
    for anchored, own in zip(estimates, free, strict=True):  # same samples, same turn
        np.testing.assert_allclose(anchored.pose[:3, :3], own.pose[:3, :3])
        np.testing.assert_allclose(anchored.model_pose, own.model_pose)


def test_a_center_far_from_the_model_tying_point_is_not_taken(sampler, scene_crops):
    crops, truth, _ = scene_crops
    far = truth[:1, :3, 3] + [0.0, 0.0, 0.05]  # 5 cm off: another node, or none
    estimate = sampler.sample(crops[:1], seed=0, anchors=far)[0]
    assert not estimate.anchored
    np.testing.assert_allclose(estimate.pose[:3, 3], estimate.model_pose[:3, 3])


def test_anchoring_moves_only_within_the_gate():
    pose = se3.make_transform(se3.random_rotation(np.random.default_rng(1)), [0.1, 0.2, 0.3])
    near, far = np.array([0.105, 0.2, 0.3]), np.array([0.12, 0.2, 0.3])
    moved = anchored_pose(pose, near, 0.01)
    np.testing.assert_allclose(moved[:3, 3], near)
    np.testing.assert_allclose(moved[:3, :3], pose[:3, :3])
    assert anchored_pose(pose, far, 0.01) is pose
    assert anchored_pose(pose, near, None) is pose  # anchoring off
    assert anchored_pose(pose, None, 0.01) is pose


def test_bad_anchors_are_refused(sampler, scene_crops):
    crops = scene_crops[0][:2]
    with pytest.raises(ValueError, match=r"expected \(2, 3\), one per cloud"):
        sampler.sample(crops, anchors=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="finite"):
        sampler.sample(crops, anchors=np.full((2, 3), np.nan))


def test_a_consensus_away_from_the_center_gives_way_to_one_at_it(sampler):
    rng = np.random.default_rng(5)
    rotation = se3.random_rotation(rng)
    elsewhere = [se3.make_transform(rotation, [0.03, 0.0, 0.0])] * 3  # agree, off the node
    at_node = se3.make_transform(rotation, [0.001, 0.0, 0.0])
    samples = np.stack([*elsewhere, at_node])
    cloud = rng.normal(0, 0.01, (50, 3))  # no bars: the refinement is refused
    far_scene = scene_trees([np.full((5, 3), 10.0)])[0]
    sampling = sampler.config.sampling
    chosen = sampler._estimate(samples, cloud, far_scene, np.zeros(3), None, (), sampling)
    assert chosen.anchored and chosen.scores[3] < chosen.scores[0]
    np.testing.assert_allclose(chosen.model_pose[:3, 3], at_node[:3, 3], atol=1e-9)
    np.testing.assert_allclose(chosen.pose[:3, 3], np.zeros(3))
    free = sampler._estimate(samples, cloud, far_scene, None, None, (), sampling)  # no center
    np.testing.assert_allclose(free.pose[:3, 3], elsewhere[0][:3, 3], atol=1e-9)


def test_with_a_node_frame_a_pose_tied_far_from_the_center_takes_the_frame(sampler, scene_crops):
    crops, truth, points = scene_crops
    far = truth[:1, :3, 3] + [0.0, 0.0, 0.05]  # perception's center, 5 cm off the model's
    frame = truth[:1].copy()
    frame[0, :3, 3] = far[0]
    estimate = sampler.sample(crops[:1], seed=0, scenes=[points], anchors=far, frames=frame)[0]
    assert not estimate.anchored and estimate.needs_review
    np.testing.assert_allclose(estimate.pose[:3, 3], far[0], atol=1e-9)  # at the center
    assert any("not anchored" in reason for reason in estimate.review_reasons)


def test_poses_are_reviewed_against_the_node_frames(sampler, scene_crops):
    crops, truth, points = scene_crops
    behind = truth @ np.diag([1.0, -1.0, -1.0, 1.0])  # frames seen from the other side
    estimates = sampler.sample(
        crops, seed=0, scenes=[points] * 3, frames=behind, node_flags=[["partial"], [], []]
    )
    for estimate, frame in zip(estimates, behind, strict=True):
        assert estimate.flipped and estimate.pose[:3, 2] @ frame[:3, 2] > 0.98  # 11 degrees
    assert estimates[0].needs_review
    assert "partial node (one arm hidden)" in estimates[0].review_reasons
    assert estimates[0].to_dict()["review_reasons"] == list(estimates[0].review_reasons)


def test_a_pose_off_the_bars_bisector_is_corrected_and_flagged(sampler):
    rng = np.random.default_rng(8)
    frame = se3.random_transform(rng, translation_scale=0.1)
    turn = se3.make_transform(se3.so3_exp([0.0, 0.0, np.radians(34.0)]), np.zeros(3))
    samples = np.stack([frame @ turn] * 4)
    cloud = frame[:3, 3] + rng.normal(0, 0.01, (50, 3))  # no bars: no refinement
    far_scene = scene_trees([np.full((5, 3), 10.0)])[0]
    sampling = sampler.config.sampling
    estimate = sampler._estimate(samples, cloud, far_scene, None, frame, (), sampling)
    assert np.degrees(metrics.rotation_error(estimate.pose, frame, symmetric=False)) < 1e-6
    assert estimate.checks == ("model and geometry disagree by 34 deg",)
    np.testing.assert_allclose(estimate.features["offset_deg"], 34.0, atol=1e-6)
    assert estimate.features["review_checks"] == 1.0


def test_a_final_pose_over_10_degrees_from_the_frame_takes_the_frame(sampler):
    rng = np.random.default_rng(10)
    frame = se3.random_transform(rng, translation_scale=0.1)
    x_off = se3.make_transform(se3.so3_exp([0.0, 0.0, np.radians(8.0)]), np.zeros(3))
    tilt = se3.make_transform(se3.so3_exp([np.radians(8.0), 0.0, 0.0]), np.zeros(3))
    samples = np.stack([frame @ x_off @ tilt] * 4)
    cloud = frame[:3, 3] + rng.normal(0, 0.01, (50, 3))  # no bars: no refinement
    far_scene = scene_trees([np.full((5, 3), 10.0)])[0]
    estimate = sampler._estimate(
        samples, cloud, far_scene, None, frame, (), sampler.config.sampling
    )
    assert np.degrees(metrics.rotation_error(estimate.pose, frame, symmetric=False)) < 1e-6
    np.testing.assert_allclose(estimate.pose[:3, 3], samples[0, :3, 3], atol=1e-9)
    assert estimate.features["frame_deg"] < 1e-6 and estimate.features["corrected"] == 1.0


def test_confidence_is_the_calibrated_probability_and_sets_the_flag(sampler):
    rng = np.random.default_rng(9)
    frame = se3.random_transform(rng, translation_scale=0.1)
    samples = np.stack([frame] * 4)
    cloud = frame[:3, 3] + rng.normal(0, 0.01, (50, 3))
    far_scene = scene_trees([np.full((5, 3), 10.0)])[0]
    sampling, calibration = sampler.config.sampling, sampler.calibration
    estimate = sampler._estimate(samples, cloud, far_scene, None, frame, (), sampling)
    assert estimate.confidence == calibration.probability(estimate.features)
    assert estimate.agreement == 1.0
    always = dataclasses.replace(calibration, review_below=1.0)
    strict = PoseSampler(sampler.model, sampler.config, calibration=always)
    flagged = strict._estimate(samples, cloud, far_scene, None, frame, ("noisy",), sampling)
    assert flagged.review_reasons[0].startswith("low confidence: ")
    assert flagged.review_reasons[1:] == flagged.checks == ("noisy crop",)
    never = dataclasses.replace(calibration, review_below=0.0)
    lenient = PoseSampler(sampler.model, sampler.config, calibration=never)
    trusted = lenient._estimate(samples, cloud, far_scene, None, frame, ("noisy",), sampling)
    assert not trusted.needs_review and trusted.checks == ("noisy crop",)
    partial = lenient._estimate(samples, cloud, far_scene, None, frame, ("partial",), sampling)
    assert partial.review_reasons == ("partial node (one arm hidden)",)  # flagged whatever p


def test_bad_frames_are_refused(sampler, scene_crops):
    crops = scene_crops[0][:2]
    with pytest.raises(ValueError, match=r"expected \(2, 4, 4\), one per cloud"):
        sampler.sample(crops, frames=np.tile(np.eye(4), (1, 1, 1)))
    with pytest.raises(ValueError, match="node_flags: 1 for 2 clouds"):
        sampler.sample(crops, node_flags=[[]])
