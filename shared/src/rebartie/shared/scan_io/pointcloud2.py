"""Points and colours of a `sensor_msgs/PointCloud2` message, any field layout."""

from __future__ import annotations

from typing import Any

import numpy as np

from rebartie.shared.scan_io.common import FormatError, check_count, xyz_columns

# sensor_msgs/PointField datatype codes
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def _point_dtype(message: Any) -> np.dtype:
    """The structured dtype of one point: named fields at their offsets, `point_step` bytes."""
    order = ">" if message.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for field in message.fields:
        if not field.name or field.name in names:  # padding, or a repeated name
            continue
        if field.datatype not in _FIELD_TYPES:
            raise FormatError(
                f"PointCloud2 field '{field.name}' has unknown datatype {field.datatype}"
            )
        kind = np.dtype(order + _FIELD_TYPES[field.datatype])
        names.append(field.name)
        formats.append(kind if field.count <= 1 else (kind, (field.count,)))
        offsets.append(field.offset)
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise FormatError(
            f"PointCloud2 has no {', '.join(missing)} field (fields: {', '.join(names)})"
        )
    try:
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": message.point_step}
        )
    except ValueError as error:
        raise FormatError(
            f"PointCloud2 fields do not fit point_step {message.point_step} ({error})"
        ) from None


def _rows(message: Any, dtype: np.dtype) -> np.ndarray:
    """The points `(height * width,)` of the message, rows `row_step` bytes apart."""
    height, width = int(message.height), int(message.width)
    data = np.asarray(message.data, dtype=np.uint8)
    needed = (
        0 if height * width == 0 else (height - 1) * message.row_step + width * message.point_step
    )
    if message.row_step < width * message.point_step or len(data) < needed:
        raise FormatError(
            f"PointCloud2 of {height} x {width} points (point_step {message.point_step}, "
            f"row_step {message.row_step}) needs {needed} data bytes, has {len(data)}"
        )
    grid = np.ndarray((height, width), dtype, data, strides=(message.row_step, message.point_step))
    return grid.reshape(-1)


def _colors(points: np.ndarray) -> np.ndarray | None:
    """Colours `(N, 3)` in [0, 1] from a packed `rgb`/`rgba` field or r, g, b fields."""
    names = points.dtype.names or ()
    packed_name = next((name for name in ("rgb", "rgba") if name in names), None)
    if packed_name is not None:
        packed = points[packed_name]
        if packed.dtype.itemsize != 4:
            raise FormatError(f"PointCloud2 field '{packed_name}' is not 4 bytes")
        bits = packed.astype(packed.dtype.newbyteorder("=")).view(np.uint32)
        channels = np.stack([(bits >> shift) & 0xFF for shift in (16, 8, 0)], axis=1)
        return (channels / 255.0).astype(np.float32)
    if {"r", "g", "b"} <= set(names):
        channels = np.stack([points[c].astype(np.float64) for c in "rgb"], axis=1)
        return (channels / 255.0).astype(np.float32)
    return None


def read_pointcloud2(message: Any, max_points: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Points `(N, 3)` float64 (organised clouds row by row, NaN kept for `reading` to drop)
    and colours of a deserialised PointCloud2 message (float32/64 or integer coordinates,
    either endianness; intensity and other fields are read past)."""
    check_count(int(message.height) * int(message.width), max_points)
    points = _rows(message, _point_dtype(message))
    return xyz_columns(points), _colors(points)
