"""Metrics on hand-computed cases: matching, detection rates, order, D_g and its symmetry."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.shared import se3
from rebartie.shared.metrics import (
    NodeMatch,
    match_nodes,
    pose_distance,
    prediction_error,
    rotation_error,
    score_poses,
    success_rate,
    summarize_detection,
)

ATOL = 1e-12


def _pose(rotvec=(0.0, 0.0, 0.0), position=(0.0, 0.0, 0.0)) -> np.ndarray:
    return se3.make_transform(se3.so3_exp(np.array(rotvec, float)), np.array(position, float))


# ----------------------------------------------------------------------------- matching


def test_match_nodes_hand_case():
    truth = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    detected = [[1.005, 0, 0], [0.002, 0, 0], [5, 5, 5]]
    match = match_nodes(truth, detected)
    np.testing.assert_array_equal(match.truth_index, [0, 1])
    np.testing.assert_array_equal(match.detected_index, [1, 0])
    np.testing.assert_allclose(match.distance_m, [0.002, 0.005], atol=ATOL)
    assert match.success == match.recall == pytest.approx(2 / 3)
    assert match.precision == pytest.approx(2 / 3)
    assert not match.order_exact  # truth 0, 1 detected as 2nd, 1st
    assert match.kendall_tau == pytest.approx(-1.0)


def test_match_maximises_pairs_where_greedy_nearest_would_not():
    # X is nearest to A, but only A can take Y: the best assignment is A-Y, B-X
    truth = [[0.0, 0, 0], [0.016, 0, 0]]  # A, B
    detected = [[0.0079, 0, 0], [-0.0095, 0, 0]]  # X, Y
    match = match_nodes(truth, detected)
    assert match.n_found == 2
    np.testing.assert_array_equal(match.detected_index, [1, 0])
    np.testing.assert_allclose(match.distance_m, [0.0095, 0.0081], atol=ATOL)


def test_match_tolerance_is_inclusive_and_configurable():
    truth, detected = [[0.0, 0, 0]], [[0.0, 0.01, 0]]  # exactly 1 cm apart
    assert match_nodes(truth, detected).n_found == 1
    assert match_nodes(truth, detected, tolerance_m=0.009).n_found == 0


def test_match_with_empty_sides():
    nothing = match_nodes([[0.0, 0, 0]], np.zeros((0, 3)))
    assert (nothing.recall, nothing.precision, nothing.n_found) == (0.0, 0.0, 0)
    no_truth = match_nodes(np.zeros((0, 3)), [[0.0, 0, 0]])
    assert (no_truth.recall, no_truth.precision) == (1.0, 0.0)
    assert match_nodes(np.zeros((0, 3)), np.zeros((0, 3))).precision == 1.0


def test_kendall_tau_of_one_swap():
    truth = np.arange(4.0)[:, None] * [1.0, 0, 0]
    detected = truth[[0, 2, 1, 3]]  # nodes 1 and 2 tied in the wrong order
    match = match_nodes(truth, detected)
    assert not match.order_exact
    assert match.kendall_tau == pytest.approx((5 - 1) / 6)  # 5 concordant, 1 discordant pair
    in_order = match_nodes(truth, truth + 0.001)
    assert in_order.order_exact and in_order.kendall_tau == pytest.approx(1.0)


def test_order_counts_matched_nodes_only():
    # node 1 is missed; the other three are detected in order
    truth = np.arange(4.0)[:, None] * [1.0, 0, 0]
    match = match_nodes(truth, truth[[0, 2, 3]])
    assert match.order_exact and match.recall == 0.75


def test_summarize_detection_weighs_scenes_equally():
    a = NodeMatch(np.array([0, 1]), np.array([1, 0]), np.zeros(2), n_truth=2, n_detected=4)
    b = NodeMatch(np.array([0]), np.array([0]), np.zeros(1), n_truth=4, n_detected=1)
    summary = summarize_detection([a, b])
    assert summary.n_scenes == 2
    assert summary.success == pytest.approx((1.0 + 0.25) / 2)
    assert summary.precision == pytest.approx((0.5 + 1.0) / 2)
    assert summary.order_exact == pytest.approx(0.5)
    assert summary.kendall_tau == pytest.approx((-1.0 + 1.0) / 2)
    with pytest.raises(ValueError):
        summarize_detection([])


# ----------------------------------------------------------------------------- pose distance


@pytest.mark.parametrize(
    ("predicted", "expected"),
    [
        (_pose(position=(0.01, 0, 0)), 1.0),  # 1 cm: 1 cm^2
        (_pose(position=(0.0, 0.02, 0)), 4.0),  # 2 cm: 4 cm^2
        (_pose(rotvec=(0.5, 0, 0)), 0.05),  # 0.5 rad about x: 0.1 * 0.5
        (_pose(rotvec=(0.5, 0, 0), position=(0.01, 0, 0)), 1.05),
    ],
)
def test_pose_distance_hand_cases(predicted, expected):
    assert pose_distance(predicted, np.eye(4)) == pytest.approx(expected, abs=ATOL)


def test_pose_distance_matches_the_paper_quaternion_formula():
    rng = np.random.default_rng(5)
    predicted, truth = se3.random_transform(rng, 100, 0.02), se3.random_transform(rng, 100, 0.02)
    q1, q2 = se3.matrix_to_quat(predicted[:, :3, :3]), se3.matrix_to_quat(truth[:, :3, :3])
    theta = 2 * np.arccos(np.clip(np.abs(np.sum(q1 * q2, axis=1)), 0, 1))
    position_cm = 100 * np.linalg.norm(predicted[:, :3, 3] - truth[:, :3, 3], axis=1)
    expected = position_cm**2 + 0.1 * theta
    distance = pose_distance(predicted, truth, symmetric=False)
    np.testing.assert_allclose(distance, expected, atol=1e-7)  # acos loses ~1e-8 near 1
    assert distance.shape == (100,)
    assert np.all(pose_distance(predicted, truth) <= distance + ATOL)  # symmetry only lowers


def test_quarter_turn_about_the_approach_axis_is_no_error():
    quarter = _pose(rotvec=(0, 0, np.pi / 2))
    assert pose_distance(quarter, np.eye(4)) == pytest.approx(0.0, abs=ATOL)
    assert pose_distance(quarter, np.eye(4), symmetric=False) == pytest.approx(0.1 * np.pi / 2)


@pytest.mark.parametrize(
    ("rotvec", "expected_deg"),
    [
        ((0, 0, np.radians(100)), 10.0),  # 100 deg about z: 10 deg from a quarter turn
        ((0, 0, np.radians(45)), 45.0),  # half way between two quarter turns
        ((0, 0, np.pi), 0.0),  # half turn about z: two quarter turns
        ((np.pi / 2, 0, 0), 90.0),  # a turn about x is not a symmetry
        ((0, np.pi, 0), 180.0),  # approaching from the wrong side stays wrong
    ],
)
def test_rotation_error_over_symmetries(rotvec, expected_deg):
    angle = rotation_error(_pose(rotvec=rotvec), np.eye(4))
    assert np.degrees(angle) == pytest.approx(expected_deg, abs=1e-9)


def test_symmetry_turns_about_the_truth_frame_z_axis():
    rng = np.random.default_rng(8)
    truth = se3.random_transform(rng, 20, 0.5)
    quarter = se3.compose(truth, _pose(rotvec=(0, 0, np.pi / 2)))  # turned about its own z
    np.testing.assert_allclose(rotation_error(quarter, truth), 0.0, atol=1e-7)
    tilted = se3.compose(truth, _pose(rotvec=(0.2, 0, 0)))
    np.testing.assert_allclose(rotation_error(tilted, truth), 0.2, atol=1e-12)


# ----------------------------------------------------------------------------- pose scores


def test_score_poses_errors_in_mm_and_degrees():
    predicted = _pose(rotvec=(0, 0, np.radians(100)), position=(0.003, 0, 0.004))  # 5 mm
    scores = score_poses(predicted[None], np.eye(4)[None])
    np.testing.assert_allclose(scores.position_mm, [5.0], atol=1e-9)
    np.testing.assert_allclose(scores.angle_deg, [10.0], atol=1e-9)
    np.testing.assert_allclose(scores.distance, [0.25 + 0.1 * np.radians(10)], atol=1e-12)


def test_success_rate_and_prediction_error_over_scenes():
    eye = np.eye(4)

    def shifted(cm: float) -> np.ndarray:
        return _pose(position=(np.sqrt(cm) / 100, 0, 0))  # D_g = cm exactly

    scene_a = score_poses(np.stack([shifted(0.5), shifted(2.0)]), np.stack([eye, eye]))
    scene_b = score_poses(shifted(0.1)[None], eye[None], n_nodes=3)  # 2 nodes undetected
    np.testing.assert_allclose(scene_a.distance, [0.5, 2.0], atol=1e-12)
    assert success_rate([scene_a, scene_b], threshold=1.0) == pytest.approx((1 / 2 + 1 / 3) / 2)
    assert success_rate([scene_a, scene_b], threshold=0.5) == pytest.approx((0 + 1 / 3) / 2)
    assert prediction_error([scene_a, scene_b]) == pytest.approx((0.5 + 2.0 + 0.1) / 3)


def test_score_poses_refuses_inconsistent_inputs():
    with pytest.raises(ValueError, match="2 predicted poses for 1"):
        score_poses(np.stack([np.eye(4)] * 2), np.eye(4)[None])
    with pytest.raises(ValueError, match="n_nodes = 0"):
        score_poses(np.eye(4)[None], np.eye(4)[None], n_nodes=0)
