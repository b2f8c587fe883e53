"""The binary wire format of bus messages: a typed JSON header, then raw array buffers.

Layout of a payload (all integers little-endian):

    b"RBT1" | uint32 header length H | H bytes of UTF-8 JSON header | zero padding to 8 |
    array buffers, each starting on an 8-byte boundary of the data section

The header: `kind` (the message class name), `schema_version`, `job_id`, `body` (the
message's other fields as JSON, each array replaced by `{"$array": i}`) and `arrays`
(for each i: `dtype` from an allow-list, `shape`, `offset` into the data section,
`nbytes`). Decoding trusts nothing: every inconsistency raises `CodecError`, and decoded
arrays are read-only views of the payload (no copy).
"""

from __future__ import annotations

import itertools
import json
import math
import struct
from typing import Annotated, Any, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rebartie.shared import SCHEMA_VERSION
from rebartie.shared.errors import CodecError
from rebartie.shared.schemas import ARRAY_CONTEXT_KEY, MESSAGE_TYPES, Message

MAGIC = b"RBT1"
MAX_HEADER_BYTES = 4 << 20  # node lists and timings are small; a bigger header is an attack
ALLOWED_DTYPES = {
    name: np.dtype(name).newbyteorder("<")
    for name in ("float32", "float64", "int32", "int64", "uint8", "bool")
}
_ALIGN = 8
_PREFIX = struct.Struct("<4sI")
_MAX_NDIM = 8

M = TypeVar("M", bound=Message)


def _aligned(size: int) -> int:
    """`size` rounded up to a multiple of the buffer alignment."""
    return -(-size // _ALIGN) * _ALIGN


class _ArrayEntry(BaseModel):
    """One array's description in the header."""

    model_config = ConfigDict(extra="forbid")

    dtype: str
    shape: list[Annotated[int, Field(ge=0)]] = Field(max_length=_MAX_NDIM)
    offset: int = Field(ge=0)
    nbytes: int = Field(ge=0)


class _Header(BaseModel):
    """The JSON header of a payload."""

    model_config = ConfigDict(extra="forbid")

    kind: str
    schema_version: int
    job_id: str
    body: dict[str, Any]
    arrays: list[_ArrayEntry]


class _ArrayTable:
    """The arrays of one message, by index: filled while dumping, read while validating."""

    def __init__(self, arrays: list[np.ndarray] | None = None) -> None:
        self.arrays: list[np.ndarray] = arrays or []
        self.used: set[int] = set()

    def put(self, array: np.ndarray) -> dict[str, int]:
        """Keep `array`; its reference in the header body."""
        self.arrays.append(array)
        return {"$array": len(self.arrays) - 1}

    def take(self, reference: Any) -> np.ndarray:
        """The array a header body reference points to; ValueError for anything else."""
        if not (isinstance(reference, dict) and reference.keys() == {"$array"}):
            raise ValueError("an array must travel as a buffer reference, not inline")
        index = reference["$array"]
        if not isinstance(index, int) or isinstance(index, bool):
            raise ValueError("array reference is not an integer")
        if not 0 <= index < len(self.arrays):
            raise ValueError(f"array reference {index} out of range")
        self.used.add(index)
        return self.arrays[index]


# ----------------------------------------------------------------------------- encode


def encode(message: Message) -> bytes:
    """The wire bytes of a message (header, then 8-byte-aligned little-endian buffers)."""
    table = _ArrayTable()
    body = message.model_dump(mode="json", context={ARRAY_CONTEXT_KEY: table})
    del body["schema_version"], body["job_id"]
    buffers, entries, offset = [], [], 0
    for array in table.arrays:
        buffer = _little_endian(array)
        entries.append(
            {
                "dtype": buffer.dtype.name,
                "shape": list(buffer.shape),
                "offset": offset,
                "nbytes": buffer.nbytes,
            }
        )
        buffers.append(buffer)
        offset = _aligned(offset + buffer.nbytes)
    header = json.dumps(
        {
            "kind": type(message).__name__,
            "schema_version": message.schema_version,
            "job_id": message.job_id,
            "body": body,
            "arrays": entries,
        },
        separators=(",", ":"),
        allow_nan=False,
    ).encode()
    return _assemble(header, buffers)


def _little_endian(array: np.ndarray) -> np.ndarray:
    """A C-contiguous little-endian array of an allowed dtype (a copy only when needed)."""
    array = np.asarray(array)
    name = array.dtype.name
    if name not in ALLOWED_DTYPES:
        raise CodecError(f"cannot encode an array of dtype {array.dtype}")
    return np.ascontiguousarray(array, dtype=ALLOWED_DTYPES[name])


def _assemble(header: bytes, buffers: list[np.ndarray]) -> bytes:
    """Prefix, header, padding and buffers joined with one copy of each buffer."""
    if len(header) > MAX_HEADER_BYTES:
        raise CodecError(f"header of {len(header)} bytes exceeds {MAX_HEADER_BYTES}")
    head = _PREFIX.pack(MAGIC, len(header)) + header
    parts: list[bytes | memoryview] = [head, bytes(_aligned(len(head)) - len(head))]
    for buffer in buffers:
        parts.append(buffer.reshape(-1).data.cast("B"))
        parts.append(bytes(_aligned(buffer.nbytes) - buffer.nbytes))
    return b"".join(parts)


# ----------------------------------------------------------------------------- decode


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | tuple[type[M], ...]) -> M:
    """The message of one of the `expected` classes held by `payload`; CodecError otherwise."""
    expected = expected if isinstance(expected, tuple) else (expected,)
    payload = memoryview(payload).cast("B")
    header, data = _read_header(payload)
    cls = _message_class(header, expected)
    arrays = [_read_array(data, index, entry) for index, entry in enumerate(header.arrays)]
    _check_layout(header.arrays, len(data))
    table = _ArrayTable(arrays)
    fields = {**header.body, "schema_version": header.schema_version, "job_id": header.job_id}
    try:
        message = cls.model_validate(fields, context={ARRAY_CONTEXT_KEY: table})
    except ValidationError as error:
        raise CodecError(f"invalid {header.kind}: {_summary(error)}") from None
    unused = sorted(set(range(len(arrays))) - table.used)
    if unused:
        raise CodecError(f"{header.kind}: arrays {unused} are not referenced by any field")
    return message


def _read_header(payload: memoryview) -> tuple[_Header, memoryview]:
    """The checked header and the data section after it."""
    if len(payload) < _PREFIX.size:
        raise CodecError(f"truncated payload: {len(payload)} bytes, no room for the prefix")
    magic, length = _PREFIX.unpack_from(payload)
    if magic != MAGIC:
        raise CodecError(f"not a rebartie message (magic {bytes(magic)!r}, expected {MAGIC!r})")
    if length > MAX_HEADER_BYTES:
        raise CodecError(f"header of {length} bytes exceeds the limit of {MAX_HEADER_BYTES}")
    end = _PREFIX.size + length
    if len(payload) < end:
        raise CodecError(f"truncated payload: header of {length} bytes, {len(payload)} in all")
    try:
        header = _Header.model_validate_json(bytes(payload[_PREFIX.size : end]))
    except ValidationError as error:
        raise CodecError(f"bad header: {_summary(error)}") from None
    return header, payload[min(_aligned(end), len(payload)) :]


def _message_class(header: _Header, expected: tuple[type[M], ...]) -> type[M]:
    """The expected class the header names, once its kind and version are checked."""
    if header.kind not in MESSAGE_TYPES:
        raise CodecError(f"unknown message kind '{header.kind}'")
    if header.schema_version != SCHEMA_VERSION:
        raise CodecError(
            f"{header.kind} of schema version {header.schema_version}, "
            f"this build speaks version {SCHEMA_VERSION}"
        )
    by_name = {cls.__name__: cls for cls in expected}
    if header.kind not in by_name:
        names = ", ".join(by_name)
        raise CodecError(f"unexpected message kind '{header.kind}' (expected {names})")
    return by_name[header.kind]


def _read_array(data: memoryview, index: int, entry: _ArrayEntry) -> np.ndarray:
    """A read-only view of one array's buffer, after checking its entry against the data."""
    dtype = ALLOWED_DTYPES.get(entry.dtype)
    if dtype is None:
        raise CodecError(f"array {index}: dtype '{entry.dtype}' is not allowed")
    count = math.prod(entry.shape)
    if count * dtype.itemsize != entry.nbytes:
        raise CodecError(
            f"array {index}: shape {entry.shape} of {entry.dtype} is "
            f"{count * dtype.itemsize} bytes, header says {entry.nbytes}"
        )
    if entry.offset % _ALIGN:
        raise CodecError(f"array {index}: offset {entry.offset} is not {_ALIGN}-byte aligned")
    if entry.offset + entry.nbytes > len(data):
        raise CodecError(
            f"array {index}: bytes {entry.offset}-{entry.offset + entry.nbytes} lie beyond "
            f"the {len(data)} bytes of data (truncated?)"
        )
    array = np.frombuffer(data, dtype, count, entry.offset).reshape(entry.shape)
    array.flags.writeable = False  # a view of the payload, even of a bytearray
    if dtype == np.bool_ and count and array.view(np.uint8).max() > 1:
        raise CodecError(f"array {index}: bool buffer holds bytes other than 0 and 1")
    return array


def _check_layout(entries: list[_ArrayEntry], data_size: int) -> None:
    """Refuse buffers that share bytes, or bytes after the last buffer (never written)."""
    spans = sorted((e.offset, e.offset + e.nbytes) for e in entries if e.nbytes)
    for (_, end), (start, _) in itertools.pairwise(spans):
        if start < end:
            raise CodecError("array buffers overlap")
    last = max((end for _, end in spans), default=0)
    if data_size > _aligned(last):
        raise CodecError(f"{data_size - _aligned(last)} trailing bytes after the last array")


def _summary(error: ValidationError, limit: int = 3) -> str:
    """The first few problems of a validation error, one line each joined by '; '."""
    problems = [
        f"{'.'.join(str(part) for part in item['loc']) or 'message'}: {item['msg']}"
        for item in error.errors(include_url=False)[:limit]
    ]
    more = error.error_count() - limit
    return "; ".join(problems) + (f" (and {more} more)" if more > 0 else "")
