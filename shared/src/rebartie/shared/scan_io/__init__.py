"""Point-cloud scans as NumPy arrays: read and write `.ply`, `.pcd`, `.xyz` and `.npz` files.

Each format is decoded by a maintained library where one reads the same files as fast
(pypcd4 for binary and binary_compressed PCD bodies, rosbags, laspy, pye57, Open3D for depth
images), else by NumPy (PLY, ascii PCD, XYZ, NPZ: see each module for the measurement), and
checked by our own code before and after, so that a malformed file is refused with a
`ScanError` that names the file and the problem, never a traceback.

Accepted contents:
- `.ply`: ascii, binary_little_endian or binary_big_endian; a `vertex` element with x, y, z
  (any numeric type) and optionally red, green, blue (uchar 0-255, ushort 0-65535 or
  float 0-1); other properties are ignored and other elements (faces...) are skipped.
- `.pcd`: DATA ascii, binary or binary_compressed (LZF); FIELDS x y z and optionally a
  packed `rgb` or `rgba` field; other fields are ignored.
- `.xyz`: text, whitespace- or comma-separated, 3 columns (x y z) or 6 (x y z r g b);
  colours in [0, 1], or integers 0-255 when any exceeds 1; `#` lines are comments.
- `.npz`: `points (N, 3)` and optional `colors (N, 3)` in [0, 1] (or uint8); never unpickled.

No return: a point whose x, y and z are all zero (how ToF and stereo cameras mark a pixel
without a return) or all NaN (PCL's mark in organised clouds) is dropped and counted in
`Scan.dropped`, however many there are (a real frame often has 30-60 %), in every format,
organised or not. Other non-finite points (some coordinates NaN, or Inf) are dropped and
counted too while they are at most `max_nonfinite_fraction` of the points with a return
(default 0.1 %, stray returns); more than that means a broken export and the file is
refused. Colours must be finite and in [0, 1] (a slack of 1e-6 is clipped).

Units: points are kept in the file's units; `units.resolve_units` recognises metres,
centimetres or millimetres and `units.to_metres` converts.
"""

from rebartie.shared.scan_io.common import (
    DEFAULT_MAX_NONFINITE_FRACTION,
    DEFAULT_MAX_POINTS,
    SCAN_EXTENSIONS,
)
from rebartie.shared.scan_io.lzf import lzf_decompress
from rebartie.shared.scan_io.reading import Scan, read_scan, read_scan_bytes
from rebartie.shared.scan_io.writing import scan_to_bytes, write_scan

__all__ = [
    "DEFAULT_MAX_NONFINITE_FRACTION",
    "DEFAULT_MAX_POINTS",
    "SCAN_EXTENSIONS",
    "Scan",
    "lzf_decompress",
    "read_scan",
    "read_scan_bytes",
    "scan_to_bytes",
    "write_scan",
]
