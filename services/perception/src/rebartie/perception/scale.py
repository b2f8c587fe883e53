"""Estimate the bar diameter of a scan, which sets every length of the node filter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

LINEAR_RATIO = 0.25  # second / first variance below this: a neighbourhood on one straight bar


@dataclass(frozen=True)
class BarScale:
    """Bar diameters of a scan (metres): the `typical` one and the `large` one (85th
    percentile), which differ when a mesh mixes bar sizes; the sensor `noise` (Gaussian
    standard deviation, metres), how many bar pieces (`samples`) they rest on, and the
    direction `away` `(3,)` from the camera the pieces' curvature shows (None: unclear)."""

    typical: float
    large: float
    noise: float
    samples: int
    away: np.ndarray | None = None


def linear_seeds(
    pool: np.ndarray, rng: np.random.Generator, count: int, radius_m: float, neighbours: int = 192
) -> np.ndarray:
    """Up to `count` points `(S, 3)` of a coarse cloud `pool` `(P, 3)` lying on straight bars.

    A point is on a straight bar when the principal variances of its neighbourhood
    (nearest `neighbours` within `radius_m`) show one long axis.
    """
    if len(pool) < 3:
        return np.zeros((0, 3))
    trial = pool[rng.choice(len(pool), size=min(6 * count, len(pool)), replace=False)]
    offsets, valid = _neighbourhoods(pool, trial, radius_m, neighbours)
    _, linear = _neighbourhood_axes(offsets, valid)
    return trial[linear & (valid.sum(axis=1) >= 6)][:count]


def estimate_bar_diameter(
    points: np.ndarray,
    pool: np.ndarray,
    rng: np.random.Generator,
    samples: int = 60,
    radius_m: float = 0.05,
    max_neighbours: int = 512,
    max_diameter_m: float = 0.04,
) -> BarScale | None:
    """Bar diameters (metres) from the width of straight bar pieces, or None if none is seen.

    Seeds on straight bars come from the coarse cloud `pool` (`linear_seeds`); each seed's
    fine neighbourhood in `points` `(N, 3)` within `radius_m`, across the bar, is the bar's
    silhouette: a camera samples it evenly, so its lateral coordinate is uniform over the
    diameter D plus Gaussian noise. The second and fourth moments then give D free of the
    noise (`uniform_width`). Widths over `max_diameter_m` are not bars.
    """
    seeds = linear_seeds(pool, rng, samples, radius_m)
    if len(seeds) < 3 or len(points) < 10:
        return None
    offsets, valid = _neighbourhoods(points, seeds, radius_m, max_neighbours)
    axes, linear = _neighbourhood_axes(offsets, valid)
    keep = linear & (valid.sum(axis=1) >= 12)
    lateral = np.einsum("skd,sd->sk", offsets[keep], axes[keep][..., 1])
    depth = np.einsum("skd,sd->sk", offsets[keep], axes[keep][..., 2])
    widths, noise = uniform_width(lateral, valid[keep])
    bar = (widths > 0.002) & (widths < max_diameter_m)
    curvature, depth_noise = section_curvature(lateral, depth, valid[keep])
    # depth cameras err mostly along the ray, which the width's moments do not see
    noise = np.maximum(noise, np.sqrt(np.maximum(depth_noise**2 - (0.02 * widths) ** 2, 0.0)))
    round_bar = bar & round_section(curvature, widths)
    # obstacle edges and strips can be as wide as bars but are flat: trust the round
    # pieces when there are enough (noise flattens real bars too, so not always)
    chosen = round_bar if round_bar.sum() >= max(10, 0.2 * bar.sum()) else bar
    if chosen.sum() < 3:
        return None
    return BarScale(
        float(np.median(widths[chosen])),
        float(np.percentile(widths[chosen], 85)),
        float(np.percentile(noise[chosen], 25)),  # obstacle pieces look noisier than bars
        int(chosen.sum()),
        away_from_curvature(curvature[chosen], axes[keep][chosen][:, :, 2]),
    )


def section_curvature(
    lateral: np.ndarray, depth: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed curvature c `(S,)` of a parabola depth = a + b s + c s^2 through each
    cross-section `(S, K)` (masked), positive when the arc bulges toward -depth, and the
    robust spread `(S,)` of the depths about it (metres).

    On a noise-free half circle of diameter D the parabola misses by 0.02 D (robust
    spread), so the spread is the depth noise wherever that is larger.
    """
    w = valid.astype(float)
    design = np.stack([w, lateral * w, lateral**2 * w], axis=2)
    normal = np.einsum("ski,skj->sij", design, design) + 1e-15 * np.eye(3)
    coefficients = np.linalg.solve(normal, np.einsum("ski,sk->si", design, depth * w)[..., None])
    residual = np.where(
        valid, depth - np.einsum("ski,si->sk", design, coefficients[..., 0]), np.nan
    )
    spread = 1.4826 * np.nanmedian(np.abs(residual), axis=1)
    return coefficients[:, 2, 0], np.nan_to_num(spread)


def round_section(curvature: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Mask `(S,)` of cross-sections curved like a bar of their width.

    A parabola fitted to a bar's visible half-circle has a curvature radius 1 / (2|c|) of
    about 0.6 times the bar radius; flat strips and edges are far flatter. Accepted:
    0.25-2.5 times the radius.
    """
    ratio = 1.0 / (2.0 * np.maximum(np.abs(curvature), 1e-9)) / np.maximum(widths / 2, 1e-9)
    return (ratio > 0.25) & (ratio < 2.5)


VOTE_SIGMAS = 2.0  # how far past chance the pieces' summed votes must reach


def away_from_curvature(curvature: np.ndarray, depth_axes: np.ndarray) -> np.ndarray | None:
    """The direction `(3,)` away from the camera that bar pieces agree on, or None.

    A camera sees the near half of a bar, which bulges toward it: along a cross-section's
    depth axis `(S, 3)` the arc's curvature is positive when that axis points away. Needs
    the pieces' votes to agree (mean vote length over a half) beyond chance: random signs
    sum to about the square root of their count, so a handful of pieces says nothing (3
    cross-sections of a far stereo mesh, fattened flat, voted 2 to 1 for the wrong side).
    """
    votes = np.sign(curvature)[:, None] * depth_axes
    total = votes.sum(axis=0)
    needed = max(0.5 * len(votes), VOTE_SIGMAS * np.sqrt(len(votes)))
    if len(votes) == 0 or np.linalg.norm(total) < needed:
        return None
    return total / np.linalg.norm(total)


def uniform_width(values: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Width and noise `(S,)` of uniform-plus-Gaussian samples `(S, K)` (masked).

    For U(-D/2, D/2) + N(0, s^2) with u = D^2 / 12: m2 = u + s^2 and m4 = 3 m2^2 - 1.2 u^2,
    so u = sqrt((3 m2^2 - m4) / 1.2) whatever s is, and s = sqrt(m2 - u). Samples beyond
    2.5 robust standard deviations of the median are dropped first (stray returns would
    swamp m4).
    """
    masked = np.where(valid, values, np.nan)
    median = np.nanmedian(masked, axis=1, keepdims=True)
    spread = 1.4826 * np.nanmedian(np.abs(masked - median), axis=1, keepdims=True)
    inside = valid & (np.abs(values - median) <= 2.5 * spread + 1e-6)
    weight = inside.astype(float)
    count = np.maximum(weight.sum(axis=1), 1.0)
    mean = (values * weight).sum(axis=1) / count
    centred = (values - mean[:, None]) * weight
    m2 = (centred**2).sum(axis=1) / count
    m4 = (centred**4).sum(axis=1) / count
    uniform_variance = np.sqrt(np.maximum(3 * m2**2 - m4, 0.0) / 1.2)
    noise = np.sqrt(np.maximum(m2 - uniform_variance, 0.0))
    return np.sqrt(12 * uniform_variance), noise


def _neighbourhoods(
    cloud: np.ndarray, seeds: np.ndarray, radius_m: float, neighbours: int
) -> tuple[np.ndarray, np.ndarray]:
    """Offsets `(S, K, 3)` from each seed to its nearest cloud points within `radius_m`,
    and which of them exist `(S, K)`."""
    k = min(neighbours, len(cloud))
    distances, index = cKDTree(cloud).query(seeds, k=k, distance_upper_bound=radius_m)
    valid = np.isfinite(distances.reshape(len(seeds), k))
    index = np.where(valid, index.reshape(len(seeds), k), 0)
    return np.where(valid[..., None], cloud[index] - seeds[:, None], 0.0), valid


def _neighbourhood_axes(offsets: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axes `(S, 3, 3)` (columns, variance descending) and line-likeness `(S,)`."""
    count = np.maximum(valid.sum(axis=1), 1)[:, None]
    mean = offsets.sum(axis=1) / count
    centred = np.where(valid[..., None], offsets - mean[:, None], 0.0)
    variances, axes = np.linalg.eigh(np.einsum("ski,skj->sij", centred, centred))
    return axes[..., ::-1], variances[:, 1] < LINEAR_RATIO * np.maximum(variances[:, 2], 1e-18)
