"""Tying order of the nodes (Section III-D): the paper's, chosen axis orders, serpentine."""

from __future__ import annotations

import numpy as np

from rebartie.shared.errors import RebartieError

PAPER_KEYS = ("-y", "+z", "+x")  # far layer first, then bottom row first, then left to right
_AXIS = {"x": 0, "y": 1, "z": 2}


class OrderError(RebartieError, ValueError):
    """A tying order is not one perception knows."""


def parse_order(order: str) -> tuple[tuple[str, str, str], bool]:
    """Sort keys and serpentine flag of an order name.

    `paper` is the paper's order; `serpentine` is the paper's order with every other row
    reversed; three signed axes such as `-y,+x,+z` (optionally after `serpentine:`) give
    any other order, the first key slowest.
    """
    serpentine = order.startswith("serpentine")
    spec = order.split(":", 1)[1] if ":" in order else ""
    if order in ("paper", "serpentine"):
        return PAPER_KEYS, serpentine
    keys = tuple(k.strip() for k in (spec if serpentine else order).split(","))
    valid = (
        len(keys) == 3
        and all(len(k) == 2 and k[0] in "+-" and k[1] in _AXIS for k in keys)
        and len({k[1] for k in keys}) == 3
    )
    if not valid:
        raise OrderError(
            f"unknown order {order!r}: use paper, serpentine, or three signed axes "
            "such as -y,+z,+x (optionally serpentine:-y,+z,+x)"
        )
    return keys, serpentine  # type: ignore[return-value]


def group_ranks(values: np.ndarray, tolerance: float) -> np.ndarray:
    """Rank `(N,)` of each value's group; groups chain values less than `tolerance` apart."""
    order = np.argsort(values, kind="stable")
    starts = np.concatenate([[0], (np.diff(values[order]) >= tolerance).astype(np.int64)])
    ranks = np.empty(len(values), dtype=np.int64)
    ranks[order] = np.cumsum(starts)
    return ranks


def order_nodes(
    centers: np.ndarray,
    frame: np.ndarray,
    tolerance_m: float,
    keys: tuple[str, str, str] = PAPER_KEYS,
    serpentine: bool = False,
    layer_tolerance_m: float | None = None,
) -> np.ndarray:
    """Permutation `(N,)` putting node centers `(N, 3)` in tying order.

    Coordinates are taken in `frame` `(3, 3)` (columns x, y, z). Nodes group into layers
    along the first key, then, within each layer, into rows along the second key (values
    closer than `tolerance_m`, half the bar spacing, count as equal, so noise does not
    split them); rows run along the third key. Grouping rows per layer matters: the layers
    of a mesh are shifted in-plane, and pooled they would chain rows across layers.
    `layer_tolerance_m` (default `tolerance_m`) groups the first key: layers can lie closer
    than half the spacing. With `serpentine`, every other row of each layer runs
    backwards, so the gun does not fly back across the mesh between rows.
    """
    if len(centers) == 0:
        return np.zeros(0, dtype=np.int64)
    local = centers @ frame
    signed = [(1.0 if key[0] == "+" else -1.0) * local[:, _AXIS[key[1]]] for key in keys]
    layer = group_ranks(signed[0], tolerance_m if layer_tolerance_m is None else layer_tolerance_m)
    row = np.zeros(len(centers), dtype=np.int64)
    for value in np.unique(layer):
        inside = layer == value
        row[inside] = group_ranks(signed[1][inside], tolerance_m)
    along = signed[2]
    if serpentine:
        along = np.where(row % 2 == 1, -along, along)
    return np.lexsort((along, row, layer))


def layer_tolerance(row_tolerance_m: float, diameter_m: float) -> float:
    """Grouping tolerance (metres) of the layer key: the rows' (half the spacing) or two
    bar diameters (3 cm at least), whichever is less. Layers lie at least a mesh's
    thickness plus 2 cm apart and sit flat in the ordering frame, so this keeps them apart
    even when they are closer than half the spacing."""
    return min(row_tolerance_m, max(2 * diameter_m, 0.03))


def travel_length(centers: np.ndarray) -> float:
    """Length (metres) of the path through node centers `(N, 3)` in the given order."""
    return float(np.linalg.norm(np.diff(centers, axis=0), axis=1).sum()) if len(centers) else 0.0


def estimate_spacing(centers: np.ndarray, frame: np.ndarray, same_layer_m: float) -> float | None:
    """Median in-plane distance (metres) from each node to its nearest node in its layer.

    Nodes are in one layer when their depths (frame y) differ by under `same_layer_m`;
    None when no node has a neighbour in its layer.
    """
    if len(centers) < 2:
        return None
    local = centers @ frame
    plane = local[:, [0, 2]]
    distance = np.linalg.norm(plane[:, None] - plane[None], axis=2)
    same = np.abs(local[:, None, 1] - local[None, :, 1]) < same_layer_m
    distance = np.where(same & ~np.eye(len(centers), dtype=bool), distance, np.inf)
    nearest = distance.min(axis=1)
    nearest = nearest[np.isfinite(nearest)]
    return float(np.median(nearest)) if len(nearest) else None
