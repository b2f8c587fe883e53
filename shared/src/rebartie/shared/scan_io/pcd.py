"""PCD scans: read DATA ascii, binary or binary_compressed; write ascii or binary.

Reading is our strict header check, then a decoder per DATA, chosen by measurement on 1M
points (`shared/bench/bench_scan_read.py --libraries`, a shared 2-core machine):
- binary and binary_compressed bodies: pypcd4 (LZF by the C `lzf` library), after our
  checks of the body's size, size words and LZF result: as fast as the NumPy view it
  replaces on binary (0.05 s with our checks), a tenth slower on binary_compressed (it
  copies each field out); Open3D's tensor reader takes 0.3 s. pypcd4's own header parser
  is too loose to trust (it stops after 10 lines, needs COUNT and WIDTH, cuts names at
  ':'), so it is handed a header it composed itself from ours, fields named by position.
- ascii bodies: NumPy's `loadtxt` over the body as one stream and our row and type checks
  (`common.typed_rows`), 1.9 s. pypcd4 (NumPy's `loadtxt` too) and Open3D take 1.8-2.2 s,
  but pypcd4 splits rows on single spaces only (a tab or two spaces refused), and Open3D
  reads a bad value as 0, and a short, missing or extra row as uninitialised memory or
  nothing, without an error.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from typing import TypeVar, cast

import numpy as np
import pypcd4

from rebartie.shared.scan_io.common import (
    FormatError,
    RowField,
    check_count,
    color_bytes,
    numeric_columns,
    row_dtype,
    split_header,
    text_table,
    typed_rows,
    xyz_columns,
)

_PCD_END = re.compile(rb"^DATA[^\n]*\n", re.MULTILINE)
_PCD_TYPES = {"F": "f", "I": "i", "U": "u"}
_PCD_LETTERS = {kind: letter for letter, kind in _PCD_TYPES.items()}
PCD_WRITE_ENCODINGS = ("ascii", "binary")

_Default = TypeVar("_Default", bound=int | None)


@dataclass
class _PcdHeader:
    """The parsed header of a PCD file."""

    fields: list[str]
    dtypes: list[np.dtype]
    counts: list[int]
    width: int
    height: int
    points: int
    data: str

    def row_fields(self) -> list[RowField]:
        """(name, little-endian dtype, COUNT) of each field."""
        return list(zip(self.fields, self.dtypes, self.counts, strict=True))

    def row_dtype(self) -> np.dtype:
        """Structured dtype of one point (sub-arrays for COUNT > 1)."""
        return row_dtype(self.row_fields())


# ----------------------------------------------------------------------------- reading


def read_pcd(data: bytes, max_points: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and colours of a PCD file (organised or not: pixels without a return are
    dropped with every format's, in `reading`)."""
    text, start = split_header(data, _PCD_END, "PCD")
    header = _parse_pcd_header(text)
    check_count(header.points, max_points)
    missing = [axis for axis in "xyz" if axis not in header.fields]
    if missing:
        raise FormatError(f"PCD FIELDS lack {', '.join(missing)}")
    if any(header.counts[header.fields.index(axis)] != 1 for axis in "xyz"):
        raise FormatError("PCD fields x, y, z must have COUNT 1")
    if header.data == "ascii":
        table = _pcd_ascii_rows(data[start:], header)
    else:
        body = memoryview(data)[start:]
        if header.data == "binary":
            _check_binary_size(len(body), header)
        else:
            _check_compressed_sizes(body, header)
        table = _decoded_rows(body, header)
    return xyz_columns(table), _pcd_colors(table)


def _parse_pcd_header(text: str) -> _PcdHeader:
    """Check and parse the header lines of a PCD file."""
    entries: dict[str, list[str]] = {}
    for line in text.splitlines():
        words = line.split()
        if words and not words[0].startswith("#"):
            entries[words[0].upper()] = words[1:]
    for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
        if key not in entries:
            raise FormatError(f"PCD header has no {key} line")
    fields = entries["FIELDS"]
    counts = _pcd_integers(entries.get("COUNT", ["1"] * len(fields)), "COUNT")
    if 0 in counts:
        raise FormatError("PCD COUNT of 0")
    sizes = _pcd_integers(entries["SIZE"], "SIZE")
    if not len(fields) == len(sizes) == len(entries["TYPE"]) == len(counts):
        raise FormatError("PCD FIELDS, SIZE, TYPE and COUNT have different lengths")
    if len(set(fields)) != len(fields):
        raise FormatError("PCD FIELDS repeat a name")
    dtypes = [_pcd_dtype(kind, size) for kind, size in zip(entries["TYPE"], sizes, strict=True)]
    width = _pcd_single(entries, "WIDTH", None)
    height = _pcd_single(entries, "HEIGHT", 1)
    points = _pcd_single(entries, "POINTS", None if width is None else width * height)
    if points is None:
        raise FormatError("PCD header has neither POINTS nor WIDTH")
    if width is not None and width * height != points:
        raise FormatError(f"PCD WIDTH x HEIGHT = {width * height} but POINTS = {points}")
    mode = entries["DATA"][0].lower() if entries["DATA"] else ""
    if mode not in ("ascii", "binary", "binary_compressed"):
        raise FormatError(f"PCD DATA '{mode}' is not ascii, binary or binary_compressed")
    return _PcdHeader(fields, dtypes, counts, width or points, height, points, mode)


def _pcd_integers(words: list[str], key: str) -> list[int]:
    """Non-negative integers of a PCD header line."""
    if not all(word.isdigit() for word in words):
        raise FormatError(f"PCD {key} holds a value that is not a non-negative integer")
    return [int(word) for word in words]


def _pcd_single(entries: dict[str, list[str]], key: str, default: _Default) -> int | _Default:
    """One non-negative integer header value, or `default` when the line is absent."""
    if key not in entries:
        return default
    values = _pcd_integers(entries[key], key)
    if len(values) != 1:
        raise FormatError(f"PCD {key} should hold one value")
    return values[0]


def _pcd_dtype(kind: str, size: int) -> np.dtype:
    """Little-endian NumPy dtype of a PCD TYPE letter and SIZE in bytes."""
    valid = {"F": (4, 8), "I": (1, 2, 4, 8), "U": (1, 2, 4, 8)}
    if kind not in valid or size not in valid[kind]:
        raise FormatError(f"PCD field of TYPE {kind} and SIZE {size} is not supported")
    return np.dtype(f"<{_PCD_TYPES[kind]}{size}")


def _pcd_ascii_rows(body: bytes, header: _PcdHeader) -> np.ndarray:
    """Structured rows of an ASCII PCD body, each value cast to its declared type; NumPy
    parses the body as one stream (splitting it into lines first cost a tenth more)."""
    fields = header.row_fields()
    n_columns = sum(count for _, _, count in fields)
    if not body or body.isspace():
        table = np.empty((0, n_columns))
    else:
        table = numeric_columns(io.BytesIO(body), n_columns, "point")
    if len(table) != header.points:
        raise FormatError(f"header declares {header.points} points but {len(table)} rows follow")
    return typed_rows(table, fields, "point")


def _check_binary_size(available: int, header: _PcdHeader) -> None:
    """Refuse a binary body shorter than the header declares, or a row or more longer."""
    itemsize = header.row_dtype().itemsize
    needed = header.points * itemsize
    if available < needed:
        raise FormatError(
            f"truncated: header declares {header.points} points ({needed} bytes), "
            f"only {available} bytes follow"
        )
    if available - needed >= max(itemsize, 1):
        raise FormatError(
            f"header declares {header.points} points but {available - needed} further bytes follow"
        )


def _check_compressed_sizes(body: memoryview, header: _PcdHeader) -> None:
    """Refuse binary_compressed size words that disagree with the header or the file."""
    if len(body) < 8:
        raise FormatError("truncated: binary_compressed data has no size words")
    compressed, raw = (int(v) for v in np.frombuffer(body, "<u4", 2))
    needed = header.points * header.row_dtype().itemsize
    if raw != needed:
        raise FormatError(
            f"binary_compressed data unpacks to {raw} bytes, {header.points} points need {needed}"
        )
    if len(body) - 8 < compressed:
        raise FormatError(
            f"truncated: {compressed} compressed bytes declared, {len(body) - 8} present"
        )


def _decoded_rows(body: memoryview, header: _PcdHeader) -> np.ndarray:
    """Structured rows of a checked binary or binary_compressed body, decoded by pypcd4.

    pypcd4 reads a header it composed from ours, with the fields named by position (its
    header pattern cuts a name at a ':' or '/'); our row dtype then names them. A
    corrupt LZF stream is the only failure left after the size checks.
    """
    metadata = pypcd4.MetaData.model_validate(
        {
            "fields": tuple(f"f{number}" for number in range(len(header.fields))),
            "size": tuple(dtype.itemsize for dtype in header.dtypes),
            "type": tuple(_PCD_LETTERS[dtype.kind] for dtype in header.dtypes),
            "count": tuple(header.counts),
            "width": header.width,
            "height": header.height,
            "points": header.points,
            "data": header.data,
        }
    )
    stream = io.BytesIO(metadata.compose_header().encode("ascii") + body)
    try:  # pypcd4 asks for a BufferedReader, and only iterates, reads and seeks
        rows = pypcd4.PointCloud.from_fileobj(cast(io.BufferedReader, stream)).pc_data
    except ValueError:  # the C decoder: a literal run or back reference past either end
        raise FormatError("corrupt LZF data: a run or back reference past either end") from None
    except TypeError:  # the C decoder's None: the output did not fit the declared size
        raise FormatError("corrupt LZF data: unpacks to more bytes than declared") from None
    except RuntimeError:  # pypcd4's own check of the decompressed size
        raise FormatError("corrupt LZF data: unpacks to fewer bytes than declared") from None
    return rows.view(header.row_dtype())


def _pcd_colors(table: np.ndarray) -> np.ndarray | None:
    """Colours `(N, 3)` float32 in [0, 1] from a packed `rgb` / `rgba` field (0x00RRGGBB bits)."""
    names = table.dtype.names or ()  # always structured rows, here
    name = next((n for n in ("rgb", "rgba") if n in names), None)
    if name is None:
        return None
    if table.dtype[name].itemsize != 4 or table.dtype[name].shape:
        raise FormatError(f"PCD field '{name}' must be one 4-byte value per point")
    packed = np.ascontiguousarray(table[name]).view("<u4")
    channels = np.stack([(packed >> shift) & 0xFF for shift in (16, 8, 0)], axis=1)
    return (channels / 255.0).astype(np.float32)


# ----------------------------------------------------------------------------- writing


def pcd_bytes(
    points: np.ndarray,
    colors: np.ndarray | None,
    encoding: str,
    size: tuple[int, int] | None = None,
) -> bytes:
    """A PCD v0.7 file: x, y, z as F 4, colours as PCL's packed float `rgb`.

    `size` (width, height) writes an organised cloud, points row by row (NaN xyz: no
    return); by default one row of all the points.

    Coordinates are float32 (0.5 um rounding at 10 m), as PCL, Open3D and CloudCompare all
    read them (Open3D 0.20 reads binary F 8 coordinates as zeros).
    """
    fields = ["x", "y", "z"] + (["rgb"] if colors is not None else [])
    header = [
        "# .PCD v0.7 - Point Cloud Data file format (written by rebartie)",
        "VERSION 0.7",
        f"FIELDS {' '.join(fields)}",
        f"SIZE {' '.join('4' * len(fields))}",
        f"TYPE {' '.join('F' * len(fields))}",
        f"COUNT {' '.join('1' * len(fields))}",
        f"WIDTH {len(points) if size is None else size[0]}",
        f"HEIGHT {1 if size is None else size[1]}",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(points)}",
        f"DATA {encoding}",
    ]
    head = ("\n".join(header) + "\n").encode("ascii")
    rows = np.empty((len(points), len(fields)), "<f4")
    rows[:, :3] = points
    if colors is not None:
        channels = color_bytes(colors).astype(np.uint32)
        packed = (channels[:, 0] << 16) | (channels[:, 1] << 8) | channels[:, 2]
        rows[:, 3] = packed.view("<f4")
    if encoding == "binary":
        return head + rows.tobytes()
    # nine significant digits bring every float32 back bit for bit, packed rgb included
    return head + text_table(rows.astype(np.float64), ["%.9g"] * len(fields))
