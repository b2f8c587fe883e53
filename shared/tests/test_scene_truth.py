"""The scene simulator's ground truth agrees with its points, and with the documented frames."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.shared.scene import (
    LABEL_NOISE,
    LABEL_OBSTACLE,
    LABEL_REBAR,
    SceneSpec,
    generate_scene,
    paper_order,
)
from rebartie.shared.scene.bars import bar_mesh, distance_to_axis
from rebartie.shared.scene.camera import cast_rays
from rebartie.shared.scene.obstacles import MAX_PRESS_M

SMALL = (320, 240)  # camera resolution of these tests: quick, still ~10k points


@pytest.fixture(scope="module")
def grid_scene():
    """Two tilted layers of 2 x 3 crossings with obstacles, no Gaussian noise."""
    spec = SceneSpec(
        rows=2,
        columns=3,
        layers=2,
        diameter_m=0.02,
        cross_diameter_m=0.012,
        spacing_m=0.18,
        tilt_deg=(2.0, -1.5, 3.0),
        offset_m=(0.02, -0.01),
        obstacles=3,
        seed=11,
        image_size=SMALL,
        horizontal_in_front=False,
    )
    return generate_scene(spec)


def test_rebar_points_lie_on_their_bar_surfaces(grid_scene):
    """Without noise a rebar point is within 0.1 mm of its bar's surface (64-facet cylinder)."""
    scene = grid_scene
    rebar = scene.labels == LABEL_REBAR
    assert rebar.sum() > 2000
    assert np.all(scene.bar_index[rebar] >= 0) and np.all(scene.bar_index[~rebar] == -1)
    for index, bar in enumerate(scene.bars):
        on_bar = scene.points[scene.bar_index == index]
        assert len(on_bar) > 50, f"bar {index} is hardly seen"
        off_surface = np.abs(distance_to_axis(on_bar, bar) - bar.radius)
        assert off_surface.max() < 1e-4
        along = np.abs((on_bar - bar.point) @ bar.direction)
        assert along.max() <= bar.length / 2 + 1e-6


def test_noisy_rebar_points_stay_within_noise_of_the_surface():
    """With 2 mm noise, 99.9 % of rebar points lie within 4 sigma of their bar's surface."""
    scene = generate_scene(
        SceneSpec(rows=1, columns=2, noise_std_m=0.002, seed=3, image_size=SMALL)
    )
    off = np.concatenate(
        [
            np.abs(distance_to_axis(scene.points[scene.bar_index == i], bar) - bar.radius)
            for i, bar in enumerate(scene.bars)
        ]
    )
    assert np.quantile(off, 0.999) < 4 * 0.002
    assert 0.001 < np.median(off) < 0.003  # the noise is really there


def test_node_centers_are_axis_contacts_next_to_rebar_points(grid_scene):
    """A center is (r1 + r2) / 2 from both axes and within a bar radius of seen rebar
    (plus two pixels' footprint at its depth: the camera samples the surface that finely)."""
    scene = grid_scene
    rebar = scene.points[scene.labels == LABEL_REBAR]
    camera_position = scene.camera.pose[:3, 3]
    for node in scene.nodes:
        first, second = (scene.bars[b] for b in node.bars)
        half_gap = (first.radius + second.radius) / 2
        for bar in (first, second):
            assert distance_to_axis(node.center[None], bar)[0] == pytest.approx(half_gap, abs=1e-9)
        nearest = np.linalg.norm(rebar - node.center, axis=1).min()
        pixel = np.linalg.norm(node.center - camera_position) / scene.camera.fx
        assert nearest < max(first.radius, second.radius) + 2 * pixel
        assert node.visible_points > 0


def test_tying_pose_is_a_proper_rotation_with_the_stated_axes(grid_scene):
    """Origin at the center, z along the normal away from the camera, x the bisector."""
    scene = grid_scene
    camera_position = scene.camera.pose[:3, 3]
    normal = scene.mesh_pose[:3, 1]
    for node in scene.nodes:
        rotation = node.pose[:3, :3]
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(node.pose[:3, 3], node.center, atol=1e-12)
        x, y, z = rotation.T
        np.testing.assert_allclose(z, normal, atol=1e-12)
        assert z @ (node.center - camera_position) > 0  # the gun comes from the camera side
        horizontal, vertical = (scene.bars[b].direction for b in node.bars)
        assert horizontal @ scene.mesh_pose[:3, 0] > 0.99  # canonical signs: +x of the mesh
        assert vertical @ scene.up > 0.99  # and up
        np.testing.assert_allclose([x @ horizontal, x @ vertical], [0.5**0.5] * 2, atol=1e-12)
        np.testing.assert_allclose(y, np.cross(z, x), atol=1e-12)


def test_truth_index_is_the_paper_order(grid_scene):
    """Far layer first, then bottom row first, then left to right."""
    nodes = grid_scene.nodes
    assert [n.index for n in nodes] == list(range(len(nodes)))
    keys = [(-n.layer, n.row, n.column) for n in nodes]
    assert keys == sorted(keys)


def test_paper_order_groups_values_within_half_a_spacing():
    """Nodes of a slightly wavy row still sort as one row, left to right."""
    frame = np.eye(3)  # x right, y away from the camera, z up
    centers = np.array([[0.2, 0.0, 0.01], [0.0, 0.0, 0.0], [0.1, 0.0, -0.01], [0.05, 0.0, 0.2]])
    order = paper_order(centers, frame, tolerance=0.05)
    assert order.tolist() == [1, 2, 0, 3]
    far = np.array([[0.0, 0.0, 0.0], [0.0, 0.15, 0.3]])
    assert paper_order(far, frame, 0.05).tolist() == [1, 0]


def test_labels_partition_the_points(grid_scene):
    """Every point has one of the three labels; obstacles and a few noise points exist."""
    labels = grid_scene.labels
    assert labels.dtype == np.uint8 and labels.shape == (len(grid_scene.points),)
    assert set(np.unique(labels)) <= {LABEL_REBAR, LABEL_OBSTACLE, LABEL_NOISE}
    noise_fraction = np.mean(labels == LABEL_NOISE)
    assert 0.001 < noise_fraction < 0.01
    assert np.sum(labels == LABEL_OBSTACLE) > 0
    colors = grid_scene.colors
    assert colors.dtype == np.float32 and colors.min() >= 0 and colors.max() <= 1
    rust = colors[labels == LABEL_REBAR].mean(axis=0)
    assert rust[0] > rust[1] > rust[2]  # rebar looks rusty: red over green over blue


def test_obstacles_never_hide_a_bar(grid_scene):
    """Obstacles hide no pixel of a bar, but where a touching one presses on a bar's end."""
    scene = grid_scene
    bars = [bar_mesh(bar) for bar in scene.bars]
    alone = cast_rays(scene.camera, bars)
    together = cast_rays(scene.camera, bars + [o.mesh() for o in scene.obstacles])
    assert len(scene.obstacles) == 3 and any(o.touching for o in scene.obstacles)
    still_seen = np.isin(alone.ray, together.ray[together.geometry < len(bars)])
    assert still_seen.mean() > 0.99
    for point, index in zip(alone.points[~still_seen], alone.geometry[~still_seen], strict=True):
        bar = scene.bars[index]
        to_end = bar.length / 2 - abs((point - bar.point) @ bar.direction)
        assert to_end <= MAX_PRESS_M + 1e-6


def test_same_spec_gives_identical_arrays():
    """Reproducible from the seed; another seed changes the draws."""
    spec = SceneSpec(rows=2, columns=2, obstacles=2, noise_std_m=0.001, seed=5, image_size=SMALL)
    first, second = generate_scene(spec), generate_scene(spec)
    np.testing.assert_array_equal(first.points, second.points)
    np.testing.assert_array_equal(first.colors, second.colors)
    np.testing.assert_array_equal(first.labels, second.labels)
    other = generate_scene(SceneSpec(**{**spec.to_dict(), "seed": 6}))
    assert len(other.points) != len(first.points) or not np.array_equal(other.points, first.points)


def test_points_budget_scales_the_resolution():
    """`target_points` gives a scan within 15 % of the asked size."""
    for target in (20_000, 60_000):
        scene = generate_scene(
            SceneSpec(rows=2, columns=3, obstacles=2, seed=2, target_points=target)
        )
        assert abs(len(scene.points) - target) < 0.15 * target
