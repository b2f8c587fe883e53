"""Read a scan file or its bytes into a `Scan`: dispatch on the extension, then shared checks."""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rebartie.shared.errors import ScanError
from rebartie.shared.scan_io.common import (
    DEFAULT_MAX_NONFINITE_FRACTION,
    DEFAULT_MAX_POINTS,
    FormatError,
    checked_colors,
    scan_format,
)
from rebartie.shared.scan_io.depth import DEPTH_EXTENSIONS, intrinsics_from, read_depth
from rebartie.shared.scan_io.e57 import read_e57
from rebartie.shared.scan_io.las import read_las
from rebartie.shared.scan_io.npz import read_npz
from rebartie.shared.scan_io.options import ScanOptions
from rebartie.shared.scan_io.pcd import read_pcd
from rebartie.shared.scan_io.ply import read_ply
from rebartie.shared.scan_io.rosbag import BAG_EXTENSIONS, read_bag
from rebartie.shared.scan_io.xyz import read_xyz

# (data, max_points) -> points (N, 3), colours (N, 3) or None
FormatReader = Callable[[bytes, int], tuple[np.ndarray, np.ndarray | None]]
_READERS: dict[str, FormatReader] = {
    ".ply": read_ply,
    ".pcd": read_pcd,
    ".xyz": read_xyz,
    ".npz": read_npz,
    ".las": read_las,
    ".laz": read_las,
}
# formats whose libraries read from a path (an upload goes through a temporary file)
_PATH_FORMATS = (*BAG_EXTENSIONS, ".e57")
_ROS2_BAG_METADATA = "metadata.yaml"


@dataclass(frozen=True)
class Scan:
    """A point cloud read from a file: `points (N, 3)` float64 in the file's units (metres
    unless the file says otherwise, see `units.py`), `colors (N, 3)` float32 in [0, 1] or
    None, the file's `path`, how many no-return or non-finite points were `dropped` while
    reading, and the sensor `frame_id` where the file names one (ROS bags)."""

    points: np.ndarray
    colors: np.ndarray | None
    path: str
    dropped: int = 0
    frame_id: str | None = None

    def __len__(self) -> int:
        return len(self.points)


def read_scan(
    path: str | Path,
    max_points: int = DEFAULT_MAX_POINTS,
    max_nonfinite_fraction: float = DEFAULT_MAX_NONFINITE_FRACTION,
    options: ScanOptions | None = None,
) -> Scan:
    """Read a scan file (any of `SCAN_EXTENSIONS`, or a ROS 2 bag folder) into a `Scan`,
    the cloud `options` picks where a file holds several; ScanError if unusable."""
    path, options = Path(path), options or ScanOptions()
    if path.is_dir() and (path / _ROS2_BAG_METADATA).is_file():
        return _read_path_format(
            path, ".db3", str(path), options, max_points, max_nonfinite_fraction
        )
    suffix = scan_format(path.name)  # refuse an unknown extension before touching the disk
    if not path.exists():
        raise ScanError(f"{path}: no such file")
    if not path.is_file():
        raise ScanError(f"{path}: not a regular file")
    if suffix in _PATH_FORMATS:
        if path.stat().st_size == 0:
            raise ScanError(f"{path}: file is empty")
        return _read_path_format(
            path, suffix, str(path), options, max_points, max_nonfinite_fraction
        )
    try:
        data = path.read_bytes()
    except OSError as error:
        raise ScanError(f"{path}: cannot read ({error.strerror})") from None
    return parse_scan(data, str(path), path.name, max_points, max_nonfinite_fraction, options)


def read_scan_bytes(
    data: bytes,
    filename: str,
    max_points: int = DEFAULT_MAX_POINTS,
    max_nonfinite_fraction: float = DEFAULT_MAX_NONFINITE_FRACTION,
    options: ScanOptions | None = None,
) -> Scan:
    """Parse the bytes of an uploaded scan file named `filename` (its extension: the format)."""
    options = options or ScanOptions()
    suffix = scan_format(filename)
    if suffix in _PATH_FORMATS and data:
        with tempfile.TemporaryDirectory(prefix="rebartie-scan-") as folder:
            path = Path(folder) / f"upload{suffix}"
            path.write_bytes(bytes(data))
            return _read_path_format(
                path, suffix, filename, options, max_points, max_nonfinite_fraction
            )
    return parse_scan(bytes(data), filename, filename, max_points, max_nonfinite_fraction, options)


def parse_scan(
    data: bytes,
    name: str,
    filename: str,
    max_points: int,
    max_nonfinite_fraction: float,
    options: ScanOptions | None = None,
) -> Scan:
    """Dispatch on the extension of `filename`, then apply the shared checks of `_finish`."""
    suffix = scan_format(filename)
    if not data:
        raise ScanError(f"{name}: file is empty")
    try:
        if suffix in DEPTH_EXTENSIONS:
            points, colors = _read_depth(
                data, suffix, options or ScanOptions(), filename, max_points
            )
        else:
            points, colors = _READERS[suffix](data, max_points)
    except FormatError as error:
        raise ScanError(f"{name}: {error}") from None
    return _finish(name, points, colors, max_points, max_nonfinite_fraction)


def _read_depth(
    data: bytes, suffix: str, options: ScanOptions, filename: str, max_points: int
) -> tuple[np.ndarray, None]:
    """A depth image with the intrinsics `options` name, or the `<stem>.json`/`.yaml` beside it."""
    source = options.intrinsics
    if source is None:
        beside = [Path(filename).with_suffix(s) for s in (".json", ".yaml", ".yml")]
        source = next((p for p in beside if Path(filename).is_file() and p.is_file()), None)
    intrinsics = None if source is None else intrinsics_from(source)
    return read_depth(data, suffix, intrinsics, max_points)


def _read_path_format(
    path: Path,
    suffix: str,
    name: str,
    options: ScanOptions,
    max_points: int,
    max_nonfinite_fraction: float,
) -> Scan:
    """A bag or E57 file, read by its library from `path` (shown as `name`)."""
    try:
        if suffix == ".e57":
            points, colors, frame_id = (*read_e57(path, options.scan, max_points), None)
        else:
            points, colors, frame_id = read_bag(path, options, max_points)
    except FormatError as error:
        raise ScanError(f"{name}: {error}") from None
    return _finish(name, points, colors, max_points, max_nonfinite_fraction, frame_id)


def _finish(
    name: str,
    points: np.ndarray,
    colors: np.ndarray | None,
    max_points: int,
    max_nonfinite_fraction: float,
    frame_id: str | None = None,
) -> Scan:
    """Drop no-return and (few) non-finite points, check colours, count; build the Scan."""
    if len(points) > max_points:  # whatever they hold: the file is larger than allowed
        raise ScanError(f"{name}: {len(points)} points exceed the limit of {max_points}")
    absent = no_return_mask(points)
    keep = ~absent
    nonfinite = keep & ~_finite_mask(points)
    n_bad, n_present = int(nonfinite.sum()), int(keep.sum())
    if n_bad > max_nonfinite_fraction * n_present:
        raise ScanError(
            f"{name}: {n_bad} of {n_present} points have NaN or Inf coordinates "
            f"(more than {max_nonfinite_fraction:.2%} are refused)"
        )
    keep &= ~nonfinite
    every = bool(keep.all())  # the common case: no copy of what the reader gave, if writable
    if colors is not None:
        colors = checked_colors(name, colors if every else colors[keep])
    points = np.require(points if every else points[keep], np.float64, ["C", "W"])
    if len(points) == 0:
        n_absent = int(absent.sum())
        detail = f" ({n_absent} no-return points: all zero or all NaN)" if n_absent else ""
        raise ScanError(f"{name}: holds no points{detail}")
    return Scan(points, colors, name, dropped=int(len(keep) - len(points)), frame_id=frame_id)


def no_return_mask(points: np.ndarray) -> np.ndarray:
    """Mask `(N,)` of the points `(N, 3)` a sensor marks as "no return": all three
    coordinates zero (ToF and stereo cameras) or all NaN (PCL's organised clouds)."""
    x, y, z = np.asarray(points).T  # column by column: six times faster than along axis 1
    return ((x == 0) & (y == 0) & (z == 0)) | (np.isnan(x) & np.isnan(y) & np.isnan(z))


def _finite_mask(points: np.ndarray) -> np.ndarray:
    """Mask `(N,)` of the points `(N, 3)` whose three coordinates are finite."""
    x, y, z = np.asarray(points).T
    return np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
