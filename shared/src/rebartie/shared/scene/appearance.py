"""Colours of the points: rusty bars, site-like obstacles, light falling off at grazing angles."""

from __future__ import annotations

import numpy as np

# typical site materials: concrete, plywood formwork, timber, tarpaulin, paint, plastic
OBSTACLE_PALETTE = np.array(
    [
        [0.58, 0.58, 0.55],
        [0.80, 0.66, 0.45],
        [0.62, 0.45, 0.28],
        [0.16, 0.32, 0.62],
        [0.22, 0.46, 0.26],
        [0.86, 0.86, 0.84],
        [0.18, 0.18, 0.20],
        [0.90, 0.48, 0.12],
    ]
)


def rust_colors(rng: np.random.Generator, count: int) -> np.ndarray:
    """Base colours `(count, 3)` in [0, 1] of rusty bars, each bar a little different."""
    low, high = np.array([0.38, 0.18, 0.09]), np.array([0.62, 0.34, 0.20])
    return rng.uniform(low, high, (count, 3))


def obstacle_colors(rng: np.random.Generator, count: int) -> np.ndarray:
    """Base colours `(count, 3)` in [0, 1] of obstacles, drawn from site materials."""
    picks = OBSTACLE_PALETTE[rng.integers(len(OBSTACLE_PALETTE), size=count)]
    return np.clip(picks + rng.normal(0.0, 0.04, picks.shape), 0.0, 1.0)


def shade(
    rng: np.random.Generator, base: np.ndarray, normals: np.ndarray, directions: np.ndarray
) -> np.ndarray:
    """Seen colours `(K, 3)` float32: base `(K, 3)` lit from the camera, with pixel noise.

    A light at the camera makes brightness follow the cosine between the surface normal
    `(K, 3)` and the ray `(K, 3)`; a little ambient light keeps grazing surfaces visible.
    """
    cosine = np.abs(np.einsum("ij,ij->i", normals, directions))
    lit = base * (0.35 + 0.65 * cosine)[:, None]
    return np.clip(lit + rng.normal(0.0, 0.02, lit.shape), 0.0, 1.0).astype(np.float32)
