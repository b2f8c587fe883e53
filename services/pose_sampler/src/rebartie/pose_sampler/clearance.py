"""Clearance of the tying gun placed at a pose: does it cut through the scene? (NumPy)

Two measures: `GunClearance`, the shipped one (the bisector gun as surface points, the
distance from them to the scene), which the default model's choices were made and
measured with; and `ToolClearance`, the signed distance of the scene to a tool's solid
(`rebartie.shared.tool`), which also sees points deep inside the body (the surface points
are 6 mm apart there: a post through the body's middle can read as clear). A model
taught with its own tool (`sampling.tool`) is checked with `ToolClearance`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rebartie.shared import se3
from rebartie.shared.gun import gun_points
from rebartie.shared.tool import ToolGeometry, tool_from

GUN_SPACING_M = 0.002
ROBUST_RANK = 3  # a gun point needs 3 scene points this close: stray returns do not collide
CLEARANCE_CAP_M = 0.05  # farther clearances are reported as this
NEAR_M = 0.02  # the first, cheaper search for the clearance goes this far


class GunClearance:
    """Distances from a scene to the tying gun (sampled once at `GUN_SPACING_M`).

    The gun's jaws keep about 10 mm of air around a crossing they tie, so a correct pose
    sees no scene point within a few millimetres of the gun. The clearance is the smallest
    distance from a gun point to its `ROBUST_RANK`-th nearest scene point (capped at
    `CLEARANCE_CAP_M`); the gun `collides` when that is under `min_clearance_m`.
    """

    def __init__(self, min_clearance_m: float = 0.002) -> None:
        self.gun = gun_points(GUN_SPACING_M)
        self.min_clearance_m = min_clearance_m

    def clearance_m(self, scene: cKDTree, poses: np.ndarray) -> np.ndarray:
        """Robust clearance (m) `(K,)` of a scene (k-d tree of its points) at poses `(K, 4, 4)`."""
        if scene.n < ROBUST_RANK:
            return np.full(len(poses), CLEARANCE_CAP_M)
        out = np.array(
            [self._robust_distance(scene, se3.transform_points(p, self.gun)) for p in poses]
        )
        return np.minimum(out, CLEARANCE_CAP_M)

    @staticmethod
    def _robust_distance(scene: cKDTree, placed: np.ndarray) -> float:
        """The smallest distance (m) from `placed (G, 3)` to a `ROBUST_RANK`-th nearest scene
        point, inf beyond the cap. A first search within `NEAR_M` finds it for a correct pose
        (10-15 mm) at a fifth of the cost; only when none is that near does the search go
        out to the cap. Exact: a distance found within the bound is the smallest."""
        for bound in (NEAR_M, CLEARANCE_CAP_M):
            distances, _ = scene.query(placed, k=ROBUST_RANK, distance_upper_bound=bound)
            smallest = float(distances[:, -1].min())
            if np.isfinite(smallest):
                break
        return smallest

    def collides(self, clearance_m: np.ndarray) -> np.ndarray:
        """Whether each clearance `(K,)` is too small: the gun would cut through points."""
        return np.asarray(clearance_m) < self.min_clearance_m


class ToolClearance:
    """Clearance (m) of a tool's solid placed at poses: the `ROBUST_RANK`-th smallest
    signed distance from the scene's points to it (0 where that many lie inside), capped
    at `CLEARANCE_CAP_M`; the tool `collides` under `min_clearance_m`."""

    def __init__(self, tool: ToolGeometry, min_clearance_m: float = 0.002) -> None:
        self.tool = tool
        self.min_clearance_m = min_clearance_m
        self._reach = tool.reach_m() + CLEARANCE_CAP_M

    def clearance_m(self, scene: cKDTree, poses: np.ndarray) -> np.ndarray:
        """Robust clearance (m) `(K,)` of a scene (k-d tree of its points) at poses `(K, 4, 4)`."""
        out = np.full(len(poses), CLEARANCE_CAP_M)
        for k, pose in enumerate(np.asarray(poses, dtype=np.float64)):
            near = scene.query_ball_point(pose[:3, 3], self._reach)
            if len(near) < ROBUST_RANK:
                continue
            local = (scene.data[near] - pose[:3, 3]) @ pose[:3, :3]
            out[k] = min(self.tool.clearance_m(local, ROBUST_RANK), CLEARANCE_CAP_M)
        return out

    def collides(self, clearance_m: np.ndarray) -> np.ndarray:
        """Whether each clearance `(K,)` is too small: the tool would cut through points."""
        return np.asarray(clearance_m) < self.min_clearance_m


def clearance_for(tool: dict | None) -> GunClearance | ToolClearance:
    """The clearance of a model's tool (`sampling.tool`): `ToolClearance` of its tool, or
    the shipped `GunClearance` for a model that names none (every model before tools)."""
    return GunClearance() if tool is None else ToolClearance(tool_from(tool))
