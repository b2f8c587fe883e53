"""Ranking by agreement modulo quarter turns, and the gun clearance check."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rebartie.pose_sampler.clearance import CLEARANCE_CAP_M, ROBUST_RANK, GunClearance
from rebartie.pose_sampler.ranking import agreeing_fraction, agreement_scores, symmetric_angles
from rebartie.shared import se3
from rebartie.shared.scene import LABEL_REBAR, generate_scene
from rebartie.shared.scene.suites import suite_specs


def test_quarter_turns_about_z_count_as_the_same_pose():
    rng = np.random.default_rng(0)
    rotation = se3.random_rotation(rng)
    turned = rotation @ se3.so3_exp(np.array([0, 0, np.pi / 2]))
    tilted = rotation @ se3.so3_exp(np.array([0.1, 0, 0]))
    assert symmetric_angles(rotation, turned, 4) == pytest.approx(0, abs=1e-9)
    assert symmetric_angles(rotation, turned, 1) == pytest.approx(np.pi / 2, abs=1e-9)
    assert symmetric_angles(rotation, tilted, 4) == pytest.approx(0.1, abs=1e-9)


def test_the_largest_agreeing_group_ranks_first():
    rng = np.random.default_rng(1)
    mode = se3.random_transform(rng, translation_scale=0.1)
    near = [mode @ se3.se3_exp(np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 5e-4, 3)]))
            for _ in range(5)]  # fmt: skip
    stray = list(se3.random_transform(rng, 3, translation_scale=0.1))
    poses = np.stack(near + stray)
    scores = agreement_scores(poses, 4, agree_m=0.004, agree_rad=0.07)
    assert np.argmax(scores) < 5
    assert scores[:5].min() > scores[5:].max()
    assert agreeing_fraction(poses, int(np.argmax(scores)), 4, 0.004, 0.07) == pytest.approx(5 / 8)


@pytest.fixture(scope="module")
def node_scene():
    scene = generate_scene(suite_specs("train-2", 1)[0])
    return scene.points[scene.labels == LABEL_REBAR], scene.nodes[0].pose


def test_the_true_pose_clears_its_node_and_a_turned_one_collides(node_scene):
    points, pose = node_scene
    clearance = GunClearance()
    tree = cKDTree(points)
    ok = clearance.clearance_m(tree, pose[None])[0]
    assert ok > 0.005  # the jaws keep about 10 mm of air around the bars they tie
    # turned 45 degrees about the approach axis, the jaws lie on the bars
    turned = pose @ se3.make_transform(se3.so3_exp(np.array([0, 0, np.pi / 4])), np.zeros(3))
    assert clearance.collides(clearance.clearance_m(tree, turned[None]))[0]
    shifted = pose @ se3.make_transform(np.eye(3), np.array([0.0, 0.05, 0.0]))
    assert clearance.collides(clearance.clearance_m(tree, shifted[None]))[0]


def test_clearance_is_one_search_out_to_the_cap(node_scene):
    points, pose = node_scene
    clearance, tree = GunClearance(), cKDTree(points)
    # backed off along the approach: 12 mm of air, then 24 and 44 mm (past the first
    # search), then beyond the cap
    offsets = [0.0, 0.11, 0.13, 0.4]
    poses = np.stack([pose @ se3.make_transform(np.eye(3), np.array([0, 0, -d])) for d in offsets])
    expected = []
    for placed in (se3.transform_points(p, clearance.gun) for p in poses):
        distances, _ = tree.query(placed, k=ROBUST_RANK, distance_upper_bound=CLEARANCE_CAP_M)
        expected.append(min(distances[:, -1].min(), CLEARANCE_CAP_M))
    found = clearance.clearance_m(tree, poses)
    np.testing.assert_array_equal(found, expected)
    assert 0.02 < found[1] < found[2] < CLEARANCE_CAP_M == found[3]


def test_poses_facing_the_sensor_are_half_turned_about_x():
    from rebartie.pose_sampler.sampler import facing_away_from_origin

    rng = np.random.default_rng(2)
    poses = se3.random_transform(rng, 20, translation_scale=1.0)
    turned = facing_away_from_origin(poses)
    away = np.einsum("ki,ki->k", turned[:, :3, 2], turned[:, :3, 3])
    assert np.all(away >= 0)
    np.testing.assert_allclose(turned[:, :3, 0], poses[:, :3, 0])  # x kept, y and z flipped
    np.testing.assert_allclose(turned[:, :3, 3], poses[:, :3, 3])
    np.testing.assert_allclose(np.linalg.det(turned[:, :3, :3]), 1.0)
