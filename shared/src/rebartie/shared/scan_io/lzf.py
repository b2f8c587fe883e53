"""LZF decompression, as PCL's binary_compressed PCD files use it (the C `lzf` library).

The PCD reader leaves LZF to pypcd4, which calls the same library; this stays for callers
of `scan_io.lzf_decompress`.
"""

from __future__ import annotations

import lzf

from rebartie.shared.scan_io.common import FormatError


def lzf_decompress(source: bytes, expected_size: int) -> bytes:
    """Decompress LZF data (as in PCL's binary_compressed PCD) of a known size, in bytes;
    FormatError for corrupt data or data of another size."""
    if expected_size == 0:
        return b""
    try:
        out = lzf.decompress(source, expected_size)
    except ValueError:
        raise FormatError("corrupt LZF data: a run or back reference past either end") from None
    if out is None:
        raise FormatError("corrupt LZF data: unpacks to more bytes than declared")
    if len(out) != expected_size:
        raise FormatError(f"corrupt LZF data: unpacks to {len(out)} of {expected_size} bytes")
    return out
