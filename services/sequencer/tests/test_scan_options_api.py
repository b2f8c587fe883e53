"""The scan reader's options through `POST /jobs`: `params.scan_options` picks a bag's
topic and message (by index or time), an `intrinsics` file field makes a depth image a
scan; both reach the runner, and a bad option is a 422 naming it. Bags are written by
rosbags, depth images by Open3D."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from fastapi.testclient import TestClient
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
WIDTH, HEIGHT, FOCAL = 64, 48, 60.0


@pytest.fixture
def client(settings, scripted):
    app = create_app(settings, lambda s: Runtime(s, scripted, AlwaysReady(s.services)))
    with TestClient(app) as test_client:
        yield test_client


def _cloud(points: np.ndarray, stamp_s: int):
    """A sensor_msgs/PointCloud2 of float32 x, y, z."""
    types = TYPESTORE.types
    fields = [types["sensor_msgs/msg/PointField"](name=a, offset=4 * k, datatype=7, count=1)
              for k, a in enumerate("xyz")]  # fmt: skip
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=stamp_s, nanosec=0), frame_id="camera"
    )
    data = np.frombuffer(points.astype("<f4").tobytes(), np.uint8)
    return types["sensor_msgs/msg/PointCloud2"](
        header=header, height=1, width=len(points), fields=fields, is_bigendian=False,
        point_step=12, row_step=12 * len(points), data=data, is_dense=True,
    )  # fmt: skip


def _bag(tmp_path, messages: dict[str, list[np.ndarray]]) -> bytes:
    """An MCAP bag written by rosbags: per topic, one cloud a second from t = 1 s."""
    with Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, clouds in messages.items():
            connection = writer.add_connection(
                topic, "sensor_msgs/msg/PointCloud2", typestore=TYPESTORE
            )
            for second, points in enumerate(clouds, start=1):
                message = TYPESTORE.serialize_cdr(_cloud(points, second), connection.msgtype)
                writer.write(connection, second * 10**9, message)
    return next((tmp_path / "bag").glob("*.mcap")).read_bytes()


@pytest.fixture
def two_topic_bag(tmp_path, scan_grid) -> bytes:
    """/front: one 200-point cloud; /rear: 400 points at 1 s, then all 800 at 2 s (all of
    the 2 x 2 grid scan's nodes in each)."""
    points, _ = scan_grid(rows=2, columns=2)
    return _bag(tmp_path, {"/front": [points[::4]], "/rear": [points[::2], points]})


def _submit(client, name: str, data: bytes, scan_options=None, intrinsics=None):
    files = {"scan": (name, data)} | ({"intrinsics": intrinsics} if intrinsics else {})
    params = {} if scan_options is None else {"scan_options": scan_options}
    return client.post("/jobs", files=files, data={"params": json.dumps(params)})


def _succeeded(client, until, response) -> dict:
    assert response.status_code == 202, response.text
    job_id = response.json()["id"]
    return until(lambda: _final(client.get(f"/jobs/{job_id}").json()))


def _final(job: dict) -> dict | None:
    assert job["status"] != "failed", job["error"]
    return job if job["status"] == "succeeded" else None


@pytest.mark.parametrize(
    ("scan_options", "points"),
    [({"topic": "/rear", "message": 1}, 800), ({"topic": "/rear", "time_s": 0.5}, 800),
     ({"topic": "/rear"}, 400), ({"topic": "/front"}, 200)],
)  # fmt: skip
def test_scan_options_pick_the_bag_message_for_intake_and_runner(
    client, until, two_topic_bag, scan_options, points
):
    job = _succeeded(client, until, _submit(client, "cell.mcap", two_topic_bag, scan_options))
    assert job["scan"]["points"] == points and job["result"]["scan_points"] == points
    assert job["params"]["scan_options"]["topic"] == scan_options["topic"]


@pytest.mark.parametrize(
    ("name", "scan_options", "needle"),
    [
        ("cell.mcap", {"topic": "/side"}, "no topic '/side' (PointCloud2 topics: /front, /rear)"),
        ("cell.mcap", None, "choose one with --topic or scan_options.topic"),
        ("cell.mcap", {"topic": "/rear", "message": 5}, "no message 5"),
        ("cell.mcap", {"topic": "/rear", "message": 0, "time_s": 1}, "not both"),
        ("cell.mcap", {"message": -1}, "scan_options.message"),
        ("cell.mcap", {"time_s": "soon"}, "scan_options.time_s"),
        ("cell.mcap", {"frame": 2}, "scan_options.frame"),
        ("grid.xyz", {"topic": "/rear"}, "scan_options.topic applies to ROS bags"),
        ("grid.xyz", {"scan": 1}, "scan_options.scan applies to E57 files"),
    ],
)
def test_bad_scan_options_are_422_naming_the_problem(
    client, two_topic_bag, name, scan_options, needle
):
    data = two_topic_bag if name.endswith(".mcap") else b"0 0 0\n1 0 0\n0 1 0\n"
    response = _submit(client, name, data, scan_options)
    assert response.status_code == 422 and needle in response.json()["detail"], response.text


def _depth_png(tmp_path, scan_grid) -> tuple[bytes, int]:
    """A 16-bit depth PNG (mm, written by Open3D) of the grid scan seen along +y, and how
    many pixels have a return."""
    points, _ = scan_grid(rows=2, columns=2)
    camera = np.stack([points[:, 0], -points[:, 2], points[:, 1]], axis=1)  # looking along y
    u = np.rint(FOCAL * camera[:, 0] / camera[:, 2] + WIDTH / 2).astype(int)
    v = np.rint(FOCAL * camera[:, 1] / camera[:, 2] + HEIGHT / 2).astype(int)
    inside = (u >= 0) & (u < WIDTH) & (v >= 0) & (v < HEIGHT)
    depth = np.zeros((HEIGHT, WIDTH), np.uint16)
    depth[v[inside], u[inside]] = np.rint(camera[inside, 2] * 1000)
    o3d.io.write_image(str(tmp_path / "frame.png"), o3d.geometry.Image(depth))
    return (tmp_path / "frame.png").read_bytes(), int(np.count_nonzero(depth))


CAMERA_JSON = {"fx": FOCAL, "fy": FOCAL, "cx": WIDTH / 2, "cy": HEIGHT / 2,
               "width": WIDTH, "height": HEIGHT}  # fmt: skip
CAMERA_INFO_YAML = (
    f"image_width: {WIDTH}\nimage_height: {HEIGHT}\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
    f"  data: [{FOCAL}, 0, {WIDTH / 2}, 0, {FOCAL}, {HEIGHT / 2}, 0, 0, 1]\n"
)


@pytest.mark.parametrize(
    "intrinsics",
    [("camera.json", json.dumps(CAMERA_JSON)), ("camera_info.yaml", CAMERA_INFO_YAML)],
)
def test_a_depth_image_with_its_intrinsics_is_planned(
    client, until, tmp_path, scan_grid, intrinsics
):
    png, returns = _depth_png(tmp_path, scan_grid)
    assert returns > 100
    job = _succeeded(client, until, _submit(client, "frame.png", png, intrinsics=intrinsics))
    assert job["scan"]["points"] == returns and job["result"]["scan_points"] == returns


@pytest.mark.parametrize(
    ("name", "intrinsics", "needle"),
    [
        ("frame.png", None, "depth image without intrinsics"),
        ("frame.png", ("camera.txt", "fx 1"), "intrinsics 'camera.txt': not a camera file"),
        ("frame.png", ("camera.json", "{}"), "no pinhole intrinsics found"),
        ("frame.png", ("camera.json", "{fx"), "frame.png"),
        ("grid.xyz", ("camera.json", json.dumps(CAMERA_JSON)), "intrinsics apply to depth images"),
    ],
)
def test_bad_depth_uploads_are_422_naming_the_problem(
    client, tmp_path, scan_grid, name, intrinsics, needle
):
    data = _depth_png(tmp_path, scan_grid)[0] if name.endswith(".png") else b"0 0 0\n1 0 0\n"
    response = _submit(client, name, data, intrinsics=intrinsics)
    assert response.status_code == 422 and needle in response.json()["detail"], response.text
