"""Tying poses relative to their node's bars: what a demonstration teaches (NumPy).

A node's bar frame (4, 4) has z the normal of its two bars' directions (away from the
camera), x a bisector of them and its origin at the crossing. A demonstrated pose P of a
node with bar frame F teaches the relative rotation R = F^T P: identity for the
simulator's demonstrations (approach along the normal, jaws on the bisector), a 45-degree
turn about z for a saddle tie, a tilt for an approach that clears a wall. The node looks
the same after a quarter turn of F about its z, and the pose the same after a quarter turn
about its own z (the metrics' symmetry), so a relative rotation stands for the 16
rotations Rz(a) R Rz(b), a and b quarter turns.

At inference the node's frame is fitted on its bars (`refine_on_bars` from perception's
frame) and the model's pose expressed in it; one within `snap_rad` of taught rotations
takes their mean (the bars are fitted to a fraction of a degree, the model's own rotation
scatters by a few), and the result is applied in the fitted frame: the taught pose keeps
its relation to the bars however the node is turned, and the model still chooses which of
the symmetric variants (which side a tilt goes to) from what it sees.
"""

from __future__ import annotations

import math

import numpy as np

from rebartie.pose_sampler.bar_refinement import BarRefinement, refine_on_bars
from rebartie.shared import se3

FIT_STARTS_DEG = (0.0, 22.5, 45.0, 67.5)  # one start is within 11.25 degrees of the bars
# a demonstrated approach may be tilted 25 degrees off the normal: the fit may turn that
# much plus the start's offset from the bars
DEMO_FIT = BarRefinement(max_turn_rad=math.radians(40.0))
AGREE_RAD = math.radians(3.0)


def quarter_turns(order: int) -> np.ndarray:
    """Rotations `(order, 3, 3)` about z by multiples of 2 pi / order."""
    angles = 2 * math.pi * np.arange(order) / order
    return np.stack([se3.so3_exp(np.array([0.0, 0.0, a])) for a in angles])


def symmetric_variants(relative: np.ndarray, order: int = 4) -> np.ndarray:
    """The rotations `(order**2, 3, 3)` Rz(a) R Rz(b) equivalent to `relative (3, 3)`."""
    turns = quarter_turns(order)
    return np.einsum("aij,jk,bkl->abil", turns, relative, turns).reshape(-1, 3, 3)


def relative_rotation(frame: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The rotation `(3, 3)` of `pose (4, 4)` in the node's bar `frame (4, 4)`."""
    return frame[:3, :3].T @ pose[:3, :3]


def node_bar_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
    """The bar frame `(4, 4)` of the crossing a demonstrated `pose` ties, fitted on
    `points (N, 3)` (metres) near it, at the pose's position; None when no two bars fit.

    The fit starts from the pose turned about its approach by each of FIT_STARTS_DEG (a
    saddle tie's jaws lie along a bar, not between the bars). A start on the wrong pair
    of directions can settle on a wall beside the node, so the fit most starts agree on
    (within AGREE_RAD, over the symmetries) is kept; among those, the one that turned least.
    """
    near = points[np.linalg.norm(points - pose[:3, 3], axis=1) <= 0.06]
    fits, turns = [], []
    for degrees in FIT_STARTS_DEG:
        start = pose @ se3.make_transform(
            se3.so3_exp(np.array([0.0, 0.0, math.radians(degrees)])), np.zeros(3)
        )
        fitted = refine_on_bars(start, near, DEMO_FIT) if len(near) else None
        if fitted is not None:
            fits.append(fitted)
            turns.append(float(se3.rotation_angle(start[:3, :3], fitted[:3, :3])))
    if not fits:
        return None
    votes = [sum(_same_frame(a, b) for b in fits) for a in fits]
    best = max(range(len(fits)), key=lambda i: (votes[i], -turns[i]))
    return fits[best]


def _same_frame(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two bar frames `(4, 4)` agree within AGREE_RAD up to a quarter turn."""
    variants = a[:3, :3] @ quarter_turns(4)
    return bool(se3.rotation_angle(variants, b[:3, :3][None]).min() <= AGREE_RAD)


def taught_rotations(quats_xyzw: tuple[tuple[float, ...], ...]) -> np.ndarray:
    """The taught relative rotations `(T, 3, 3)` of a config's quaternions."""
    if not quats_xyzw:
        return np.eye(3)[None]
    return np.stack([se3.quat_to_matrix(np.array(q)) for q in quats_xyzw])


def snap_to_taught(
    relative: np.ndarray, taught: np.ndarray, snap_rad: float, order: int = 4
) -> tuple[np.ndarray, float]:
    """The taught rotation `(3, 3)` the model's `relative (3, 3)` stands for, and the
    model's angle (rad) from the nearest taught variant.

    Each taught rotation `(T, 3, 3)` is taken in its variant nearest `relative`; those
    within `snap_rad` of it are averaged (chordal mean). None within: `relative` itself.
    """
    nearest, angles = [], []
    for rotation in taught:
        variants = symmetric_variants(rotation, order)
        distances = se3.rotation_angle(variants, relative[None])
        best = int(np.argmin(distances))
        nearest.append(variants[best])
        angles.append(float(distances[best]))
    angles_array = np.array(angles)
    close = angles_array <= snap_rad
    if not close.any():
        return relative, float(angles_array.min())
    mean = se3.orthonormalize(np.mean(np.stack(nearest)[close], axis=0))
    return mean, float(angles_array.min())


def cluster_summary(relatives: np.ndarray, order: int = 4) -> dict:
    """How far the taught relative rotations `(T, 3, 3)` lie from the first one and from
    the bisector-and-normal habit (degrees, over the symmetries): for a training summary."""
    identity = symmetric_variants(np.eye(3), order)
    spread = [
        float(
            np.degrees(se3.rotation_angle(symmetric_variants(r, order), relatives[0][None]).min())
        )
        for r in relatives
    ]
    off_geometry = [
        float(np.degrees(se3.rotation_angle(identity, r[None]).min())) for r in relatives
    ]
    return {
        "spread_deg_max": round(max(spread), 2),
        "off_geometry_deg_median": round(float(np.median(off_geometry)), 2),
    }
