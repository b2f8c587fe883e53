"""Node crops: the slice of the rebar cloud around each node that the pose sampler sees."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.voxels import VoxelGrid


def node_crops(rebar_points: np.ndarray, centers: np.ndarray, radius_m: float) -> list[np.ndarray]:
    """The rebar points `(M_i, 3)` within `radius_m` of each node center `(K, 3)`."""
    if len(centers) == 0:
        return []
    if len(rebar_points) == 0:
        return [np.zeros((0, 3)) for _ in centers]
    neighbours = cKDTree(rebar_points).query_ball_point(centers, radius_m)
    return [rebar_points[np.sort(np.asarray(index, dtype=np.int64))] for index in neighbours]


def voxel_crops(
    points: np.ndarray,
    grid: VoxelGrid,
    voxel_tree: cKDTree,
    voxel_ids: np.ndarray,
    centers: np.ndarray,
    radius_m: float,
    voxel_reach_m: float,
    usable: np.ndarray | None = None,
) -> list[np.ndarray]:
    """The same crops as `node_crops`, from the input points `(N, 3)` of some voxels.

    `voxel_tree` indexes the centroids of the voxels `voxel_ids` `(V,)` of `grid`, of
    which those `usable` `(V,)` (default all: the rebar voxels) give points. A point lies
    at most `voxel_reach_m` from its voxel's centroid, so only the points of voxels within
    `radius_m + voxel_reach_m` of a center are measured: the cost follows the crops'
    size, not the scan's.
    """
    crops = []
    near_voxels = voxel_tree.query_ball_point(centers, radius_m + voxel_reach_m)
    for center, near in zip(centers, near_voxels, strict=True):
        near = np.asarray(near, dtype=np.int64)
        if usable is not None:
            near = near[usable[near]]
        index = np.sort(grid.points_in(voxel_ids[near]))
        candidates = points[index]
        crops.append(candidates[np.linalg.norm(candidates - center, axis=1) <= radius_m])
    return crops
