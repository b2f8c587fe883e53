"""IGSO3: normalisation, agreement of the two exact forms, sampling, and the score."""

import math

import numpy as np
import pytest

from rebartie.pose_sampler import igso3
from rebartie.shared import se3

ANGLES = np.linspace(0.0, math.pi, 40001)


@pytest.mark.parametrize("eps", [0.002, 0.05, 0.5, 1.0, 3.0])
def test_angle_density_integrates_to_one(eps):
    total = np.trapezoid(igso3.igso3_angle_density(ANGLES, eps), ANGLES)
    assert total == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("eps", [0.3, 0.9, 1.5])
def test_image_sum_and_character_series_agree(eps, monkeypatch):
    angles = np.linspace(0.01, 3.1, 50)
    eps_array = np.full_like(angles, eps)
    monkeypatch.setattr(igso3, "_SERIES_ABOVE_EPS", 100.0)
    images = igso3._density_and_log_slope(angles, eps_array)
    monkeypatch.setattr(igso3, "_SERIES_ABOVE_EPS", 1e-9)
    series = igso3._density_and_log_slope(angles, eps_array)
    np.testing.assert_allclose(images[0], series[0], rtol=1e-10)
    np.testing.assert_allclose(images[1], series[1], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("eps", [0.01, 0.2, 2.0])
def test_sampled_angles_follow_the_density(eps):
    rng = np.random.default_rng(7)
    n = 20000
    angles = np.linalg.norm(igso3.sample_igso3(np.full(n, eps), rng), axis=1)
    edges = np.linspace(0, min(math.pi, 8 * math.sqrt(eps)), 31)
    observed, _ = np.histogram(angles, edges)
    fine = np.linspace(edges[0], edges[-1], 30 * 200 + 1)
    cdf = np.concatenate([[0], np.cumsum(np.diff(fine) * igso3.igso3_angle_density(fine[1:], eps))])
    expected = n * np.diff(np.interp(edges, fine, cdf))
    # Poisson counts: every bin within 4 standard deviations (seeded draw)
    assert np.all(np.abs(observed - expected) <= 4 * np.sqrt(expected) + 3)


def test_sampled_axes_are_isotropic():
    rng = np.random.default_rng(3)
    rotvec = igso3.sample_igso3(np.full(20000, 0.3), rng)
    axes = rotvec / np.linalg.norm(rotvec, axis=1, keepdims=True)
    np.testing.assert_allclose(axes.mean(0), 0.0, atol=0.03)


@pytest.mark.parametrize("eps", [0.003, 0.1, 0.8, 2.5])
def test_score_matches_finite_differences(eps):
    rng = np.random.default_rng(11)
    rotvec = igso3.sample_igso3(np.full(5, eps), rng)
    h = 1e-6
    for r in rotvec:
        rotation = se3.so3_exp(r)
        numeric = []
        for axis in np.eye(3):
            plus = se3.so3_log(rotation @ se3.so3_exp(h * axis))
            minus = se3.so3_log(rotation @ se3.so3_exp(-h * axis))
            diff = igso3.igso3_log_density(plus, eps) - igso3.igso3_log_density(minus, eps)
            numeric.append(diff / (2 * h))
        analytic = igso3.igso3_score(r, eps)
        np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-5 / eps)


def test_score_is_gaussian_for_small_eps_and_angles():
    eps = 1e-3
    rotvec = np.array([1e-3, -2e-3, 5e-4])
    np.testing.assert_allclose(igso3.igso3_score(rotvec, eps), -rotvec / (2 * eps), rtol=1e-3)


def test_non_positive_eps_is_refused():
    with pytest.raises(ValueError, match="positive"):
        igso3.igso3_density(0.1, 0.0)
