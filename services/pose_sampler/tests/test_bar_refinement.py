"""Refinement of a tying pose on its two bars: synthetic crossings with known poses."""

import math

import numpy as np
import pytest

from rebartie.pose_sampler.bar_refinement import BarRefinement, refine_on_bars
from rebartie.shared import metrics, se3


def crossing_cloud(pose: np.ndarray, rng: np.random.Generator, radius=0.008, noise=0.0005):
    """Visible half-cylinders (seen from -z of the pose) of two bars along the pose's
    diagonals, one behind the other, 12 cm long, in the pose's parent frame."""
    points = []
    for k, (direction, depth) in enumerate((((1, 1), 0.0), ((1, -1), 2 * radius))):
        u = np.array([*direction, 0.0]) / math.sqrt(2.0)
        across = np.cross([0.0, 0.0, 1.0], u)
        along = rng.uniform(-0.06, 0.06, 1500)
        angle = rng.uniform(-math.pi / 2, math.pi / 2, 1500)  # the front half, facing -z
        local = (
            along[:, None] * u
            + radius * np.sin(angle)[:, None] * across
            + (depth + radius - radius * np.cos(angle))[:, None] * [0.0, 0.0, 1.0]
        )
        if k == 1:  # the back bar is hidden where the front bar covers it
            local = local[np.abs(local @ np.cross([0.0, 0.0, 1.0], [1, 1, 0]) / 2**0.5) > radius]
        points.append(local + rng.normal(0, noise, local.shape))
    return se3.transform_points(pose, np.concatenate(points))


@pytest.fixture
def truth():
    return se3.random_transform(np.random.default_rng(3), translation_scale=1.0)


@pytest.mark.parametrize("tilt_deg", [2.0, 5.0, 8.0, 25.0])
def test_a_tilted_pose_is_turned_back_onto_the_bars(truth, tilt_deg):
    rng = np.random.default_rng(int(tilt_deg))
    cloud = crossing_cloud(truth, rng)
    axis = rng.normal(size=3)
    turn = se3.so3_exp(math.radians(tilt_deg) * axis / np.linalg.norm(axis))
    guess = truth @ se3.make_transform(turn, [0.001, -0.001, 0.0])
    refined = refine_on_bars(guess, cloud)
    assert refined is not None
    assert math.degrees(metrics.rotation_error(refined, truth)) < 0.5
    np.testing.assert_allclose(refined[:3, 3], guess[:3, 3])  # the position is kept


def test_a_turn_beyond_the_limit_is_refused(truth):
    cloud = crossing_cloud(truth, np.random.default_rng(0))
    guess = truth @ se3.make_transform(se3.so3_exp([0.0, 0.0, math.radians(20)]), np.zeros(3))
    assert refine_on_bars(guess, cloud, BarRefinement(max_turn_rad=math.radians(10))) is None


def test_a_cloud_with_one_bar_is_refused(truth):
    cloud = crossing_cloud(truth, np.random.default_rng(1))
    local = se3.transform_points(se3.invert(truth), cloud)
    one_bar = cloud[np.abs(local[:, 0] + local[:, 1]) > 0.03]  # the arms of the (1, 1) bar
    assert refine_on_bars(truth, one_bar) is None
