"""The rigid-transform option moves the points and every piece of truth together."""

from __future__ import annotations

import dataclasses

import numpy as np

from rebartie.shared.scene import SceneSpec, generate_scene
from rebartie.shared.se3 import random_transform, transform_points


def test_transform_moves_points_and_truth_together():
    """Scene(T) = T applied to Scene(identity), to float64 rounding (1e-9 m)."""
    spec = SceneSpec(
        rows=2, columns=2, layers=2, obstacles=2, noise_std_m=0.001, seed=8, image_size=(240, 180)
    )
    transform = random_transform(np.random.default_rng(42), translation_scale=2.0)
    plain = generate_scene(spec)
    moved = generate_scene(dataclasses.replace(spec, transform=transform))
    np.testing.assert_allclose(moved.points, transform_points(transform, plain.points), atol=1e-9)
    np.testing.assert_array_equal(moved.labels, plain.labels)
    np.testing.assert_array_equal(moved.colors, plain.colors)
    for a, b in zip(plain.nodes, moved.nodes, strict=True):
        assert a.index == b.index and a.bars == b.bars
        np.testing.assert_allclose(b.pose, transform @ a.pose, atol=1e-9)
        assert a.visible_points == b.visible_points
    np.testing.assert_allclose(moved.up, transform[:3, :3] @ [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(moved.camera.pose, transform @ plain.camera.pose, atol=1e-9)
    np.testing.assert_allclose(moved.mesh_pose, transform @ plain.mesh_pose, atol=1e-9)
    for a, b in zip(plain.bars, moved.bars, strict=True):
        np.testing.assert_allclose(
            b.point, transform_points(transform, a.point[None])[0], atol=1e-9
        )
        np.testing.assert_allclose(b.direction, transform[:3, :3] @ a.direction, atol=1e-12)


def test_default_scene_is_upright_in_front_of_the_camera():
    """No transform: z is up, the camera at the origin looks along +y at the mesh."""
    scene = generate_scene(SceneSpec(rows=2, columns=2, seed=1, image_size=(160, 120)))
    np.testing.assert_array_equal(scene.up, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(scene.camera.pose[:3, 3], 0.0)
    np.testing.assert_allclose(scene.camera.pose[:3, 2], [0.0, 1.0, 0.0])  # optical axis
    assert 0.6 <= scene.mesh_pose[1, 3] <= 1.5
    assert np.all(scene.points[:, 1] > 0.2)
