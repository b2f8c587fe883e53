"""Ground truth of a scene: node centers, tying poses, the paper's tying order, visibility."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from rebartie.shared.se3 import make_transform, matrix_to_pose, pose_to_matrix

LABEL_REBAR, LABEL_OBSTACLE, LABEL_NOISE = 0, 1, 2
LABEL_NAMES = {LABEL_REBAR: "rebar", LABEL_OBSTACLE: "obstacle", LABEL_NOISE: "noise"}
VISIBLE_RADIUS_M = 0.02  # rebar points this close to a node center count as seeing the node


@dataclass(frozen=True)
class TruthNode:
    """One crossing: tying-order `index`, `center` `(3,)` m, tying `pose` `(4, 4)`, the two
    bars it joins (horizontal, vertical), its layer/row/column and its visible rebar points."""

    index: int
    center: np.ndarray
    pose: np.ndarray
    bars: tuple[int, int]
    layer: int
    row: int
    column: int
    visible_points: int

    def to_dict(self) -> dict:
        """JSON-ready node with the pose as position and xyzw quaternion."""
        position, quat = matrix_to_pose(self.pose)
        return {
            "index": self.index,
            "center": self.center.tolist(),
            "pose": {"position": position.tolist(), "quat_xyzw": quat.tolist()},
            "bars": list(self.bars),
            "layer": self.layer,
            "row": self.row,
            "column": self.column,
            "visible_points": self.visible_points,
        }

    @classmethod
    def from_dict(cls, data: dict) -> TruthNode:
        """A node from its `to_dict` form."""
        pose = data["pose"]
        return cls(
            index=int(data["index"]),
            center=np.asarray(data["center"], dtype=float),
            pose=pose_to_matrix(np.asarray(pose["position"]), np.asarray(pose["quat_xyzw"])),
            bars=tuple(data["bars"]),
            layer=int(data["layer"]),
            row=int(data["row"]),
            column=int(data["column"]),
            visible_points=int(data["visible_points"]),
        )


def tying_pose(
    center: np.ndarray, normal: np.ndarray, horizontal: np.ndarray, vertical: np.ndarray
) -> np.ndarray:
    """Tying pose `(4, 4)` at a node: z = `normal` (away from the camera), x = bisector.

    `horizontal` and `vertical` `(3,)` are the two bar directions with canonical signs
    (towards the mesh's +x and up); y = z cross x completes a right-handed frame.
    """
    z = normal / np.linalg.norm(normal)
    bisector = horizontal / np.linalg.norm(horizontal) + vertical / np.linalg.norm(vertical)
    x = bisector - (bisector @ z) * z
    x /= np.linalg.norm(x)
    return make_transform(np.stack([x, np.cross(z, x), z], axis=1), center)


def group_ranks(values: np.ndarray, tolerance: float) -> np.ndarray:
    """Rank `(N,)` of each value's group, groups chaining values less than `tolerance` apart."""
    order = np.argsort(values, kind="stable")
    starts = np.concatenate([[0], (np.diff(values[order]) >= tolerance).astype(int)])
    ranks = np.empty(len(values), dtype=int)
    ranks[order] = np.cumsum(starts)
    return ranks


def paper_order(
    centers: np.ndarray, frame: np.ndarray, tolerance: float, depth_tolerance: float | None = None
) -> np.ndarray:
    """Indices `(N,)` that put node centers `(N, 3)` in the paper's default tying order.

    In `frame` `(3, 3)` (columns x, y = normal away from the camera, z = up) nodes go by -y
    (the far layer first), then +z (bottom row first), then +x; coordinates closer than
    `tolerance` (half the bar spacing) count as equal, depths closer than `depth_tolerance`
    (default `tolerance`; half the layer gap where layers are closer than a spacing) too.
    Rows are grouped within each layer, so a layer shifted by half a spacing cannot chain
    rows.
    """
    local = centers @ frame
    layer = group_ranks(-local[:, 1], tolerance if depth_tolerance is None else depth_tolerance)
    row = _ranks_within(local[:, 2], layer, tolerance)
    return np.lexsort((local[:, 0], row, layer))


def structural_order(
    centers: np.ndarray, frame: np.ndarray, layers: np.ndarray, rows: np.ndarray
) -> np.ndarray:
    """The paper's order `(N,)` from known structure: each node's `layers` and `rows` `(N,)`.

    Layers go by their mean -y (far first), rows within a layer by their mean z (bottom
    first), nodes within a row by x: the ground truth needs no grouping tolerance.
    """
    local = centers @ frame
    layer_key = _group_mean(-local[:, 1], layers)
    row_key = _group_mean(local[:, 2], layers * (rows.max() + 1) + rows)
    return np.lexsort((local[:, 0], row_key, layer_key))


def _group_mean(values: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Each value replaced by the mean of its group `(N,)`."""
    _, inverse = np.unique(groups, return_inverse=True)
    sums = np.bincount(inverse, weights=values)
    return (sums / np.bincount(inverse))[inverse]


def _ranks_within(values: np.ndarray, groups: np.ndarray, tolerance: float) -> np.ndarray:
    """`group_ranks` of `values` computed separately inside each of `groups`."""
    ranks = np.zeros(len(values), dtype=int)
    for group in np.unique(groups):
        members = groups == group
        ranks[members] = group_ranks(values[members], tolerance)
    return ranks


def visible_point_counts(
    points: np.ndarray,
    labels: np.ndarray,
    centers: np.ndarray,
    radius: float = VISIBLE_RADIUS_M,
) -> np.ndarray:
    """Number `(M,)` of rebar points within `radius` m of each center `(M, 3)`."""
    rebar = points[labels == LABEL_REBAR]
    if len(rebar) == 0:
        return np.zeros(len(centers), dtype=int)
    return cKDTree(rebar).query_ball_point(centers, radius, return_length=True).astype(int)


def label_counts(labels: np.ndarray) -> dict[str, int]:
    """How many points `labels` `(N,)` gives each label, by name."""
    return {name: int(np.sum(labels == value)) for value, name in LABEL_NAMES.items()}
