"""The bar diameter and noise the filter's lengths scale with."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception.scale import away_from_curvature, estimate_bar_diameter, uniform_width
from rebartie.perception.voxels import voxel_downsample


def test_uniform_width_undoes_gaussian_noise():
    rng = np.random.default_rng(0)
    values = rng.uniform(-0.01, 0.01, (50, 2000)) + rng.normal(0, 0.003, (50, 2000))
    width, noise = uniform_width(values, np.ones(values.shape, dtype=bool))
    assert np.median(width) == pytest.approx(0.02, rel=0.05)
    assert np.median(noise) == pytest.approx(0.003, rel=0.15)


@pytest.mark.parametrize("diameter", [0.012, 0.025])
@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_bar_diameter_of_a_grid(make_grid, diameter, noise):
    # the estimate only sets the filter's scale, which tolerates 0.9-1.4x: 3 mm voxels
    # add a uniform, not Gaussian, spread, so it runs up to ~20% high
    scene = make_grid(rows=2, columns=2, diameter=diameter, noise=noise, seed=1)
    fine, _ = voxel_downsample(scene.points, 0.003)
    coarse, _ = voxel_downsample(fine, 0.008)
    estimate = estimate_bar_diameter(fine, coarse, np.random.default_rng(2))
    assert 0.9 * diameter < estimate.typical < 1.25 * diameter
    assert estimate.noise < max(2 * noise, 0.0015)


def test_no_bar_no_diameter(make_plane):
    points = make_plane((0, 1, 0), (0, 1.0, 0), 0.3, np.random.default_rng(3))
    fine, _ = voxel_downsample(points, 0.003)
    coarse, _ = voxel_downsample(fine, 0.008)
    assert estimate_bar_diameter(fine, coarse, np.random.default_rng(4)) is None


def test_a_handful_of_curvature_votes_orients_nothing():
    """3 bar pieces are too few to say, even agreeing (a far stereo mesh put every node a
    bar's width toward the camera on such a vote); 20 voting 16 to 4 are not."""
    depth = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.6, 0.8, 0.0]])
    assert away_from_curvature(np.array([1.0, 1.0, 1.0]), depth) is None
    many = np.where(np.arange(20) < 16, 1.0, -1.0)
    away = away_from_curvature(many, np.tile([0.0, 1.0, 0.0], (20, 1)))
    assert away is not None and away @ [0.0, 1.0, 0.0] > 0.99
    assert away_from_curvature(np.zeros(0), np.zeros((0, 3))) is None
