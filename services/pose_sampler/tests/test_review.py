"""The review of a tying pose against its node's frame: side, bisector, tilt and reasons.

Frames are random rigid transforms (seeded, float64); a pose built from its frame by exact
turns must come back within 1e-9 (rad or m); a pose refined on a synthetic crossing within
0.5 degree of the truth, as in test_bar_refinement.
"""

import math

import numpy as np
import pytest

from rebartie.pose_sampler.review import (
    PoseEvidence,
    ReviewBounds,
    bisector_offset,
    facing_camera_side,
    held_to_frame,
    review_pose,
    settle_on_geometry,
)
from rebartie.shared import metrics, se3

EXACT = 1e-9
GOOD = PoseEvidence(agreement=0.75, clearance_m=0.01, anchored=True, anchor_distance_m=0.003)


def turned(frame: np.ndarray, rz_deg: float = 0.0, rx_deg: float = 0.0) -> np.ndarray:
    """`frame (4, 4)` turned about its own z by rz_deg, then about its x by rx_deg."""
    about_z = se3.make_transform(se3.so3_exp([0.0, 0.0, math.radians(rz_deg)]), np.zeros(3))
    about_x = se3.make_transform(se3.so3_exp([math.radians(rx_deg), 0.0, 0.0]), np.zeros(3))
    return frame @ about_z @ about_x


def crossing_cloud(frame: np.ndarray, angle_deg: float, rng: np.random.Generator) -> np.ndarray:
    """Front half-surfaces of two bars (radius 8 mm) crossing at `angle_deg`, symmetric
    about the frame's x, the first in front of the second, seen from the frame's -z."""
    points, radius = [], 0.008
    for k, sign in enumerate((1.0, -1.0)):
        half = math.radians(angle_deg / 2)
        u = np.array([math.cos(half), sign * math.sin(half), 0.0])
        across = np.cross([0.0, 0.0, 1.0], u)
        along = rng.uniform(-0.06, 0.06, 1500)
        theta = rng.uniform(-math.pi / 2, math.pi / 2, 1500)
        local = (
            along[:, None] * u
            + radius * np.sin(theta)[:, None] * across
            + (2 * k * radius + radius - radius * np.cos(theta))[:, None] * [0.0, 0.0, 1.0]
        )
        points.append(local + rng.normal(0, 0.0005, local.shape))
    return se3.transform_points(frame, np.concatenate(points))


@pytest.fixture
def frame() -> np.ndarray:
    return se3.random_transform(np.random.default_rng(13), translation_scale=1.0)


def test_a_pose_facing_away_is_flipped_to_the_camera_side(frame):
    away = turned(frame, rz_deg=3.0, rx_deg=180.0)  # approaches from behind the mesh
    assert away[:3, 2] @ frame[:3, 2] < 0
    review = review_pose(away, GOOD, frame)
    assert review.geometry.flipped and not review.geometry.corrected
    assert review.pose[:3, 2] @ frame[:3, 2] > 1 - EXACT
    np.testing.assert_allclose(review.pose[:3, 0], away[:3, 0], atol=EXACT)  # x is kept
    assert not review.needs_review  # a consistent flip is a symmetry, not a doubt


def test_a_crop_turned_to_face_away_is_tied_from_the_camera_side(frame):
    rng = np.random.default_rng(1)
    cloud = crossing_cloud(frame, 90.0, rng)
    motion = se3.random_transform(rng, translation_scale=0.5)
    moved_frame = motion @ frame
    moved_cloud = se3.transform_points(motion, cloud)
    away = turned(moved_frame, rz_deg=-4.0, rx_deg=180.0 + 3.0)
    check = settle_on_geometry(away, moved_frame, cloud=moved_cloud)
    assert check.flipped
    assert check.pose[:3, 2] @ moved_frame[:3, 2] > math.cos(math.radians(10.0))


def test_a_flip_the_samples_split_on_is_flagged(frame):
    away = turned(frame, rx_deg=180.0)
    samples = np.stack([away, away, frame, frame])  # half the samples on each side
    review = review_pose(away, GOOD, frame, samples=samples)
    assert review.geometry.flipped
    assert review.reasons == (
        "approach side flipped to the camera side; 50% of the samples came from it",
    )


def test_a_pose_34_degrees_off_the_bisector_is_corrected_and_flagged(frame):
    review = review_pose(turned(frame, rz_deg=34.0), GOOD, frame)
    assert review.geometry.corrected
    assert math.degrees(review.geometry.offset_rad) == pytest.approx(34.0, abs=1e-6)
    assert metrics.rotation_error(review.pose, frame, symmetric=False) < EXACT
    assert review.reasons == ("model and geometry disagree by 34 deg",)


def test_a_corrected_pose_is_refined_on_the_right_bars():
    rng = np.random.default_rng(2)
    truth = se3.random_transform(rng, translation_scale=1.0)
    cloud = crossing_cloud(truth, 90.0, rng)
    frame = turned(truth, rz_deg=2.0, rx_deg=4.0)  # a normal fitted 4 degrees off
    wrong = turned(truth, rz_deg=-34.0)  # as the demo's nodes 3 and 7
    check = settle_on_geometry(wrong, frame, cloud=cloud)
    assert check.corrected and check.refined
    assert math.degrees(metrics.rotation_error(check.pose, truth)) < 0.5
    np.testing.assert_allclose(check.pose[:3, 3], wrong[:3, 3], atol=EXACT)  # not moved


def test_a_pose_5_degrees_off_is_kept_unflagged(frame):
    pose = turned(frame, rz_deg=5.0, rx_deg=2.0)
    review = review_pose(pose, GOOD, frame)
    assert not review.geometry.corrected
    np.testing.assert_array_equal(review.pose, pose)
    assert not review.needs_review and review.reasons == ()


def test_a_pose_15_degrees_off_is_corrected_without_a_flag(frame):
    review = review_pose(turned(frame, rz_deg=-15.0), GOOD, frame)
    assert review.geometry.corrected and not review.needs_review
    assert metrics.rotation_error(review.pose, frame, symmetric=False) < EXACT


@pytest.mark.parametrize("quarter_turns", [1, 2, 3])
def test_every_bisector_of_either_sign_is_accepted(frame, quarter_turns):
    pose = turned(frame, rz_deg=90.0 * quarter_turns + 4.0)
    offset, k = bisector_offset(pose, frame)
    assert k == quarter_turns and math.degrees(offset) == pytest.approx(4.0, abs=1e-6)
    review = review_pose(pose, GOOD, frame)
    np.testing.assert_array_equal(review.pose, pose)


def test_a_tilted_approach_is_corrected_onto_the_frame_and_flagged_when_far(frame):
    review = review_pose(turned(frame, rz_deg=3.0, rx_deg=15.0), GOOD, frame)
    assert review.geometry.corrected and not review.needs_review  # corrected, as for x
    assert review.pose[:3, 2] @ frame[:3, 2] > 1 - EXACT
    far = review_pose(turned(frame, rz_deg=3.0, rx_deg=25.0), GOOD, frame)
    assert far.geometry.corrected and far.pose[:3, 2] @ frame[:3, 2] > 1 - EXACT
    assert far.reasons == ("approach tilted 25 deg from the node normal",)


def test_both_bisectors_of_a_60_degree_crossing(frame):
    rng = np.random.default_rng(6)
    cloud = crossing_cloud(frame, 60.0, rng)
    obtuse = turned(frame, rz_deg=90.0 + 6.0)  # along the frame's y, the obtuse bisector
    review = review_pose(obtuse, GOOD, frame)
    assert not review.needs_review
    np.testing.assert_array_equal(review.pose, obtuse)
    wrong = turned(frame, rz_deg=90.0 + 30.0)  # nearer the y bisector than the x one
    check = settle_on_geometry(wrong, frame, cloud=cloud)
    offset, k = bisector_offset(check.pose, frame)
    assert check.corrected and k == 1 and abs(math.degrees(offset)) < 0.5
    assert check.pose[:3, 2] @ frame[:3, 2] > math.cos(math.radians(0.5))
    acute = settle_on_geometry(turned(frame, rz_deg=-25.0), frame, cloud=cloud)
    assert acute.corrected and abs(math.degrees(bisector_offset(acute.pose, frame)[0])) < 0.5


def test_a_partial_node_is_flagged_with_its_reason(frame):
    review = review_pose(frame, GOOD, frame, flags=("partial",))
    assert review.needs_review and review.reasons == ("partial node (one arm hidden)",)
    assert review_pose(frame, GOOD, frame, flags=("noisy",)).reasons == ("noisy crop",)
    assert not review_pose(frame, GOOD, frame, flags=("sparse",)).needs_review


@pytest.mark.parametrize(
    ("evidence", "reason"),
    [
        (PoseEvidence(0.125, 0.01, anchored=True, anchor_distance_m=0.0), "samples disagree: 12%"),
        (PoseEvidence(0.5, 0.001, collides=True), "gun collides with the scene"),
        (PoseEvidence(0.5, 0.0025), "small gun clearance: 2.5 mm"),
        (PoseEvidence(0.5, 0.01, anchor_distance_m=0.056), "not anchored: model tied 56 mm"),
    ],
)
def test_weak_evidence_is_flagged_with_its_reason(frame, evidence, reason):
    review = review_pose(frame, evidence, frame)
    assert len(review.reasons) == 1 and review.reasons[0].startswith(reason)


def test_without_a_frame_only_the_evidence_is_judged():
    pose = se3.random_transform(np.random.default_rng(5))
    review = review_pose(pose, GOOD)
    assert review.geometry is None and not review.needs_review
    np.testing.assert_array_equal(review.pose, pose)


def test_the_review_moves_with_the_scene(frame):
    rng = np.random.default_rng(7)
    pose = turned(frame, rz_deg=27.0, rx_deg=170.0)
    motion = se3.random_transform(rng, translation_scale=2.0)
    here, moved = review_pose(pose, GOOD, frame), review_pose(motion @ pose, GOOD, motion @ frame)
    np.testing.assert_allclose(moved.pose, motion @ here.pose, atol=1e-9)
    assert moved.reasons == here.reasons


def test_facing_camera_side_keeps_a_pose_on_it(frame):
    pose, flipped = facing_camera_side(frame, frame)
    assert pose is frame and not flipped


def test_bad_bounds_are_refused():
    with pytest.raises(ValueError, match="bisector_rad"):
        ReviewBounds(bisector_rad=0.0)
    with pytest.raises(ValueError, match="disagree_rad"):
        ReviewBounds(bisector_rad=0.3, disagree_rad=0.2)
    with pytest.raises(ValueError, match="side_split"):
        ReviewBounds(side_split=0.7)


def test_a_pose_within_each_bound_but_over_them_together_is_held_to_the_frame(frame):
    pose = turned(frame, rz_deg=90.0 + 8.0, rx_deg=8.0)  # x 8 deg off bisector y, z 8 off
    check = settle_on_geometry(pose, frame)
    assert not check.corrected  # each within 10 degrees: kept by the geometry check
    held = held_to_frame(check.pose, frame)
    assert math.degrees(metrics.rotation_error(check.pose, frame)) > 10.0
    np.testing.assert_allclose(held[:3, :3], turned(frame, rz_deg=90.0)[:3, :3], atol=EXACT)
    np.testing.assert_allclose(held[:3, 3], pose[:3, 3], atol=EXACT)  # not moved
    assert held_to_frame(turned(frame, rz_deg=5.0, rx_deg=5.0), frame) is None
