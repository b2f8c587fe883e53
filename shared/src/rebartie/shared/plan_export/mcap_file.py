"""A plan as an MCAP file of ROS 2 messages, for Foxglove and RViz (`ros2 bag play`).

Written with the `mcap` and `mcap-ros2-support` libraries; the message definitions come
from `rosbags`' ROS 2 Humble type store, so they are the ones ROS ships. Topics (all in the
plan's frame, "scan" or "robot"):

- `/rebartie/tying_poses`: `geometry_msgs/msg/PoseArray`, the tying poses in tying order;
- `/rebartie/scan`: `sensor_msgs/msg/PointCloud2` (x, y, z float32), when points are given;
- `/rebartie/plan_markers`: `visualization_msgs/msg/MarkerArray`: a sphere and a number per
  node (orange where it needs review, grey where skipped), the path as a line strip, the
  tying gun at each pose as a triangle list.
"""

from __future__ import annotations

import io
import time

import numpy as np
from mcap_ros2.writer import Writer

from rebartie.shared import se3
from rebartie.shared.gun import gun_mesh
from rebartie.shared.plan_export.frames import plan_nodes, pose_matrices

POSES_TOPIC = "/rebartie/tying_poses"
SCAN_TOPIC = "/rebartie/scan"
MARKERS_TOPIC = "/rebartie/plan_markers"
_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32
_SPHERE, _LINE_STRIP, _TRIANGLE_LIST, _TEXT = 2, 4, 11, 9  # visualization_msgs/Marker types
_NODE_DIAMETER_M = 0.02
_COLORS = {  # RGBA
    "node": (0.1, 0.8, 0.2, 1.0),
    "review": (1.0, 0.55, 0.0, 1.0),
    "skipped": (0.5, 0.5, 0.5, 0.6),
    "path": (0.2, 0.5, 1.0, 1.0),
    "label": (1.0, 1.0, 1.0, 1.0),
    "gun": (0.8, 0.8, 0.85, 0.5),
}


def _schema(writer: Writer, typename: str):
    """Register `typename` (e.g. geometry_msgs/msg/Pose) with its ROS 2 definition."""
    from rosbags.typesys import Stores, get_typestore

    text, _digest = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(typename, ros_version=2)
    return writer.register_msgdef(typename, text)


def _header(frame_id: str, stamp_ns: int) -> dict:
    return {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}, "frame_id": frame_id}


def _pose(matrix: np.ndarray) -> dict:
    position, quat = se3.matrix_to_pose(matrix)
    return {
        "position": dict(zip("xyz", position.tolist(), strict=True)),
        "orientation": dict(zip("xyzw", quat.tolist(), strict=True)),
    }


def pose_array(nodes: list[dict], header: dict) -> dict:
    """A PoseArray of the nodes' tying poses, taken as the plan gives them."""
    poses = []
    for node in nodes:
        position, quat = node["pose"]["position"], node["pose"]["quat_xyzw"]
        poses.append({
            "position": dict(zip("xyz", map(float, position), strict=True)),
            "orientation": dict(zip("xyzw", map(float, quat), strict=True)),
        })  # fmt: skip
    return {"header": header, "poses": poses}


def point_cloud(points: np.ndarray, header: dict) -> dict:
    """An unorganised PointCloud2 of points `(N, 3)`, x y z float32 little-endian."""
    cloud = np.ascontiguousarray(points, dtype="<f4")
    fields = [{"name": axis, "offset": 4 * k, "datatype": _FLOAT32, "count": 1}
              for k, axis in enumerate("xyz")]  # fmt: skip
    return {
        "header": header, "height": 1, "width": len(cloud), "fields": fields,
        "is_bigendian": False, "point_step": 12, "row_step": 12 * len(cloud),
        "data": cloud.tobytes(), "is_dense": True,
    }  # fmt: skip


def _marker(header: dict, ns: str, marker_id: int, kind: int, pose: np.ndarray, **extra) -> dict:
    """A Marker with every field of the definition set (defaults where `extra` is silent)."""
    color = dict(zip("rgba", extra.pop("rgba"), strict=True))
    scale = extra.pop("scale", (1.0, 1.0, 1.0))
    marker = {
        "header": header, "ns": ns, "id": marker_id, "type": kind, "action": 0,
        "pose": _pose(pose), "scale": dict(zip("xyz", scale, strict=True)), "color": color,
        "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False, "points": [],
        "colors": [], "text": "", "mesh_resource": "", "mesh_use_embedded_materials": False,
    }  # fmt: skip
    marker.update(extra)
    return marker


def _node_color(node: dict) -> tuple[float, ...]:
    if node.get("skipped"):
        return _COLORS["skipped"]
    return _COLORS["review"] if node.get("needs_review") else _COLORS["node"]


def _points(points: np.ndarray) -> list[dict]:
    return [dict(zip("xyz", point, strict=True)) for point in np.asarray(points).tolist()]


def marker_array(nodes: list[dict], transforms: np.ndarray, header: dict) -> dict:
    """Markers for the nodes `(K,)` at their tying poses `(K, 4, 4)`: sphere, number, gun; and
    the path through the poses."""
    vertices, triangles = gun_mesh()
    gun_points = _points(vertices[triangles.reshape(-1)])
    markers = []
    for number, (node, transform) in enumerate(zip(nodes, transforms, strict=True)):
        size = (_NODE_DIAMETER_M,) * 3
        # the number floats on the camera side of the node, against the approach
        label_at = transform[:3, 3] - 1.5 * _NODE_DIAMETER_M * transform[:3, 2]
        label_pose = se3.make_transform(np.eye(3), label_at)
        text = str(node.get("index", number))
        markers += [
            _marker(header, "nodes", number, _SPHERE, transform, rgba=_node_color(node),
                    scale=size),
            _marker(header, "numbers", number, _TEXT, label_pose, rgba=_COLORS["label"],
                    scale=size, text=text),
            _marker(header, "gun", number, _TRIANGLE_LIST, transform, rgba=_COLORS["gun"],
                    points=gun_points),
        ]  # fmt: skip
    if len(transforms) > 1:
        path = _points(transforms[:, :3, 3])
        markers.append(
            _marker(header, "path", 0, _LINE_STRIP, np.eye(4), rgba=_COLORS["path"],
                    scale=(0.005, 0, 0), points=path)
        )  # fmt: skip
    return {"markers": markers}


def plan_mcap(
    plan: dict,
    scan_points: np.ndarray | None,
    camera_to_robot: np.ndarray | None,
    stamp_ns: int | None = None,
) -> bytes:
    """The MCAP bytes of a plan already in its output frame (see `plan_in_output_frame`);
    `scan_points (N, 3)` in the scan frame, moved by `camera_to_robot` where given."""
    nodes = plan_nodes(plan)
    stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
    frame_id = str(plan.get("frame_id", "scan"))
    header = _header(frame_id, stamp_ns)
    output = io.BytesIO()
    writer = Writer(output)
    poses_schema = _schema(writer, "geometry_msgs/msg/PoseArray")
    writer.write_message(POSES_TOPIC, poses_schema, pose_array(nodes, header), stamp_ns, stamp_ns)
    if scan_points is not None:
        points = np.asarray(scan_points, dtype=np.float64).reshape(-1, 3)
        cloud_frame = frame_id if camera_to_robot is not None or frame_id == "scan" else "scan"
        if camera_to_robot is not None:
            points = se3.transform_points(camera_to_robot, points)
        cloud_schema = _schema(writer, "sensor_msgs/msg/PointCloud2")
        cloud = point_cloud(points, _header(cloud_frame, stamp_ns))
        writer.write_message(SCAN_TOPIC, cloud_schema, cloud, stamp_ns, stamp_ns)
    markers_schema = _schema(writer, "visualization_msgs/msg/MarkerArray")
    markers = marker_array(nodes, pose_matrices(nodes), header)
    writer.write_message(MARKERS_TOPIC, markers_schema, markers, stamp_ns, stamp_ns)
    writer.finish()
    return output.getvalue()
