"""Write points and colours to a scan file, or to the bytes one would hold."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from rebartie.shared.errors import ScanError
from rebartie.shared.scan_io.common import checked_colors, scan_format
from rebartie.shared.scan_io.npz import npz_bytes
from rebartie.shared.scan_io.pcd import PCD_WRITE_ENCODINGS, pcd_bytes
from rebartie.shared.scan_io.ply import PLY_ENCODINGS, ply_bytes
from rebartie.shared.scan_io.xyz import xyz_bytes

# formats with variants (PLY, PCD): the writer, its encodings and the default one
_ENCODED_WRITERS: dict[
    str, tuple[Callable[[np.ndarray, np.ndarray | None, str], bytes], tuple[str, ...], str]
] = {
    ".ply": (ply_bytes, PLY_ENCODINGS, "binary_little_endian"),
    ".pcd": (pcd_bytes, PCD_WRITE_ENCODINGS, "binary"),
}
# formats with a single encoding (XYZ, NPZ)
_PLAIN_WRITERS: dict[str, Callable[[np.ndarray, np.ndarray | None], bytes]] = {
    ".xyz": xyz_bytes,
    ".npz": npz_bytes,
}


def write_scan(
    path: str | Path,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    encoding: str | None = None,
) -> Path:
    """Write points `(N, 3)` metres and colours `(N, 3)` in [0, 1] to a scan file; returns it.

    The extension picks the format; `encoding` picks the PLY variant (default
    binary_little_endian) or the PCD DATA (default binary).
    """
    path = Path(path)
    data = scan_to_bytes(path.name, points, colors, encoding=encoding)
    try:
        path.write_bytes(data)
    except OSError as error:
        raise ScanError(f"{path}: cannot write ({error.strerror})") from None
    return path


def scan_to_bytes(
    filename: str,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    encoding: str | None = None,
) -> bytes:
    """The bytes of the scan file `filename` would hold (see `write_scan`)."""
    suffix = scan_format(filename)
    if suffix in _PLAIN_WRITERS:
        if encoding:
            raise ScanError(f"{filename}: no {suffix} encoding '{encoding}'")
        return _PLAIN_WRITERS[suffix](*_writable(filename, points, colors))
    writer, encodings, default = _ENCODED_WRITERS[suffix]
    encoding = encoding or default
    if encoding not in encodings:
        raise ScanError(f"{filename}: no {suffix} encoding '{encoding}'")
    return writer(*_writable(filename, points, colors), encoding)


def _writable(
    filename: str, points: np.ndarray, colors: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Points float64 and colours float32 checked for shape, finiteness and range."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ScanError(f"cannot write {filename}: points have shape {points.shape}, not (N, 3)")
    if not np.isfinite(points).all():
        raise ScanError(f"cannot write {filename}: points hold NaN or Inf")
    if colors is None:
        return points, None
    colors = np.asarray(colors)
    colors = colors / 255.0 if colors.dtype == np.uint8 else colors.astype(np.float64)
    if colors.shape != points.shape:
        raise ScanError(f"cannot write {filename}: colours {colors.shape}, points {points.shape}")
    return points, checked_colors(f"cannot write {filename}", colors)
