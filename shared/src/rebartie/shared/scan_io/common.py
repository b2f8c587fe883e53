"""Checks and table helpers the scan formats share: limits, colours, headers, text rows."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from rebartie.shared.errors import ScanError

SCAN_EXTENSIONS = (
    ".ply", ".pcd", ".xyz", ".npz",  # point-cloud files
    ".bag", ".db3", ".mcap",  # ROS bags (sensor_msgs/PointCloud2)
    ".e57", ".las", ".laz",  # laser scanners
    ".png", ".npy",  # depth images in mm, with the camera's intrinsics
)  # fmt: skip
DEFAULT_MAX_POINTS = 10_000_000
DEFAULT_MAX_NONFINITE_FRACTION = 1e-3
_COLOR_SLACK = 1e-6
_MAX_HEADER_BYTES = 1 << 16  # a real header is a few hundred bytes; do not scan a whole blob

RowField = tuple[str, np.dtype, int]  # (name, dtype, count) of one field of a structured row


class FormatError(Exception):
    """A problem found by a format reader; `reading.parse_scan` prefixes the file name."""


def scan_format(filename: str) -> str:
    """The lower-case extension of a scan file name, refused unless it is a known format."""
    suffix = Path(filename).suffix.lower()
    if suffix not in SCAN_EXTENSIONS:
        shown = f"'{suffix}'" if suffix else "no extension"
        expected = ", ".join(SCAN_EXTENSIONS)
        raise ScanError(f"{filename}: unknown scan format {shown} (expected one of {expected})")
    return suffix


def check_count(count: int, max_points: int) -> None:
    """Refuse a declared point count above the limit before allocating anything."""
    if count > max_points:
        raise FormatError(f"{count} points exceed the limit of {max_points}")


def checked_colors(name: str, colors: np.ndarray) -> np.ndarray:
    """Colours `(N, 3)` float32 in [0, 1]; ScanError for non-finite or out-of-range values."""
    if not np.isfinite(colors).all():
        raise ScanError(f"{name}: colours hold NaN or Inf values")
    low, high = float(colors.min(initial=0.0)), float(colors.max(initial=0.0))
    if low < -_COLOR_SLACK or high > 1 + _COLOR_SLACK:
        raise ScanError(f"{name}: colours out of range [0, 1] (found {low:g} to {high:g})")
    return np.clip(colors, 0.0, 1.0).astype(np.float32)


def numeric_columns(lines: list[bytes] | io.BytesIO, n_columns: int, what: str) -> np.ndarray:
    """Parse text rows (lines, or a stream of them: blank lines skipped, `#` not a comment)
    into `(rows, n_columns)` float64; FormatError naming the row."""
    if isinstance(lines, list) and not lines:
        return np.empty((0, n_columns))
    comments = None if isinstance(lines, io.BytesIO) else "#"
    try:
        table = np.loadtxt(lines, dtype=np.float64, ndmin=2, comments=comments)
    except ValueError as error:
        raise FormatError(f"bad {what} data: {error}".split("; use `usecols`")[0]) from None
    if table.shape[1] != n_columns:
        raise FormatError(f"{what} rows have {table.shape[1]} values, expected {n_columns}")
    return table


def text_rows(lines: list[bytes], fields: list[RowField], what: str) -> np.ndarray:
    """Structured rows from text lines, each value checked against and cast to its declared type."""
    return typed_rows(numeric_columns(lines, sum(c for _, _, c in fields), what), fields, what)


def typed_rows(table: np.ndarray, fields: list[RowField], what: str) -> np.ndarray:
    """Structured rows from a float64 table `(rows, columns)`, each value checked against and
    cast to its field's type.

    A packed rgb float keeps its bits through float32.
    """
    rows = np.empty(len(table), row_dtype(fields))
    column = 0
    for name, dtype, count in fields:
        values = table[:, column : column + count]
        if dtype.kind in "iu":
            info = np.iinfo(dtype)
            # NaN fails the equality too, so it is refused here
            if np.any((values < info.min) | (values > info.max) | (values != np.rint(values))):
                raise FormatError(f"{what} property '{name}' holds values that are not {dtype}")
        elif np.any(np.abs(values[np.isfinite(values)]) > np.finfo(dtype).max):
            raise FormatError(f"{what} property '{name}' holds values too large for {dtype}")
        rows[name] = values[:, 0] if count == 1 else values
        column += count
    return rows


def row_dtype(fields: list[RowField]) -> np.dtype:
    """Structured dtype of (name, dtype, count) fields, sub-arrays where count > 1."""
    return np.dtype([(n, d) if c == 1 else (n, d, (c,)) for n, d, c in fields])


def xyz_columns(table: np.ndarray) -> np.ndarray:
    """Coordinates `(N, 3)` float64 from the x, y, z fields of structured rows."""
    return np.stack([np.asarray(table[axis], dtype=np.float64) for axis in "xyz"], axis=1)


def scale_integer_colors(values: np.ndarray) -> np.ndarray:
    """Colour channels `(N, 3)` of an unsigned integer or float dtype as float32 in [0, 1]."""
    if values.dtype.kind == "u":
        return (values / np.iinfo(values.dtype).max).astype(np.float32)
    if values.dtype.kind == "f":
        return values.astype(np.float32)
    raise FormatError(f"colour channels of type {values.dtype} are not supported")


def split_header(data: bytes, end_marker: re.Pattern[bytes], what: str) -> tuple[str, int]:
    """The header text up to and including the line `end_marker` matches, and where data starts."""
    match = end_marker.search(data, 0, _MAX_HEADER_BYTES)
    if match is None:
        raise FormatError(f"no end of {what} header within {_MAX_HEADER_BYTES} bytes")
    try:
        header = data[: match.end()].decode("ascii")
    except UnicodeDecodeError:
        raise FormatError(f"{what} header is not ASCII text") from None
    return header, match.end()


def color_bytes(colors: np.ndarray) -> np.ndarray:
    """Colours `(N, 3)` in [0, 1] as uint8 0-255 (rounded)."""
    return np.rint(colors * 255.0).astype(np.uint8)


def text_table(columns: np.ndarray, formats: list[str]) -> bytes:
    """Rows of numbers as text lines, one format per column."""
    buffer = io.BytesIO()
    np.savetxt(buffer, columns, fmt=formats)
    return buffer.getvalue()
