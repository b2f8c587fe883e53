"""E57 scans whose points are not cartesian: spherical-only scans read into the file's frame,
and scans with no coordinate fields refused. pye57's writer only writes cartesian scans, so
these scans are built with libE57Format's own node API (`pye57.libe57`)."""

from __future__ import annotations

import re
import uuid
from pathlib import Path

import numpy as np
import pye57
import pytest
from pye57 import libe57

from rebartie.shared import se3
from rebartie.shared.errors import ScanError
from rebartie.shared.scan_io import read_scan, read_scan_bytes
from rebartie.shared.scan_io.options import ScanOptions

FLOAT64_TOL = 1e-12  # double-precision fields and pose, ranges of a few metres


def _pose_node(imf: libe57.ImageFile, rotation: np.ndarray, translation: np.ndarray):
    """An E57 pose: rotation `(3, 3)` as a wxyz quaternion, translation `(3,)` in metres."""
    pose = libe57.StructureNode(imf)
    for name, keys, values in (
        ("rotation", "wxyz", se3.matrix_to_quat(rotation)[[3, 0, 1, 2]]),
        ("translation", "xyz", translation),
    ):
        node = libe57.StructureNode(imf)
        for key, value in zip(keys, values, strict=True):
            node.set(key, libe57.FloatNode(imf, float(value)))
        pose.set(name, node)
    return pose


def _field_node(imf: libe57.ImageFile, values: np.ndarray):
    """A prototype field: double floats, or integers bounded by the values."""
    if values.dtype.kind == "f":
        return libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE)
    low, high = int(values.min()), int(values.max())
    return libe57.IntegerNode(imf, low, low, high)


def write_e57_scan(path: Path, fields: dict[str, np.ndarray], pose=None) -> Path:
    """A one-scan E57 file whose points hold exactly `fields` (name -> `(N,)` array), with
    an optional pose (rotation `(3, 3)`, translation `(3,)`), written by libE57Format."""
    e57 = pye57.E57(str(path), mode="w")  # the library's root header, an empty data3D
    imf = e57.image_file
    scan = libe57.StructureNode(imf)
    scan.set("guid", libe57.StringNode(imf, f"{{{uuid.uuid4()}}}"))
    if pose is not None:
        scan.set("pose", _pose_node(imf, *pose))
    prototype = libe57.StructureNode(imf)
    for name, values in fields.items():
        prototype.set(name, _field_node(imf, values))
    points = libe57.CompressedVectorNode(imf, prototype, libe57.VectorNode(imf, True))
    scan.set("points", points)
    e57.data3d.append(scan)
    count = len(next(iter(fields.values())))
    buffers = libe57.VectorSourceDestBuffer()
    for name, values in fields.items():
        column = np.ascontiguousarray(values)
        buffers.append(libe57.SourceDestBuffer(imf, name, column, count, True, True))
    writer = points.writer(buffers)
    writer.write(count)
    writer.close()
    e57.close()
    return path


def test_a_spherical_scan_is_read_into_the_file_frame_with_invalid_points_dropped(tmp_path):
    rng = np.random.default_rng(7)
    n = 200
    distance = rng.uniform(0.5, 5.0, n)
    azimuth = rng.uniform(-np.pi, np.pi, n)
    elevation = rng.uniform(-np.pi / 2, np.pi / 2, n)
    invalid = (rng.random(n) < 0.1).astype(np.int8)  # 1: direction only, no range
    rotation, translation = se3.random_rotation(rng), rng.uniform(-3.0, 3.0, 3)
    fields = {"sphericalRange": distance, "sphericalAzimuth": azimuth,
              "sphericalElevation": elevation, "sphericalInvalidState": invalid}  # fmt: skip
    path = write_e57_scan(tmp_path / "tls.e57", fields, pose=(rotation, translation))

    scan = read_scan(path)
    # ASTM E2807: azimuth from +x towards +y, elevation up from the xy plane
    local = distance[:, None] * np.stack(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
         np.sin(elevation)], axis=1)  # fmt: skip
    expected = (local @ rotation.T + translation)[invalid == 0]
    assert scan.points.dtype == np.float64 and scan.colors is None
    np.testing.assert_allclose(scan.points, expected, rtol=0, atol=FLOAT64_TOL)


@pytest.mark.parametrize(
    ("fields", "holds"),
    [
        (("intensity",), "it holds intensity"),
        (("cartesianX", "cartesianY", "intensity"), "it holds cartesianX, cartesianY, intensity"),
        (("sphericalRange", "sphericalAzimuth"), "it holds sphericalAzimuth, sphericalRange"),
    ],
)
def test_an_e57_scan_without_coordinates_is_refused_naming_what_it_holds(tmp_path, fields, holds):
    values = np.random.default_rng(5).random(10)
    path = write_e57_scan(tmp_path / "site.e57", dict.fromkeys(fields, values))
    problem = re.escape(
        "site.e57: E57 scan 0 has no cartesian (cartesianX/Y/Z) or spherical "
        f"(sphericalRange/Azimuth/Elevation) coordinate fields; {holds}"
    )
    with pytest.raises(ScanError, match=f"{problem}$"):
        read_scan(path)
    with pytest.raises(ScanError, match=f"^{problem}$"):  # an upload, read from its bytes
        read_scan_bytes(path.read_bytes(), "site.e57", options=ScanOptions(scan=0))
