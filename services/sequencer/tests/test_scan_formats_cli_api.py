"""Bags, LAS, E57 and depth images through `POST /jobs` (422 naming the problem for bad
files), and `rebartie plan --out` with a hand-eye calibration, read back with the MCAP
libraries."""

from __future__ import annotations

import io
import json
import uuid

import laspy
import numpy as np
import pye57
import pytest
from fastapi.testclient import TestClient
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from pye57 import libe57
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.shared import se3
from rebartie.shared.cli import main
from rebartie.shared.scene import generate_scene, suite_specs

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture
def client(settings, scripted):
    app = create_app(settings, lambda s: Runtime(s, scripted, AlwaysReady(s.services)))
    with TestClient(app) as test_client:
        yield test_client


def _bag(tmp_path, topic: str, message) -> bytes:
    """The bytes of a one-message ROS 2 MCAP bag written by rosbags."""
    with Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(topic, message.__msgtype__, typestore=TYPESTORE)
        writer.write(connection, 1, TYPESTORE.serialize_cdr(message, message.__msgtype__))
    return next((tmp_path / "bag").glob("*.mcap")).read_bytes()


def _cloud(points: np.ndarray):
    types = TYPESTORE.types
    fields = [types["sensor_msgs/msg/PointField"](name=a, offset=4 * k, datatype=7, count=1)
              for k, a in enumerate("xyz")]  # fmt: skip
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="camera"
    )
    data = np.frombuffer(points.astype("<f4").tobytes(), np.uint8)
    return types["sensor_msgs/msg/PointCloud2"](
        header=header, height=1, width=len(points), fields=fields, is_bigendian=False,
        point_step=12, row_step=12 * len(points), data=data, is_dense=True,
    )  # fmt: skip


def _empty_las() -> bytes:
    buffer = io.BytesIO()
    laspy.LasData(laspy.LasHeader(point_format=0, version="1.2")).write(buffer)
    return buffer.getvalue()


def _e57_of_intensities_only(path) -> bytes:
    """A one-scan E57 file at `path` whose points hold intensity and no coordinates, written
    by libE57Format's node API (pye57's own writer always writes cartesian fields)."""
    e57 = pye57.E57(str(path), mode="w")
    imf = e57.image_file
    prototype = libe57.StructureNode(imf)
    prototype.set("intensity", libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE))
    points = libe57.CompressedVectorNode(imf, prototype, libe57.VectorNode(imf, True))
    scan = libe57.StructureNode(imf)
    scan.set("guid", libe57.StringNode(imf, f"{{{uuid.uuid4()}}}"))
    scan.set("points", points)
    e57.data3d.append(scan)
    intensity = np.linspace(0.0, 1.0, 10)
    buffers = libe57.VectorSourceDestBuffer()
    buffers.append(libe57.SourceDestBuffer(imf, "intensity", intensity, 10, True, True))
    writer = points.writer(buffers)
    writer.write(10)
    writer.close()
    e57.close()
    return path.read_bytes()


def _bad_uploads(tmp_path) -> list[tuple[str, bytes, str]]:
    text = TYPESTORE.types["std_msgs/msg/String"](data="no cloud here")
    good = _bag(tmp_path / "good", "/points", _cloud(np.ones((20, 3))))
    return [
        ("chat.mcap", _bag(tmp_path / "chat", "/chat", text), "no sensor_msgs/PointCloud2 topic"),
        ("cut.mcap", good[: len(good) // 3], "not a readable ROS bag"),
        ("empty.las", _empty_las(), "LAS file holds no points"),
        (
            "site.e57",
            _e57_of_intensities_only(tmp_path / "site.e57"),
            "E57 scan 0 has no cartesian",
        ),
        ("depth.png", (tmp_path / "good" / "bag" / "metadata.yaml").read_bytes(), "intrinsics"),
    ]


def test_bad_bags_las_e57_and_depth_images_are_422_naming_the_problem(client, tmp_path):
    for name, data, needle in _bad_uploads(tmp_path):
        response = client.post("/jobs", files={"scan": (name, data)})
        assert response.status_code == 422, name
        assert needle in response.json()["detail"] and name in response.json()["detail"]


def test_plan_of_an_e57_without_coordinates_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "site.e57"
    _e57_of_intensities_only(path)
    assert main(["plan", str(path), "--samples", "4"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("rebartie plan: error: ") and "\n" not in error
    assert f"{path}: E57 scan 0 has no cartesian" in error and error.endswith("holds intensity")


def test_a_bag_upload_is_queued(client, tmp_path, scan_grid):
    points, _ = scan_grid(rows=2, columns=2)
    response = client.post(
        "/jobs", files={"scan": ("cell.mcap", _bag(tmp_path, "/p", _cloud(points)))}
    )
    assert response.status_code == 202


def test_plan_from_a_bag_to_mcap_in_the_robot_frame(tmp_path, capsys):
    scene = generate_scene(suite_specs("test-1", 1)[0])
    bag = tmp_path / "cell.mcap"
    bag.write_bytes(_bag(tmp_path, "/camera/points", _cloud(scene.points)))
    camera_to_robot = se3.random_transform(np.random.default_rng(11))
    position, quat = se3.matrix_to_pose(camera_to_robot)
    calibration = tmp_path / "handeye.yaml"
    calibration.write_text(
        "transformation: {" + ", ".join(f"{k}: {float(v)!r}" for k, v in
        zip(("x", "y", "z", "qx", "qy", "qz", "qw"), [*position, *quat], strict=True)) + "}\n"
    )  # fmt: skip
    argv = [str(bag), "--samples", "4", "--camera-to-robot", str(calibration)]
    assert main(["plan", *argv, "--out", str(tmp_path / "plan.mcap")]) == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert record["scan_frame_id"] == "camera" and len(record["nodes"]) == len(scene.nodes)
    with (tmp_path / "plan.mcap").open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        poses = {c.topic: m for _, c, _, m in reader.iter_decoded_messages()}[
            "/rebartie/tying_poses"
        ]
    assert poses.header.frame_id == "robot"
    read = [[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
             p.orientation.z, p.orientation.w] for p in poses.poses]  # fmt: skip
    given = [n["pose"]["position"] + n["pose"]["quat_xyzw"] for n in record["nodes"]]
    np.testing.assert_allclose(read, given, atol=1e-6)
    truth = np.array(
        [camera_to_robot[:3, :3] @ n.center + camera_to_robot[:3, 3] for n in scene.nodes]
    )
    found = np.array([n["center"] for n in record["nodes"]])
    assert np.linalg.norm(found[:, None] - truth[None], axis=2).min(axis=0).max() < 0.01


def test_plan_out_with_an_unknown_extension_is_a_one_line_error(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "scan.ply"), "--out", str(tmp_path / "plan.txt")]) == 2
    assert "unknown plan file extension" in capsys.readouterr().err
