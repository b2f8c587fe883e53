"""Issue 13's acceptance crops through the committed node model, with perception's frame:
a crop with a third bar, a crop turned to face away, a noisy crop, a crop with a partial
node. Each pose must come from the camera side (z within 10 degrees of the frame's) and
be right (within `metrics.STRICT_MM` and 10 degrees of the truth) or flagged with its
reason.

Crossings are synthetic (front half-surfaces of 16 mm bars seen from the frame's -z, 0.5 mm
noise unless stated), placed by seeded random rigid transforms about 1 m from the camera.
"""

import math

import numpy as np
import pytest

from rebartie.pose_sampler import load_sampler
from rebartie.shared import metrics, se3

RADIUS = 0.008
STRICT_DEG = max(metrics.STRICT_DEG)
SIDE_COS = math.cos(math.radians(10.0))


def bar_surface(
    direction, depth: float, rng: np.random.Generator, radius: float = RADIUS, n: int = 1500
) -> np.ndarray:
    """Front half-surface `(n, 3)` of a bar along `direction` (in the plane z = 0) of the
    node's local frame, 12 cm long, its front `depth` metres behind z = 0."""
    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    across = np.cross([0.0, 0.0, 1.0], u)
    along = rng.uniform(-0.06, 0.06, n)
    theta = rng.uniform(-math.pi / 2, math.pi / 2, n)
    behind = depth + radius - radius * np.cos(theta)
    return (
        along[:, None] * u + radius * np.sin(theta)[:, None] * across + behind[:, None] * [0, 0, 1]
    )


def crossing(rng: np.random.Generator, extra=(), keep=None, noise_m: float = 0.0005):
    """A crossing's crop `(N, 3)` in its local frame (bar x in front, bar y behind it),
    with `extra` bars' points, only the points where `keep(points)` holds, and noise."""
    points = np.concatenate(
        [bar_surface([1, 0, 0], 0.0, rng), bar_surface([0, 1, 0], 2 * RADIUS, rng), *extra]
    )
    if keep is not None:
        points = points[keep(points)]
    return points + rng.normal(0.0, noise_m, points.shape)


def placed(rng: np.random.Generator, local: np.ndarray, away: bool = False):
    """The crop moved to a random pose about 1 m in front of the camera, and its true
    tying pose `(4, 4)`: at the bars' contact, x on a bisector, z away from the camera.
    `away`: the camera is on the other side of the mesh (the crop as seen, turned away
    from the gun the model learnt), so the true pose and perception's frame are half a
    turn about x from the crop's own."""
    turn = [rng.normal(0.0, 0.2), rng.normal(0.0, 0.2), rng.uniform(0.0, 2 * math.pi)]
    node = se3.make_transform(se3.so3_exp(turn), np.array([0.05, -0.03, 1.0]))
    truth = node @ se3.make_transform(se3.so3_exp([0.0, 0.0, math.pi / 4]), np.zeros(3))
    truth[:3, 3] = se3.transform_points(node, np.array([[0.0, 0.0, 2 * RADIUS]]))[0]
    if away:
        truth = truth @ np.diag([1.0, -1.0, -1.0, 1.0])
    return se3.transform_points(node, local), truth


def acceptance_crops(rng: np.random.Generator) -> dict[str, tuple[np.ndarray, np.ndarray, tuple]]:
    """Name -> (crop, true pose, perception's flags) of every acceptance case."""

    def third(direction, depth, radius=RADIUS, shift=(0.0, 0.0, 0.0), cut=None):
        points = bar_surface(direction, depth, rng, radius) + shift
        return points if cut is None else points[cut(points)]

    # a bar lapped beside the first, ending 2 cm past the node
    lapped = third([1, 0, 0], 0.0, shift=(0.0, 2 * RADIUS, 0.0), cut=lambda p: p[:, 0] > -0.02)
    cases = {
        "stirrup behind": (crossing(rng, [third([1, 1, 0], 4 * RADIUS, 0.005)]), ()),
        "stirrup in front": (crossing(rng, [third([1, 1, 0], -0.01, 0.005)]), ()),
        "lapped bar": (crossing(rng, [lapped]), ()),
        "parallel bar 35 mm off": (crossing(rng, [third([1, 0, 0], 0.0, shift=(0, 0.035, 0))]), ()),
        "noisy 3 mm": (crossing(rng, noise_m=0.003), ("noisy",)),
        "noisy 5 mm, unflagged by perception": (crossing(rng, noise_m=0.005), ()),
        "partial": (
            crossing(rng, keep=lambda p: (p[:, 2] < RADIUS) | (p[:, 1] > -0.005)),
            ("partial",),
        ),
    }
    out = {}
    for name, (local, flags) in cases.items():
        out[name] = (*placed(rng, local), flags)
    out["turned to face away"] = (*placed(rng, crossing(rng), away=True), ())
    return out


@pytest.fixture(scope="module")
def reviewed():
    """Name -> (estimate, true pose) of every acceptance case, sampled in one batch."""
    cases = acceptance_crops(np.random.default_rng(13))
    crops = [crop for crop, _, _ in cases.values()]
    truth = np.stack([pose for _, pose, _ in cases.values()])
    estimates = load_sampler("node").sample(
        crops,
        seed=0,
        scenes=crops,
        anchors=truth[:, :3, 3],
        frames=truth,
        node_flags=[flags for _, _, flags in cases.values()],
    )
    return dict(zip(cases, zip(estimates, truth, strict=True), strict=True))


CASES = (
    "stirrup behind", "stirrup in front", "lapped bar", "parallel bar 35 mm off",
    "noisy 3 mm", "noisy 5 mm, unflagged by perception", "partial", "turned to face away",
)  # fmt: skip


@pytest.mark.parametrize("case", CASES)
def test_the_pose_faces_the_camera_side_and_is_right_or_flagged(reviewed, case):
    estimate, truth = reviewed[case]
    assert estimate.pose[:3, 2] @ truth[:3, 2] > SIDE_COS  # never from behind the mesh
    score = metrics.score_poses(estimate.pose[None], truth[None])
    right = score.position_mm[0] <= metrics.STRICT_MM and score.angle_deg[0] <= STRICT_DEG
    assert right or (estimate.needs_review and estimate.review_reasons), (
        f"{case}: {score.position_mm[0]:.1f} mm, {score.angle_deg[0]:.1f} deg, not flagged"
    )


def test_a_third_bar_does_not_turn_the_pose_onto_it(reviewed):
    for case in ("stirrup behind", "stirrup in front", "lapped bar"):
        estimate, truth = reviewed[case]
        angle = metrics.score_poses(estimate.pose[None], truth[None]).angle_deg[0]
        assert angle <= 5.0, f"{case}: {angle:.1f} deg"


def test_a_gun_on_a_neighbouring_bar_is_flagged_with_its_reason(reviewed):
    estimate, _ = reviewed["parallel bar 35 mm off"]
    assert "gun collides with the scene" in estimate.review_reasons


def test_perception_doubts_are_flagged_with_their_reasons(reviewed):
    assert "partial node (one arm hidden)" in reviewed["partial"][0].review_reasons
    noisy = reviewed["noisy 3 mm"][0]
    assert "noisy crop" in noisy.checks  # the review's reason; the calibration may trust it


def test_a_crop_turned_to_face_away_is_tied_from_its_camera_side(reviewed):
    estimate, truth = reviewed["turned to face away"]
    score = metrics.score_poses(estimate.pose[None], truth[None])
    assert score.position_mm[0] <= 1e-6 and score.angle_deg[0] <= 2.0
