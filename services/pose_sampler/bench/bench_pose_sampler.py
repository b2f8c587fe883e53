"""Benchmark of the pose sampler: seconds per node for batches of 1, 16 and 36 crops.

Crops are balls around the true nodes of a 36-node `test-11` scene. Prints one line per
device and batch size, the process's peak memory, and the pre-detection time on the whole
scan; runs on CUDA too when a GPU is present. `make bench` calls this script.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch

from rebartie.pose_sampler import load_sampler
from rebartie.shared import NODE_CROP_RADIUS_M
from rebartie.shared.scene import LABEL_REBAR, generate_scene
from rebartie.shared.scene.suites import suite_specs

BATCHES = (1, 16, 36)


def node_crops(scene) -> list[np.ndarray]:
    """Ball crops `[(M, 3)]` of the rebar points around every true node of a scene."""
    rebar = scene.points[scene.labels == LABEL_REBAR]
    return [
        rebar[np.linalg.norm(rebar - node.center, axis=1) <= NODE_CROP_RADIUS_M]
        for node in scene.nodes
    ]


def timed(function, repeats: int) -> float:
    """Smallest wall time in seconds of `repeats` calls (the machine is shared)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - start)
    return best


def bench_device(device: str, crops: list[np.ndarray], scan: np.ndarray, repeats: int) -> None:
    """Print per-node latency for each batch size, then the pre-detection time; on the
    CPU with one torch thread and with torch's default (one per core)."""
    sampler = load_sampler("node", device)
    sampler.sample(crops[:2], seed=0)  # warm-up: lazy initialisation, kernels
    predetect = load_sampler("predetect", device)
    default = torch.get_num_threads()
    for threads in sorted({1, default}) if device == "cpu" else [default]:
        torch.set_num_threads(threads)
        label = f"{device} {threads} thr" if device == "cpu" else device
        for size in BATCHES:
            batch = crops[:size]
            seconds = timed(lambda b=batch: sampler.sample(b, seed=0), repeats)
            print(f"{label:9s} node model   batch {size:2d}: {seconds:6.2f} s, "
                  f"{seconds / size:.3f} s per node")  # fmt: skip
        seconds = timed(lambda: predetect.sample([scan], seed=0), repeats)
        print(f"{label:9s} predetect    whole scan ({len(scan)} points): {seconds:.2f} s")
    torch.set_num_threads(default)
    if device == "cuda":
        print(f"cuda  peak GPU memory: {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    scene = generate_scene(suite_specs("test-11", 1)[0])
    crops = node_crops(scene)
    mean_points = int(np.mean([len(c) for c in crops]))
    threads = torch.get_num_threads()
    print(f"torch {torch.__version__}, {threads} CPU threads, {len(crops)} crops, "
          f"{mean_points} points each on average")  # fmt: skip
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        bench_device(device, crops, scene.points, args.repeats)
    if not torch.cuda.is_available():
        print("cuda  not available on this machine: GPU figures skipped")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of the process: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
