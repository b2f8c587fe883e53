"""Bad files of the robot-cell and survey formats against the real stack: a truncated bag,
a wrong topic, a bag without a point cloud, a LAS file with no points, a depth image
without its intrinsics (and with the wrong ones), a scan index past an E57 file's end, an
E57 scan with no cartesian or spherical fields.
Each is sent to the real job API and must get a 4xx whose message names the problem;
`make reliability` counts them. Files are written by rosbags, laspy, pye57 and Open3D."""

from __future__ import annotations

import io
import json
import uuid

import httpx
import laspy
import numpy as np
import open3d as o3d
import pye57
import pytest
from pye57 import libe57
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

pytestmark = pytest.mark.reliability

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
CLOUD = "sensor_msgs/msg/PointCloud2"


def _cloud(points: np.ndarray):
    """A sensor_msgs/PointCloud2 of float32 x, y, z."""
    types = TYPESTORE.types
    fields = [types["sensor_msgs/msg/PointField"](name=a, offset=4 * k, datatype=7, count=1)
              for k, a in enumerate("xyz")]  # fmt: skip
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="camera"
    )
    return types[CLOUD](
        header=header, height=1, width=len(points), fields=fields, is_bigendian=False,
        point_step=12, row_step=12 * len(points), is_dense=True,
        data=np.frombuffer(points.astype("<f4").tobytes(), np.uint8),
    )  # fmt: skip


def _bag(folder, topic: str, message) -> bytes:
    """A one-message ROS 2 MCAP bag written by rosbags."""
    with Writer(folder / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(topic, message.__msgtype__, typestore=TYPESTORE)
        writer.write(connection, 10**9, TYPESTORE.serialize_cdr(message, message.__msgtype__))
    return next((folder / "bag").glob("*.mcap")).read_bytes()


def _empty_las() -> bytes:
    buffer = io.BytesIO()
    laspy.LasData(laspy.LasHeader(point_format=0, version="1.2")).write(buffer)
    return buffer.getvalue()


def _depth_png(folder) -> bytes:
    """A 16-bit depth PNG (mm) written by Open3D: a wall 1 m away."""
    o3d.io.write_image(str(folder / "depth.png"), o3d.geometry.Image(np.full((8, 8), 1000, "u2")))
    return (folder / "depth.png").read_bytes()


def _one_scan_e57(folder, points: np.ndarray) -> bytes:
    writer = pye57.E57(str(folder / "site.e57"), mode="w")
    writer.write_scan_raw({f"cartesian{a}": points[:, k] for k, a in enumerate("XYZ")})
    writer.close()
    return (folder / "site.e57").read_bytes()


def _e57_without_coordinates(folder) -> bytes:
    """A one-scan E57 file whose points hold intensity only, written by libE57Format's node
    API (pye57's own writer always writes cartesian fields)."""
    e57 = pye57.E57(str(folder / "intensity.e57"), mode="w")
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
    return (folder / "intensity.e57").read_bytes()


def bad_format_files(folder, points: np.ndarray) -> dict[str, tuple]:
    """case -> (file name, bytes, params, intrinsics file or None, what the refusal names)."""
    for name in ("good", "chat"):
        (folder / name).mkdir()
    bag = _bag(folder / "good", "/points", _cloud(points))
    chat = _bag(folder / "chat", "/chat", TYPESTORE.types["std_msgs/msg/String"](data="hi"))
    depth = _depth_png(folder)
    wrong_camera = ("camera.json", json.dumps({"fx": 5, "fy": 5, "cx": 2, "cy": 2, "width": 4,
                                               "height": 4}))  # fmt: skip
    return {
        "truncated bag": ("cut.mcap", bag[: len(bag) // 3], None, None, "not a readable ROS bag"),
        "wrong topic": ("cell.mcap", bag, {"topic": "/lidar"}, None, "no topic '/lidar'"),
        "bag message past its end": ("cell.mcap", bag, {"message": 4}, None, "no message 4"),
        "bag without a point cloud": ("chat.mcap", chat, None, None, "no sensor_msgs/PointCloud2"),
        "LAS with no points": ("empty.las", _empty_las(), None, None, "LAS file holds no points"),
        "depth image without intrinsics": ("depth.png", depth, None, None, "without intrinsics"),
        "depth image with another camera's intrinsics": (
            "depth.png",
            depth,
            None,
            wrong_camera,
            "intrinsics are for 4 x 4",
        ),
        "E57 scan past the file's end": (
            "site.e57",
            _one_scan_e57(folder, points),
            {"scan": 2},
            None,
            "there is no scan 2",
        ),
        "E57 with no cartesian fields": (
            "site.e57",
            _e57_without_coordinates(folder),
            None,
            None,
            "E57 scan 0 has no cartesian (cartesianX/Y/Z) or spherical",
        ),
    }


def _post(stack, name, data, scan_options, intrinsics) -> httpx.Response:
    headers = {"Authorization": f"Bearer {stack.api_key}"}
    files = {"scan": (name, data)} | ({"intrinsics": intrinsics} if intrinsics else {})
    params = {"n_samples": 2} | ({"scan_options": scan_options} if scan_options else {})
    form = {"params": json.dumps(params)}
    return httpx.post(f"{stack.url}/jobs", files=files, data=form, headers=headers, timeout=60)


def test_bad_bags_las_e57_and_depth_images_get_a_4xx_naming_the_problem(
    stack, make_grid, tmp_path, record_property
):
    points = np.asarray(make_grid(points=2000)[0], np.float64)
    outcomes = {}
    for case, (name, data, options, intrinsics, needle) in bad_format_files(
        tmp_path, points
    ).items():
        response = _post(stack, name, data, options, intrinsics)
        detail = response.json().get("detail", "")
        assert 400 <= response.status_code < 500, (case, response.status_code, detail)
        assert needle in detail, (case, detail)
        outcomes[case] = f"{response.status_code}: {detail}"
    assert all(p.alive for p in stack.processes.values()), "a bad file killed a process"
    record_property("bad_format_files_tried", len(outcomes))
    record_property("bad_format_files_refused_4xx_naming_the_problem", len(outcomes))
    for case, outcome in outcomes.items():
        print(f"  {case}: {outcome}")
