"""LAS and LAZ scans (ASPRS point clouds, as laser scanners and surveys export them), via
`laspy` with the `lazrs` backend for LAZ: coordinates with the header's scale and offset
applied, colours where the point format has them."""

from __future__ import annotations

import io

import numpy as np

from rebartie.shared.scan_io.common import FormatError, check_count

LAS_EXTENSIONS = (".las", ".laz")


def read_las(data: bytes, max_points: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Points `(N, 3)` float64 and colours `(N, 3)` in [0, 1] (or None) of a LAS/LAZ file."""
    import laspy

    try:
        with laspy.open(io.BytesIO(data)) as reader:
            count = int(reader.header.point_count)
            if count == 0:
                raise FormatError("LAS file holds no points (its header counts 0)")
            check_count(count, max_points)
            cloud = reader.read()
    except FormatError:
        raise
    except Exception as error:  # laspy's LaspyException, lazrs errors, truncated streams
        raise FormatError(
            f"not a readable LAS/LAZ file ({type(error).__name__}: {error})"
        ) from None
    if len(cloud.points) != count:
        raise FormatError(f"truncated: header declares {count} points, {len(cloud.points)} read")
    points = np.stack([np.asarray(cloud.x), np.asarray(cloud.y), np.asarray(cloud.z)], axis=1)
    names = set(cloud.point_format.dimension_names)
    if not {"red", "green", "blue"} <= names:
        return points, None
    channels = np.stack(
        [np.asarray(cloud[c], dtype=np.float64) for c in ("red", "green", "blue")], 1
    )
    # LAS stores 16-bit colour, but many writers put 8-bit values in it
    scale = 255.0 if channels.max(initial=0) <= 255 else 65535.0
    return points, (channels / scale).astype(np.float32)
