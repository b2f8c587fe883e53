"""SE(3) diffusion: the analytic body-frame score against finite differences, its scale."""

import numpy as np
import pytest

from rebartie.pose_sampler.diffusion import (
    DiffusionSchedule,
    apply_body_twist,
    displacement_log_density,
    displacement_score,
    perturb_poses,
    sample_displacements,
)
from rebartie.shared import se3

SCHEDULE = DiffusionSchedule(angular_scale=2.0, linear_scale_m=0.03, t_min=0.002, t_max=1.0)


@pytest.mark.parametrize("t", [0.004, 0.05, 0.6])
def test_score_matches_finite_differences_of_the_log_density(t):
    rng = np.random.default_rng(5)
    displacements = sample_displacements(SCHEDULE, np.full(4, t), rng)
    h = 1e-6
    times = np.full(1, t)
    for displacement in displacements:
        numeric = []
        for direction in np.eye(6):
            plus = apply_body_twist(displacement, h * direction)[None]
            minus = apply_body_twist(displacement, -h * direction)[None]
            difference = displacement_log_density(SCHEDULE, plus, times) - displacement_log_density(
                SCHEDULE, minus, times
            )
            numeric.append(difference[0] / (2 * h))
        analytic = displacement_score(SCHEDULE, displacement[None], times)[0]
        scale = np.abs(analytic).max()
        np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-6 * scale)


def test_score_does_not_depend_on_the_target_pose():
    rng = np.random.default_rng(2)
    targets = se3.random_transform(rng, 3, 0.5)
    t = np.array([0.01, 0.1, 0.5])
    noisy, scores = perturb_poses(SCHEDULE, targets, t, np.random.default_rng(9))
    displacement = se3.invert(targets) @ noisy
    expected = displacement_score(SCHEDULE, displacement, t) * SCHEDULE.normaliser(t)
    np.testing.assert_allclose(scores, expected, rtol=1e-9, atol=1e-9)


def test_normalised_linear_targets_have_unit_variance_per_axis():
    rng = np.random.default_rng(4)
    t = np.repeat(SCHEDULE.sample_times(rng, 8), 2500)
    _, scores = perturb_poses(SCHEDULE, np.eye(4)[None].repeat(len(t), 0), t, rng)
    np.testing.assert_allclose(np.mean(scores[:, 3:] ** 2, 0), 1.0, atol=0.05)


def test_translation_noise_has_the_scheduled_spread():
    rng = np.random.default_rng(8)
    displacement = sample_displacements(SCHEDULE, np.full(20000, 0.25), rng)
    std = displacement[:, :3, 3].std(0)
    np.testing.assert_allclose(std, SCHEDULE.sigma_m(0.25), rtol=0.03)


def test_bad_schedules_are_refused():
    with pytest.raises(ValueError, match="t_min"):
        DiffusionSchedule(t_min=1.0, t_max=0.5)
    with pytest.raises(ValueError, match="linear_scale_m"):
        DiffusionSchedule(linear_scale_m=0.0)
