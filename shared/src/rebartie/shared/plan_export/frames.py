"""Plan poses as matrices, and a plan moved from the scan frame into the robot frame."""

from __future__ import annotations

import copy

import numpy as np

from rebartie.shared import se3
from rebartie.shared.calibration import CalibrationError, rigid_matrix
from rebartie.shared.errors import RebartieError


class PlanExportError(RebartieError, ValueError):
    """A plan cannot be exported: unknown format, malformed plan or transform."""


def checked_transform(transform: np.ndarray) -> np.ndarray:
    """`transform` as a rigid `(4, 4)` float64; PlanExportError if it is not one."""
    try:
        return rigid_matrix(transform)
    except CalibrationError as error:
        raise PlanExportError(f"camera_to_robot: {error}") from None


def plan_nodes(plan: dict) -> list[dict]:
    """The plan's nodes in tying order; PlanExportError if the plan has none or lacks poses."""
    nodes = plan.get("nodes") if isinstance(plan, dict) else None
    if not isinstance(nodes, list):
        raise PlanExportError("plan has no 'nodes' list (expected a job result)")
    for number, node in enumerate(nodes):
        pose = node.get("pose") if isinstance(node, dict) else None
        if not isinstance(pose, dict) or "position" not in pose or "quat_xyzw" not in pose:
            raise PlanExportError(f"plan node {number} has no pose (position, quat_xyzw)")
    return nodes


def pose_matrices(nodes: list[dict]) -> np.ndarray:
    """The tying poses `(K, 4, 4)` of plan nodes."""
    if not nodes:
        return np.zeros((0, 4, 4))
    positions = np.array([node["pose"]["position"] for node in nodes], dtype=np.float64)
    quats = np.array([node["pose"]["quat_xyzw"] for node in nodes], dtype=np.float64)
    return se3.pose_to_matrix(positions, quats)


def _moved_pose(transform: np.ndarray, pose: dict) -> dict:
    matrix = transform @ se3.pose_to_matrix(np.array(pose["position"]), np.array(pose["quat_xyzw"]))
    position, quat = se3.matrix_to_pose(matrix)
    return {**pose, "position": position.tolist(), "quat_xyzw": quat.tolist()}


def plan_in_output_frame(plan: dict, camera_to_robot: np.ndarray | None) -> dict:
    """A copy of `plan` in the robot frame when `camera_to_robot` is given and the plan is
    still in the scan frame; else the plan as it is (checked)."""
    nodes = plan_nodes(plan)
    if camera_to_robot is None or plan.get("frame_id", "scan") != "scan":
        return plan
    transform = checked_transform(camera_to_robot)
    moved = copy.deepcopy(plan)
    moved["frame_id"] = "robot"
    for node, source in zip(moved["nodes"], nodes, strict=True):
        node["pose"] = _moved_pose(transform, source["pose"])
        if isinstance(source.get("frame"), dict):
            node["frame"] = _moved_pose(transform, source["frame"])
        if source.get("center") is not None:
            center = np.array([source["center"]], dtype=np.float64)
            node["center"] = se3.transform_points(transform, center)[0].tolist()
    if isinstance(plan.get("t_prev"), dict):
        moved["t_prev"] = _moved_pose(transform, plan["t_prev"])
    return moved
