"""Node centers measured across the camera's view, for a scan in its camera's frame.

A depth camera samples a bar evenly across its silhouette as the camera sees it, square to
the ray, not square to the mesh normal (`crossing.view_center`), and its noise lies along
the ray. The bars' fits and every check stay as the mesh-normal cross-sections and the
depth noise's tubes gave them (they were chosen on them); only an accepted node's center is
measured again after the checks: across the view, each bar's points told apart by their
in-plane offsets, which the depth noise barely reaches.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.crossing import fit_crossing
from rebartie.perception.nodes import CheckedNode, local_points
from rebartie.perception.params import PerceptionParams

MAX_MOVE = 0.5  # of a bar diameter: a center moving farther is a fit astray, kept as it was
# of the depth noise, what the refit allows the points' in-plane offsets from a bar's line
# (a camera's noise lies along its rays; the mesh-normal tube of 3 sigma_z mixed the bars:
# far stereo, sigma_z 13 mm round 14 and 28 mm bars, took half a stirrup's points off the
# other bar). Chosen on real-* scenes 0-19.
LATERAL_SHARE = 0.35
SAME_PLANE = float(np.cos(np.radians(10.0)))  # a refit's bars' plane within 10 deg of the fit's


def centered_in_view(
    checked: list[CheckedNode],
    cloud: np.ndarray,
    tree: cKDTree,
    diameter_m: float,
    noise_m: float,
    away: np.ndarray | None,
    params: PerceptionParams,
    camera: np.ndarray | None = None,
) -> list[CheckedNode]:
    """The checked nodes, each accepted two-bar node's center (and its fit's) measured
    across the view from `camera` `(3,)` (the frame's origin by default); the fine cloud
    `(M, 3)` with its tree, `away` the direction the fits were oriented by."""
    camera = np.zeros(3) if camera is None else camera
    return [
        _centered(node, cloud, tree, diameter_m, noise_m, away, params, camera) for node in checked
    ]


def _centered(node, cloud, tree, diameter_m, noise_m, away, params, camera) -> CheckedNode:
    """One node with its center measured across the view, or as it was where it is not an
    accepted two-bar node (a corner's bend is no crossing), or its refit sees another
    plane or strays."""
    if not node.accepted or node.fit is None or "corner" in node.flags:
        return node
    refit = fit_crossing(
        local_points(node.center, cloud, tree, diameter_m, params),
        node.center,
        diameter_m,
        away,
        params.min_bar_points,
        noise_m,
        camera=camera,
        lateral_noise_m=LATERAL_SHARE * noise_m,
    )
    if refit is None or refit.view_center is None or refit.normal @ node.fit.normal < SAME_PLANE:
        return node  # clutter beside the node (a lip, a wall) tilts a refit's plane
    center = refit.view_center
    if np.linalg.norm(center - node.center) > MAX_MOVE * diameter_m:
        return node
    return replace(node, center=center, fit=replace(node.fit, center=center))
