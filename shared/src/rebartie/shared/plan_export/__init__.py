"""A tying plan (a job result) in the forms robots and their tools consume.

`export_plan(plan, fmt)` turns the job result as a dict (`JobResult.model_dump(mode="json")`,
fields an operator console adds to a node, such as `skipped` or `approved`, passed through)
into the bytes of one of `PLAN_FORMATS`:

- `json`: the plan itself;
- `csv`: one row per node for robot controllers and PLCs: position in mm, quaternion, ZYX
  Euler angles in degrees (KUKA's A, B, C), UR rotation vector in radians, review flags;
- `mcap`: ROS 2 messages for Foxglove and RViz: `geometry_msgs/PoseArray` of the tying
  poses in order, the scan as `sensor_msgs/PointCloud2`, `visualization_msgs/MarkerArray`
  with numbered nodes, the path and the gun.

With `camera_to_robot` (4, 4), the scan frame's pose in the robot base frame, a plan still
in the scan frame and the scan points are moved into the robot frame; a plan already in
the robot frame (a job run with `camera_to_robot`) is kept as it is.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rebartie.shared.plan_export.frames import PlanExportError, plan_in_output_frame
from rebartie.shared.plan_export.tables import plan_csv, plan_json


@dataclass(frozen=True)
class PlanFormat:
    """How a plan format is served: its HTTP `media_type` and file `extension` (with dot)."""

    media_type: str
    extension: str


PLAN_FORMATS: dict[str, PlanFormat] = {
    "json": PlanFormat("application/json", ".json"),
    "csv": PlanFormat("text/csv", ".csv"),
    "mcap": PlanFormat("application/x-mcap", ".mcap"),
}


def _plan_mcap(
    plan: dict, scan_points: np.ndarray | None, camera_to_robot: np.ndarray | None
) -> bytes:
    from rebartie.shared.plan_export.mcap_file import plan_mcap  # the ROS libraries load on use

    return plan_mcap(plan, scan_points, camera_to_robot)


_WRITERS: dict[str, Callable[[dict, np.ndarray | None, np.ndarray | None], bytes]] = {
    "json": lambda plan, _points, _transform: plan_json(plan),
    "csv": lambda plan, _points, _transform: plan_csv(plan),
    "mcap": _plan_mcap,
}


def export_plan(
    plan: dict,
    fmt: str,
    *,
    scan_points: np.ndarray | None = None,
    camera_to_robot: np.ndarray | None = None,
) -> bytes:
    """The bytes of `plan` (a job result dict) in format `fmt` (a key of `PLAN_FORMATS`);
    `scan_points (N, 3)` metres in the scan frame go into formats that carry a cloud (mcap).
    PlanExportError names an unknown format or a malformed plan or transform."""
    if fmt not in PLAN_FORMATS:
        known = ", ".join(PLAN_FORMATS)
        raise PlanExportError(f"unknown plan format '{fmt}' (expected one of {known})")
    plan = plan_in_output_frame(plan, camera_to_robot)
    return _WRITERS[fmt](plan, scan_points, camera_to_robot)


def format_for_path(path: str) -> str:
    """The plan format named by a file's extension; PlanExportError for an unknown one."""
    suffix = "." + path.rsplit(".", 1)[-1].lower() if "." in path else ""
    for name, plan_format in PLAN_FORMATS.items():
        if plan_format.extension == suffix:
            return name
    known = ", ".join(f.extension for f in PLAN_FORMATS.values())
    raise PlanExportError(f"{path}: unknown plan file extension (expected one of {known})")


__all__ = ["PLAN_FORMATS", "PlanExportError", "PlanFormat", "export_plan", "format_for_path"]
