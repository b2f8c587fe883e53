"""Ranking of sampled poses by agreement, modulo the node's turn symmetry about z (NumPy).

Samples of a well-trained model pile up at the modes of the learnt density; a sample that
many others agree with is the most probable. Each sample's score is a soft count of the
samples within `agree_m` and `agree_rad` of it (itself included), the angle taken as the
smallest over the quarter turns about the approach axis that leave a crossing unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from rebartie.shared import se3


def turn_symmetries(order: int) -> np.ndarray:
    """Rotations `(order, 3, 3)` about z by multiples of 2 pi / order."""
    angles = 2 * math.pi * np.arange(order) / order
    return se3.so3_exp(np.stack([np.zeros(order), np.zeros(order), angles], -1))


def symmetric_angles(r1: np.ndarray, r2: np.ndarray, order: int) -> np.ndarray:
    """Angles (rad) between rotations `(..., 3, 3)`, minimised over the turns of r2 about its z."""
    turned = r2[..., None, :, :] @ turn_symmetries(order)
    return se3.rotation_angle(r1[..., None, :, :], turned).min(-1)


def pairwise_distances(poses: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Position distances (m) and symmetric angles (rad), both `(K, K)`, of poses `(K, 4, 4)`."""
    positions = poses[:, :3, 3]
    distance = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    rotations = poses[:, :3, :3]
    angle = symmetric_angles(rotations[:, None], rotations[None], order)
    return distance, angle


def agreement_scores(poses: np.ndarray, order: int, agree_m: float, agree_rad: float) -> np.ndarray:
    """Soft count `(K,)` of the samples agreeing with each sample `(K, 4, 4)`."""
    distance, angle = pairwise_distances(poses, order)
    closeness = (distance / agree_m) ** 2 + (angle / agree_rad) ** 2
    return np.exp(-0.5 * closeness).sum(1)


def agreeing_fraction(
    poses: np.ndarray, chosen: int, order: int, agree_m: float, agree_rad: float
) -> float:
    """Fraction of the samples within the agreement distances of sample `chosen`."""
    distance, angle = pairwise_distances(poses, order)
    agree = (distance[chosen] <= agree_m) & (angle[chosen] <= agree_rad)
    return float(agree.mean())


def consensus_pose(
    poses: np.ndarray, chosen: int, order: int, agree_m: float, agree_rad: float
) -> np.ndarray:
    """Mean pose `(4, 4)` of the samples `(K, 4, 4)` agreeing with sample `chosen`.

    Each agreeing rotation is first turned about its z by the symmetry that brings it
    closest to the chosen one; rotations are averaged by projecting their mean onto SO(3).
    Averaging the agreeing samples cancels part of their independent errors.
    """
    turns = turn_symmetries(order)
    reference = poses[chosen, :3, :3]
    turned = poses[:, None, :3, :3] @ turns  # (K, order, 3, 3)
    angles = se3.rotation_angle(reference[None, None], turned)
    best = turned[np.arange(len(poses)), angles.argmin(1)]
    distance = np.linalg.norm(poses[:, :3, 3] - poses[chosen, :3, 3], axis=1)
    agree = (distance <= agree_m) & (angles.min(1) <= agree_rad)
    agree[chosen] = True
    rotation = se3.orthonormalize(best[agree].mean(0))
    return se3.make_transform(rotation, poses[agree, :3, 3].mean(0))
