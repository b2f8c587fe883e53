"""LZF decompression, as PCL's binary_compressed PCD files use it."""

from __future__ import annotations

from rebartie.shared.scan_io.common import FormatError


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
                raise FormatError("corrupt LZF data: literal run past the end")
            out += source[position : position + run]
            position += run
        else:
            position = _lzf_back_reference(source, position, control, out)
        if len(out) > expected_size:
            raise FormatError("corrupt LZF data: unpacks to more bytes than declared")
    if len(out) != expected_size:
        raise FormatError(f"corrupt LZF data: unpacks to {len(out)} of {expected_size} bytes")
    return bytes(out)


def _lzf_back_reference(source: bytes, position: int, control: int, out: bytearray) -> int:
    """Append one LZF back reference to `out`; returns the position after it."""
    length = control >> 5
    extra = 2 if length == 7 else 1
    if position + extra > len(source):
        raise FormatError("corrupt LZF data: back reference past the end")
    if length == 7:
        length += source[position]
    distance = ((control & 0x1F) << 8) + source[position + extra - 1] + 1
    length += 2
    start = len(out) - distance
    if start < 0:
        raise FormatError("corrupt LZF data: back reference before the start")
    if distance >= length:
        out += out[start : start + length]
    else:  # the copy overlaps what it writes: repeat the period
        period = out[start:]
        out += (period * (length // distance + 1))[:length]
    return position + extra
