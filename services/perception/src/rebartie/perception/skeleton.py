"""Pull a rebar cloud onto its bars' center lines before the orthogonal filter.

The filter assumes neighbours lie along thin lines; real bars are a diameter thick and
noisy, so the vectors to nearby neighbours point anywhere across the bar. A few mean-shift
steps move every point toward the weighted mean of the cloud around it, but only across
its neighbourhood's main axis: across a bar that reaches the center line, while bar ends
keep their place (a full mean shift would pull short arms back into the crossing).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def contract_to_skeleton(
    points: np.ndarray,
    weights: np.ndarray,
    radius_m: float,
    iterations: int = 2,
    max_neighbours: int = 32,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """Points `(N, 3)` moved `iterations` lateral mean-shift steps over the fixed cloud.

    `weights` `(N,)` are the cloud points' masses (for voxel centroids: how many input
    points each stands for); the kernel is Epanechnikov's, of `radius_m` metres, over the
    nearest `max_neighbours` points (a cap that keeps the cost linear in N). Each step
    drops the shift's component along the neighbourhood's principal axis.
    """
    tree = cKDTree(points) if tree is None else tree
    k = min(max_neighbours, len(points))
    moved = points
    for _ in range(iterations):
        distances, index = tree.query(moved, k=k, distance_upper_bound=radius_m)
        distances, index = distances.reshape(len(moved), k), index.reshape(len(moved), k)
        inside = np.isfinite(distances)
        safe = np.where(inside, index, 0)
        kernel = np.where(inside, weights[safe] * (1.0 - (distances / radius_m) ** 2), 0.0)
        total = np.maximum(kernel.sum(axis=1), 1e-12)
        neighbours = points[safe]
        mean = np.einsum("nk,nkd->nd", kernel, neighbours) / total[:, None]
        centred = (neighbours - mean[:, None]) * np.sqrt(kernel / total[:, None])[..., None]
        axis = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))[1][:, :, 2]
        shift = mean - moved
        shift -= np.einsum("nd,nd->n", shift, axis)[:, None] * axis
        moved = np.where(inside.any(axis=1)[:, None], moved + shift, moved)
    return moved
