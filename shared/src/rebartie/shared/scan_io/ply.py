"""PLY scans: read the vertex element (ascii or binary, other elements skipped), write one.

Read with our own header check and NumPy, no PLY library, by measurement on 1M points
(`shared/bench/bench_scan_read.py --libraries`, a shared 2-core machine):
- binary: a NumPy view of the vertex rows, 0.03 s. plyfile reads the same files, as fast
  only when it can memory-map a file on disk, and then it reads every element (faces
  too); from memory (an upload) it goes row by row in Python: 15 s. Open3D's tensor
  reader: 0.17 s, from a path only.
- ascii: NumPy's loadtxt and our row and type checks, 3.7 s. Open3D's reader takes 1.0 s
  but returns uninitialised memory for a row it cannot parse (with a log warning only)
  and takes extra or misaligned rows silently; plyfile takes 15 s.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from rebartie.shared.scan_io.common import (
    FormatError,
    RowField,
    check_count,
    color_bytes,
    row_dtype,
    scale_integer_colors,
    split_header,
    text_rows,
    text_table,
    xyz_columns,
)

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_ENDIANS = {"binary_little_endian": "<", "binary_big_endian": ">"}
PLY_ENCODINGS = ("ascii", *_PLY_ENDIANS)
_PLY_END = re.compile(rb"^end_header[ \t]*\r?\n", re.MULTILINE)
_PLY_COLOR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


@dataclass
class _PlyElement:
    """One `element` of a PLY header: its rows' scalar properties and list properties."""

    name: str
    count: int
    properties: list[tuple[str, str, str | None]]  # (name, item type code, list count code)

    def scalar_fields(self, endian: str) -> list[RowField]:
        """(name, dtype, 1) of each property; only for elements without list properties."""
        return [(name, np.dtype(endian + code), 1) for name, code, _ in self.properties]

    def row_dtype(self, endian: str) -> np.dtype:
        """Structured dtype of one row; only for elements without list properties."""
        return row_dtype(self.scalar_fields(endian))

    @property
    def has_lists(self) -> bool:
        return any(count is not None for _, _, count in self.properties)


# ----------------------------------------------------------------------------- reading


def read_ply(data: bytes, max_points: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and colours of a PLY file's vertex element."""
    if not data.startswith(b"ply"):
        raise FormatError("not a PLY file (it does not start with 'ply')")
    header, start = split_header(data, _PLY_END, "PLY")
    encoding, elements = _parse_ply_header(header)
    names = [element.name for element in elements]
    if "vertex" not in names:
        raise FormatError("PLY header declares no vertex element")
    index = names.index("vertex")
    vertex = elements[index]
    check_count(vertex.count, max_points)
    names = [name for name, _, _ in vertex.properties]
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise FormatError(f"vertex element has no {', '.join(missing)} property")
    if vertex.has_lists:
        raise FormatError("vertex element with list properties is not supported")
    is_last = index == len(elements) - 1
    if encoding == "ascii":
        table = _ply_ascii_vertices(data[start:], elements[:index], vertex, is_last)
    else:
        table = _ply_binary_vertices(data, start, elements[:index], vertex, is_last, encoding)
    return xyz_columns(table), _ply_colors(table)


def _parse_ply_header(header: str) -> tuple[str, list[_PlyElement]]:
    """The encoding and the elements declared by a PLY header."""
    encoding: str | None = None
    elements: list[_PlyElement] = []
    for number, line in enumerate(header.splitlines()[1:-1], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) != 3 or words[1] not in PLY_ENCODINGS or words[2] != "1.0":
                raise FormatError(f"PLY header line {number}: bad format line '{line}'")
            encoding = words[1]
        elif words[0] == "element":
            elements.append(_ply_element(words, number, line))
        elif words[0] == "property":
            if not elements:
                raise FormatError(f"PLY header line {number}: property before any element")
            elements[-1].properties.append(_ply_property(words, number, line))
        else:
            raise FormatError(f"PLY header line {number}: unknown keyword '{words[0]}'")
    if encoding is None:
        raise FormatError("PLY header has no format line")
    for element in elements:
        names = [name for name, _, _ in element.properties]
        if len(set(names)) != len(names):
            raise FormatError(f"PLY element '{element.name}' repeats a property name")
    return encoding, elements


def _ply_element(words: list[str], number: int, line: str) -> _PlyElement:
    """An `element NAME COUNT` header line."""
    if len(words) != 3 or not words[2].isdigit():
        raise FormatError(f"PLY header line {number}: bad element line '{line}'")
    return _PlyElement(words[1], int(words[2]), [])


def _ply_property(words: list[str], number: int, line: str) -> tuple[str, str, str | None]:
    """A `property TYPE NAME` or `property list COUNT_TYPE ITEM_TYPE NAME` header line."""
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return words[2], _PLY_TYPES[words[1]], None
    if len(words) == 5 and words[1] == "list" and {words[2], words[3]} <= _PLY_TYPES.keys():
        if _PLY_TYPES[words[2]][0] == "f":
            raise FormatError(f"PLY header line {number}: list count of float type")
        return words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]
    raise FormatError(f"PLY header line {number}: bad property line '{line}'")


def _ply_ascii_vertices(
    body: bytes, before: list[_PlyElement], vertex: _PlyElement, is_last: bool
) -> np.ndarray:
    """Vertex rows `(count, n_properties)` float64 of an ASCII PLY body; earlier rows skipped."""
    lines = [line for line in body.splitlines() if line.strip()]
    skip = sum(element.count for element in before)
    rows = lines[skip : skip + vertex.count]
    if len(rows) < vertex.count:
        raise FormatError(
            f"truncated: header declares {vertex.count} vertices, "
            f"only {max(len(lines) - skip, 0)} rows follow"
        )
    if is_last and len(lines) > skip + vertex.count:
        raise FormatError(
            f"header declares {vertex.count} vertices but {len(lines) - skip} rows follow"
        )
    return text_rows(rows, vertex.scalar_fields("="), "vertex")


def _ply_binary_vertices(
    data: bytes,
    start: int,
    before: list[_PlyElement],
    vertex: _PlyElement,
    is_last: bool,
    encoding: str,
) -> np.ndarray:
    """Vertex rows (structured array) of a binary PLY body; earlier elements skipped."""
    endian = _PLY_ENDIANS[encoding]
    offset = start
    for element in before:
        offset = _skip_binary_element(data, offset, element, endian)
    dtype = vertex.row_dtype(endian)
    needed, available = vertex.count * dtype.itemsize, len(data) - offset
    if available < needed:
        raise FormatError(
            f"truncated: header declares {vertex.count} vertices ({needed} bytes), "
            f"only {available} bytes of vertex data follow"
        )
    if is_last and available - needed >= max(dtype.itemsize, 1):
        raise FormatError(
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
        uniform_end = _skip_uniform_lists(data, offset, element, endian)
        if uniform_end is None:
            end = _skip_rows_one_by_one(data, offset, element, endian)
        else:
            end = uniform_end
    if end > len(data):
        raise FormatError(f"truncated inside element '{element.name}'")
    return end


def _list_row_dtype(element: _PlyElement, lengths: list[int], endian: str) -> np.dtype:
    """Structured dtype of a row whose list properties have the given lengths."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    lists = iter(lengths)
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
    lengths: list[int] = []
    cursor = offset
    for _, code, count_code in element.properties:
        if count_code is None:
            cursor += np.dtype(code).itemsize
            continue
        count_dtype = np.dtype(endian + count_code)
        if cursor + count_dtype.itemsize > len(data):
            raise FormatError(f"truncated inside element '{element.name}'")
        length = int(np.frombuffer(data, count_dtype, 1, cursor)[0])
        if length < 0:
            raise FormatError(f"negative list length in element '{element.name}'")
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


def _ply_colors(table: np.ndarray) -> np.ndarray | None:
    """Colours `(N, 3)` float32 in [0, 1] from red, green, blue (or diffuse_*), if present."""
    names = table.dtype.names or ()
    for channels in _PLY_COLOR_NAMES:
        present = [channel in names for channel in channels]
        if not any(present):
            continue
        if not all(present):
            raise FormatError(f"vertex element has only some of {', '.join(channels)}")
        types = {table.dtype[channel] for channel in channels}
        if len(types) != 1:
            raise FormatError("colour properties have different types")
        return scale_integer_colors(np.stack([table[c] for c in channels], axis=1))
    return None


# ----------------------------------------------------------------------------- writing


def ply_bytes(points: np.ndarray, colors: np.ndarray | None, encoding: str) -> bytes:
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
        columns = points if colors is None else np.hstack([points, color_bytes(colors)])
        return head + text_table(columns, ["%.17g"] * 3 + ["%d"] * (len(fields) - 3))
    rows = np.empty(len(points), [(name, _PLY_ENDIANS[encoding] + code) for name, code in fields])
    for axis, name in enumerate("xyz"):
        rows[name] = points[:, axis]
    if colors is not None:
        for channel, name in enumerate(("red", "green", "blue")):
            rows[name] = color_bytes(colors)[:, channel]
    return head + rows.tobytes()
