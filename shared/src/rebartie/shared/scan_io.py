"""Point-cloud scans as NumPy arrays: read and write `.ply`, `.pcd`, `.xyz` and `.npz` files.

Everything is parsed with NumPy so that a malformed file is refused with a `ScanError`
that names the file and the problem, never a traceback.

Accepted contents:
- `.ply`: ascii, binary_little_endian or binary_big_endian; a `vertex` element with x, y, z
  (any numeric type) and optionally red, green, blue (uchar 0-255, ushort 0-65535 or
  float 0-1); other properties are ignored and other elements (faces...) are skipped.
- `.pcd`: DATA ascii, binary or binary_compressed (LZF); FIELDS x y z and optionally a
  packed `rgb` or `rgba` field; other fields are ignored.
- `.xyz`: text, whitespace- or comma-separated, 3 columns (x y z) or 6 (x y z r g b);
  colours in [0, 1], or integers 0-255 when any exceeds 1; `#` lines are comments.
- `.npz`: `points (N, 3)` and optional `colors (N, 3)` in [0, 1] (or uint8); never unpickled.

Non-finite coordinates: points with NaN or Inf coordinates are dropped and counted in
`Scan.dropped` while they are at most `max_nonfinite_fraction` of the file (default 0.1 %,
stray returns); more than that means a broken export and the file is refused. Exception:
in an organised `.pcd` (HEIGHT > 1) an all-NaN point is PCL's mark for a pixel without a
return, so those are always dropped (and counted). Colours must be finite and in [0, 1]
(a slack of 1e-6 is clipped).
"""

from __future__ import annotations

import io
import re
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rebartie.shared.errors import ScanError

SCAN_EXTENSIONS = (".ply", ".pcd", ".xyz", ".npz")
DEFAULT_MAX_POINTS = 10_000_000
DEFAULT_MAX_NONFINITE_FRACTION = 1e-3
_COLOR_SLACK = 1e-6
_MAX_HEADER_BYTES = 1 << 16  # a real header is a few hundred bytes; do not scan a whole blob


@dataclass(frozen=True)
class Scan:
    """A point cloud read from a file: `points (N, 3)` float64 metres, `colors (N, 3)`
    float32 in [0, 1] or None, the file's `path`, and how many non-finite points were
    `dropped` while reading."""

    points: np.ndarray
    colors: np.ndarray | None
    path: str
    dropped: int = 0

    def __len__(self) -> int:
        return len(self.points)


# ----------------------------------------------------------------------------- reading


def read_scan(
    path: str | Path,
    max_points: int = DEFAULT_MAX_POINTS,
    max_nonfinite_fraction: float = DEFAULT_MAX_NONFINITE_FRACTION,
) -> Scan:
    """Read a scan file (`.ply`, `.pcd`, `.xyz`, `.npz`) into a `Scan`; ScanError if unusable."""
    path = Path(path)
    _scan_format(path.name)  # refuse an unknown extension before touching the disk
    if not path.exists():
        raise ScanError(f"{path}: no such file")
    if not path.is_file():
        raise ScanError(f"{path}: not a regular file")
    try:
        data = path.read_bytes()
    except OSError as error:
        raise ScanError(f"{path}: cannot read ({error.strerror})") from None
    return _parse(data, str(path), path.name, max_points, max_nonfinite_fraction)


def read_scan_bytes(
    data: bytes,
    filename: str,
    max_points: int = DEFAULT_MAX_POINTS,
    max_nonfinite_fraction: float = DEFAULT_MAX_NONFINITE_FRACTION,
) -> Scan:
    """Parse the bytes of an uploaded scan file named `filename` (its extension: the format)."""
    return _parse(bytes(data), filename, filename, max_points, max_nonfinite_fraction)


def _scan_format(filename: str) -> str:
    """The lower-case extension of a scan file name, refused unless it is a known format."""
    suffix = Path(filename).suffix.lower()
    if suffix not in SCAN_EXTENSIONS:
        shown = f"'{suffix}'" if suffix else "no extension"
        expected = ", ".join(SCAN_EXTENSIONS)
        raise ScanError(f"{filename}: unknown scan format {shown} (expected one of {expected})")
    return suffix


def _parse(
    data: bytes, name: str, filename: str, max_points: int, max_nonfinite_fraction: float
) -> Scan:
    """Dispatch on the extension, then apply the shared checks of `_finish`."""
    suffix = _scan_format(filename)
    if not data:
        raise ScanError(f"{name}: file is empty")
    reader = {".ply": _read_ply, ".pcd": _read_pcd, ".xyz": _read_xyz, ".npz": _read_npz}[suffix]
    try:
        points, colors, absent = reader(data, max_points)
    except _FormatError as error:
        raise ScanError(f"{name}: {error}") from None
    return _finish(name, points, colors, absent, max_points, max_nonfinite_fraction)


class _FormatError(Exception):
    """A problem found by a format reader; `_parse` prefixes the file name."""


def _check_count(count: int, max_points: int) -> None:
    """Refuse a declared point count above the limit before allocating anything."""
    if count > max_points:
        raise _FormatError(f"{count} points exceed the limit of {max_points}")


def _finish(
    name: str,
    points: np.ndarray,
    colors: np.ndarray | None,
    absent: np.ndarray | None,
    max_points: int,
    max_nonfinite_fraction: float,
) -> Scan:
    """Drop absent and (few) non-finite points, check colours, count and size; build the Scan."""
    keep = np.ones(len(points), bool) if absent is None else ~absent
    nonfinite = keep & ~np.isfinite(points).all(axis=1)
    n_bad, n_present = int(nonfinite.sum()), int(keep.sum())
    if n_bad > max_nonfinite_fraction * n_present:
        raise ScanError(
            f"{name}: {n_bad} of {n_present} points have NaN or Inf coordinates "
            f"(more than {max_nonfinite_fraction:.2%} are refused)"
        )
    keep &= ~nonfinite
    if colors is not None:
        colors = _checked_colors(name, colors[keep])
    points = np.ascontiguousarray(points[keep], dtype=np.float64)
    if len(points) == 0:
        raise ScanError(f"{name}: holds no points")
    if len(points) > max_points:
        raise ScanError(f"{name}: {len(points)} points exceed the limit of {max_points}")
    return Scan(points, colors, name, dropped=int(len(keep) - len(points)))


def _checked_colors(name: str, colors: np.ndarray) -> np.ndarray:
    """Colours `(N, 3)` float32 in [0, 1]; ScanError for non-finite or out-of-range values."""
    if not np.isfinite(colors).all():
        raise ScanError(f"{name}: colours hold NaN or Inf values")
    low, high = float(colors.min(initial=0.0)), float(colors.max(initial=0.0))
    if low < -_COLOR_SLACK or high > 1 + _COLOR_SLACK:
        raise ScanError(f"{name}: colours out of range [0, 1] (found {low:g} to {high:g})")
    return np.clip(colors, 0.0, 1.0).astype(np.float32)


def _numeric_columns(lines: list[bytes], n_columns: int, what: str) -> np.ndarray:
    """Parse text rows into `(len(lines), n_columns)` float64; _FormatError naming the row."""
    if not lines:
        return np.empty((0, n_columns))
    try:
        table = np.loadtxt(lines, dtype=np.float64, ndmin=2)
    except ValueError as error:
        raise _FormatError(f"bad {what} data: {error}".split("; use `usecols`")[0]) from None
    if table.shape[1] != n_columns:
        raise _FormatError(f"{what} rows have {table.shape[1]} values, expected {n_columns}")
    return table


def _text_rows(
    lines: list[bytes], fields: list[tuple[str, np.dtype, int]], what: str
) -> np.ndarray:
    """Structured rows from text lines, each value checked against and cast to its declared type.

    `fields` are (name, dtype, count); a packed rgb float keeps its bits through float32.
    """
    table = _numeric_columns(lines, sum(count for _, _, count in fields), what)
    rows = np.empty(len(lines), _row_dtype(fields))
    column = 0
    for name, dtype, count in fields:
        values = table[:, column : column + count]
        if dtype.kind in "iu":
            info = np.iinfo(dtype)
            # NaN fails the equality too, so it is refused here
            if np.any((values < info.min) | (values > info.max) | (values != np.rint(values))):
                raise _FormatError(f"{what} property '{name}' holds values that are not {dtype}")
        elif np.any(np.abs(values[np.isfinite(values)]) > np.finfo(dtype).max):
            raise _FormatError(f"{what} property '{name}' holds values too large for {dtype}")
        rows[name] = values[:, 0] if count == 1 else values
        column += count
    return rows


def _row_dtype(fields: list[tuple[str, np.dtype, int]]) -> np.dtype:
    """Structured dtype of (name, dtype, count) fields, sub-arrays where count > 1."""
    return np.dtype([(n, d) if c == 1 else (n, d, (c,)) for n, d, c in fields])


def _scale_integer_colors(values: np.ndarray) -> np.ndarray:
    """Colour channels `(N, 3)` of an unsigned integer or float dtype as float32 in [0, 1]."""
    if values.dtype.kind == "u":
        return (values / np.iinfo(values.dtype).max).astype(np.float32)
    if values.dtype.kind == "f":
        return values.astype(np.float32)
    raise _FormatError(f"colour channels of type {values.dtype} are not supported")


def _split_header(data: bytes, end_marker: re.Pattern[bytes], what: str) -> tuple[str, int]:
    """The header text up to and including the line `end_marker` matches, and where data starts."""
    match = end_marker.search(data, 0, _MAX_HEADER_BYTES)
    if match is None:
        raise _FormatError(f"no end of {what} header within {_MAX_HEADER_BYTES} bytes")
    try:
        header = data[: match.end()].decode("ascii")
    except UnicodeDecodeError:
        raise _FormatError(f"{what} header is not ASCII text") from None
    return header, match.end()


# ----------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_ENCODINGS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_END = re.compile(rb"^end_header[ \t]*\r?\n", re.MULTILINE)
_PLY_COLOR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


@dataclass
class _PlyElement:
    """One `element` of a PLY header: its rows' scalar properties and list properties."""

    name: str
    count: int
    properties: list[tuple[str, str, str | None]]  # (name, item type code, list count code)

    def scalar_fields(self, endian: str) -> list[tuple[str, np.dtype, int]]:
        """(name, dtype, 1) of each property; only for elements without list properties."""
        return [(name, np.dtype(endian + code), 1) for name, code, _ in self.properties]

    def row_dtype(self, endian: str) -> np.dtype:
        """Structured dtype of one row; only for elements without list properties."""
        return _row_dtype(self.scalar_fields(endian))

    @property
    def has_lists(self) -> bool:
        return any(count is not None for _, _, count in self.properties)


def _read_ply(data: bytes, max_points: int) -> tuple[np.ndarray, np.ndarray | None, None]:
    """Points and colours of a PLY file's vertex element."""
    if not data.startswith(b"ply"):
        raise _FormatError("not a PLY file (it does not start with 'ply')")
    header, start = _split_header(data, _PLY_END, "PLY")
    encoding, elements = _parse_ply_header(header)
    names = [element.name for element in elements]
    if "vertex" not in names:
        raise _FormatError("PLY header declares no vertex element")
    index = names.index("vertex")
    vertex = elements[index]
    _check_count(vertex.count, max_points)
    names = [name for name, _, _ in vertex.properties]
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise _FormatError(f"vertex element has no {', '.join(missing)} property")
    if vertex.has_lists:
        raise _FormatError("vertex element with list properties is not supported")
    is_last = index == len(elements) - 1
    if encoding == "ascii":
        table = _ply_ascii_vertices(data[start:], elements[:index], vertex, is_last)
    else:
        table = _ply_binary_vertices(data, start, elements[:index], vertex, is_last, encoding)
    return _xyz_columns(table), _ply_colors(table), None


def _parse_ply_header(header: str) -> tuple[str, list[_PlyElement]]:
    """The encoding and the elements declared by a PLY header."""
    encoding, elements = None, []
    for number, line in enumerate(header.splitlines()[1:-1], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) != 3 or words[1] not in _PLY_ENCODINGS or words[2] != "1.0":
                raise _FormatError(f"PLY header line {number}: bad format line '{line}'")
            encoding = words[1]
        elif words[0] == "element":
            elements.append(_ply_element(words, number, line))
        elif words[0] == "property":
            if not elements:
                raise _FormatError(f"PLY header line {number}: property before any element")
            elements[-1].properties.append(_ply_property(words, number, line))
        else:
            raise _FormatError(f"PLY header line {number}: unknown keyword '{words[0]}'")
    if encoding is None:
        raise _FormatError("PLY header has no format line")
    for element in elements:
        names = [name for name, _, _ in element.properties]
        if len(set(names)) != len(names):
            raise _FormatError(f"PLY element '{element.name}' repeats a property name")
    return encoding, elements


def _ply_element(words: list[str], number: int, line: str) -> _PlyElement:
    """An `element NAME COUNT` header line."""
    if len(words) != 3 or not words[2].isdigit():
        raise _FormatError(f"PLY header line {number}: bad element line '{line}'")
    return _PlyElement(words[1], int(words[2]), [])


def _ply_property(words: list[str], number: int, line: str) -> tuple[str, str, str | None]:
    """A `property TYPE NAME` or `property list COUNT_TYPE ITEM_TYPE NAME` header line."""
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return words[2], _PLY_TYPES[words[1]], None
    if len(words) == 5 and words[1] == "list" and {words[2], words[3]} <= _PLY_TYPES.keys():
        if _PLY_TYPES[words[2]][0] == "f":
            raise _FormatError(f"PLY header line {number}: list count of float type")
        return words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]
    raise _FormatError(f"PLY header line {number}: bad property line '{line}'")


def _ply_ascii_vertices(
    body: bytes, before: list[_PlyElement], vertex: _PlyElement, is_last: bool
) -> np.ndarray:
    """Vertex rows `(count, n_properties)` float64 of an ASCII PLY body; earlier rows skipped."""
    lines = [line for line in body.splitlines() if line.strip()]
    skip = sum(element.count for element in before)
    rows = lines[skip : skip + vertex.count]
    if len(rows) < vertex.count:
        raise _FormatError(
            f"truncated: header declares {vertex.count} vertices, "
            f"only {max(len(lines) - skip, 0)} rows follow"
        )
    if is_last and len(lines) > skip + vertex.count:
        raise _FormatError(
            f"header declares {vertex.count} vertices but {len(lines) - skip} rows follow"
        )
    return _text_rows(rows, vertex.scalar_fields("="), "vertex")


def _ply_binary_vertices(
    data: bytes,
    start: int,
    before: list[_PlyElement],
    vertex: _PlyElement,
    is_last: bool,
    encoding: str,
) -> np.ndarray:
    """Vertex rows (structured array) of a binary PLY body; earlier elements skipped."""
    endian = _PLY_ENCODINGS[encoding]
    offset = start
    for element in before:
        offset = _skip_binary_element(data, offset, element, endian)
    dtype = vertex.row_dtype(endian)
    needed, available = vertex.count * dtype.itemsize, len(data) - offset
    if available < needed:
        raise _FormatError(
            f"truncated: header declares {vertex.count} vertices ({needed} bytes), "
            f"only {available} bytes of vertex data follow"
        )
    if is_last and available - needed >= max(dtype.itemsize, 1):
        raise _FormatError(
            f"header declares {vertex.count} vertices but {available - needed} bytes "
            "of further data follow"
        )
    return np.frombuffer(data, dtype=dtype, count=vertex.count, offset=offset)


def _skip_binary_element(data: bytes, offset: int, element: _PlyElement, endian: str) -> int:
    """Byte offset just after a binary element's rows (list lengths read as needed)."""
    if not element.has_lists:
        end = offset + element.count * element.row_dtype(endian).itemsize
    elif element.count == 0:
        end = offset
    else:
        end = _skip_uniform_lists(data, offset, element, endian)
        if end is None:
            end = _skip_rows_one_by_one(data, offset, element, endian)
    if end > len(data):
        raise _FormatError(f"truncated inside element '{element.name}'")
    return end


def _list_row_dtype(element: _PlyElement, lengths: list[int], endian: str) -> np.dtype:
    """Structured dtype of a row whose list properties have the given lengths."""
    fields, lists = [], iter(lengths)
    for name, code, count_code in element.properties:
        if count_code is None:
            fields.append((name, endian + code))
        else:
            fields.append((f"{name}__n", endian + count_code))
            fields.append((name, endian + code, (next(lists),)))
    return np.dtype(fields)


def _first_row_lengths(
    data: bytes, offset: int, element: _PlyElement, endian: str
) -> tuple[list[int], int]:
    """The lengths of the list properties of the row at `offset`, and that row's size in bytes."""
    lengths, cursor = [], offset
    for _, code, count_code in element.properties:
        if count_code is None:
            cursor += np.dtype(code).itemsize
            continue
        count_dtype = np.dtype(endian + count_code)
        if cursor + count_dtype.itemsize > len(data):
            raise _FormatError(f"truncated inside element '{element.name}'")
        length = int(np.frombuffer(data, count_dtype, 1, cursor)[0])
        if length < 0:
            raise _FormatError(f"negative list length in element '{element.name}'")
        lengths.append(length)
        cursor += count_dtype.itemsize + length * np.dtype(code).itemsize
    return lengths, cursor - offset


def _skip_uniform_lists(data: bytes, offset: int, element: _PlyElement, endian: str) -> int | None:
    """End of the element when every row's lists are as long as the first row's, else None.

    The common case (all faces triangles) is then checked with one vectorised view.
    """
    lengths, _ = _first_row_lengths(data, offset, element, endian)
    dtype = _list_row_dtype(element, lengths, endian)
    if offset + element.count * dtype.itemsize > len(data):
        return None
    rows = np.frombuffer(data, dtype, element.count, offset)
    names = [name for name, _, count_code in element.properties if count_code is not None]
    if all(np.all(rows[f"{name}__n"] == n) for name, n in zip(names, lengths, strict=True)):
        return offset + element.count * dtype.itemsize
    return None


def _skip_rows_one_by_one(data: bytes, offset: int, element: _PlyElement, endian: str) -> int:
    """End of an element with lists of varying length, walking its rows."""
    for _ in range(element.count):
        _, size = _first_row_lengths(data, offset, element, endian)
        offset += size
    return offset


def _xyz_columns(table: np.ndarray) -> np.ndarray:
    """Coordinates `(N, 3)` float64 from the x, y, z fields of structured rows."""
    return np.stack([np.asarray(table[axis], dtype=np.float64) for axis in "xyz"], axis=1)


def _ply_colors(table: np.ndarray) -> np.ndarray | None:
    """Colours `(N, 3)` float32 in [0, 1] from red, green, blue (or diffuse_*), if present."""
    names = table.dtype.names or ()
    for channels in _PLY_COLOR_NAMES:
        present = [channel in names for channel in channels]
        if not any(present):
            continue
        if not all(present):
            raise _FormatError(f"vertex element has only some of {', '.join(channels)}")
        types = {table.dtype[channel] for channel in channels}
        if len(types) != 1:
            raise _FormatError("colour properties have different types")
        return _scale_integer_colors(np.stack([table[c] for c in channels], axis=1))
    return None


# ----------------------------------------------------------------------------- PCD

_PCD_END = re.compile(rb"^DATA[^\n]*\n", re.MULTILINE)
_PCD_TYPES = {"F": "f", "I": "i", "U": "u"}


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

    def row_fields(self) -> list[tuple[str, np.dtype, int]]:
        """(name, little-endian dtype, COUNT) of each field."""
        return list(zip(self.fields, self.dtypes, self.counts, strict=True))

    def row_dtype(self) -> np.dtype:
        """Structured dtype of one point (sub-arrays for COUNT > 1)."""
        return _row_dtype(self.row_fields())


def _read_pcd(data: bytes, max_points: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Points, colours and the mask of absent (organised NaN) points of a PCD file."""
    text, start = _split_header(data, _PCD_END, "PCD")
    header = _parse_pcd_header(text)
    _check_count(header.points, max_points)
    missing = [axis for axis in "xyz" if axis not in header.fields]
    if missing:
        raise _FormatError(f"PCD FIELDS lack {', '.join(missing)}")
    if any(header.counts[header.fields.index(axis)] != 1 for axis in "xyz"):
        raise _FormatError("PCD fields x, y, z must have COUNT 1")
    body = data[start:]
    if header.data == "ascii":
        table = _pcd_ascii_rows(body, header)
    elif header.data == "binary":
        table = _pcd_binary_rows(body, header)
    else:
        table = _pcd_compressed_rows(body, header)
    points = _xyz_columns(table)
    absent = np.isnan(points).all(axis=1) if header.height > 1 else np.zeros(len(points), bool)
    return points, _pcd_colors(table), absent


def _parse_pcd_header(text: str) -> _PcdHeader:
    """Check and parse the header lines of a PCD file."""
    entries: dict[str, list[str]] = {}
    for line in text.splitlines():
        words = line.split()
        if words and not words[0].startswith("#"):
            entries[words[0].upper()] = words[1:]
    for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
        if key not in entries:
            raise _FormatError(f"PCD header has no {key} line")
    fields = entries["FIELDS"]
    counts = _pcd_integers(entries.get("COUNT", ["1"] * len(fields)), "COUNT")
    if 0 in counts:
        raise _FormatError("PCD COUNT of 0")
    sizes = _pcd_integers(entries["SIZE"], "SIZE")
    if not len(fields) == len(sizes) == len(entries["TYPE"]) == len(counts):
        raise _FormatError("PCD FIELDS, SIZE, TYPE and COUNT have different lengths")
    if len(set(fields)) != len(fields):
        raise _FormatError("PCD FIELDS repeat a name")
    dtypes = [_pcd_dtype(kind, size) for kind, size in zip(entries["TYPE"], sizes, strict=True)]
    width = _pcd_single(entries, "WIDTH", None)
    height = _pcd_single(entries, "HEIGHT", 1)
    points = _pcd_single(entries, "POINTS", None if width is None else width * height)
    if points is None:
        raise _FormatError("PCD header has neither POINTS nor WIDTH")
    if width is not None and width * height != points:
        raise _FormatError(f"PCD WIDTH x HEIGHT = {width * height} but POINTS = {points}")
    mode = entries["DATA"][0].lower() if entries["DATA"] else ""
    if mode not in ("ascii", "binary", "binary_compressed"):
        raise _FormatError(f"PCD DATA '{mode}' is not ascii, binary or binary_compressed")
    return _PcdHeader(fields, dtypes, counts, width or points, height, points, mode)


def _pcd_integers(words: list[str], key: str) -> list[int]:
    """Non-negative integers of a PCD header line."""
    if not all(word.isdigit() for word in words):
        raise _FormatError(f"PCD {key} holds a value that is not a non-negative integer")
    return [int(word) for word in words]


def _pcd_single(entries: dict[str, list[str]], key: str, default: int | None) -> int | None:
    """One non-negative integer header value, or `default` when the line is absent."""
    if key not in entries:
        return default
    values = _pcd_integers(entries[key], key)
    if len(values) != 1:
        raise _FormatError(f"PCD {key} should hold one value")
    return values[0]


def _pcd_dtype(kind: str, size: int) -> np.dtype:
    """Little-endian NumPy dtype of a PCD TYPE letter and SIZE in bytes."""
    valid = {"F": (4, 8), "I": (1, 2, 4, 8), "U": (1, 2, 4, 8)}
    if kind not in valid or size not in valid[kind]:
        raise _FormatError(f"PCD field of TYPE {kind} and SIZE {size} is not supported")
    return np.dtype(f"<{_PCD_TYPES[kind]}{size}")


def _pcd_ascii_rows(body: bytes, header: _PcdHeader) -> np.ndarray:
    """Structured rows of an ASCII PCD body, each value cast to its declared type."""
    lines = [line for line in body.splitlines() if line.strip()]
    if len(lines) != header.points:
        raise _FormatError(f"header declares {header.points} points but {len(lines)} rows follow")
    return _text_rows(lines, header.row_fields(), "point")


def _pcd_binary_rows(body: bytes, header: _PcdHeader) -> np.ndarray:
    """Structured rows of a binary (row-major) PCD body, viewed without a copy."""
    dtype = header.row_dtype()
    needed = header.points * dtype.itemsize
    if len(body) < needed:
        raise _FormatError(
            f"truncated: header declares {header.points} points ({needed} bytes), "
            f"only {len(body)} bytes follow"
        )
    if len(body) - needed >= max(dtype.itemsize, 1):
        raise _FormatError(
            f"header declares {header.points} points but {len(body) - needed} further bytes follow"
        )
    return np.frombuffer(body, dtype, header.points)


def _pcd_compressed_rows(body: bytes, header: _PcdHeader) -> np.ndarray:
    """Structured rows of a binary_compressed PCD body: LZF of the fields one after another."""
    if len(body) < 8:
        raise _FormatError("truncated: binary_compressed data has no size words")
    compressed, raw = (int(v) for v in np.frombuffer(body, "<u4", 2))
    dtype = header.row_dtype()
    if raw != header.points * dtype.itemsize:
        raise _FormatError(
            f"binary_compressed data unpacks to {raw} bytes, "
            f"{header.points} points need {header.points * dtype.itemsize}"
        )
    if len(body) - 8 < compressed:
        raise _FormatError(
            f"truncated: {compressed} compressed bytes declared, {len(body) - 8} present"
        )
    columns = lzf_decompress(body[8 : 8 + compressed], raw)
    rows = np.empty(header.points, dtype)
    offset = 0
    for name in header.fields:
        field = dtype[name]
        values = np.frombuffer(
            columns, field.base, header.points * int(np.prod(field.shape)), offset
        )
        rows[name] = values.reshape((header.points, *field.shape))
        offset += values.nbytes
    return rows


def _pcd_colors(table: np.ndarray) -> np.ndarray | None:
    """Colours `(N, 3)` float32 in [0, 1] from a packed `rgb` / `rgba` field (0x00RRGGBB bits)."""
    names = table.dtype.names
    name = next((n for n in ("rgb", "rgba") if n in names), None)
    if name is None:
        return None
    if table.dtype[name].itemsize != 4 or table.dtype[name].shape:
        raise _FormatError(f"PCD field '{name}' must be one 4-byte value per point")
    packed = np.ascontiguousarray(table[name]).view("<u4")
    channels = np.stack([(packed >> shift) & 0xFF for shift in (16, 8, 0)], axis=1)
    return (channels / 255.0).astype(np.float32)


def lzf_decompress(source: bytes, expected_size: int) -> bytes:
    """Decompress LZF data (as in PCL's binary_compressed PCD) of a known size, in bytes.

    Each control byte is either a literal run (< 32: copy the next ctrl + 1 bytes) or a back
    reference (length in its top 3 bits, extended by one byte when 7; 13-bit distance).
    """
    out = bytearray()
    position, end = 0, len(source)
    while position < end:
        control = source[position]
        position += 1
        if control < 32:
            run = control + 1
            if position + run > end:
                raise _FormatError("corrupt LZF data: literal run past the end")
            out += source[position : position + run]
            position += run
        else:
            position = _lzf_back_reference(source, position, control, out)
        if len(out) > expected_size:
            raise _FormatError("corrupt LZF data: unpacks to more bytes than declared")
    if len(out) != expected_size:
        raise _FormatError(f"corrupt LZF data: unpacks to {len(out)} of {expected_size} bytes")
    return bytes(out)


def _lzf_back_reference(source: bytes, position: int, control: int, out: bytearray) -> int:
    """Append one LZF back reference to `out`; returns the position after it."""
    length = control >> 5
    extra = 2 if length == 7 else 1
    if position + extra > len(source):
        raise _FormatError("corrupt LZF data: back reference past the end")
    if length == 7:
        length += source[position]
    distance = ((control & 0x1F) << 8) + source[position + extra - 1] + 1
    length += 2
    start = len(out) - distance
    if start < 0:
        raise _FormatError("corrupt LZF data: back reference before the start")
    if distance >= length:
        out += out[start : start + length]
    else:  # the copy overlaps what it writes: repeat the period
        period = out[start:]
        out += (period * (length // distance + 1))[:length]
    return position + extra


# ----------------------------------------------------------------------------- XYZ and NPZ


def _read_xyz(data: bytes, max_points: int) -> tuple[np.ndarray, np.ndarray | None, None]:
    """Points (and colours with 6 columns) of a whitespace- or comma-separated text file."""
    lines = [
        line
        for line in data.replace(b",", b" ").splitlines()
        if line.strip() and not line.lstrip().startswith(b"#")
    ]
    _check_count(len(lines), max_points)
    if not lines:
        return np.empty((0, 3)), None, None
    n_columns = len(lines[0].split())
    if n_columns not in (3, 6):
        raise _FormatError(f"rows have {n_columns} columns, expected 3 (x y z) or 6 (x y z r g b)")
    table = _numeric_columns(lines, n_columns, "point")
    colors = _xyz_colors(table[:, 3:]) if n_columns == 6 else None
    return table[:, :3], colors, None


def _xyz_colors(values: np.ndarray) -> np.ndarray:
    """Colour columns `(N, 3)`: kept when all are at most 1, else read as integers 0-255."""
    if not values.max() > 1:  # also keeps NaN for the colour check to name
        return values.astype(np.float32)
    if values.min() < 0 or values.max() > 255 or not np.all(values == np.rint(values)):
        raise _FormatError("colour columns are neither in [0, 1] nor integers 0-255")
    return (values / 255.0).astype(np.float32)


# what a damaged archive raises (RuntimeError: encrypted or unknown compression method)
_NPZ_ERRORS = (
    ValueError,
    OSError,
    EOFError,
    KeyError,
    RuntimeError,
    zipfile.BadZipFile,
    zlib.error,
)


def _read_npz(data: bytes, max_points: int) -> tuple[np.ndarray, np.ndarray | None, None]:
    """Arrays `points (N, 3)` and optional `colors (N, 3)` of a NumPy .npz archive."""
    if not data.startswith(b"PK"):
        raise _FormatError("not an .npz archive (no zip signature)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            if "points" not in archive.files:
                raise _FormatError(f"archive has no 'points' array (it has {archive.files})")
            # refuse an oversized array from the zip directory, before inflating it
            limit = max_points * 3 * 8 + 4096
            for name in ("points", "colors"):
                if name in archive.files and archive.zip.getinfo(f"{name}.npy").file_size > limit:
                    raise _FormatError(f"'{name}' is larger than {max_points} points allow")
            points = _npz_array(archive, "points")
            colors = _npz_array(archive, "colors") if "colors" in archive.files else None
    except _NPZ_ERRORS as error:
        raise _FormatError(f"unreadable .npz archive ({error})") from None
    return points.astype(np.float64), _npz_colors(colors, points.shape), None


def _npz_array(archive: np.lib.npyio.NpzFile, name: str) -> np.ndarray:
    """One `(N, 3)` real array of an archive; a pickled object array is refused."""
    try:
        array = archive[name]
    except ValueError as error:
        if "allow_pickle" in str(error):
            raise _FormatError(f"'{name}' is a pickled object array (refused)") from None
        raise
    if array.dtype.kind not in "fiu":
        raise _FormatError(f"'{name}' has dtype {array.dtype}, expected real numbers")
    if array.ndim != 2 or array.shape[1] != 3:
        raise _FormatError(f"'{name}' has shape {array.shape}, expected (N, 3)")
    return array


def _npz_colors(colors: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray | None:
    """An archive's colours as float32, uint8 arrays scaled from 0-255."""
    if colors is None:
        return None
    if colors.shape != shape:
        raise _FormatError(f"'colors' has shape {colors.shape}, 'points' {shape}")
    if colors.dtype == np.uint8:
        return (colors / 255.0).astype(np.float32)
    return colors.astype(np.float32)


# ----------------------------------------------------------------------------- writing

_DEFAULT_ENCODING = {".ply": "binary_little_endian", ".pcd": "binary", ".xyz": None, ".npz": None}
_ENCODINGS = {
    ".ply": tuple(_PLY_ENCODINGS),
    ".pcd": ("ascii", "binary"),
    ".xyz": (None,),
    ".npz": (None,),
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
    suffix = _scan_format(filename)
    encoding = encoding or _DEFAULT_ENCODING[suffix]
    if encoding not in _ENCODINGS[suffix]:
        raise ScanError(f"{filename}: no {suffix} encoding '{encoding}'")
    points, colors = _writable(filename, points, colors)
    if suffix == ".ply":
        return _ply_bytes(points, colors, encoding)
    if suffix == ".pcd":
        return _pcd_bytes(points, colors, encoding)
    if suffix == ".xyz":
        columns = points if colors is None else np.hstack([points, colors])
        formats = ["%.17g"] * 3 + ["%.9g"] * (columns.shape[1] - 3)
        return _text_table(columns, formats)
    buffer = io.BytesIO()
    arrays = {"points": points} if colors is None else {"points": points, "colors": colors}
    np.savez(buffer, **arrays)
    return buffer.getvalue()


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
    return points, _checked_colors(f"cannot write {filename}", colors)


def _color_bytes(colors: np.ndarray) -> np.ndarray:
    """Colours `(N, 3)` in [0, 1] as uint8 0-255 (rounded)."""
    return np.rint(colors * 255.0).astype(np.uint8)


def _text_table(columns: np.ndarray, formats: list[str]) -> bytes:
    """Rows of numbers as text lines, one format per column."""
    buffer = io.BytesIO()
    np.savetxt(buffer, columns, fmt=formats)
    return buffer.getvalue()


def _ply_bytes(points: np.ndarray, colors: np.ndarray | None, encoding: str) -> bytes:
    """A PLY file: x, y, z as double, red, green, blue as uchar."""
    fields = [("x", "f8"), ("y", "f8"), ("z", "f8")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    ply_names = {"f8": "double", "u1": "uchar"}
    header = [
        "ply",
        f"format {encoding} 1.0",
        "comment written by rebartie",
        f"element vertex {len(points)}",
        *(f"property {ply_names[code]} {name}" for name, code in fields),
        "end_header",
    ]
    head = ("\n".join(header) + "\n").encode("ascii")
    if encoding == "ascii":
        columns = points if colors is None else np.hstack([points, _color_bytes(colors)])
        return head + _text_table(columns, ["%.17g"] * 3 + ["%d"] * (len(fields) - 3))
    rows = np.empty(len(points), [(name, _PLY_ENCODINGS[encoding] + code) for name, code in fields])
    for axis, name in enumerate("xyz"):
        rows[name] = points[:, axis]
    if colors is not None:
        for channel, name in enumerate(("red", "green", "blue")):
            rows[name] = _color_bytes(colors)[:, channel]
    return head + rows.tobytes()


def _pcd_bytes(points: np.ndarray, colors: np.ndarray | None, encoding: str) -> bytes:
    """A PCD v0.7 file: x, y, z as F 4, colours as PCL's packed float `rgb`.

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
        f"WIDTH {len(points)}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(points)}",
        f"DATA {encoding}",
    ]
    head = ("\n".join(header) + "\n").encode("ascii")
    rows = np.empty((len(points), len(fields)), "<f4")
    rows[:, :3] = points
    if colors is not None:
        channels = _color_bytes(colors).astype(np.uint32)
        packed = (channels[:, 0] << 16) | (channels[:, 1] << 8) | channels[:, 2]
        rows[:, 3] = packed.view("<f4")
    if encoding == "binary":
        return head + rows.tobytes()
    # nine significant digits bring every float32 back bit for bit, packed rgb included
    return head + _text_table(rows.astype(np.float64), ["%.9g"] * len(fields))
