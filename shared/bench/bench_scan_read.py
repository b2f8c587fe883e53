"""Prints the PLY and PCD readers' times on 1M points: before (the hand-written readers of
commit 2e1d511, loaded from git) and now, as ratios in one run.

`--libraries` adds the libraries weighed for each variant (pypcd4, plyfile, Open3D's tensor
I/O) reading the same files, timed to arrays of the same points (float64 `(N, 3)`), without
our checks; plyfile reads from memory row by row, so that flag adds about a minute.

    .venv/bin/python shared/bench/bench_scan_read.py [--points N] [--libraries]
"""

from __future__ import annotations

import argparse
import atexit
import importlib.util
import io
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import ModuleType

import numpy as np
from timing import best_of  # beside this script

from rebartie.shared.scan_io import scan_to_bytes

BEFORE_COMMIT = "2e1d511429efacb286bac86216e76ac792e5497a"  # the last hand-written readers
SCAN_IO = "shared/src/rebartie/shared/scan_io"
REPO = Path(__file__).resolve().parents[2]


def before_package() -> ModuleType | None:
    """The scan_io package as of BEFORE_COMMIT, imported as `scan_io_before`; None
    outside a git checkout that holds that commit."""
    try:
        names = subprocess.run(
            ["git", "-C", str(REPO), "ls-tree", "--name-only", f"{BEFORE_COMMIT}:{SCAN_IO}"],
            capture_output=True, check=True, text=True,
        ).stdout.split()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return None
    root = tempfile.mkdtemp(prefix="scan-io-before-")
    atexit.register(shutil.rmtree, root, True)
    folder = Path(root) / "scan_io_before"
    folder.mkdir()
    for name in names:
        source = subprocess.run(
            ["git", "-C", str(REPO), "show", f"{BEFORE_COMMIT}:{SCAN_IO}/{name}"],
            capture_output=True, check=True, text=True,
        ).stdout  # fmt: skip
        (folder / name).write_text(source.replace("rebartie.shared.scan_io", "scan_io_before"))
    spec = importlib.util.spec_from_file_location(
        "scan_io_before", folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    assert spec is not None and spec.loader is not None
    package = importlib.util.module_from_spec(spec)
    sys.modules["scan_io_before"] = package
    spec.loader.exec_module(package)
    return package


def pypcd4_compressed(points: np.ndarray, colors: np.ndarray) -> bytes:
    """A binary_compressed PCD of x y z float32 on a 1/1024 m grid (as a sensor quantises;
    pypcd4 writes incompressible data as binary) and packed rgb, written by pypcd4."""
    import pypcd4

    channels = np.rint(colors * 255).astype(np.uint32)
    rgb = ((channels[:, 0] << 16) | (channels[:, 1] << 8) | channels[:, 2]).view(np.float32)
    columns = [*(np.round(points * 1024) / 1024).astype(np.float32).T, rgb]
    cloud = pypcd4.PointCloud.from_points(columns, ("x", "y", "z", "rgb"), (np.float32,) * 4)
    buffer = io.BytesIO()
    cloud.save(buffer, encoding=pypcd4.Encoding.BINARY_COMPRESSED)
    assert b"DATA binary_compressed\n" in buffer.getvalue()[:1000]
    return buffer.getvalue()


def variants(points: np.ndarray, colors: np.ndarray) -> dict[str, tuple[str, bytes]]:
    """File name and bytes of each PLY and PCD variant of the same cloud."""
    return {
        "pcd binary": ("scan.pcd", scan_to_bytes("scan.pcd", points, colors)),
        "pcd binary_compressed": ("scan.pcd", pypcd4_compressed(points, colors)),
        "pcd ascii": ("scan.pcd", scan_to_bytes("scan.pcd", points, colors, encoding="ascii")),
        "ply binary_little_endian": ("scan.ply", scan_to_bytes("scan.ply", points, colors)),
        "ply ascii": ("scan.ply", scan_to_bytes("scan.ply", points, colors, encoding="ascii")),
    }


def _xyz(table: np.ndarray) -> np.ndarray:
    """Points `(N, 3)` float64 from structured rows with x, y, z."""
    return np.stack([np.asarray(table[axis], np.float64) for axis in "xyz"], axis=1)


def library_readers(variant: str, path: Path, data: bytes) -> dict[str, Callable[[], object]]:
    """The libraries weighed for one variant, each reading it to points `(N, 3)` float64."""
    import open3d as o3d
    import plyfile
    import pypcd4

    def open3d_tensor() -> np.ndarray:
        return o3d.t.io.read_point_cloud(str(path)).point.positions.numpy().astype(np.float64)

    readers: dict[str, Callable[[], object]] = {"open3d.t.io": open3d_tensor}
    if variant.startswith("pcd"):
        readers["pypcd4"] = lambda: _xyz(pypcd4.PointCloud.from_fileobj(io.BytesIO(data)).pc_data)
    elif "binary" in variant:
        readers["plyfile mmap"] = lambda: _xyz(plyfile.PlyData.read(path, mmap="c")["vertex"].data)
        readers["plyfile memory"] = lambda: _xyz(
            plyfile.PlyData.read(io.BytesIO(data), mmap=False)["vertex"].data
        )
    else:
        readers["plyfile"] = lambda: _xyz(plyfile.PlyData.read(path)["vertex"].data)
    return readers


def format_reader(package: ModuleType, filename: str) -> Callable[[bytes, int], object]:
    """The PLY or PCD reader of a scan_io package (the part the libraries replace)."""
    suffix = Path(filename).suffix[1:]
    return getattr(importlib.import_module(f"{package.__name__}.{suffix}"), f"read_{suffix}")


def variant_times(
    packages: list[ModuleType], filename: str, data: bytes, repeat: int
) -> dict[str, list[float]]:
    """Best seconds of each package's format reader and of its `read_scan_bytes` on `data`."""
    times: dict[str, list[float]] = {"reader": [], "scan": []}
    for package in packages:
        reader = format_reader(package, filename)
        times["reader"].append(best_of(repeat, partial(reader, data, 1 << 62)))
        times["scan"].append(best_of(repeat, partial(package.read_scan_bytes, data, filename)))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3, help="best of, for binary variants")
    parser.add_argument("--libraries", action="store_true", help="also time the libraries")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    points = rng.normal(size=(args.points, 3))
    colors = rng.uniform(size=(args.points, 3)).astype(np.float32)
    before = before_package()
    packages = [importlib.import_module("rebartie.shared.scan_io")]
    packages[:0] = [] if before is None else [before]
    shown = "not in this checkout" if before is None else BEFORE_COMMIT[:7]
    print(f"scan readers, {args.points} points, ms; before: {shown}; best of {args.repeat}")
    print(f"  {'':26s} {'format reader':^26s}   {'read_scan_bytes (+ checks)':^26s}")
    print(f"  {'variant':26s}" + f" {'before':>8s} {'now':>8s} {'ratio':>7s}  " * 2)
    with tempfile.TemporaryDirectory() as folder:
        for variant, (filename, data) in variants(points, colors).items():
            repeat = 1 if "ascii" in variant else args.repeat
            times = variant_times(packages, filename, data, repeat)
            print(f"  {variant:26s}" + "".join(_columns(times[kind]) for kind in times), flush=True)
            if args.libraries:
                path = Path(folder) / f"{variant.replace(' ', '-')}{Path(filename).suffix}"
                path.write_bytes(data)
                for name, read in library_readers(variant, path, data).items():
                    print(f"    {name:24s} {'':8s} {best_of(repeat, read) * 1e3:8.1f}", flush=True)


def _columns(seconds: list[float]) -> str:
    """Before, now (ms) and before / now; only now where no before was loaded."""
    if len(seconds) == 1:
        return f" {'-':>8s} {seconds[0] * 1e3:8.1f} {'-':>7s}  "
    old, now = seconds
    return f" {old * 1e3:8.1f} {now * 1e3:8.1f} {old / now:7.2f}  "


if __name__ == "__main__":
    main()
