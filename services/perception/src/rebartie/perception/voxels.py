"""Voxel-grid downsampling that remembers which voxel every input point fell in."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_KEY_BITS = 21  # 2**21 voxels per axis: 2 km at 1 mm, far beyond any scan


def voxel_keys(points: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """One int64 key per point `(N,)` naming its cube of side `voxel_size_m` (metres)."""
    cells = np.floor((points - points.min(axis=0)) / voxel_size_m).astype(np.int64)
    if cells.size and cells.max() >= 1 << _KEY_BITS:
        raise ValueError(f"scan too large for voxels of {voxel_size_m} m")
    return (cells[:, 0] << (2 * _KEY_BITS)) | (cells[:, 1] << _KEY_BITS) | cells[:, 2]


@dataclass(frozen=True)
class VoxelGrid:
    """Occupied voxels of a cloud: centroids `(V, 3)`, each point's voxel `(N,)`, and the
    points grouped by voxel: `members` `(N,)` point indices, voxel v's being
    `members[starts[v]:starts[v + 1]]` (`starts` `(V + 1,)`)."""

    centroids: np.ndarray
    voxel_of_point: np.ndarray
    members: np.ndarray
    starts: np.ndarray

    def points_in(self, voxels: np.ndarray) -> np.ndarray:
        """Indices `(M,)` of the points in the given voxels `(K,)`, in no useful order."""
        voxels = np.asarray(voxels, dtype=np.int64)
        lengths = self.starts[voxels + 1] - self.starts[voxels]
        offsets = np.repeat(self.starts[voxels] - np.cumsum(lengths) + lengths, lengths)
        return self.members[offsets + np.arange(lengths.sum())]


def voxel_grid(points: np.ndarray, voxel_size_m: float) -> VoxelGrid:
    """The `VoxelGrid` of points `(N, 3)` on cubes of side `voxel_size_m` (metres).

    Centroids (not voxel centers) keep sub-voxel accuracy; the mapping lets per-voxel
    results (labels, masks) go back to the input points.
    """
    points = np.asarray(points, dtype=float)
    if len(points) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return VoxelGrid(np.zeros((0, 3)), empty, empty, np.zeros(1, dtype=np.int64))
    keys = voxel_keys(points, voxel_size_m)
    members = np.argsort(keys, kind="stable")
    sorted_keys = keys[members]
    first = np.concatenate([[True], sorted_keys[1:] != sorted_keys[:-1]])
    voxel_of_sorted = np.cumsum(first) - 1
    voxel_of_point = np.empty(len(points), dtype=np.int64)
    voxel_of_point[members] = voxel_of_sorted
    count = int(voxel_of_sorted[-1]) + 1
    starts = np.concatenate([np.flatnonzero(first), [len(points)]])
    sums = np.stack([np.bincount(voxel_of_point, points[:, k], count) for k in range(3)], axis=1)
    return VoxelGrid(sums / np.diff(starts)[:, None], voxel_of_point, members, starts)


def voxel_downsample(points: np.ndarray, voxel_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Centroids `(V, 3)` of the occupied voxels and each point's voxel index `(N,)`."""
    grid = voxel_grid(points, voxel_size_m)
    return grid.centroids, grid.voxel_of_point
