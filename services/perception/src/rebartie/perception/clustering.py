"""DBSCAN clustering of a scan and the paper's rebar-cluster comparison (Section III-B)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree


def dbscan_labels(points: np.ndarray, eps_m: float, min_points: int) -> np.ndarray:
    """DBSCAN cluster label `(N,)` of each point `(N, 3)`, -1 for noise (Open3D's DBSCAN)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(cloud.cluster_dbscan(eps_m, min_points), dtype=np.int64)


def drop_small_clusters(labels: np.ndarray, min_size: int) -> np.ndarray:
    """Labels `(N,)` with clusters under `min_size` members set to -1, the rest renumbered
    0, 1, ... from the largest cluster down."""
    out = np.full(len(labels), -1, dtype=np.int64)
    clustered = labels >= 0
    if not clustered.any():
        return out
    sizes = np.bincount(labels[clustered])
    big = np.flatnonzero(sizes >= min_size)
    big = big[np.argsort(-sizes[big], kind="stable")]
    new_id = np.full(len(sizes), -1, dtype=np.int64)
    new_id[big] = np.arange(len(big))
    out[clustered] = new_id[labels[clustered]]
    return out


def attach_fragments(
    points: np.ndarray, raw_labels: np.ndarray, labels: np.ndarray, reach_m: float
) -> np.ndarray:
    """Labels `(N,)` with the members of small clusters joined to a big cluster within reach.

    `raw_labels` are DBSCAN's, `labels` the same with small clusters dropped. A bar behind
    a thicker one is cut where the front bar hides it, and its short overhang can fall
    into a cluster of its own; DBSCAN noise (isolated points) stays noise.
    """
    fragment = (raw_labels >= 0) & (labels < 0)
    big = np.flatnonzero(labels >= 0)
    if not fragment.any() or len(big) == 0:
        return labels
    distance, nearest = cKDTree(points[big]).query(points[fragment], distance_upper_bound=reach_m)
    joined = labels.copy()
    close = np.isfinite(distance)
    joined[np.flatnonzero(fragment)[close]] = labels[big[nearest[close]]]
    return joined


def reference_counts(
    points: np.ndarray,
    labels: np.ndarray,
    pose_prev: np.ndarray,
    reference_radius_m: float,
    search_radius_m: float,
) -> np.ndarray:
    """Per cluster `(C,)`: how many reference points have one of its points within reach.

    The reference cloud is the points `(N, 3)` within `reference_radius_m` of pose-prev's
    position `(3,)`; a reference point counts for a cluster when a point of that cluster
    lies within `search_radius_m` of it (the paper's comparison). Counted on the
    reference points' nearest clustered neighbours, so the cost is one tree query.
    """
    n_clusters = int(labels.max()) + 1 if len(labels) else 0
    counts = np.zeros(max(n_clusters, 0), dtype=np.int64)
    clustered = np.flatnonzero(labels >= 0)
    if n_clusters == 0:
        return counts
    reference = points[np.linalg.norm(points - pose_prev, axis=1) < reference_radius_m]
    if len(reference) == 0:
        return counts
    k = min(16, len(clustered))
    distances, index = cKDTree(points[clustered]).query(reference, k=k)
    distances, index = distances.reshape(len(reference), k), index.reshape(len(reference), k)
    near = distances < search_radius_m
    for cluster in range(n_clusters):
        counts[cluster] = np.sum((near & (labels[clustered][index] == cluster)).any(axis=1))
    return counts


def rebar_clusters(node_clusters: np.ndarray) -> np.ndarray:
    """Ids of the rebar clusters: every cluster holding a verified node `(K,)` (-1: none).

    The paper keeps the one cluster nearest T-prev; further layers and bars cut apart by
    clutter fall into clusters of their own, so that drops them, and a filter keeping only
    the reference cluster's bar size dropped layers whose noisy fits differ (Test IX: R_s
    98.1% against 99.9%). The node checks, not the clusters, keep obstacles out.
    """
    return np.unique(node_clusters[node_clusters >= 0])


def reference_cluster(node_clusters: np.ndarray, reference: np.ndarray | None) -> int | None:
    """The cluster best matching the reference `(C,)`, or None when T-prev missed the mesh:
    no reference point near any cluster, or the best cluster holds no verified node."""
    if reference is None or len(reference) == 0 or reference.max() == 0:
        return None
    best = int(np.argmax(reference))
    return best if np.any(node_clusters == best) else None
