"""Prints the wire codec's round-trip time and the scan readers' times for 1M points."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from timing import best_of  # beside this script

from rebartie.shared.codec import decode, encode
from rebartie.shared.scan_io import read_scan, write_scan
from rebartie.shared.schemas import PerceptionRequest


def main() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(1_000_000, 3))
    colors = rng.uniform(size=(1_000_000, 3)).astype(np.float32)
    message = PerceptionRequest(job_id="bench", points=points, colors=colors)
    payload = encode(message)
    print(f"codec: 1M-point PerceptionRequest, {len(payload) / 1e6:.0f} MB")
    print(f"  encode        {best_of(3, lambda: encode(message)) * 1e3:8.1f} ms")
    print(f"  decode        {best_of(3, lambda: decode(payload, PerceptionRequest)) * 1e3:8.1f} ms")
    with tempfile.TemporaryDirectory() as folder:
        for suffix in (".ply", ".pcd", ".npz", ".xyz"):
            path = Path(folder) / f"scan{suffix}"
            write = best_of(1, lambda p=path: write_scan(p, points, colors))
            read = best_of(2, lambda p=path: read_scan(p))
            print(f"scan {suffix:5s} write {write * 1e3:8.1f} ms   read {read * 1e3:8.1f} ms")


if __name__ == "__main__":
    main()
