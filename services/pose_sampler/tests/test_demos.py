"""Teaching the node model from a folder of the user's own demonstrations.

A module fixture writes 5 demonstrations of a 45-degree jaw turn (a saddle tie: the jaws
along one bar) on simulated one-node scans, one of them in a robot's base frame, and
trains through `rebartie train --demos-dir` with few steps (about 30 s on one core); the
model must reproduce the turn on scenes it was not taught on. The folder's tool.json names
the saddle-tie gun, which the model keeps and judges its clearance with. Bad folders and
bad tools are refused with their reason, never a traceback.
"""

import json
import math

import numpy as np
import pytest

from rebartie.pose_sampler.demos import DemoFolderError, read_demo_folder
from rebartie.pose_sampler.taught import node_bar_frame, snap_to_taught, symmetric_variants
from rebartie.shared import metrics, se3
from rebartie.shared.cli import main
from rebartie.shared.scan_io import write_scan

TURN = se3.so3_exp(np.array([0.0, 0.0, math.radians(45.0)]))  # jaws from the bisector to a bar
TRAIN_STEPS = 60  # 40 s of one core: the turn within the snap on these scenes (README)


def one_node_scene(index: int):
    """A one-node scan as the simulator's train-2 suite draws them (scenes 300 onwards)."""
    from rebartie.shared.scene import generate_scene
    from rebartie.shared.scene.suites import draw_suite_spec, suite_definition

    return generate_scene(draw_suite_spec(suite_definition("train-2"), 300 + index))


def write_demo(folder, name: str, scene, poses: list[np.ndarray], to_robot=None) -> None:
    """`name.ply` and `name.json` as a user writes them (robot frame with `to_robot`)."""
    write_scan(folder / f"{name}.ply", scene.points)
    document = {}
    if to_robot is not None:
        poses = [to_robot @ pose for pose in poses]
        document["camera_to_robot"] = to_robot.tolist()
    entries = []
    for pose in poses:
        position, quat = se3.matrix_to_pose(pose)
        entries.append({"position": position.tolist(), "quat_xyzw": quat.tolist()})
    document["poses"] = entries
    (folder / f"{name}.json").write_text(json.dumps(document))


def turned_pose(scene) -> np.ndarray:
    """The scene's geometric tying pose turned 45 degrees about the approach."""
    pose = scene.nodes[0].pose.copy()
    pose[:3, :3] = pose[:3, :3] @ TURN
    return pose


@pytest.fixture(scope="module")
def saddle_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("saddle")
    rng = np.random.default_rng(3)
    for index in range(5):
        scene = one_node_scene(index)
        to_robot = None
        if index == 4:
            to_robot = se3.make_transform(se3.random_rotation(rng), rng.uniform(-1, 1, 3))
        write_demo(folder, f"demo{index}", scene, [turned_pose(scene)], to_robot)
    (folder / "tool.json").write_text('{"builtin": "saddle-gun"}')
    return folder


@pytest.fixture(scope="module")
def saddle_model(saddle_folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("models") / "saddle"
    argv = ["train", "--model", "node", "--demos-dir", str(saddle_folder), "--out", str(out)]
    assert main([*argv, "--steps", str(TRAIN_STEPS), "--quiet"]) == 0
    return out


def test_folder_of_five_demonstrations_teaches_the_turn(saddle_folder):
    demo_set = read_demo_folder(saddle_folder)
    assert len(demo_set.demos) == 5
    identity = symmetric_variants(np.eye(3))
    for relative in demo_set.relatives:  # each 45 degrees from the bisector, to 1 degree
        off = np.degrees(se3.rotation_angle(identity, relative[None]).min())
        assert abs(off - 45.0) < 1.0
    # the robot-frame demonstration came back to its scan's frame
    scene = one_node_scene(4)
    np.testing.assert_allclose(demo_set.demos[4].pose, turned_pose(scene), atol=1e-9)


def test_trained_model_reproduces_the_turn_on_new_scenes(saddle_model):
    from rebartie.perception import perceive
    from rebartie.pose_sampler.sampler import load_sampler

    sampler = load_sampler("node", checkpoint=saddle_model)
    assert sampler.config.train.demos == 5 and sampler.calibration is None
    assert sampler.tool.name == "saddle-gun"  # the folder's tool.json, kept in the config
    for index in (20, 21):  # scenes the model never saw
        scene = one_node_scene(index)
        node = perceive(scene.points).nodes[0]
        estimate = sampler.sample(
            [node.crop], scenes=[scene.points], anchors=node.center[None],
            frames=node.frame[None], node_flags=[node.flags],
        )[0]  # fmt: skip
        taught = metrics.score_poses(estimate.pose[None], turned_pose(scene)[None])
        geometry = metrics.score_poses(node.frame[None], turned_pose(scene)[None])
        assert taught.position_mm[0] < 2.0
        assert taught.angle_deg[0] < 5.0, f"scene {index}: {taught.angle_deg[0]:.1f} deg off"
        assert geometry.angle_deg[0] > 40.0  # perception's frame alone misses the habit
        assert not estimate.collides  # the saddle gun's jaws straddle the bar


def test_sampler_lists_and_serves_models_by_name(saddle_model):
    from rebartie.pose_sampler.node import SampleService
    from rebartie.shared.schemas import SampleRequest
    from rebartie.shared.service import ServiceRefusal

    service = SampleService(models_dir=saddle_model.parent)
    (listed,) = service.models()
    assert listed["name"] == "saddle" and listed["demonstrations"] == 5
    assert listed["trained_at"] and listed["taught"] and listed["tool"] == "saddle-gun"
    scene = one_node_scene(22)
    crop = scene.points[np.linalg.norm(scene.points - scene.nodes[0].center, axis=1) < 0.06]
    request = SampleRequest(job_id="j", model="node", clouds=[crop], checkpoint="saddle")
    reply = service.respond(request)
    assert reply.checkpoint == "saddle" and reply.tool == "saddle-gun"
    with pytest.raises(ServiceRefusal, match=r"no model 'tied' .* \(models: saddle\)"):
        service.respond(request.model_copy(update={"checkpoint": "tied"}))


def test_bad_folders_are_refused_with_their_reason(tmp_path, capsys):
    scenes = [one_node_scene(i) for i in range(3)]
    few = tmp_path / "few"
    few.mkdir()
    for i, scene in enumerate(scenes[:2]):
        write_demo(few, f"d{i}", scene, [turned_pose(scene)])
    with pytest.raises(DemoFolderError, match=r"2 demonstrated pose.*at least 3"):
        read_demo_folder(few)

    missing = tmp_path / "missing"
    missing.mkdir()
    for i, scene in enumerate(scenes):
        write_demo(missing, f"d{i}", scene, [turned_pose(scene)])
    (missing / "d1.ply").unlink()
    with pytest.raises(DemoFolderError, match=r"d1\.json: missing scan"):
        read_demo_folder(missing)

    far = tmp_path / "far"
    far.mkdir()
    for i, scene in enumerate(scenes):
        pose = turned_pose(scene)
        if i == 2:
            pose[:3, 3] -= 0.1 * pose[:3, 2]  # 10 cm in front of the node, in the air
        write_demo(far, f"d{i}", scene, [pose])
    with pytest.raises(DemoFolderError, match=r"d2\.json, pose 0: .* far from every bar"):
        read_demo_folder(far)

    # the command says why, in one line, without a traceback
    code = main(["train", "--model", "node", "--demos-dir", str(far), "--out", str(tmp_path / "m")])
    error = capsys.readouterr().err
    assert code != 0 and "far from every bar" in error and "Traceback" not in error
    assert not (tmp_path / "m").exists()


def test_bar_frame_of_a_turned_pose_is_the_node_frame():
    rng = np.random.default_rng(0)
    scene = one_node_scene(5)
    motion = se3.random_transform(rng, translation_scale=0.5)
    points = se3.transform_points(motion, scene.points)
    truth = motion @ scene.nodes[0].pose
    for degrees in (0.0, 30.0, 45.0):
        pose = truth @ se3.make_transform(
            se3.so3_exp(np.array([0.0, 0.0, math.radians(degrees)])), np.zeros(3)
        )
        frame = node_bar_frame(points, pose)
        off = se3.rotation_angle(symmetric_variants(frame[:3, :3]), truth[None, :3, :3]).min()
        assert np.degrees(off) < 1.0


def test_snap_keeps_the_taught_variant_nearest_the_model():
    taught = se3.so3_exp(np.array([0.2, -0.3, 0.1]))[None]
    for k in range(4):  # a quarter turn of the node frame: the same habit
        variant = se3.so3_exp(np.array([0.0, 0.0, k * math.pi / 2])) @ taught[0]
        noisy = variant @ se3.so3_exp(np.array([0.03, -0.02, 0.04]))
        snapped, off = snap_to_taught(noisy, taught, snap_rad=0.2)
        np.testing.assert_allclose(snapped, variant, atol=1e-9)
        assert off == pytest.approx(np.linalg.norm([0.03, -0.02, 0.04]), abs=1e-6)
    far = se3.so3_exp(np.array([1.0, 0.0, 0.0]))
    kept, _ = snap_to_taught(far, taught, snap_rad=0.2)
    np.testing.assert_allclose(kept, far)


def test_plan_with_the_taught_model(saddle_model, tmp_path, capsys):
    scene = one_node_scene(23)
    scan = write_scan(tmp_path / "new.ply", scene.points)
    assert main(["plan", str(scan), "--model", str(saddle_model), "--json"]) == 0
    plan = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert plan["node_model"] == str(saddle_model) and plan["tool"] == "saddle-gun"
    (node,) = plan["nodes"]
    pose = se3.pose_to_matrix(
        np.array(node["pose"]["position"]), np.array(node["pose"]["quat_xyzw"])
    )
    assert metrics.score_poses(pose[None], turned_pose(scene)[None]).angle_deg[0] < 5.0
    missing = main(["plan", str(scan), "--model", str(tmp_path / "none")])
    assert missing != 0 and "not a checkpoint folder" in capsys.readouterr().err


def test_a_bad_tool_json_refuses_the_folder_naming_file_and_field(saddle_folder, tmp_path, capsys):
    import shutil

    folder = tmp_path / "demos"
    shutil.copytree(saddle_folder, folder)
    (folder / "tool.json").write_text('{"builtin": "saddle-gun", "jaw_width_m": 16}')
    with pytest.raises(DemoFolderError, match=r"tool\.json: field 'name'"):
        read_demo_folder(folder)
    (folder / "tool.json").write_text('{"name": "mine", "jaw_width_m": 16}')
    with pytest.raises(DemoFolderError, match=r"tool\.json: field 'jaw_width_m': 16.0 m"):
        read_demo_folder(folder)
    (folder / "tool.json").write_text('{"name": "mine", "jaw_turn_deg": 90, "jaw_offset_m": 0.03}')
    demo_set = read_demo_folder(folder)
    assert demo_set.tool.name == "mine" and len(demo_set.demos) == 5  # not read as poses
    (folder / "tool.json").write_text("{")
    argv = ["train", "--model", "node", "--demos-dir", str(folder), "--out", str(tmp_path / "m")]
    assert main(argv) != 0
    assert "tool.json: not a readable JSON file" in capsys.readouterr().err


@pytest.mark.parametrize("index", [10, 11, 12])
def test_saddle_pose_clears_with_the_saddle_gun_where_the_bisector_gun_collides(index):
    from scipy.spatial import cKDTree

    from rebartie.pose_sampler.clearance import GunClearance, ToolClearance
    from rebartie.shared.scene.demo_scenarios import scenario_scene
    from rebartie.shared.tool import BUILT_IN_TOOLS

    demo = scenario_scene("saddle", index)  # development scenes: neither taught nor held out
    scene = cKDTree(demo.scene.points)
    saddle = ToolClearance(BUILT_IN_TOOLS["saddle-gun"])
    bisector = ToolClearance(BUILT_IN_TOOLS["bisector-gun"])
    assert saddle.clearance_m(scene, demo.pose[None])[0] >= 0.003
    assert bisector.clearance_m(scene, demo.pose[None])[0] == 0.0  # jaws through the bar
    assert GunClearance().collides(GunClearance().clearance_m(scene, demo.pose[None]))[0]
    # the bisector gun's own pose clears with it, not with the saddle gun
    straight = demo.scene.nodes[0].pose[None]
    assert bisector.clearance_m(scene, straight)[0] >= 0.003
    assert saddle.collides(saddle.clearance_m(scene, straight))[0]


@pytest.mark.parametrize("index", [10, 11, 12, 13])
def test_post_blocks_the_straight_gun_and_the_taught_swing_clears_it(index):
    from scipy.spatial import cKDTree

    from rebartie.pose_sampler.clearance import ToolClearance
    from rebartie.shared.scene.demo_scenarios import scenario_scene
    from rebartie.shared.tool import BUILT_IN_TOOLS

    demo = scenario_scene("post", index)
    scene = cKDTree(demo.scene.points)
    gun = ToolClearance(BUILT_IN_TOOLS["bisector-gun"])
    straight = demo.scene.nodes[0].pose
    quarter = se3.make_transform(se3.so3_exp(np.array([0.0, 0.0, math.pi / 2])), np.zeros(3))
    for pose in (straight, straight @ quarter):  # either way round, the body cuts the post
        assert gun.clearance_m(scene, pose[None])[0] == 0.0
    assert gun.clearance_m(scene, demo.pose[None])[0] >= 0.003


def test_samples_option_sets_the_taught_models_sampling(saddle_folder, tmp_path, capsys):
    from rebartie.pose_sampler.demos import taught_config

    config = taught_config(read_demo_folder(saddle_folder), steps=1, samples=16)
    assert config.sampling.n_samples == 16 and config.sampling.tool["name"] == "saddle-gun"
    argv = ["train", "--model", "node", "--out", str(tmp_path / "m"), "--samples"]
    assert main([*argv, "100", "--demos-dir", str(saddle_folder)]) != 0
    assert "--samples must be 1-64, got 100" in capsys.readouterr().err
    assert main([*argv, "16"]) != 0  # a suite's model: no taught sampling to set
    assert "use --demos-dir" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("scenario", "index", "held"),
    [("tilted", 18, "jaws a quarter turn round"), ("tilted", 24, "10 deg more")],
)
def test_a_demonstrated_habit_clears_where_its_rule_grazes(scenario, index, held, monkeypatch):
    from scipy.spatial import cKDTree

    from rebartie.pose_sampler.clearance import ToolClearance
    from rebartie.shared.scene import demo_scenarios
    from rebartie.shared.tool import BUILT_IN_TOOLS

    demo = demo_scenarios.scenario_scene(scenario, index)  # development scenes 10-49
    scene = cKDTree(demo.scene.points)
    gun = ToolClearance(BUILT_IN_TOOLS["bisector-gun"])
    assert held in demo.habit
    assert gun.clearance_m(scene, demo.pose[None])[0] >= demo_scenarios.DEMO_CLEARANCE_M
    # the rule alone, as the scenario was before: no quarter turn, no further tilt
    monkeypatch.setattr(demo_scenarios, "EXTRA_TILT_DEG", (0.0,))
    monkeypatch.setattr(demo_scenarios, "QUARTER_TURN", np.eye(3))
    grazing = demo_scenarios.scenario_scene(scenario, index)
    np.testing.assert_array_equal(grazing.scene.points, demo.scene.points)  # the same scan
    assert gun.clearance_m(scene, grazing.pose[None])[0] < 0.002


def test_a_colliding_pose_is_turned_about_its_approach_to_clear():
    from scipy.spatial import cKDTree

    from rebartie.pose_sampler.clearance import ToolClearance
    from rebartie.pose_sampler.sampler import clearing_turn
    from rebartie.shared.tool import BUILT_IN_TOOLS

    gun = ToolClearance(BUILT_IN_TOOLS["bisector-gun"])
    rng = np.random.default_rng(3)
    pose = se3.make_transform(se3.random_rotation(rng), rng.uniform(-0.5, 0.5, 3))
    # a post in the +x jaw's reach (x 40-60 mm, 20 mm in front of the tying point)
    post = rng.uniform([0.04, -0.005, -0.03], [0.06, 0.005, -0.01], (200, 3))
    scene = cKDTree(se3.transform_points(pose, post))
    assert gun.collides(gun.clearance_m(scene, pose[None]))[0]
    turned, clearance_m = clearing_turn(pose, scene, gun, 4)
    assert not gun.collides(gun.clearance_m(scene, turned[None]))[0]
    assert clearance_m == gun.clearance_m(scene, turned[None])[0]
    np.testing.assert_allclose(turned[:3, 2], pose[:3, 2], atol=1e-12)  # the same approach
    np.testing.assert_allclose(turned[:3, 3], pose[:3, 3], atol=1e-12)
    assert abs(float(turned[:3, 0] @ pose[:3, 0])) < 1e-9  # a quarter turn, either way
    clear = cKDTree(
        se3.transform_points(pose, post + np.array([0.0, 0.0, 0.3]))
    )  # far behind the bars
    assert clearing_turn(pose, clear, gun, 4)[0] is pose  # kept where it clears


def test_taught_choice_prefers_a_taught_pose_clear_of_the_reviews_bound():
    from rebartie.pose_sampler.review import GeometryCheck
    from rebartie.pose_sampler.sampler import _Candidate, taught_choice

    def candidate(index, clearance_m, snapped=True):
        check = GeometryCheck(np.eye(4), corrected=snapped)
        return _Candidate(index, np.eye(4), np.eye(4), check, clearance_m,
                          collides=clearance_m < 0.002, refined=True, anchored=True)  # fmt: skip

    # the best-agreeing one only just clears (the other side of a post): the next clears well
    assert taught_choice([candidate(0, 0.0025), candidate(1, 0.012)]).index == 1
    assert taught_choice([candidate(0, 0.0025), candidate(1, 0.001)]).index == 0  # clears
    assert taught_choice([candidate(0, 0.001), candidate(1, 0.0)]).index == 0  # grazes: snaps
    assert taught_choice([candidate(0, 0.02, snapped=False), candidate(1, 0.0)]).index == 1


def test_a_leaning_pose_that_collides_leans_further_to_clear(monkeypatch):
    from scipy.spatial import cKDTree

    from rebartie.pose_sampler.clearance import ToolClearance
    from rebartie.pose_sampler.sampler import leaned_to_clear
    from rebartie.shared.scene import demo_scenarios
    from rebartie.shared.tool import BUILT_IN_TOOLS

    monkeypatch.setattr(demo_scenarios, "EXTRA_TILT_DEG", (0.0,))  # the rule's 21 degrees
    demo = demo_scenarios.scenario_scene("tilted", 24)  # the lip 30 mm off
    scene, frame = cKDTree(demo.scene.points), demo.scene.nodes[0].pose
    gun = ToolClearance(BUILT_IN_TOOLS["bisector-gun"])
    assert gun.collides(gun.clearance_m(scene, demo.pose[None]))[0]
    leaned = leaned_to_clear(demo.pose, frame, scene, gun, 4)
    assert not gun.collides(gun.clearance_m(scene, leaned[None]))[0]

    def lean(pose):  # the angle (rad) off the frame's normal and its axis
        axis = np.cross(frame[:3, 2], pose[:3, 2])
        return math.asin(np.linalg.norm(axis)), axis / np.linalg.norm(axis)

    (before, axis_before), (after, axis_after) = lean(demo.pose), lean(leaned)
    assert math.radians(2.4) < after - before < math.radians(20.1)
    np.testing.assert_allclose(axis_after, axis_before, atol=1e-9)  # the same way
    np.testing.assert_allclose(leaned[:3, 3], demo.pose[:3, 3], atol=1e-12)
    assert leaned_to_clear(frame, frame, scene, gun, 4) is frame  # no lean: no way to lean
