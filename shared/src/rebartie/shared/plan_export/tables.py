"""A plan as JSON, and as a CSV table for robot controllers and PLCs."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
from scipy.spatial.transform import Rotation

from rebartie.shared.plan_export.frames import plan_nodes, pose_matrices

CSV_COLUMNS = (
    "index", "x_mm", "y_mm", "z_mm", "qx", "qy", "qz", "qw",
    "euler_z_deg", "euler_y_deg", "euler_x_deg", "rx_rad", "ry_rad", "rz_rad",
    "needs_review", "review_reasons", "flags",
)  # fmt: skip
# node fields the fixed columns above already carry (or that are not scalars)
_CONSUMED = {"index", "pose", "center", "frame", "needs_review", "review_reasons", "flags"}


def plan_json(plan: dict) -> bytes:
    """The plan as indented UTF-8 JSON."""
    return (json.dumps(plan, indent=2) + "\n").encode()


def _extra_columns(nodes: list[dict]) -> list[str]:
    """Scalar node fields beyond the fixed columns (confidence, skipped, approved...), in
    order of first appearance."""
    names: dict[str, None] = {}
    for node in nodes:
        for name, value in node.items():
            if name not in _CONSUMED and (value is None or isinstance(value, str | int | float)):
                names.setdefault(name, None)
    return list(names)


def _cell(value: object) -> object:
    """A CSV cell: booleans as 0/1 (what a PLC reads), lists joined by ';'."""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, list):
        return ";".join(str(item) for item in value)
    return "" if value is None else value


def plan_csv(plan: dict) -> bytes:
    """One row per node in tying order: position mm, quaternion xyzw, intrinsic ZYX Euler
    angles (deg: rotate about z, then the new y, then the new x), rotation vector (rad), the
    review flags, then any further scalar node fields under their own names."""
    nodes = plan_nodes(plan)
    extras = _extra_columns(nodes)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([*CSV_COLUMNS, *extras])
    transforms = pose_matrices(nodes)
    if len(nodes):
        rotations = Rotation.from_matrix(transforms[:, :3, :3])
        eulers, rotvecs = rotations.as_euler("ZYX", degrees=True), rotations.as_rotvec()
        quats = np.array([node["pose"]["quat_xyzw"] for node in nodes], dtype=np.float64)
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)  # the plan's own sign
    for number, node in enumerate(nodes):
        position_mm = transforms[number, :3, 3] * 1000.0
        numbers = np.concatenate([position_mm, quats[number], eulers[number], rotvecs[number]])
        fixed = [node.get("index", number), *(f"{value:.6f}" for value in numbers)]
        flags = [node.get(name, default) for name, default in
                 (("needs_review", False), ("review_reasons", []), ("flags", []))]  # fmt: skip
        writer.writerow([_cell(v) for v in (*fixed, *flags, *(node.get(n) for n in extras))])
    return buffer.getvalue().encode()
