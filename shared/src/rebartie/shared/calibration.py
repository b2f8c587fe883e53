"""The camera-to-robot transform from a hand-eye calibration file.

`load_camera_to_robot(path)` gives the scan (camera) frame's pose in the robot base frame
as a rigid `(4, 4)` matrix, from the files calibration tools write:

- JSON: a 4x4 matrix (nested lists, or under `"matrix"`), or `{"position", "quat_xyzw"}`;
- YAML (`.yaml`/`.yml`): translation + quaternion as easy_handeye writes it
  (`transformation: {x, y, z, qx, qy, qz, qw}`, eye-to-hand), or as a
  `geometry_msgs/Transform` (`translation: {x, y, z}`, `rotation: {x, y, z, w}`, optionally
  under `transform:` as in a TransformStamped, which MoveIt's calibration publishes).

An eye-in-hand calibration (`eye_on_hand: true`) is the camera in the gripper frame, not in
the base frame: it is refused, since the robot's pose at scan time is needed as well.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from rebartie.shared import se3
from rebartie.shared.errors import RebartieError

_UNIT_TOLERANCE = 1e-3
_RIGID_TOLERANCE = 1e-6


class CalibrationError(RebartieError):
    """A calibration file is missing, malformed, or holds no camera-to-robot transform."""


def load_camera_to_robot(path: str | Path) -> np.ndarray:
    """The camera-to-robot transform `(4, 4)` of a calibration file; CalibrationError
    naming the file and the problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise CalibrationError(f"{path}: cannot read the calibration ({error})") from None
    try:
        content = _parse(text, path.suffix.lower())
        return camera_to_robot_from(content)
    except (CalibrationError, ValueError, TypeError) as error:
        raise CalibrationError(f"{path}: {error}") from None


def _parse(text: str, suffix: str) -> Any:
    if suffix in (".yaml", ".yml"):
        import yaml

        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise CalibrationError(f"not valid YAML ({error})") from None
    if suffix == ".json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as error:
            raise CalibrationError(f"not valid JSON ({error})") from None
    raise CalibrationError(f"unknown calibration format '{suffix}' (expected .json or .yaml)")


def camera_to_robot_from(content: Any) -> np.ndarray:
    """The rigid transform `(4, 4)` a parsed calibration holds; ValueError naming what lacks."""
    if isinstance(content, dict):
        if content.get("eye_on_hand") or content.get("parameters", {}).get("eye_on_hand"):
            raise CalibrationError(
                "an eye-in-hand calibration gives the camera in the gripper frame; "
                "compose it with the robot's pose at scan time into a camera-to-robot file"
            )
        for key in ("matrix", "transformation", "transform"):
            if key in content:
                return camera_to_robot_from(content[key])
        if {"x", "y", "z", "qx", "qy", "qz", "qw"} <= content.keys():
            return _from_pose(
                [content[k] for k in "xyz"], [content[k] for k in ("qx", "qy", "qz", "qw")]
            )
        if {"translation", "rotation"} <= content.keys():
            t, r = content["translation"], content["rotation"]
            return _from_pose([t[k] for k in "xyz"], [r[k] for k in "xyzw"])
        if {"position", "quat_xyzw"} <= content.keys():
            return _from_pose(content["position"], content["quat_xyzw"])
        raise CalibrationError(
            "no transform found (expected a 4x4 matrix, x y z qx qy qz qw, "
            "translation + rotation, or position + quat_xyzw)"
        )
    return rigid_matrix(content)


def _from_pose(position: list, quat_xyzw: list) -> np.ndarray:
    position_array = np.asarray(position, dtype=np.float64)
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    if (
        position_array.shape != (3,)
        or quat.shape != (4,)
        or not np.isfinite([*position_array, *quat]).all()
    ):
        raise CalibrationError("translation must be 3 numbers and the quaternion 4, all finite")
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > _UNIT_TOLERANCE:
        raise CalibrationError(f"quaternion of norm {norm:.6g} is not a unit quaternion")
    return se3.pose_to_matrix(position_array, quat / norm)


def rigid_matrix(rows: Any) -> np.ndarray:
    """`rows` as a rigid transform `(4, 4)` float64; CalibrationError if it is not one."""
    matrix = np.asarray(rows, dtype=np.float64)
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise CalibrationError(
            f"a matrix calibration must be 4x4 and finite, got shape {matrix.shape}"
        )
    rotation = matrix[:3, :3]
    if (
        np.abs(rotation.T @ rotation - np.eye(3)).max() > _RIGID_TOLERANCE
        or np.linalg.det(rotation) < 0
        or np.abs(matrix[3] - [0, 0, 0, 1]).max() > _RIGID_TOLERANCE
    ):
        raise CalibrationError(
            "the matrix is not a rigid transform (orthonormal rotation, last row 0 0 0 1)"
        )
    return matrix
