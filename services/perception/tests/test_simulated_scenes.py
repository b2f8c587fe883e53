"""Perception on the shared simulator's scenes: obstacles, layers, noise (1 cm matching)."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception import perceive
from rebartie.shared.metrics import match_nodes
from rebartie.shared.scene import generate_scene
from rebartie.shared.scene.demo_scenarios import scenario_scene
from rebartie.shared.scene.spec import SceneSpec
from rebartie.shared.scene.suites import suite_specs


@pytest.mark.parametrize(("suite", "index"), [("test-5", 0), ("test-8", 1), ("test-9", 2)])
def test_every_node_of_a_simulated_scene_is_found(suite, index):
    scene = generate_scene(suite_specs(suite, index + 1)[index])
    result = perceive(scene.points, up=scene.up)
    match = match_nodes(np.array([n.center for n in scene.nodes]), result.centers)
    assert match.recall == 1.0 and match.precision == 1.0
    # centers: sub-millimetre without noise, a few millimetres with it
    assert np.median(match.distance_m) < (0.004 if scene.spec.noise_std_m else 0.001)


def test_a_rigidly_moved_simulated_scene_gives_the_same_nodes():
    spec = suite_specs("test-4", 2)[1]
    transform = np.array(
        [[0.0, 0.0, 1.0, 0.2], [1.0, 0.0, 0.0, -0.1], [0.0, 1.0, 0.0, 0.3], [0, 0, 0, 1.0]]
    )
    moved_spec = type(spec)(**{**spec.to_dict(), "transform": transform.tolist()})
    base, moved = generate_scene(spec), generate_scene(moved_spec)
    first = perceive(base.points, up=base.up).centers
    second = perceive(moved.points, up=moved.up).centers
    np.testing.assert_allclose(second, first @ transform[:3, :3].T + transform[:3, 3], atol=0.002)


def _visible_truth(scene) -> np.ndarray:
    """Centers `(K, 3)` of the true nodes the camera sees."""
    return np.array([n.center for n in scene.nodes if n.visible]).reshape(-1, 3)


@pytest.mark.parametrize(("suite", "index"), [("real-tof", 1), ("real-structured", 2)])
def test_real_site_scenes_through_a_sensor_model_are_found(suite, index):
    scene = generate_scene(suite_specs(suite, index + 1)[index])
    result = perceive(scene.points, up=scene.up)
    match = match_nodes(_visible_truth(scene), result.centers)
    assert match.recall == 1.0 and match.precision == 1.0
    assert np.median(match.distance_m) < 0.003


@pytest.mark.parametrize(("suite", "index"), [("test-5", 3), ("real-wall", 1)])
def test_a_wrong_t_prev_never_costs_a_node(suite, index):
    scene = generate_scene(suite_specs(suite, index + 1)[index])
    alone = perceive(scene.points, up=scene.up)
    rng = np.random.default_rng(index)
    obstacle = scene.points[scene.labels == 1]
    wrong = [np.eye(4) for _ in range(3)]
    wrong[0][:3, 3] = obstacle[len(obstacle) // 2]  # on an obstacle
    wrong[1][:3, 3] = scene.points.mean(axis=0) + np.array([0.0, 3.0, 0.0])  # far, on nothing
    wrong[2][:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0] * [1, 1, -1]  # turned about
    wrong[2][:3, :3] *= np.sign(np.linalg.det(wrong[2][:3, :3]))
    for t_prev in wrong:
        given = perceive(scene.points, t_prev=t_prev, up=scene.up)
        np.testing.assert_array_equal(given.centers, alone.centers)


def test_the_corners_of_a_rectangular_cage_are_found_with_their_bisector_frames():
    # a corner bar sits in its stirrup's bend: the stirrup leaves along two arms, not across
    spec = SceneSpec(
        name="cage-corners",
        seed=3,
        structure="cage-rect",
        sensor="structured",
        rows=2,
        columns=3,
        spacing_m=0.15,
        layer_gap_m=0.25,
        diameter_m=0.016,
        cross_diameter_m=0.012,
        camera_distance_m=0.9,
        view_deg=(12.0, 3.0),
    )
    scene = generate_scene(spec)
    result = perceive(scene.points, up=scene.up)
    corners = [n for n in scene.nodes if n.visible and n.column in (0, spec.columns - 1)]
    assert len(corners) >= 4
    truth = np.array([n.center for n in corners])
    match = match_nodes(truth, result.centers)
    assert match.recall == 1.0
    assert np.median(match.distance_m) < 0.003
    for k, found in zip(match.truth_index, match.detected_index, strict=True):
        node = result.nodes[found]
        assert "corner" in node.flags
        approach = node.frame[:3, 2]  # the bisector of the stirrup's arms, as the truth's
        assert abs(approach @ np.asarray(corners[k].pose)[:3, 2]) > np.cos(np.radians(10))


def _recall_and_precision(spec: SceneSpec) -> tuple[float, float, object]:
    scene = generate_scene(spec)
    result = perceive(scene.points, up=scene.up)
    match = match_nodes(_visible_truth(scene), result.centers)
    return match.recall, match.precision, match


def test_a_far_time_of_flight_mesh_is_found():
    # 2 m out a ToF camera puts 3 pixels across a 16 mm bar, its noise 4.5 mm: the core the
    # other bar hides is wider than a bar, and the bars' cross-sections lie beyond it
    spec = suite_specs("real-bent", 8)[7]  # ribbed, sagging, two layers, two obstacles
    assert spec.sensor == "tof" and spec.camera_distance_m > 1.7
    recall, precision, _ = _recall_and_precision(spec)
    assert recall >= 0.75 and precision >= 0.8


def test_thin_bars_widened_by_a_far_stereo_camera_are_found():
    # stereo noise and edge fattening make far 14 mm bars look twice as thick: at that
    # size nearly every fit fails, and stock sizes are tried
    spec = SceneSpec(
        name="far-stereo-skew", seed=5, sensor="stereo", rows=2, columns=6, layers=2,
        diameter_m=0.014, cross_diameter_m=0.014, spacing_m=0.194, layer_gap_m=0.105,
        crossing_angle_deg=65.0, bar_gap_m=0.003, camera_distance_m=1.4, view_deg=(-8.0, 1.4),
    )  # fmt: skip
    recall, precision, _ = _recall_and_precision(spec)
    assert recall >= 0.8 and precision >= 0.9


def test_far_side_cage_corners_under_time_of_flight_noise_are_placed_where_the_bars_touch():
    # a far-side stirrup's bend seen through the gaps at 2 m of ToF noise passes as two round
    # crossing bars, its center 2 cm off: the corner fit is tried on accepted fits too
    spec = SceneSpec(
        name="tof-cage-corners", seed=7, structure="cage-rect", sensor="tof", rows=3,
        columns=3, spacing_m=0.247, layer_gap_m=0.45, diameter_m=0.025,
        cross_diameter_m=0.01, camera_distance_m=1.45, view_deg=(11.0, 4.0),
    )  # fmt: skip
    scene = generate_scene(spec)
    result = perceive(scene.points, up=scene.up)
    corners = [n for n in scene.nodes if n.visible and n.column in (0, spec.columns - 1)]
    far = np.median([np.linalg.norm(n.center) for n in scene.nodes])
    far_corners = np.array([n.center for n in corners if np.linalg.norm(n.center) > far])
    match = match_nodes(far_corners, result.centers)
    assert len(far_corners) >= 2 and match.recall >= 0.6
    assert np.median(match.distance_m) < 0.006
    assert all("corner" in result.nodes[k].flags for k in match.detected_index)


@pytest.mark.parametrize(
    ("scenario", "index", "partial"), [("tilted", 18, False), ("tilted", 43, True)]
)
def test_a_node_beside_a_formwork_lip_is_found(scenario, index, partial):
    # scene 18: the lip tilted the crop's plane by 23 degrees and the bars' sections
    # smeared (the bars are fitted again across the view); scene 43: it also hides one
    # arm of a bar (the node is partial). Demonstration-scenario scenes 10-49 are neither
    # demonstrations (0-9) nor held out (100 on).
    demo = scenario_scene(scenario, index)
    result = perceive(demo.scene.points, up=demo.scene.up)
    center = demo.scene.nodes[0].center
    near = [n for n in result.nodes if np.linalg.norm(n.center - center) < 0.005]
    assert len(near) == 1
    assert ("partial" in near[0].flags) == partial


def test_a_thin_speck_does_not_outrank_the_node_its_size_search_ties_with():
    # obstacle scene 13 (bars 28 and 20 mm, a post beside): the 12 mm and 20 mm searches
    # each accept one node; the 12 mm one is a speck of a few dozen points, the 20 mm one
    # the real node with hundreds
    demo = scenario_scene("obstacle", 13)
    result = perceive(demo.scene.points, up=demo.scene.up)
    assert len(result.nodes) == 1
    assert np.linalg.norm(result.nodes[0].center - demo.scene.nodes[0].center) < 0.005
