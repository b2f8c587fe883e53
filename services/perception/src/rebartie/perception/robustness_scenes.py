"""The scenes of `rebartie eval robustness`: what each one holds for scoring, and why it is hard.

An `EvalScene` keeps only what the evaluation needs from a generated scene (points, the
vertical, the true nodes and which of them a camera can see) plus its `SceneAttributes`,
so that scenes can be cached on disk (`--cache DIR`) and read back without the simulator.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rebartie.shared.scene import SceneSpec, generate_scene
from rebartie.shared.scene.simulate import Scene

CACHE_VERSION = 2  # bump when what an EvalScene holds changes
CROSSING_ANGLE_FIELD = "crossing_angle_deg"  # spec field; scenes without it: the bars'
VIEW_FIELD = "view_deg"  # spec field (yaw, pitch); scenes without it: the camera's pose


@dataclass(frozen=True)
class SceneAttributes:
    """What may make a scene hard: its `sensor`, that sensor's depth noise `sigma_z_m` at the
    mesh's distance (the spec's `noise_std_m` for the legacy camera), the bars' `crossing
    angle` (degrees, 90: square), the camera's `distance_m` to the mesh (median node depth
    along the optical axis), the `view_angle_deg` between the line of sight to the mesh and
    its normal, the `layout` (node, line, plane, space, ...), and visible / hidden nodes."""

    suite: str
    name: str
    index: int
    sensor: str
    sigma_z_m: float
    crossing_angle_deg: float
    distance_m: float
    view_angle_deg: float
    layout: str
    visible_nodes: int
    hidden_nodes: int


@dataclass(frozen=True)
class EvalScene:
    """A scene as scored: `points (N, 3)` m, `up (3,)`, true `centers (G, 3)` and tying
    `poses (G, 4, 4)` in tying order, which true nodes are `visible (G,)`, its attributes."""

    points: np.ndarray
    up: np.ndarray
    centers: np.ndarray
    poses: np.ndarray
    visible: np.ndarray
    attributes: SceneAttributes


def eval_scene(scene: Scene, index: int) -> EvalScene:
    """The evaluation's view of a generated scene, scene `index` of its suite."""
    centers = np.array([node.center for node in scene.nodes]).reshape(-1, 3)
    poses = np.array([node.pose for node in scene.nodes]).reshape(-1, 4, 4)
    visible = np.array([node_visible(node) for node in scene.nodes], dtype=bool)
    return EvalScene(
        np.asarray(scene.points, dtype=float),
        np.asarray(scene.up, dtype=float),
        centers,
        poses,
        visible,
        scene_attributes(scene, index, visible),
    )


def node_visible(node) -> bool:
    """Whether a camera sees a true node: the truth's own flag when it has one (cage far
    sides), else whether any rebar point lies near its center."""
    flag = getattr(node, "visible", None)
    return bool(flag) if flag is not None else node.visible_points > 0


def scene_attributes(scene: Scene, index: int, visible: np.ndarray) -> SceneAttributes:
    """The attributes of a generated scene (see `SceneAttributes`)."""
    spec = scene.spec
    distance = mesh_distance(scene)
    return SceneAttributes(
        suite=spec.suite,
        name=spec.name,
        index=index,
        sensor=spec.sensor,
        sigma_z_m=depth_sigma(spec, distance),
        crossing_angle_deg=_spec_crossing_angle(spec, scene),
        distance_m=distance,
        view_angle_deg=_spec_view_angle(spec, scene),
        layout=spec.layout,
        visible_nodes=int(visible.sum()),
        hidden_nodes=int((~visible).sum()),
    )


def _spec_crossing_angle(spec: SceneSpec, scene: Scene) -> float:
    """The spec's crossing angle (degrees), else the one the bars show."""
    value = getattr(spec, CROSSING_ANGLE_FIELD, None)
    return float(value) if value is not None else crossing_angle(scene)


def _spec_view_angle(spec: SceneSpec, scene: Scene) -> float:
    """The angle (degrees) off the mesh normal that the spec's yaw and pitch make
    (cos = cos yaw cos pitch), else the one the camera's pose shows."""
    view = getattr(spec, VIEW_FIELD, None)
    if view is None:
        return view_angle(scene)
    yaw, pitch = np.radians(np.asarray(view, dtype=float))
    return float(np.degrees(np.arccos(np.clip(np.cos(yaw) * np.cos(pitch), -1.0, 1.0))))


def depth_sigma(spec: SceneSpec, distance_m: float) -> float:
    """Depth noise sigma (m) of the spec's sensor at `distance_m` along the optical axis;
    the spec's isotropic `noise_std_m` for the legacy camera (or without a noise model)."""
    try:
        from rebartie.shared.scene.sensors import sensor_profile
    except ImportError:
        return float(spec.noise_std_m)
    profile = sensor_profile(spec.sensor)
    noise = getattr(profile, "noise", None)
    if noise is None:
        return float(spec.noise_std_m)
    return float(noise.sigma(distance_m))


def mesh_distance(scene: Scene) -> float:
    """Median depth (m) of the true node centers along the camera's optical axis."""
    if not scene.nodes:
        return float("nan")
    centers = np.array([node.center for node in scene.nodes])
    pose = scene.camera.pose
    return float(np.median((centers - pose[:3, 3]) @ pose[:3, 2]))


def view_angle(scene: Scene) -> float:
    """Angle (degrees) between the mesh normal and the line from the camera to the nodes'
    centroid: 0 when the camera looks straight at the mesh."""
    if not scene.nodes:
        return float("nan")
    sight = np.mean([node.center for node in scene.nodes], axis=0) - scene.camera.pose[:3, 3]
    normal = scene.mesh_pose[:3, 1]
    cosine = abs(sight @ normal) / np.linalg.norm(sight)
    return float(np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0))))


def crossing_angle(scene: Scene) -> float:
    """Median angle (degrees, 0-90) between the two bars of each true node."""
    angles = []
    for node in scene.nodes:
        first, second = (np.asarray(scene.bars[b].direction, float) for b in node.bars)
        cosine = abs(first @ second) / (np.linalg.norm(first) * np.linalg.norm(second))
        angles.append(np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0))))
    return float(np.median(angles)) if angles else float("nan")


def load_eval_scene(spec: SceneSpec, index: int, cache: Path | None = None) -> EvalScene:
    """Generate scene `spec` (scene `index` of its suite), or read it from `cache`."""
    if cache is None:
        return eval_scene(generate_scene(spec), index)
    path = Path(cache) / f"{spec.name}-{_spec_key(spec)}.npz"
    if path.exists():
        return _read(path)
    scene = eval_scene(generate_scene(spec), index)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write(scene, path)
    return scene


def _spec_key(spec: SceneSpec) -> str:
    """A short hash naming a spec (and the cache layout) in file names."""
    text = json.dumps({"v": CACHE_VERSION, "spec": spec.to_dict()}, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _write(scene: EvalScene, path: Path) -> None:
    """Write an EvalScene as one .npz (written to a temporary name of this process's own,
    then moved: evaluations sharing a cache may render the same scene at once)."""
    partial = path.with_suffix(f".{os.getpid()}.partial.npz")
    np.savez_compressed(
        partial,
        points=scene.points,
        up=scene.up,
        centers=scene.centers,
        poses=scene.poses,
        visible=scene.visible,
        attributes=json.dumps(asdict(scene.attributes)),
    )
    partial.replace(path)


def _read(path: Path) -> EvalScene:
    """An EvalScene from its .npz."""
    with np.load(path) as data:
        attributes = SceneAttributes(**json.loads(str(data["attributes"])))
        return EvalScene(
            data["points"],
            data["up"],
            data["centers"],
            data["poses"],
            data["visible"].astype(bool),
            attributes,
        )
