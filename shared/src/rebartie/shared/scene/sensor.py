"""Depth-sensor effects on the ideal ray hits: dropouts, Gaussian noise and outliers."""

from __future__ import annotations

import numpy as np

from rebartie.shared.scene.camera import RayHits

GRAZING_COSINE = 0.15  # below this incidence cosine, returns get lost more and more often
FLYING_SHIFT_M = (0.01, 0.25)  # how far along its ray a flying pixel's depth is off


def grazing_keep_mask(rng: np.random.Generator, hits: RayHits) -> np.ndarray:
    """Which hits `(K,)` bool the sensor returns: grazing surfaces lose returns.

    The keep probability rises linearly from 0 at a right angle to 1 at `GRAZING_COSINE`.
    """
    cosine = np.abs(np.einsum("ij,ij->i", hits.normal, hits.direction))
    return rng.random(cosine.size) < np.clip(cosine / GRAZING_COSINE, 0.0, 1.0)


def gaussian_noise(rng: np.random.Generator, points: np.ndarray, std: float) -> np.ndarray:
    """Points `(N, 3)` moved by isotropic Gaussian noise of standard deviation `std` m."""
    if std <= 0:
        return points
    return points + rng.normal(0.0, std, points.shape)


def flying_pixels(
    rng: np.random.Generator, points: np.ndarray, directions: np.ndarray, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Indices `(count,)` of hits whose depth goes wrong, and their new points `(count, 3)`.

    A pixel mixing two surfaces reports a depth in between: the point slides along its ray.
    """
    chosen = rng.choice(len(points), size=min(count, len(points)), replace=False)
    shift = rng.uniform(*FLYING_SHIFT_M, chosen.size) * rng.choice([-1.0, 1.0], chosen.size)
    return chosen, points[chosen] + shift[:, None] * directions[chosen]


def stray_returns(
    rng: np.random.Generator,
    origin: np.ndarray,
    directions: np.ndarray,
    count: int,
    depth_range: tuple[float, float],
) -> np.ndarray:
    """Stray points `(count, 3)` on random rays of `directions` `(R, 3)` at random depths (m)."""
    if count == 0 or len(directions) == 0:
        return np.zeros((0, 3))
    rays = directions[rng.integers(len(directions), size=count)]
    return origin + rng.uniform(*depth_range, count)[:, None] * rays
