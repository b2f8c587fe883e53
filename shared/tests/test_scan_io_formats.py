"""Scans in the formats robot cells and scanners write, each file made by the real library
(rosbags, laspy + lazrs, pye57, Open3D, Pillow), read back through `read_scan`."""

from __future__ import annotations

import json

import laspy
import numpy as np
import open3d as o3d
import pye57
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from rebartie.shared import se3
from rebartie.shared.cli import main
from rebartie.shared.errors import ScanError
from rebartie.shared.scan_io import read_scan, read_scan_bytes, write_scan
from rebartie.shared.scan_io.options import ScanOptions
from rebartie.shared.scene import generate_scene, suite_specs

FLOAT32_TOL = 1e-6  # float32 coordinates of a scene within a few metres
FLOAT32, FLOAT64, UINT8, INT16 = 7, 8, 2, 3  # sensor_msgs/PointField datatypes


@pytest.fixture(scope="module")
def scene():
    return generate_scene(suite_specs("test-1", 1)[0])


def _nodes(capsys, path, *options: str) -> np.ndarray:
    """Node centers `(K, 3)` that `rebartie perceive` finds in a scan file."""
    assert main(["perceive", str(path), "--json", *options]) == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    return np.array([node["center"] for node in record["nodes"]]).reshape(-1, 3)


@pytest.fixture(scope="module")
def ply_path(scene, tmp_path_factory):
    path = tmp_path_factory.mktemp("ply") / "scene.ply"
    write_scan(path, scene.points)
    return path


_PLY_NODES: list[np.ndarray] = []  # perceived once per session: nodes of the reference PLY


@pytest.fixture
def ply_nodes(ply_path, capsys) -> np.ndarray:
    if not _PLY_NODES:
        _PLY_NODES.append(_nodes(capsys, ply_path))
    return _PLY_NODES[0]


# ----------------------------------------------------------------------------- ROS bags


def _cloud_message(typestore, points, *, big_endian=False, dtype="f4", rgb=None, height=1,
                   intensity=False, frame_id="camera_depth_optical_frame"):  # fmt: skip
    """A PointCloud2 of `points (N, 3)` in the given layout, built from rosbags' own types."""
    types = typestore.types
    order = ">" if big_endian else "<"
    fields = [("x", dtype), ("y", dtype), ("z", dtype)]
    if intensity:
        fields.append(("intensity", "f4"))
    if rgb is not None:
        fields.append(("rgb", "u4"))
    layout = np.dtype([(name, order + kind) for name, kind in fields] + [("pad", "V2")])
    rows = np.zeros(len(points), layout)
    for k, axis in enumerate("xyz"):
        rows[axis] = points[:, k]
    if intensity:
        rows["intensity"] = 1.0
    if rgb is not None:
        channels = np.rint(rgb * 255).astype(np.uint32)
        rows["rgb"] = (channels[:, 0] << 16) | (channels[:, 1] << 8) | channels[:, 2]
    codes = {"f4": FLOAT32, "f8": FLOAT64, "u4": 6}
    point_fields = [
        types["sensor_msgs/msg/PointField"](
            name=name, offset=layout.fields[name][1], datatype=codes[kind], count=1
        )
        for name, kind in fields
    ]
    header_kwargs = {"seq": 0} if "seq" in types["std_msgs/msg/Header"].__dataclass_fields__ else {}
    header = types["std_msgs/msg/Header"](
        **header_kwargs, stamp=types["builtin_interfaces/msg/Time"](sec=100, nanosec=0),
        frame_id=frame_id,
    )  # fmt: skip
    width = len(points) // height
    return types["sensor_msgs/msg/PointCloud2"](
        header=header, height=height, width=width, fields=point_fields,
        is_bigendian=big_endian, point_step=layout.itemsize, row_step=layout.itemsize * width,
        data=np.frombuffer(rows.tobytes(), np.uint8), is_dense=False,
    )  # fmt: skip


def _write_ros2(path, messages, storage):
    """A ROS 2 bag at `path` (a folder) of (topic, message) pairs; returns its data file."""
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    with Ros2Writer(path, version=9, storage_plugin=storage) as writer:
        connections = {}
        for number, (topic, message) in enumerate(messages):
            if topic not in connections:
                connections[topic] = writer.add_connection(
                    topic, message.__msgtype__, typestore=typestore
                )
            raw = typestore.serialize_cdr(message, message.__msgtype__)
            writer.write(connections[topic], (100 + number) * 10**9, raw)
    return next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_ros2_bag_gives_the_nodes_of_the_ply(scene, ply_nodes, tmp_path, capsys, storage):
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    message = _cloud_message(typestore, scene.points, rgb=np.full((len(scene.points), 3), 0.5))
    data_file = _write_ros2(tmp_path / "bag", [("/camera/points", message)], storage)
    scan = read_scan(data_file)
    np.testing.assert_allclose(scan.points, scene.points, atol=FLOAT32_TOL)
    np.testing.assert_allclose(scan.colors, 128 / 255, atol=1e-6)
    assert scan.frame_id == "camera_depth_optical_frame"
    assert read_scan(tmp_path / "bag").frame_id == scan.frame_id  # the bag folder itself
    np.testing.assert_allclose(_nodes(capsys, data_file), ply_nodes, atol=1e-6)


def test_ros1_bag_big_endian_float64_with_intensity(scene, tmp_path):
    typestore = get_typestore(Stores.ROS1_NOETIC)
    message = _cloud_message(typestore, scene.points, big_endian=True, dtype="f8", intensity=True)
    path = tmp_path / "cell.bag"
    with Ros1Writer(path) as writer:
        connection = writer.add_connection("/cloud", message.__msgtype__, typestore=typestore)
        writer.write(connection, 10**9, typestore.serialize_ros1(message, message.__msgtype__))
    scan = read_scan(path)
    np.testing.assert_array_equal(scan.points, scene.points)  # float64 both ways
    assert scan.colors is None and scan.frame_id == "camera_depth_optical_frame"


def test_organised_cloud_with_nan_pixels_and_the_message_picked(scene, tmp_path):
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    frame = np.full((6, 50, 3), np.nan)  # 6 rows of 50 pixels, a third without a return
    frame[:, :35] = scene.points[: 6 * 35].reshape(6, 35, 3)
    first = _cloud_message(typestore, scene.points[:100])
    second = _cloud_message(typestore, frame.reshape(-1, 3), height=6)
    other = _cloud_message(typestore, scene.points[:10])
    data_file = _write_ros2(
        tmp_path / "bag", [("/a", first), ("/a", second), ("/b", other)], StoragePlugin.MCAP
    )
    with pytest.raises(ScanError, match=r"2 PointCloud2 topics .*/a, /b.*--topic"):
        read_scan(data_file)
    scan = read_scan(data_file, options=ScanOptions(topic="/a", message=1))
    assert len(scan) == 6 * 35 and scan.dropped == 6 * 15
    np.testing.assert_allclose(scan.points, frame[:, :35].reshape(-1, 3), atol=FLOAT32_TOL)
    by_time = read_scan(data_file, options=ScanOptions(topic="/a", time_s=0.5))  # from start
    assert len(by_time) == len(scan)


def test_bag_refusals_name_the_problem(scene, tmp_path):
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    text = typestore.types["std_msgs/msg/String"](data="hello")
    cloud = _cloud_message(typestore, scene.points[:10])
    data_file = _write_ros2(
        tmp_path / "bag", [("/chat", text), ("/c", cloud)], StoragePlugin.SQLITE3
    )
    with pytest.raises(ScanError, match=r"no topic '/nowhere'.*PointCloud2 topics: /c"):
        read_scan(data_file, options=ScanOptions(topic="/nowhere"))
    with pytest.raises(ScanError, match="'/chat' holds std_msgs/msg/String, not a point cloud"):
        read_scan(data_file, options=ScanOptions(topic="/chat"))
    with pytest.raises(ScanError, match="1 messages: there is no message 3"):
        read_scan(data_file, options=ScanOptions(message=3))
    truncated = _write_ros2(tmp_path / "bag2", [("/c", cloud)], StoragePlugin.MCAP).read_bytes()
    with pytest.raises(ScanError, match=r"cut.mcap: not a readable ROS bag"):
        read_scan_bytes(truncated[: len(truncated) // 2], "cut.mcap")


# ----------------------------------------------------------------------------- LAS and E57


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz_give_the_nodes_of_the_ply(scene, ply_nodes, tmp_path, capsys, suffix):
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = [1e-6] * 3, scene.points.min(axis=0)
    las = laspy.LasData(header)
    las.x, las.y, las.z = scene.points.T
    las.red = las.green = las.blue = np.full(len(scene.points), 65535, np.uint16)
    path = tmp_path / f"survey{suffix}"
    las.write(path)
    scan = read_scan(path)
    np.testing.assert_allclose(scan.points, scene.points, atol=1e-6)
    np.testing.assert_allclose(scan.colors, 1.0)
    np.testing.assert_allclose(_nodes(capsys, path), ply_nodes, atol=2e-6)


def test_las_with_no_points_is_refused(tmp_path):
    path = tmp_path / "empty.las"
    laspy.LasData(laspy.LasHeader(point_format=0, version="1.2")).write(path)
    with pytest.raises(ScanError, match=r"empty.las: LAS file holds no points"):
        read_scan(path)
    with pytest.raises(ScanError, match=r"x.laz: not a readable LAS/LAZ file"):
        read_scan_bytes(b"LASF" + bytes(100), "x.laz")


def test_e57_second_scan_with_its_pose_applied(scene, tmp_path):
    rotation = se3.random_rotation(np.random.default_rng(3))
    translation = np.array([1.0, -2.0, 0.5])
    path = tmp_path / "site.e57"
    writer = pye57.E57(str(path), mode="w")
    decoy = {f"cartesian{a}": np.zeros(5) + 9 for a in "XYZ"}
    writer.write_scan_raw(decoy, name="decoy")
    data = {f"cartesian{a}": scene.points[:, k].copy() for k, a in enumerate("XYZ")}
    for channel in ("colorRed", "colorGreen", "colorBlue"):
        data[channel] = np.full(len(scene.points), 255, np.uint8)
    writer.write_scan_raw(
        data,
        name="mesh",
        rotation=se3.matrix_to_quat(rotation)[[3, 0, 1, 2]],
        translation=translation,
    )  # fmt: skip  (E57 quaternions are wxyz)
    writer.close()
    scan = read_scan(path, options=ScanOptions(scan=1))
    expected = scene.points @ rotation.T + translation
    np.testing.assert_allclose(scan.points, expected, atol=FLOAT32_TOL)  # E57 float32
    np.testing.assert_allclose(scan.colors, 1.0)
    with pytest.raises(ScanError, match="holds 2 scans: there is no scan 2"):
        read_scan(path, options=ScanOptions(scan=2))
    with pytest.raises(ScanError, match=r"bad.e57: not a readable E57 file"):
        read_scan_bytes(b"ASTM-E57" + bytes(2000), "bad.e57")


# ----------------------------------------------------------------------------- depth images


def _camera_view(points):
    """Points `(N, 3)` seen from 1.2 m in front of the mesh, in the camera frame (z forward)."""
    center = points.mean(axis=0)
    normal = np.linalg.svd(points - center)[2][2]
    camera = se3.make_transform(se3.frame_from_axes(normal, np.array([1.0, 0, 0])),
                                center - 1.2 * normal)  # fmt: skip
    return se3.transform_points(se3.invert(camera), points), camera


def test_depth_png_with_camera_info_yaml_finds_the_nodes(scene, tmp_path, capsys):
    seen, camera = _camera_view(scene.points)
    width = height = 1000
    fx = fy = 900.0
    u = np.rint(fx * seen[:, 0] / seen[:, 2] + width / 2).astype(int)
    v = np.rint(fy * seen[:, 1] / seen[:, 2] + height / 2).astype(int)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    depth = np.zeros((height, width), np.uint16)
    depth[v[inside], u[inside]] = np.rint(seen[inside, 2] * 1000)
    o3d.io.write_image(str(tmp_path / "frame.png"), o3d.geometry.Image(depth))
    info = {"image_width": width, "image_height": height,
            "camera_matrix": {"rows": 3, "cols": 3,
                              "data": [fx, 0, width / 2, 0, fy, height / 2, 0, 0, 1]}}  # fmt: skip
    (tmp_path / "camera_info.yaml").write_text(json.dumps(info))  # JSON is YAML
    with pytest.raises(ScanError, match="depth image without intrinsics"):
        read_scan(tmp_path / "frame.png")
    options = ScanOptions(intrinsics=tmp_path / "camera_info.yaml")
    scan = read_scan(tmp_path / "frame.png", options=options)
    rows, columns = np.nonzero(depth)
    z = depth[rows, columns] / 1000.0
    pinhole = np.stack([(columns - width / 2) * z / fx, (rows - height / 2) * z / fy, z], 1)
    np.testing.assert_allclose(np.sort(scan.points, axis=0), np.sort(pinhole, axis=0), atol=1e-6)
    found = _nodes(capsys, tmp_path / "frame.png", "--intrinsics", str(options.intrinsics))
    truth = se3.transform_points(se3.invert(camera), np.array([n.center for n in scene.nodes]))
    distances = np.linalg.norm(found[:, None] - truth[None], axis=2).min(axis=0)
    assert len(found) == len(truth) and distances.max() < 0.01  # every node within 1 cm


def test_depth_refusals_name_the_problem(tmp_path):
    (tmp_path / "k.json").write_text(json.dumps({"fx": 500, "fy": 500, "cx": 2, "cy": 2,
                                                 "width": 4, "height": 4}))  # fmt: skip
    options = ScanOptions(intrinsics=tmp_path / "k.json")
    o3d.io.write_image(str(tmp_path / "rgb.png"), o3d.geometry.Image(np.zeros((4, 4, 3), np.uint8)))
    with pytest.raises(ScanError, match="colour and 8-bit images are not depth images"):
        read_scan(tmp_path / "rgb.png", options=options)
    np.save(tmp_path / "wide.npy", np.full((4, 6), 1000, np.uint16))
    with pytest.raises(ScanError, match="is 6 x 4 but the intrinsics are for 4 x 4"):
        read_scan(tmp_path / "wide.npy", options=options)
    np.save(tmp_path / "ok.npy", np.full((4, 4), 1500, np.uint16))
    assert np.allclose(read_scan(tmp_path / "ok.npy", options=options).points[:, 2], 1.5)
