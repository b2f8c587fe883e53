"""E57 scans (ASTM E2807, terrestrial laser scanners), via `pye57`: one scan of the file,
cartesian or spherical, its pose header applied (points in the file's common frame), points
flagged invalid dropped, colours where present."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rebartie.shared.scan_io.common import FormatError, check_count

_XYZ = ("cartesianX", "cartesianY", "cartesianZ")
_SPHERICAL = ("sphericalRange", "sphericalAzimuth", "sphericalElevation")  # pye57 converts
_RGB = ("colorRed", "colorGreen", "colorBlue")


def _fields(e57: object, index: int) -> set[str]:
    header = e57.get_header(index)  # type: ignore[attr-defined]
    return set(header.point_fields)


def read_e57(path: Path, scan: int, max_points: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Points `(N, 3)` float64 and colours of scan `scan` of an E57 file."""
    import pye57

    try:
        e57 = pye57.E57(str(path))
        n_scans = e57.scan_count
        if scan >= n_scans:
            raise FormatError(f"E57 file holds {n_scans} scans: there is no scan {scan}")
        fields = _fields(e57, scan)
        if not (set(_XYZ) <= fields or set(_SPHERICAL) <= fields):
            raise FormatError(
                f"E57 scan {scan} has no cartesian (cartesianX/Y/Z) or spherical "
                "(sphericalRange/Azimuth/Elevation) coordinate fields; it holds "
                f"{', '.join(sorted(fields)) or 'no fields'}"
            )
        check_count(int(e57.get_header(scan).point_count), max_points)
        colored = set(_RGB) <= fields
        data = e57.read_scan(
            scan, colors=colored, intensity=False, transform=True, ignore_missing_fields=True
        )
    except FormatError:
        raise
    except Exception as error:  # libE57Format's E57Exception, truncated files
        raise FormatError(f"not a readable E57 file ({type(error).__name__}: {error})") from None
    points = np.stack([np.asarray(data[name], dtype=np.float64) for name in _XYZ], axis=1)
    if not colored:
        return points, None
    channels = np.stack([np.asarray(data[name], dtype=np.float64) for name in _RGB], axis=1)
    return points, (channels / 255.0).astype(np.float32)
