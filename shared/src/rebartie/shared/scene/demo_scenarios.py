"""Demonstration scenarios where the node's geometry alone gives the wrong tying pose.

Each scenario is a one-node scene (drawn as the `train-2` suite draws its scenes) with a
habit a demonstrator shows: the taught tying pose is the geometric one (z the mesh normal,
x the bisector of the bars, `TruthNode.pose`) turned by the habit. Demonstrations are
scenes 0-9, held-out test scenes 100 onwards (`test_scene`).

- `saddle`: a saddle tie, the gun's jaws along the horizontal bar (45 degrees about the
  approach from the bisector);
- `tilted`: a formwork lip or wall beside the node, parallel to one of its bars, on the
  camera side, 25-40 mm from the node: the straight approach's gun grazes it, and the
  demonstrator tilts the approach away from it about the bar, by 25 degrees at 25 mm
  down to 15 degrees at 40 mm;
- `obstacle`: a post (a conduit or tie-rod stub, 40-50 mm across, 50 mm long) standing out
  of the mesh towards the camera in one of the four gaps between the bars, 60-70 mm from the node:
  the gun swings its body 25 degrees away from it, about the other bisector (the straight
  gun clears this post too: the habit is one geometry does not show, not one it needs);
- `post`: a post 40-50 mm across nearer the node, its axis 40-45 mm off in a gap, from
  30 to 100 mm in front of the mesh: the straight gun's body (from 75 mm in front of the
  tying point) cuts through it, so the demonstrator swings the gun 25 degrees away from
  it, the jaws turned across the post (on the post's side they would graze it).

A demonstrator's gun was physically there, so a demonstration clears the scan: where
the rule's pose would bring the tool (`TOOLS`, its solid) within DEMO_CLEARANCE_M of a
point, the demonstrator turns the jaws a quarter turn round (the same tie) or tilts
further, in steps of 2.5 degrees up to 20 more (`_clearing_lean`); the scene's `habit`
says so. A lip 26 mm beside a node leaves a few scenes where nothing clears that much.

`write_demo_folder` writes a scenario's demonstrations as the user's own would be
(`NAME.ply` + `NAME.json` with `poses`, every third one in a robot's base frame with its
`camera_to_robot`), with a `tool.json` naming the scenario's tool (`TOOLS`), for
`rebartie train --demos-dir`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rebartie.shared import se3
from rebartie.shared.scan_io import write_scan
from rebartie.shared.scene.obstacles import Obstacle
from rebartie.shared.scene.simulate import Scene, generate_scene
from rebartie.shared.scene.spec import SceneSpecError
from rebartie.shared.scene.suites import draw_suite_spec, suite_definition
from rebartie.shared.tool import BUILT_IN_TOOLS, TOOL_FILE

SCENARIOS = ("saddle", "tilted", "obstacle", "post")
DEMO_COUNT = 10
TEST_FIRST = 100  # held-out scenes start here
# the tool a scenario's demonstrator ties with (its folder's tool.json; none: the default)
TOOLS = {"saddle": "saddle-gun", "tilted": "bisector-gun", "obstacle": "bisector-gun",
         "post": "bisector-gun"}  # fmt: skip
JAWS_ACROSS = ("obstacle", "post")  # the jaws turned across a post, not reaching to it
# a demonstrator holds the gun this clear of the scan (the sampler's review flags closer)
DEMO_CLEARANCE_M = 0.003
EXTRA_TILT_DEG = (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)
QUARTER_TURN = se3.so3_exp(np.array([0.0, 0.0, math.pi / 2]))
# mesh frame: x right, y the normal away from the camera, z up; the camera side is -y
SIDES = {"right": np.array([1.0, 0.0, 0.0]), "left": np.array([-1.0, 0.0, 0.0]),
         "above": np.array([0.0, 0.0, 1.0]), "below": np.array([0.0, 0.0, -1.0])}  # fmt: skip


@dataclass(frozen=True)
class DemoScene:
    """One scene of a scenario: the `scene`, its node's taught tying `pose (4, 4)` (scan
    frame) and the habit's `rotation (3, 3)` relative to the geometric pose, `habit` in
    words."""

    scene: Scene
    pose: np.ndarray
    relative: np.ndarray
    habit: str


def scenario_scene(scenario: str, index: int) -> DemoScene:
    """Scene `index` of `scenario` (0-9 demonstrations, TEST_FIRST on held out)."""
    if scenario not in SCENARIOS:
        raise SceneSpecError(f"unknown scenario {scenario!r}: one of {', '.join(SCENARIOS)}")
    spec = draw_suite_spec(suite_definition("train-2"), 1000 * SCENARIOS.index(scenario) + index)
    spec = dataclasses.replace(spec, name=f"demo-{scenario}-{index:03d}", suite=f"demo-{scenario}")
    rng = np.random.default_rng([SCENARIOS.index(scenario), index, 17])
    placed, lean, habit = _habit(scenario, spec, rng)
    scene = generate_scene(spec, placed)
    node = scene.nodes[0]
    if lean[0] == "turn":
        relative = _lean_in_pose_frame(node.pose, scene.mesh_pose, lean)
    else:
        relative, held = _clearing_lean(scenario, scene, lean)
        habit += held
    pose = node.pose.copy()
    pose[:3, :3] = node.pose[:3, :3] @ relative
    return DemoScene(scene, pose, relative, habit)


def _habit(scenario: str, spec, rng: np.random.Generator):
    """Obstacles (mesh frame), the habit as a rotation in the mesh frame (applied to the
    geometric pose's axes), and its description."""
    if scenario == "saddle":  # 45 degrees about the approach (mesh y): x onto the bar
        return (), ("turn", math.radians(45.0)), "jaws along the horizontal bar"
    side = list(SIDES)[int(rng.integers(4))]
    toward = SIDES[side]
    if scenario == "tilted":
        gap = float(rng.uniform(0.025, 0.04))
        degrees = 25.0 - 10.0 * (gap - 0.025) / 0.015
        return (
            (_wall(toward, gap, spec),),
            ("tilt", toward, math.radians(degrees)),
            (f"approach tilted {degrees:.0f} deg away from a lip {gap * 1000:.0f} mm {side}"),
        )
    diagonal = _gap_direction(side)
    near = scenario == "post"
    gap = float(rng.uniform(0.04, 0.045) if near else rng.uniform(0.06, 0.07))
    width = float(rng.uniform(0.04, 0.05))
    post = _post(diagonal, gap, width, front=-0.1 if near else -0.08)
    return (
        (post,),
        ("tilt", diagonal, math.radians(25.0)),
        (f"gun swung 25 deg from a {width * 1000:.0f} mm post {gap * 1000:.0f} mm off"),
    )


def _clearing_lean(scenario: str, scene: Scene, lean) -> tuple[np.ndarray, str]:
    """The tilt habit as the demonstrator holds the gun (a rotation `(3, 3)` in the
    geometric pose's frame) and how it departs from the rule, in words.

    A real demonstration clears what is there: the rule's tilt with the rule's jaws
    (`JAWS_ACROSS`: across the post), else the jaws a quarter turn round (the same tie), else
    tilted further by EXTRA_TILT_DEG, the first whose tool (`TOOLS`) clears the scan by
    DEMO_CLEARANCE_M; where none does, the one that clears most.
    """
    node = scene.nodes[0]
    tool = BUILT_IN_TOOLS[TOOLS[scenario]]
    near = scene.points - node.pose[:3, 3]
    near = near[np.linalg.norm(near, axis=1) <= tool.reach_m()]
    across = scenario in JAWS_ACROSS
    jaws = _jaws_across(node.pose, scene.mesh_pose, lean[1]) if across else np.eye(3)
    best = (-1.0, jaws, "")
    for extra in EXTRA_TILT_DEG:
        leaned = (*lean[:2], lean[2] + math.radians(extra))
        tilted = _lean_in_pose_frame(node.pose, scene.mesh_pose, leaned)
        for turn, words in ((jaws, ""), (jaws @ QUARTER_TURN, ", jaws a quarter turn round")):
            relative = tilted @ turn
            clearance = tool.clearance_m(near @ (node.pose[:3, :3] @ relative))
            held = (f", {extra:g} deg more" if extra else "") + words
            if clearance >= DEMO_CLEARANCE_M:
                return relative, held
            best = max(best, (clearance, relative, held), key=lambda b: b[0])
    return best[1], best[2] + f" (clears {1000 * best[0]:.1f} mm at best)"


def _gap_direction(side: str) -> np.ndarray:
    """The unit in-plane direction (mesh frame) of one of the four gaps between the bars."""
    x = 1.0 if side in ("right", "above") else -1.0
    z = 1.0 if side in ("right", "below") else -1.0
    return np.array([x, 0.0, z]) / math.sqrt(2.0)


def _wall(toward: np.ndarray, gap: float, spec) -> Obstacle:
    """A formwork lip (mesh frame) parallel to the bar that runs normal to `toward`, on the
    camera side: its near face `gap` from the node, from 35 mm to 220 mm in front of it."""
    front, back, thickness = -0.22, -0.035, 0.02
    along = np.array([0.0, 0.0, 1.0]) if toward[2] == 0 else np.array([1.0, 0.0, 0.0])
    center = toward * (gap + thickness / 2) + np.array([0.0, (front + back) / 2, 0.0])
    size = np.abs(toward) * thickness + np.array([0.0, back - front, 0.0]) + along * 0.6
    return Obstacle("box", "front", False, se3.make_transform(np.eye(3), center), size)


def _post(direction: np.ndarray, gap: float, width: float, front: float) -> Obstacle:
    """A post (mesh frame) along the normal, on the camera side, its axis `gap` from the
    node along the gap `direction`, from 30 mm to `-front` in front of the mesh (the camera
    sees its cap within about 10 cm of the node)."""
    back = -0.03
    center = direction * gap + np.array([0.0, (front + back) / 2, 0.0])
    pose = se3.make_transform(
        se3.frame_from_axes(np.array([0.0, 1.0, 0.0]), np.array([1.0, 0, 0])), center
    )
    return Obstacle("cylinder", "front", False, pose, np.array([width, width, back - front]))


def _lean_in_pose_frame(pose: np.ndarray, mesh_pose: np.ndarray, lean) -> np.ndarray:
    """The habit as a rotation `(3, 3)` in the geometric pose's own frame.

    ("turn", angle): about the approach; ("tilt", toward, angle): the approach leans
    towards `toward` (mesh frame), so the gun's body, behind the tying point, swings away.
    """
    if lean[0] == "turn":
        return se3.so3_exp(np.array([0.0, 0.0, lean[1]]))
    _, toward, angle = lean
    toward_local = pose[:3, :3].T @ (mesh_pose[:3, :3] @ toward)
    axis = np.cross(np.array([0.0, 0.0, 1.0]), toward_local)
    return se3.so3_exp(axis / np.linalg.norm(axis) * angle)


def _jaws_across(pose: np.ndarray, mesh_pose: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """A quarter turn `(3, 3)` about the approach where the post (`toward`, mesh frame)
    lies along the pose's x, the jaws' plane; else the identity."""
    toward_local = pose[:3, :3].T @ (mesh_pose[:3, :3] @ toward)
    if abs(toward_local[0]) <= abs(toward_local[1]):
        return np.eye(3)
    return se3.so3_exp(np.array([0.0, 0.0, math.pi / 2]))


def write_demo_folder(scenario: str, out_dir: str | Path, count: int = DEMO_COUNT) -> list[Path]:
    """Write the first `count` demonstrations of `scenario` to `out_dir` as a user's
    demonstrations folder (`NAME.ply` + `NAME.json`); returns the JSON paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if scenario in TOOLS:  # every scenario names its tool
        (out / TOOL_FILE).write_text(json.dumps({"builtin": TOOLS[scenario]}) + "\n")
    written = []
    for index in range(count):
        demo = scenario_scene(scenario, index)
        name = demo.scene.name
        write_scan(out / f"{name}.ply", demo.scene.points, demo.scene.colors)
        document: dict = {"habit": demo.habit}
        pose = demo.pose
        if index % 3 == 2:  # as a robot records it: in its base frame
            rng = np.random.default_rng(index)
            to_robot = se3.make_transform(se3.random_rotation(rng), rng.uniform(-1.0, 1.0, 3))
            pose = to_robot @ pose
            document["camera_to_robot"] = to_robot.tolist()
        position, quat = se3.matrix_to_pose(pose)
        document["poses"] = [{"position": position.tolist(), "quat_xyzw": quat.tolist()}]
        path = out / f"{name}.json"
        path.write_text(json.dumps(document, indent=1) + "\n")
        written.append(path)
    return written
