"""The node search: the paper's clusters of filter points, then what they leave out."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.mesh_lines import complete_from_lines, rescue_partial_nodes
from rebartie.perception.nodes import (
    CheckedNode,
    NodeCandidate,
    check_candidates,
    near_any,
    node_candidates,
)
from rebartie.perception.params import PerceptionParams


def greedy_candidates(
    kept: np.ndarray,
    scores: np.ndarray,
    explained: np.ndarray,
    cloud: np.ndarray,
    tree: cKDTree,
    diameter_m: float,
    noise_m: float,
    away: np.ndarray | None,
    params: PerceptionParams,
) -> list[CheckedNode]:
    """Nodes from filter points `(K, 3)` no checked node explains yet, best score first.

    Where DBSCAN chained the filter points of neighbouring nodes into one cluster, its
    mean fell between them; here each unexplained point with the highest score `(K,)`
    seeds a fit, and the points near the fitted center (or the seed) are then explained.
    """
    radius = 1.5 * diameter_m
    remaining = ~explained
    found: list[CheckedNode] = []
    while remaining.any() and len(found) < 4 * len(kept):
        best = np.flatnonzero(remaining)[np.argmax(scores[remaining])]
        seed = kept[best]
        support = int(np.sum(np.linalg.norm(kept - seed, axis=1) < radius))
        node = check_candidates(
            [NodeCandidate(-1, seed, support)], cloud, tree, diameter_m, noise_m, away, params
        )[0]
        found.append(node)
        remaining &= ~near_any(kept, np.array([seed, node.center]), radius)
    return found


def detect_nodes(
    kept: np.ndarray,
    scores: np.ndarray,
    cloud: np.ndarray,
    tree: cKDTree,
    diameter_m: float,
    noise_m: float,
    away: np.ndarray | None,
    params: PerceptionParams,
) -> list[CheckedNode]:
    """Checked nodes from the filter's kept points `(K, 3)`: the paper's DBSCAN clusters
    first, then greedy seeds for the kept points that no checked node explains, then the
    crossings of the bars fitted so far where no node was found; last, three-armed nodes
    on the mesh's bars are accepted as `partial`."""
    _, candidates = node_candidates(
        kept, params.node_eps_factor * diameter_m, params.node_min_points
    )
    checked = check_candidates(candidates, cloud, tree, diameter_m, noise_m, away, params)
    # a rejected cluster whose mean fell between two nodes leaves their points unexplained
    anchors = [c.center for c in checked if c.accepted] + [c.candidate.mean for c in checked]
    explained = near_any(kept, np.array(anchors).reshape(-1, 3), 1.5 * diameter_m)
    checked += greedy_candidates(
        kept, scores, explained, cloud, tree, diameter_m, noise_m, away, params
    )
    checked += complete_from_lines(checked, cloud, tree, diameter_m, noise_m, away, params)
    return rescue_partial_nodes(checked, noise_m, params)
