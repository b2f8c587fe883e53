"""PLY and PCD files written by the real libraries (pypcd4, plyfile, Open3D's tensor I/O) read
back identically, and our strict refusals still fire on top of pypcd4's decoding."""

from __future__ import annotations

import io

import numpy as np
import open3d as o3d
import plyfile
import pypcd4
import pytest

from rebartie.shared.errors import ScanError
from rebartie.shared.scan_io import read_scan, read_scan_bytes
from rebartie.shared.scan_io.units import resolve_units
from rebartie.shared.scene import generate_scene, suite_specs

PCD_ENCODINGS = [
    pypcd4.Encoding.ASCII,
    pypcd4.Encoding.BINARY,
    pypcd4.Encoding.BINARY_COMPRESSED,
]
COLOR_STEP = 0.5 / 255 + 1e-6  # a colour written as a 0-255 byte, rounded either way


@pytest.fixture
def cloud() -> tuple[np.ndarray, np.ndarray]:
    """Points (300, 3) float32 metres on a 1/512 m grid and colour bytes (300, 3) uint8,
    seeded (on a grid, as sensors quantise: pypcd4 writes incompressible data as binary)."""
    rng = np.random.default_rng(11)
    points = (np.round(rng.normal(scale=2.0, size=(300, 3)) * 512) / 512).astype(np.float32)
    return points, rng.integers(0, 256, (300, 3)).astype(np.uint8)


def _error(data: bytes, filename: str) -> str:
    """The message of the ScanError raised by reading `data` (which must raise)."""
    with pytest.raises(ScanError) as caught:
        read_scan_bytes(data, filename)
    assert filename in str(caught.value)
    return str(caught.value)


def _pypcd4_file(
    points: np.ndarray, rgb: np.ndarray | None, encoding: pypcd4.Encoding, **extra: np.ndarray
) -> bytes:
    """A PCD of x y z (their dtype), packed rgb and `extra` fields, written by pypcd4.

    rgb is PCL's packed float in binary files, and an integer (as Open3D writes it) in ascii
    ones: pypcd4 prints floats with 10 decimals, which zeroes a packed float's tiny value.
    """
    columns, fields = list(points.T), ["x", "y", "z"]
    if rgb is not None:
        packed = pypcd4.PointCloud.encode_rgb(rgb).ravel()
        columns.append(packed.view(np.uint32) if encoding == "ascii" else packed)
        fields.append("rgb")
    columns += list(extra.values())
    fields += list(extra)
    cloud = pypcd4.PointCloud.from_points(columns, fields, [column.dtype for column in columns])
    buffer = io.BytesIO()
    cloud.save(buffer, encoding=encoding)
    assert f"DATA {encoding.value}\n".encode() in buffer.getvalue()
    return buffer.getvalue()


# ----------------------------------------------------------------------------- pypcd4's writer


@pytest.mark.parametrize("encoding", PCD_ENCODINGS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_pypcd4_files_read_back_identically(cloud, encoding, dtype):
    points, rgb = cloud[0].astype(dtype), cloud[1]
    ring = np.arange(len(points), dtype=np.uint16) % 64
    intensity = np.linspace(0, 1, len(points), dtype=np.float32)
    data = _pypcd4_file(points, rgb, encoding, intensity=intensity, ring=ring)
    scan = read_scan_bytes(data, "lidar.pcd")
    assert scan.dropped == 0
    printed = encoding == "ascii" and dtype == np.float64  # 10 decimals
    np.testing.assert_allclose(scan.points, points, rtol=0, atol=6e-11 if printed else 0)
    np.testing.assert_array_equal(scan.colors, (rgb / 255.0).astype(np.float32))


@pytest.mark.parametrize("encoding", PCD_ENCODINGS)
def test_pypcd4_organised_cloud_with_no_returns(cloud, encoding):
    """A 20 x 15 frame: NaN pixels (PCL's no return) and zero pixels (a ToF camera's)."""
    points = cloud[0].copy()
    points[::3] = np.nan
    points[1::7] = 0.0
    written = pypcd4.PointCloud.from_xyz_points(points)
    organised = pypcd4.PointCloud(written.metadata.derive(width=20, height=15), written.pc_data)
    buffer = io.BytesIO()
    organised.save(buffer, encoding=encoding)
    assert f"DATA {encoding.value}\n".encode() in buffer.getvalue()
    scan = read_scan_bytes(buffer.getvalue(), "frame.pcd")
    absent = np.isnan(points).all(axis=1) | ~points.any(axis=1)
    assert scan.dropped == absent.sum() > 100
    np.testing.assert_array_equal(scan.points, points[~absent])


def test_a_pypcd4_scan_in_millimetres_is_recognised():
    scene = generate_scene(suite_specs("test-1", 1)[0])
    millimetres = (np.round(scene.points * 8000.0) / 8.0).astype(np.float32)  # 1/8 mm steps
    data = _pypcd4_file(millimetres, None, pypcd4.Encoding.BINARY_COMPRESSED)
    assert resolve_units(read_scan_bytes(data, "mm.pcd").points).unit == "mm"


# ----------------------------------------------------------------------------- plyfile's writer


def _plyfile_bytes(elements: list[plyfile.PlyElement], text: bool, byte_order: str) -> bytes:
    buffer = io.BytesIO()
    plyfile.PlyData(elements, text=text, byte_order=byte_order).write(buffer)
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("text", "byte_order"), [(False, "<"), (False, ">"), (True, "=")], ids=["le", "be", "ascii"]
)
@pytest.mark.parametrize("faces", ["none", "after", "before"])
@pytest.mark.parametrize("coordinate", ["f4", "f8"])
def test_plyfile_files_read_back_identically(cloud, text, byte_order, faces, coordinate):
    points, rgb = cloud
    names = ("x", "y", "z", "red", "green", "blue", "intensity")
    kinds = (coordinate,) * 3 + ("u1",) * 3 + ("f4",)
    vertex = np.empty(len(points), list(zip(names, kinds, strict=True)))
    for axis, name in enumerate("xyz"):
        vertex[name] = points[:, axis]
    for channel, name in enumerate(("red", "green", "blue")):
        vertex[name] = rgb[:, channel]
    vertex["intensity"] = 0.5
    elements = [plyfile.PlyElement.describe(vertex, "vertex")]
    # triangles and a quad: lists of varying length, which plyfile writes row by row
    polygons = [np.array([0, 1, 2]), np.array([2, 3, 4, 5]), np.array([5, 6, 7])]
    face = np.empty(len(polygons), [("vertex_indices", "O")])
    face["vertex_indices"] = polygons
    if faces != "none":
        described = plyfile.PlyElement.describe(face, "face")
        elements.insert(0 if faces == "before" else 1, described)
    scan = read_scan_bytes(_plyfile_bytes(elements, text, byte_order), "mesh.ply")
    np.testing.assert_array_equal(scan.points, points.astype(coordinate).astype(np.float64))
    np.testing.assert_array_equal(scan.colors, (rgb / 255.0).astype(np.float32))


# ----------------------------------------------------------------------------- Open3D's writer


@pytest.mark.parametrize(
    ("filename", "options"),
    [
        ("t.ply", {}),
        ("t.ply", {"write_ascii": True}),
        ("t.pcd", {}),
        ("t.pcd", {"write_ascii": True}),
        ("t.pcd", {"compressed": True}),
    ],
)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_open3d_tensor_files_read_back_identically(tmp_path, cloud, filename, options, dtype):
    points, rgb = cloud[0].astype(dtype), cloud[1]
    written = o3d.t.geometry.PointCloud(o3d.core.Tensor(points))
    written.point.colors = o3d.core.Tensor((rgb / 255.0).astype(np.float32))
    written.point.intensity = o3d.core.Tensor(np.full((len(points), 1), 0.25, np.float32))
    path = tmp_path / filename
    assert o3d.t.io.write_point_cloud(str(path), written, **options)
    scan = read_scan(path)
    if filename.endswith(".ply") and options:  # Open3D prints 6 significant digits in PLY
        np.testing.assert_allclose(scan.points, points, rtol=1e-5, atol=1e-6)
    elif options.get("write_ascii") and dtype == np.float64:  # and 10 in PCD
        np.testing.assert_allclose(scan.points, points, rtol=1e-9, atol=1e-12)
    else:
        np.testing.assert_array_equal(scan.points, points.astype(np.float64))
    np.testing.assert_allclose(scan.colors, rgb / 255.0, atol=COLOR_STEP, rtol=0)


# ----------------------------------------------------------------------------- strict refusals


def _split_pcd(data: bytes) -> tuple[bytes, bytes]:
    """A PCD file's header (up to and including the DATA line) and its body."""
    end = data.index(b"\n", data.index(b"\nDATA ") + 1) + 1
    return data[:end], data[end:]


@pytest.mark.parametrize(
    ("encoding", "lie"),
    [
        (pypcd4.Encoding.BINARY, "declares 299 points but 16 further bytes follow"),
        (pypcd4.Encoding.BINARY_COMPRESSED, "unpacks to 4800 bytes, 299 points need 4784"),
    ],
)
def test_truncated_and_lying_pypcd4_files_are_refused(cloud, encoding, lie):
    data = _pypcd4_file(cloud[0], cloud[1], encoding)
    assert "truncated" in _error(data[:-7], "cut.pcd")
    header, body = _split_pcd(data)
    lying = header.replace(b"WIDTH 300", b"WIDTH 299").replace(b"POINTS 300", b"POINTS 299")
    assert lie in _error(lying + body, "lying.pcd")


def test_corrupt_lzf_streams_are_refused_naming_the_problem():
    ones = np.ones((2, 3), np.float32)  # compressible, where two random points are not
    header, body = _split_pcd(_pypcd4_file(ones, None, pypcd4.Encoding.BINARY_COMPRESSED))
    past_either_end = "a run or back reference past either end"
    cases = [  # an LZF control byte n < 32: a literal run of n + 1 bytes
        (bytes([7, 1, 2]), past_either_end),  # 8 literal bytes, 2 there
        (bytes([0, 65, 1 << 5, 5]), past_either_end),  # a back reference 6 bytes before 1
        (bytes([31]) + bytes(32), "unpacks to more bytes than declared"),
        (bytes([7]) + bytes(8), "unpacks to fewer bytes than declared"),
    ]
    for stream, message in cases:
        words = np.array([len(stream), 24], "<u4").tobytes()  # 2 points of x y z float32
        assert f"corrupt LZF data: {message}" in _error(header + words + stream, "lzf.pcd")
    assert len(read_scan_bytes(header + body, "lzf.pcd")) == 2


def test_many_nan_coordinates_in_a_pypcd4_file_are_refused(cloud):
    points = cloud[0].copy()
    points[:5, 2] = np.nan  # 5 of 300 points with a broken coordinate: not a no-return mark
    message = _error(_pypcd4_file(points, None, pypcd4.Encoding.BINARY), "nan.pcd")
    assert "5 of 300 points have NaN or Inf" in message


def _header(*lines: str) -> bytes:
    return ("\n".join(lines) + "\n").encode()


def test_an_rgb_field_that_is_not_one_packed_value_is_refused():
    header = _header(
        "FIELDS x y z rgb", "SIZE 4 4 4 4", "TYPE F F F F", "COUNT 1 1 1 2", "WIDTH 1",
        "POINTS 1", "DATA binary",
    )  # fmt: skip
    message = _error(header + np.zeros(5, "<f4").tobytes(), "rgb.pcd")
    assert "field 'rgb' must be one 4-byte value per point" in message


# ----------------------------------------------------------------------------- beyond pypcd4


@pytest.mark.parametrize(
    "lines",
    [
        ("FIELDS x y z normal/x a:b", "SIZE 4 4 4 4 4", "TYPE F F F F F", "POINTS 2"),
        (
            "VERSION 0.7", "FIELDS x y z normal/x a:b", "SIZE 4 4 4 4 4", "TYPE F F F F F",
            "COUNT 1 1 1 1 1", "WIDTH 2", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", "POINTS 2",
            "SENSOR tof",
        ),
    ],
    ids=["no-count-no-width", "eleven-lines"],
)  # fmt: skip
def test_headers_pypcd4_alone_misreads_are_read_right(lines):
    """pypcd4 needs COUNT and WIDTH, stops after 10 lines and cuts names at ':' or '/': our
    header check reads these headers, pypcd4 decodes the body under one it composed."""
    rows = np.array([(1.0, 2.0, 3.0, 7.0, 9.0)] * 2, "<f4,<f4,<f4,<f4,<f4")
    scan = read_scan_bytes(_header(*lines, "DATA binary") + rows.tobytes(), "odd.pcd")
    np.testing.assert_array_equal(scan.points, [[1, 2, 3], [1, 2, 3]])


def test_ascii_pcd_with_tabs_and_runs_of_spaces_is_read():
    """pypcd4 splits ascii rows on single spaces; NumPy on any whitespace."""
    header = _header(
        "FIELDS x y z rgb", "SIZE 4 4 4 4", "TYPE F F F U", "COUNT 1 1 1 1", "WIDTH 2",
        "HEIGHT 1", "POINTS 2", "DATA ascii",
    )  # fmt: skip
    body = b"1\t2\t3\t16711680\n\n  4  5   6 255 \r\n"
    scan = read_scan_bytes(header + body, "tabs.pcd")
    np.testing.assert_array_equal(scan.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(scan.colors, [[1, 0, 0], [0, 0, 1]])


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (b"1 2 3 300\n4 5 6 1\n", "'ring' holds values that are not uint8"),
        (b"1 2 3 1.5\n4 5 6 1\n", "'ring' holds values that are not uint8"),
        (b"1 2 3 1\n#4 5 6 1\n", "could not convert string '#4'"),
        (b"1 2 3 1\n4 5 6\n", "number of columns changed from 4 to 3 at row 2"),
        (b"1 2 3 1\n", "declares 2 points but 1 rows follow"),
        (b"1 2 3 1\n4 5 6 1\n7 8 9 1\n", "declares 2 points but 3 rows follow"),
        (b"\n  \n", "declares 2 points but 0 rows follow"),
    ],
)
def test_malformed_ascii_pcd_bodies_are_refused(body, message):
    header = _header(
        "FIELDS x y z ring", "SIZE 4 4 4 1", "TYPE F F F U", "WIDTH 2", "POINTS 2", "DATA ascii"
    )
    assert message in _error(header + body, "bad.pcd")
