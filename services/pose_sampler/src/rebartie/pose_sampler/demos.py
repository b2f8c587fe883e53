"""A folder of the user's demonstrations: scans with the tying poses shown on them.

The folder holds pairs `NAME.<scan ext>` (any format `rebartie.shared.scan_io` reads) and
`NAME.json`:

    {"poses": [{"position": [x, y, z], "quat_xyzw": [x, y, z, w]}, ...],
     "camera_to_robot": ...}   # optional

one pose per demonstrated node, in the scan's frame (metres), or in the robot's base frame
when `camera_to_robot` (the scan frame's pose in the robot frame, any form
`rebartie.shared.calibration` reads: a 4x4 matrix or position + quat_xyzw) is given, as a
robot records them. A pose's z is the gun's approach, its origin the tying point.

An optional `tool.json` describes the tool the user ties with (`rebartie.shared.tool`: a
built-in such as `{"builtin": "saddle-gun"}`, or its body, handle and jaws): the model
keeps it in its configuration and judges the gun's clearance with it. Without one the
model checks with the shipped bisector gun.

Every pose is checked against its scan: it must lie on the scan's points (not in the air)
and two crossing bars must fit near it; their bar frame gives what the pose teaches
relative to the node (`taught`). A folder with fewer than MIN_DEMOS demonstrations, a
JSON without its scan, or a bad pose is refused with a `DemoFolderError` naming the file
and the reason.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from rebartie.pose_sampler.taught import node_bar_frame, relative_rotation
from rebartie.pose_sampler.training import Demonstration
from rebartie.shared import se3
from rebartie.shared.calibration import CalibrationError, camera_to_robot_from
from rebartie.shared.errors import RebartieError, ScanError
from rebartie.shared.scan_io import SCAN_EXTENSIONS, read_scan
from rebartie.shared.scan_io.units import UnitsError, resolve_units, to_metres
from rebartie.shared.tool import TOOL_FILE, ToolError, ToolGeometry, read_tool_file

MIN_DEMOS = 3
DEMO_STEPS = 400  # from the committed node model: about 5 minutes on one core (README)
TAUGHT_SAMPLES = 8
MAX_POSE_GAP_M = 0.02  # a tying point this far from every scan point is not on a bar


class DemoFolderError(RebartieError, ValueError):
    """A demonstrations folder cannot teach a model: the message names the file and why."""


@dataclass(frozen=True)
class DemoSet:
    """The demonstrations of a folder (`demos`, one per pose), their `names`
    (`NAME#i`), each pose's rotation relative to its node's bar frame
    (`relatives (T, 3, 3)`) and the folder's `tool` (None without a tool.json)."""

    demos: list[Demonstration]
    names: list[str]
    relatives: np.ndarray
    tool: ToolGeometry | None = None


def read_demo_folder(folder: str | Path) -> DemoSet:
    """Every demonstration of `folder`, checked; DemoFolderError naming the problem."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DemoFolderError(f"{folder}: no such folder of demonstrations")
    tool = folder_tool(folder)
    pairs = demo_pairs(folder)
    demos, names, relatives = [], [], []
    for stem, (scan_path, poses_path) in sorted(pairs.items()):
        points = _scan_in_metres(scan_path)
        tree = cKDTree(points)
        for i, pose in enumerate(read_poses(poses_path)):
            frame = _checked_pose(pose, points, tree, f"{poses_path.name}, pose {i}")
            demos.append(Demonstration(points, pose[:3, 3].copy(), pose))
            names.append(f"{stem}#{i}")
            relatives.append(relative_rotation(frame, pose))
    if len(demos) < MIN_DEMOS:
        raise DemoFolderError(
            f"{folder}: {len(demos)} demonstrated pose(s) in {len(pairs)} scan(s); "
            f"at least {MIN_DEMOS} are needed (5-10 teach a habit well)"
        )
    return DemoSet(demos, names, np.stack(relatives), tool)


def folder_tool(folder: Path) -> ToolGeometry | None:
    """The tool of the folder's tool.json (None without one); DemoFolderError naming the
    file and the field when it cannot be used."""
    path = folder / TOOL_FILE
    if not path.exists():
        return None
    try:
        return read_tool_file(path)
    except ToolError as error:
        raise DemoFolderError(str(error)) from None


def taught_config(
    demo_set: DemoSet,
    steps: int | None = None,
    seed: int = 0,
    folder: str = "",
    context_m: float | None = None,
    samples: int | None = None,
):
    """The node model's configuration for a demonstration set: the scan within
    `context_m` of each node (default: the node crop's radius) as its context, `samples`
    per node (default TAUGHT_SAMPLES), the demonstrated poses relative to their bars as
    its taught habit, the folder's tool as the one its clearance is judged with."""
    from rebartie.pose_sampler.configuration import default_config

    config = default_config("node")
    radius = config.data.crop_radius_m if context_m is None else context_m
    config.data = dataclasses.replace(config.data, context="scene", crop_radius_m=radius)
    quats = tuple(tuple(se3.matrix_to_quat(r).tolist()) for r in demo_set.relatives)
    # 8 samples over 4 views: the chosen pose is the best-agreeing one that lands on a
    # taught pose, and a few samples in ten land on another turn
    tool = None if demo_set.tool is None else demo_set.tool.to_dict()
    config.sampling = dataclasses.replace(
        config.sampling,
        taught_quats_xyzw=quats,
        n_samples=TAUGHT_SAMPLES if samples is None else samples,
        views=4,
        tool=tool,
    )
    changes = {"seed": seed, "demos": len(demo_set.demos), "demos_dir": folder}
    changes |= {"init_from": "node", "learning_rate": 3e-3}
    changes["steps"] = DEMO_STEPS if steps is None else steps
    config.train = dataclasses.replace(config.train, **changes)
    return config


def demo_pairs(folder: Path) -> dict[str, tuple[Path, Path]]:
    """`NAME -> (scan, poses json)` of the folder; a JSON without a scan beside it, or two
    scans of one name, is refused."""
    scans: dict[str, list[Path]] = {}
    for path in folder.iterdir():
        if path.suffix.lower() in SCAN_EXTENSIONS:
            scans.setdefault(path.stem, []).append(path)
    pairs = {}
    for poses in sorted(p for p in folder.glob("*.json") if p.name != TOOL_FILE):
        found = scans.get(poses.stem, [])
        if not found:
            formats = "|".join(e[1:] for e in SCAN_EXTENSIONS)
            raise DemoFolderError(f"{poses}: missing scan: no {poses.stem}.<{formats}> beside it")
        if len(found) > 1:
            raise DemoFolderError(
                f"{poses}: several scans of that name: {sorted(p.name for p in found)}"
            )
        pairs[poses.stem] = (found[0], poses)
    return pairs


def read_poses(path: Path) -> list[np.ndarray]:
    """The demonstrated poses `[(4, 4)]` of a JSON file, in its scan's frame."""
    try:
        document = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DemoFolderError(f"{path}: not a readable JSON file ({error})") from None
    if not isinstance(document, dict) or not isinstance(document.get("poses"), list):
        raise DemoFolderError(
            f'{path}: expected {{"poses": [{{"position": ..., "quat_xyzw": ...}}]}}'
        )
    if not document["poses"]:
        raise DemoFolderError(f"{path}: no poses")
    to_scan = np.eye(4)
    if document.get("camera_to_robot") is not None:
        try:
            to_scan = se3.invert(camera_to_robot_from(document["camera_to_robot"]))
        except (CalibrationError, ValueError, TypeError) as error:
            raise DemoFolderError(f"{path}: camera_to_robot: {error}") from None
    return [
        to_scan @ _pose(entry, f"{path}, pose {i}") for i, entry in enumerate(document["poses"])
    ]


def _pose(entry: object, where: str) -> np.ndarray:
    """A rigid `(4, 4)` of a `{"position", "quat_xyzw"}` entry; DemoFolderError if bad."""
    if not isinstance(entry, dict) or not {"position", "quat_xyzw"} <= entry.keys():
        raise DemoFolderError(f"{where}: expected position and quat_xyzw")
    try:
        position = np.asarray(entry["position"], dtype=np.float64)
        quat = np.asarray(entry["quat_xyzw"], dtype=np.float64)
    except (TypeError, ValueError):
        raise DemoFolderError(f"{where}: position and quat_xyzw must be numbers") from None
    if position.shape != (3,) or quat.shape != (4,) or not np.isfinite([*position, *quat]).all():
        raise DemoFolderError(f"{where}: position needs 3 finite numbers, quat_xyzw 4")
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 1e-3:
        raise DemoFolderError(f"{where}: quat_xyzw of norm {norm:.4g} is not a unit quaternion")
    return se3.pose_to_matrix(position, quat / norm)


def _scan_in_metres(path: Path) -> np.ndarray:
    """The scan's points `(N, 3)` in metres (its unit recognised from its extent)."""
    try:
        points = read_scan(path).points
        return to_metres(points, resolve_units(points, "auto"))
    except (ScanError, UnitsError) as error:
        raise DemoFolderError(f"{path}: {error}") from None


def _checked_pose(pose: np.ndarray, points: np.ndarray, tree: cKDTree, where: str) -> np.ndarray:
    """The bar frame `(4, 4)` of the node a pose ties; DemoFolderError when the pose is
    off the scan or no two bars cross there."""
    gap, _ = tree.query(pose[:3, 3])
    if gap > MAX_POSE_GAP_M:
        raise DemoFolderError(
            f"{where}: tying point {np.round(pose[:3, 3], 4).tolist()} is {gap * 1000:.0f} mm "
            f"from the nearest scan point: far from every bar (a pose in another frame? "
            f"give camera_to_robot for robot-frame poses)"
        )
    frame = node_bar_frame(points, pose)
    if frame is None:
        raise DemoFolderError(
            f"{where}: no two crossing bars fit within 60 mm of the tying point "
            f"{np.round(pose[:3, 3], 4).tolist()}: far from every bar crossing"
        )
    return frame
