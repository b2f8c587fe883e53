"""Synthetic rebar scenes: bars, obstacles, a depth camera and the ground truth.

`generate_scene(SceneSpec(...))` builds one scene; `suite_specs(name)` lists the specs of a
named suite (the paper's Table I); `write_scene` / `load_truth` / `read_scene` move scenes
to and from files.
"""

from rebartie.shared.scene.bars import Bar
from rebartie.shared.scene.camera import Camera
from rebartie.shared.scene.files import SceneFiles, SceneTruth, load_labels, load_truth, write_scene
from rebartie.shared.scene.obstacles import Obstacle
from rebartie.shared.scene.simulate import Scene, generate_scene
from rebartie.shared.scene.spec import SceneSpec, SceneSpecError
from rebartie.shared.scene.suites import SUITES, suite_specs
from rebartie.shared.scene.truth import (
    LABEL_NAMES,
    LABEL_NOISE,
    LABEL_OBSTACLE,
    LABEL_REBAR,
    TruthNode,
    paper_order,
    tying_pose,
)

__all__ = [
    "LABEL_NAMES",
    "LABEL_NOISE",
    "LABEL_OBSTACLE",
    "LABEL_REBAR",
    "SUITES",
    "Bar",
    "Camera",
    "Obstacle",
    "Scene",
    "SceneFiles",
    "SceneSpec",
    "SceneSpecError",
    "SceneTruth",
    "TruthNode",
    "generate_scene",
    "load_labels",
    "load_truth",
    "paper_order",
    "suite_specs",
    "tying_pose",
    "write_scene",
]
