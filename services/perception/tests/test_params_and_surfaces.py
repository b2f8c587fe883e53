"""Parameter checks, voxel grids and the flat-surface search."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception import PerceptionParams, PerceptionParamsError
from rebartie.perception.surfaces import flat_surface_mask
from rebartie.perception.voxels import voxel_downsample


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"voxel_size_m": 0.0}, "voxel_size_m"),
        ({"perpendicular_below": 0.95}, "perpendicular_below"),
        ({"bar_diameter_m": 0.5}, "bar_diameter_m"),
        ({"min_arms": 5}, "min_arms"),
        ({"filter_inner_factor": 4.0}, "filter_inner_factor"),
    ],
)
def test_bad_parameters_name_the_field(fields, message):
    with pytest.raises(PerceptionParamsError, match=message):
        PerceptionParams(**fields)


def test_params_round_trip_and_refuse_unknown_keys():
    params = PerceptionParams(bar_diameter_m=0.02, seed=3)
    assert PerceptionParams.from_dict(params.to_dict()) == params
    with pytest.raises(PerceptionParamsError, match="colour"):
        PerceptionParams.from_dict({"colour": 1})


def test_voxel_downsample_keeps_centroids_and_the_mapping():
    points = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.05, 0, 0]])
    centroids, inverse = voxel_downsample(points, 0.01)
    np.testing.assert_allclose(centroids[inverse[0]], [0.0005, 0, 0])
    assert inverse[0] == inverse[1] != inverse[2]


def test_a_wall_is_flat_and_the_bars_in_front_are_not(make_grid, make_plane):
    scene = make_grid(rows=2, columns=2, diameter=0.025, seed=5)
    wall = make_plane((0.0, 1.05, 0.0), (0.0, 1.0, 0.0), 0.6, np.random.default_rng(6), 0.006)
    points = np.concatenate([scene.points, wall])
    coarse, inverse = voxel_downsample(points, 0.008)
    flat = flat_surface_mask(coarse)[inverse]
    assert flat[len(scene.points) :].mean() > 0.9
    assert flat[: len(scene.points)].mean() < 0.02
