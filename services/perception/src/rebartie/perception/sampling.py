"""How densely a depth camera sampled a scan: the distance between samples at a range.

A camera's pixels fan out from its origin: neighbouring samples on a surface facing it lie
z * pitch apart at range z (pitch: the angle between pixel rays), and the fine voxel grid
merges samples closer than a voxel. Measured on the scan's own nearest-neighbour distances
where they exceed the voxels, so it needs no sensor datasheet.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

PITCH_SAMPLE = 20000  # points whose neighbour distances estimate the pitch
UNMERGED = 1.5  # neighbour distances over this many voxels were not merged by the grid
MIN_UNMERGED_SHARE = 0.05  # fewer unmerged samples: the grid sets the spacing everywhere


def angular_pitch(cloud: np.ndarray, tree: cKDTree, voxel_m: float) -> float:
    """The angle (radians) between neighbouring samples of a scan in its camera's frame
    (origin at the camera), from the fine cloud `(M, 3)` and its tree; 0 when the voxel
    grid merged nearly every neighbour (the grid's spacing holds at every range)."""
    sample = cloud[np.linspace(0, len(cloud) - 1, min(PITCH_SAMPLE, len(cloud))).astype(int)]
    if len(sample) < 10:
        return 0.0
    gap = tree.query(sample, k=2)[0][:, 1]
    unmerged = gap > UNMERGED * voxel_m
    if unmerged.mean() < MIN_UNMERGED_SHARE:
        return 0.0
    ranges = np.linalg.norm(sample[unmerged], axis=1)
    return float(np.median(gap[unmerged] / np.maximum(ranges, 1e-6)))


def sample_spacing(pitch: float, voxel_m: float) -> Callable[[float], float]:
    """The sampling distance (m) at a range (m): the pixels' spread, at least a voxel."""
    return lambda range_m: max(range_m * pitch, voxel_m)
