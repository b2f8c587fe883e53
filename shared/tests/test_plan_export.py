"""Plan exports read back with the libraries robots and viewers use: csv, mcap (mcap-ros2),
and the hand-eye calibration files that put a plan in the robot frame."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from rebartie.shared import se3
from rebartie.shared.calibration import CalibrationError, load_camera_to_robot
from rebartie.shared.plan_export import PLAN_FORMATS, PlanExportError, export_plan, format_for_path
from rebartie.shared.plan_export.mcap_file import MARKERS_TOPIC, POSES_TOPIC, SCAN_TOPIC

TOL = 1e-6


def _pose(transform: np.ndarray) -> dict:
    position, quat = se3.matrix_to_pose(transform)
    return {"position": position.tolist(), "quat_xyzw": quat.tolist()}


@pytest.fixture
def plan() -> dict:
    """A job result of three nodes in the scan frame, with console fields on the nodes."""
    rng = np.random.default_rng(7)
    nodes = []
    for index, transform in enumerate(se3.random_transform(rng, 3)):
        nodes.append({
            "index": index, "center": transform[:3, 3].tolist(), "frame": _pose(transform),
            "pose": _pose(transform), "confidence": 0.9, "needs_review": index == 1,
            "review_reasons": ["samples disagree", "low clearance"] if index == 1 else [],
            "flags": [], "crop_points": 120, "skipped": index == 2, "approved": index == 0,
        })  # fmt: skip
    return {"frame_id": "scan", "nodes": nodes, "t_prev": None, "t_prev_source": "model",
            "path_length_m": 1.0, "scan_points": 10}  # fmt: skip


def _matrices(nodes: list[dict]) -> np.ndarray:
    return np.stack(
        [se3.pose_to_matrix(n["pose"]["position"], n["pose"]["quat_xyzw"]) for n in nodes]
    )


def _messages(data: bytes) -> dict:
    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    return {channel.topic: (schema.name, message)
            for schema, channel, _, message in reader.iter_decoded_messages()}  # fmt: skip


def test_mcap_pose_array_equals_the_plan_poses(plan):
    points = np.random.default_rng(1).normal(size=(500, 3))
    messages = _messages(export_plan(plan, "mcap", scan_points=points))
    schema, poses = messages[POSES_TOPIC]
    assert schema == "geometry_msgs/msg/PoseArray" and poses.header.frame_id == "scan"
    read = [[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
             p.orientation.z, p.orientation.w] for p in poses.poses]  # fmt: skip
    given = [n["pose"]["position"] + n["pose"]["quat_xyzw"] for n in plan["nodes"]]
    np.testing.assert_allclose(read, given, atol=TOL)
    schema, cloud = messages[SCAN_TOPIC]
    assert schema == "sensor_msgs/msg/PointCloud2" and cloud.width == 500
    xyz = np.frombuffer(bytes(cloud.data), "<f4").reshape(-1, 3)
    np.testing.assert_allclose(xyz, points, atol=TOL)
    schema, markers = messages[MARKERS_TOPIC]
    namespaces = [m.ns for m in markers.markers]
    assert schema == "visualization_msgs/msg/MarkerArray"
    assert namespaces.count("nodes") == namespaces.count("gun") == 3 and "path" in namespaces
    labels = [m.text for m in markers.markers if m.ns == "numbers"]
    assert labels == ["0", "1", "2"]


def test_csv_in_the_robot_frame_with_euler_and_rotation_vector(plan):
    camera_to_robot = se3.random_transform(np.random.default_rng(2))
    rows = list(
        csv.DictReader(
            io.StringIO(export_plan(plan, "csv", camera_to_robot=camera_to_robot).decode())
        )
    )
    expected = camera_to_robot @ _matrices(plan["nodes"])
    for row, transform in zip(rows, expected, strict=True):
        xyz_mm = [float(row[c]) for c in ("x_mm", "y_mm", "z_mm")]
        np.testing.assert_allclose(xyz_mm, transform[:3, 3] * 1000, atol=1e-5)
        euler = [float(row[c]) for c in ("euler_z_deg", "euler_y_deg", "euler_x_deg")]
        from_euler = Rotation.from_euler("ZYX", euler, degrees=True).as_matrix()
        rotvec = [float(row[c]) for c in ("rx_rad", "ry_rad", "rz_rad")]
        quat = [float(row[c]) for c in ("qx", "qy", "qz", "qw")]
        for rotation in (
            from_euler,
            Rotation.from_rotvec(rotvec).as_matrix(),
            se3.quat_to_matrix(quat),
        ):
            np.testing.assert_allclose(rotation, transform[:3, :3], atol=1e-5)
    assert [row["needs_review"] for row in rows] == ["0", "1", "0"]
    assert rows[1]["review_reasons"] == "samples disagree;low clearance"
    assert [row["skipped"] for row in rows] == ["0", "0", "1"]  # console fields pass through


def test_json_in_the_robot_frame_keeps_unknown_fields(plan):
    camera_to_robot = se3.random_transform(np.random.default_rng(4))
    moved = json.loads(export_plan(plan, "json", camera_to_robot=camera_to_robot))
    assert moved["frame_id"] == "robot" and moved["nodes"][0]["approved"] is True
    np.testing.assert_allclose(
        _matrices(moved["nodes"]), camera_to_robot @ _matrices(plan["nodes"]), atol=1e-9
    )
    assert plan["frame_id"] == "scan"  # the caller's plan is left as it was
    already = {**plan, "frame_id": "robot"}  # a job run with camera_to_robot: not moved twice
    assert json.loads(export_plan(already, "json", camera_to_robot=camera_to_robot)) == already


def test_formats_and_refusals(plan):
    assert (
        PLAN_FORMATS["mcap"].extension == ".mcap" and PLAN_FORMATS["csv"].media_type == "text/csv"
    )
    assert format_for_path("out/plan.CSV") == "csv"
    with pytest.raises(PlanExportError, match="unknown plan format 'xlsx'"):
        export_plan(plan, "xlsx")
    with pytest.raises(PlanExportError, match="unknown plan file extension"):
        format_for_path("plan.txt")
    with pytest.raises(PlanExportError, match="no 'nodes' list"):
        export_plan({"frame_id": "scan"}, "csv")
    with pytest.raises(PlanExportError, match="not a rigid transform"):
        export_plan(plan, "csv", camera_to_robot=np.diag([2.0, 1, 1, 1]))


def test_calibration_files_as_the_tools_write_them(tmp_path):
    transform = se3.random_transform(np.random.default_rng(5))
    (position, quat) = se3.matrix_to_pose(transform)
    (tmp_path / "matrix.json").write_text(json.dumps(transform.tolist()))
    x, y, z = map(float, position)
    qx, qy, qz, qw = map(float, quat)
    (tmp_path / "easy_handeye.yaml").write_text(
        f"eye_on_hand: false\nrobot_base_frame: base_link\ntracking_base_frame: camera_link\n"
        f"transformation:\n  qw: {qw!r}\n  qx: {qx!r}\n  qy: {qy!r}\n  qz: {qz!r}\n"
        f"  x: {x!r}\n  y: {y!r}\n  z: {z!r}\n"
    )
    (tmp_path / "tf.yaml").write_text(
        f"transform:\n  translation: {{x: {x!r}, y: {y!r}, z: {z!r}}}\n"
        f"  rotation: {{x: {qx!r}, y: {qy!r}, z: {qz!r}, w: {qw!r}}}\n"
    )
    for name in ("matrix.json", "easy_handeye.yaml", "tf.yaml"):
        np.testing.assert_allclose(load_camera_to_robot(tmp_path / name), transform, atol=1e-12)
    (tmp_path / "hand.yaml").write_text(
        "eye_on_hand: true\ntransformation: {x: 0, y: 0, z: 0, qx: 0, qy: 0, qz: 0, qw: 1}\n"
    )
    with pytest.raises(CalibrationError, match="eye-in-hand"):
        load_camera_to_robot(tmp_path / "hand.yaml")
    (tmp_path / "bad.json").write_text(json.dumps([[1, 0, 0], [0, 1, 0]]))
    with pytest.raises(CalibrationError, match=r"bad.json: a matrix calibration must be 4x4"):
        load_camera_to_robot(tmp_path / "bad.json")
