"""The tying-gun model: its shape, and that it clears the bars at the truth tying pose."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.shared.gun import (
    BODY_FRONT_Z_M,
    body_points,
    gun_clearance,
    gun_mesh,
    gun_points,
    jaw_points,
)
from rebartie.shared.scene import LABEL_REBAR, SceneSpec, generate_scene
from rebartie.shared.scene.suites import suite_specs
from rebartie.shared.se3 import make_transform, so3_exp

MIN_CLEARANCE_M = 0.005  # the jaws keep this far from every rebar point at the truth pose


def test_gun_points_are_a_few_hundred_to_1500_with_denser_jaws():
    points, jaws, body = gun_points(), jaw_points(), body_points(0.01)
    assert 300 <= len(points) <= 2000
    assert len(jaws) > len(body)
    jaw_area = 2 * 0.156 * 2 * (0.016 + 0.006)  # two strips, length x perimeter (m^2)
    body_area = 2 * (0.06 * 0.05 + 0.06 * 0.2 + 0.05 * 0.2) + 4 * 0.03 * 0.11
    assert len(jaws) / jaw_area > 3 * len(body) / body_area


def test_gun_shape_body_behind_and_jaws_round_the_node():
    body = body_points()
    assert body[:, 2].max() == pytest.approx(BODY_FRONT_Z_M)
    assert -0.10 <= BODY_FRONT_Z_M <= -0.06
    jaws = jaw_points(0.002)
    assert jaws[:, 2].max() > 0.032 + 0.01  # past the back of two touching 32 mm bars
    np.testing.assert_allclose(np.sort(jaws[:, 0]), np.sort(-jaws[:, 0]), atol=1e-12)  # +-x
    assert np.abs(jaws[:, 1]).max() == pytest.approx(0.008)
    at_node = jaws[np.abs(jaws[:, 2]) < 0.003]
    assert np.abs(at_node[:, 0]).min() > 0.04  # wide open where the bars are


def test_gun_mesh_is_well_formed():
    vertices, triangles = gun_mesh()
    assert vertices.shape[1] == 3 and triangles.shape[1] == 3
    assert triangles.min() == 0 and triangles.max() == len(vertices) - 1
    areas = np.linalg.norm(
        np.cross(
            vertices[triangles[:, 1]] - vertices[triangles[:, 0]],
            vertices[triangles[:, 2]] - vertices[triangles[:, 0]],
        ),
        axis=1,
    )
    assert areas.min() > 0


@pytest.mark.parametrize("diameters", [(0.032, 0.032), (0.010, 0.010), (0.032, 0.012)])
def test_truth_pose_is_collision_free_for_extreme_bars(diameters):
    """At the truth pose the jaws clear every rebar point; turned 45 degrees they hit a bar."""
    spec = SceneSpec(
        diameter_m=diameters[0],
        cross_diameter_m=diameters[1],
        seed=1,
        tilt_deg=(2.0, 1.0, -2.0),
        image_size=(320, 240),
    )
    scene = generate_scene(spec)
    rebar = scene.points[scene.labels == LABEL_REBAR]
    pose = scene.nodes[0].pose
    assert gun_clearance(rebar, pose, jaws_only=True) > MIN_CLEARANCE_M
    along_bars = pose @ make_transform(so3_exp([0, 0, np.pi / 4]), np.zeros(3))
    assert gun_clearance(rebar, along_bars, jaws_only=True) < 0.002


def test_truth_poses_of_training_scenes_are_collision_free():
    """All of train-1 (obstacles, gun body included) and train-2 leave the gun room."""
    for spec in suite_specs("train-1", image_size=(240, 180)) + suite_specs(
        "train-2", 3, image_size=(240, 180)
    ):
        scene = generate_scene(spec)
        solid = scene.points[scene.labels != 2]  # noise points are no obstacle
        assert gun_clearance(solid, scene.nodes[0].pose) > MIN_CLEARANCE_M, spec.name
