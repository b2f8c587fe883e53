"""Depth images as scans: a 16-bit PNG or a `.npy` array `(H, W)` of depths in millimetres
(0: no return) and the camera's pinhole intrinsics, back-projected with Open3D's
`PointCloud.create_from_depth_image` into points in metres (camera frame: z forward).

Intrinsics files (`intrinsics_from`):
- Open3D's `PinholeCameraIntrinsic` JSON: `width`, `height`, `intrinsic_matrix` (9, by column);
- a camera JSON with `fx`, `fy`, `cx`, `cy` (optional `width`, `height`);
- a ROS `camera_info` YAML, as camera_calibration writes it (`image_width`, `image_height`,
  `camera_matrix: {data: [9]}`) or as the message echoes (`width`, `height`, `k: [9]`).
An optional `depth_scale` (depth units per metre, default 1000: millimetres) overrides.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rebartie.shared.scan_io.common import FormatError, check_count

DEPTH_EXTENSIONS = (".png", ".npy")
_MM_PER_M = 1000.0
_NO_TRUNCATION_M = 1e9


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Focal lengths and principal point in pixels, image size (None: not given), and the
    depth units per metre."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None
    depth_scale: float = _MM_PER_M


def _from_matrix(k: list, width: Any, height: Any, by_column: bool) -> dict:
    matrix = np.asarray(k, dtype=np.float64).reshape(3, 3)
    matrix = matrix.T if by_column else matrix
    return {"fx": matrix[0, 0], "fy": matrix[1, 1], "cx": matrix[0, 2], "cy": matrix[1, 2],
            "width": width, "height": height}  # fmt: skip


def _intrinsic_fields(content: dict) -> dict:
    """fx, fy, cx, cy, width, height from one of the known layouts."""
    if "intrinsic_matrix" in content:  # Open3D, column-major
        return _from_matrix(
            content["intrinsic_matrix"], content.get("width"), content.get("height"), True
        )
    if isinstance(content.get("camera_matrix"), dict):  # camera_calibration_parsers YAML
        width, height = content.get("image_width"), content.get("image_height")
        return _from_matrix(content["camera_matrix"]["data"], width, height, False)
    for key in ("k", "K"):  # sensor_msgs/CameraInfo as echoed
        if key in content:
            return _from_matrix(content[key], content.get("width"), content.get("height"), False)
    if {"fx", "fy", "cx", "cy"} <= content.keys():
        return {k: content.get(k) for k in ("fx", "fy", "cx", "cy", "width", "height")}
    raise FormatError(
        "no pinhole intrinsics found (expected intrinsic_matrix, camera_matrix, k, or fx fy cx cy)"
    )


def intrinsics_from(path: Path) -> PinholeIntrinsics:
    """The intrinsics of a camera JSON or camera_info YAML file; FormatError naming the gap."""
    try:
        text = path.read_text()
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            content = yaml.safe_load(text)
        else:
            content = json.loads(text)
    except Exception as error:  # OSError, JSON or YAML syntax
        raise FormatError(f"intrinsics {path}: cannot read ({error})") from None
    if not isinstance(content, dict):
        raise FormatError(f"intrinsics {path}: not a mapping of camera parameters")
    try:
        fields = _intrinsic_fields(content)
        width, height = (None if fields[k] is None else int(fields[k]) for k in ("width", "height"))
        intrinsics = PinholeIntrinsics(
            fx=float(fields["fx"]), fy=float(fields["fy"]),
            cx=float(fields["cx"]), cy=float(fields["cy"]), width=width, height=height,
            depth_scale=float(content.get("depth_scale", _MM_PER_M)),
        )  # fmt: skip
    except (TypeError, ValueError, KeyError) as error:
        raise FormatError(f"intrinsics {path}: malformed ({error})") from None
    if min(intrinsics.fx, intrinsics.fy, intrinsics.depth_scale) <= 0:
        raise FormatError(f"intrinsics {path}: focal lengths and depth_scale must be positive")
    return intrinsics


def _depth_array(data: bytes, suffix: str) -> np.ndarray:
    """The depth image `(H, W)` of a PNG or .npy file's bytes."""
    if suffix == ".npy":
        try:
            depth = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise FormatError(f"not a readable .npy array ({error})") from None
        if depth.ndim != 2 or depth.dtype.kind not in "uif":
            raise FormatError(
                f"a depth .npy must be a numeric (H, W) array, got {depth.dtype} {depth.shape}"
            )
        return depth
    from PIL import Image, UnidentifiedImageError

    try:
        image = Image.open(io.BytesIO(data))
        depth = np.asarray(image)
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise FormatError(f"not a readable PNG image ({error})") from None
    if depth.ndim != 2 or depth.dtype not in (np.uint16, np.int32, np.uint32):
        raise FormatError(
            f"a depth PNG must be one 16-bit channel, got mode {image.mode}: "
            "colour and 8-bit images are not depth images"
        )
    return depth


def read_depth(
    data: bytes, suffix: str, intrinsics: PinholeIntrinsics | None, max_points: int
) -> tuple[np.ndarray, None]:
    """Points `(N, 3)` metres of a depth image (pixels of depth 0 have no return)."""
    import open3d as o3d

    if intrinsics is None:
        raise FormatError(
            "depth image without intrinsics: give the camera's JSON or camera_info YAML "
            "(--intrinsics FILE, or the intrinsics file field of POST /jobs)"
        )
    depth = _depth_array(data, suffix)
    height, width = depth.shape
    if (intrinsics.width, intrinsics.height) not in ((None, None), (width, height)):
        raise FormatError(
            f"depth image is {width} x {height} but the intrinsics are for "
            f"{intrinsics.width} x {intrinsics.height}"
        )
    check_count(width * height, max_points)
    if depth.dtype.kind == "f" and not np.isfinite(depth).all():
        depth = np.where(np.isfinite(depth), depth, 0)  # NaN/Inf: no return
    image = o3d.geometry.Image(np.ascontiguousarray(depth, dtype=np.float32))  # type: ignore[call-overload]  # an ndarray is a Buffer
    camera = o3d.camera.PinholeCameraIntrinsic(
        width, height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    )
    cloud = o3d.geometry.PointCloud.create_from_depth_image(
        image, camera, depth_scale=intrinsics.depth_scale, depth_trunc=_NO_TRUNCATION_M
    )
    return np.asarray(cloud.points, dtype=np.float64), None
