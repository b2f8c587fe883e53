"""Benchmark of `rebartie.perception.perceive`: time per scan and per stage, peak memory.

Scans of 4, 16 and 36 nodes (the first scene of test-1, test-7 and test-11) at about
50k, 200k and 1M points, each perceived `--repeats` times (median reported); then the
speed goal: a 36-node scan of about 100k points against one Open3D DBSCAN pass (eps 1 cm)
over the same raw cloud, in the same run. Prints figures only; nothing is asserted.

    .venv/bin/python services/perception/bench/bench_perception.py [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time
import tracemalloc

import numpy as np
import open3d as o3d

from rebartie.perception import perceive
from rebartie.shared.scene import generate_scene
from rebartie.shared.scene.suites import suite_specs

MESHES = (("test-1", 4), ("test-7", 16), ("test-11", 36))
SIZES = (50_000, 200_000, 1_000_000)
STAGES = ("voxels", "surfaces", "clusters", "scale", "filter", "fit", "select", "crops")


def scene_at(suite: str, points: int):
    """The first scene of `suite` rendered at about `points` points."""
    spec = dataclasses.replace(suite_specs(suite, 1)[0], target_points=points)
    return generate_scene(spec)


def timed_perceive(scene, repeats: int) -> tuple[dict[str, float], float, int]:
    """Median stage timings (ms), peak NumPy memory (MiB) and node count of `repeats` runs."""
    runs = []
    for _ in range(repeats):
        result = perceive(scene.points, up=scene.up)
        runs.append(result.timings_ms)
    tracemalloc.start()
    perceive(scene.points, up=scene.up)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    median = {k: float(np.median([r.get(k, 0.0) for r in runs])) for k in runs[0]}
    return median, peak, len(result.nodes)


def raw_dbscan_ms(points: np.ndarray, repeats: int) -> float:
    """Median time (ms) of Open3D's DBSCAN (eps 1 cm, 10 points) over a raw cloud."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        cloud.cluster_dbscan(0.01, 10)
        times.append((time.perf_counter() - start) * 1000)
    return float(np.median(times))


def table(repeats: int, sizes: tuple[int, ...]) -> list[tuple[int, int, float]]:
    """Print one line per mesh and size; return (nodes, points, total ms) per line."""
    header = f"{'nodes':>5} {'points':>9} {'found':>5} {'total':>8} " + " ".join(
        f"{s:>8}" for s in STAGES
    )
    print(header + f" {'peak MiB':>8}")
    rows = []
    for suite, nodes in MESHES:
        for size in sizes:
            scene = scene_at(suite, size)
            timings, peak, found = timed_perceive(scene, repeats)
            stages = " ".join(f"{timings.get(s, 0.0):8.1f}" for s in STAGES)
            print(
                f"{nodes:>5} {len(scene.points):>9} {found:>5} {timings['total']:8.1f} "
                f"{stages} {peak:8.1f}",
                flush=True,
            )
            rows.append((nodes, len(scene.points), timings["total"]))
    return rows


def growth(rows: list[tuple[int, int, float]]) -> None:
    """Fitted exponents: time ~ points^a (per mesh) and time ~ nodes^b (per size)."""
    data = np.array(rows, dtype=float)
    for nodes in np.unique(data[:, 0]):
        part = data[data[:, 0] == nodes]
        slope = np.polyfit(np.log(part[:, 1]), np.log(part[:, 2]), 1)[0]
        print(f"time ~ points^{slope:.2f} at {int(nodes)} nodes")
    sizes = len(data) // len(MESHES)
    for k in range(sizes):
        part = data[k::sizes]  # the same target size across the meshes
        slope = np.polyfit(np.log(part[:, 0]), np.log(part[:, 2]), 1)[0]
        print(f"time ~ nodes^{slope:.2f} at about {int(np.median(part[:, 1]))} points")


def speed_goal(repeats: int) -> None:
    """The issue's goal: 36 nodes at ~100k points against one raw DBSCAN pass."""
    scene = scene_at("test-11", 100_000)
    timings, _, found = timed_perceive(scene, repeats)
    dbscan = raw_dbscan_ms(scene.points, repeats)
    print(
        f"goal: 36-node scan, {len(scene.points)} points: perceive {timings['total']:.0f} ms "
        f"({found} nodes) vs one Open3D DBSCAN (eps 1 cm) {dbscan:.0f} ms: "
        f"ratio {timings['total'] / dbscan:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per scan (median)")
    parser.add_argument("--quick", action="store_true", help="skip the 1M-point scans")
    args = parser.parse_args()
    sizes = SIZES[:2] if args.quick else SIZES
    rows = table(args.repeats, sizes)
    growth(rows)
    speed_goal(args.repeats)
    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process peak RSS {peak_rss:.0f} MiB (includes scene generation)")


if __name__ == "__main__":
    main()
