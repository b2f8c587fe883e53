"""The isotropic Gaussian on SO(3) (IGSO3): density, score and sampling, in float64 NumPy.

IGSO3(eps) is the heat kernel on SO(3) at time eps: the law of a Brownian motion on the
group whose rotation vector has variance 2*eps per axis for small eps. Its density with
respect to the normalised Haar measure depends only on the rotation angle w:

    f(w) = sum_l (2l+1) exp(-l(l+1) eps) sin((l+1/2) w) / sin(w/2).

The character series converges fast for large eps. For small eps, Poisson summation over
the half-integers j = l + 1/2 turns it into an exact sum of images,

    f(w) = sqrt(pi)/2 eps^(-3/2) exp(eps/4) / sin(w/2) sum_k (-1)^k u_k exp(-u_k^2 / (4 eps)),
    u_k = w - 2 pi k,

which needs only a handful of terms and no cancellation of large numbers.
"""

from __future__ import annotations

import math

import numpy as np

_SERIES_ABOVE_EPS = 1.0  # switch from images to the character series (both exact)
_IMAGES = np.arange(-3, 4)  # k = -3..3: the first dropped image is below 1e-15 for eps <= 1
_TINY_ANGLE = 1e-9


def _as_arrays(angle: np.ndarray, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Broadcast angles (clipped to [tiny, pi]) and eps to one float64 shape."""
    angle, eps = np.broadcast_arrays(np.asarray(angle, float), np.asarray(eps, float))
    if np.any(eps <= 0):
        raise ValueError(f"IGSO3 eps must be positive, got min {eps.min()}")
    return np.clip(angle, _TINY_ANGLE, math.pi), eps


def _image_terms(angle: np.ndarray, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image sums S(w), S'(w) `(...)` for the small-eps form, both divided by exp(-w^2/4eps).

    Dividing by the k = 0 Gaussian keeps the ratio d log f / dw finite where f underflows.
    """
    u = angle[..., None] - 2 * math.pi * _IMAGES
    sign = np.where(_IMAGES % 2 == 0, 1.0, -1.0)
    gauss = sign * np.exp(-(u * u - angle[..., None] ** 2) / (4 * eps[..., None]))
    value = np.sum(u * gauss, -1)
    slope = np.sum(gauss * (1 - u * u / (2 * eps[..., None])), -1)
    return value, slope


def _series_coefficients(eps: np.ndarray) -> np.ndarray:
    """Cosine coefficients c_m `(..., M+1)` with f(w) = sum_m c_m cos(m w), for large eps."""
    l_max = max(4, math.ceil(math.sqrt(40.0 / float(eps.min()))))
    ls = np.arange(l_max + 1)
    weights = (2 * ls + 1) * np.exp(-ls * (ls + 1) * eps[..., None])
    # chi_l(w) = 1 + 2 sum_{m=1..l} cos(m w): c_m collects a_l over every l >= m
    tail = np.cumsum(weights[..., ::-1], -1)[..., ::-1]
    return np.concatenate([tail[..., :1], 2 * tail[..., 1:]], -1)


def _density_and_log_slope(angle: np.ndarray, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """f(w) and d log f / dw, `(...)` each, choosing the exact form suited to each eps."""
    density = np.empty_like(angle)
    log_slope = np.empty_like(angle)
    small = eps <= _SERIES_ABOVE_EPS
    if np.any(small):
        w, e = angle[small], eps[small]
        value, slope = _image_terms(w, e)
        prefactor = 0.5 * math.sqrt(math.pi) * e**-1.5 * np.exp(e / 4 - w * w / (4 * e))
        density[small] = prefactor * value / np.sin(w / 2)
        log_slope[small] = slope / value - 0.5 / np.tan(w / 2)
    if np.any(~small):
        w, e = angle[~small], eps[~small]
        c = _series_coefficients(e)
        m = np.arange(c.shape[-1])
        density[~small] = np.sum(c * np.cos(m * w[:, None]), -1)
        log_slope[~small] = -np.sum(m * c * np.sin(m * w[:, None]), -1) / density[~small]
    return density, log_slope


def igso3_density(angle: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """Density `(...)` of IGSO3(eps) w.r.t. the normalised Haar measure at rotation angles (rad)."""
    angle, eps = _as_arrays(angle, eps)
    return _density_and_log_slope(angle, eps)[0]


def igso3_angle_density(angle: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """Density `(...)` of the rotation angle in [0, pi] (per radian): f(w) (1 - cos w) / pi."""
    angle, eps = _as_arrays(angle, eps)
    return _density_and_log_slope(angle, eps)[0] * (1 - np.cos(angle)) / math.pi


def igso3_log_density(rotvec: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """log f `(...)` at rotations given as rotation vectors `(..., 3)` (rad)."""
    return np.log(igso3_density(np.linalg.norm(rotvec, axis=-1), eps))


def igso3_score(rotvec: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """Score `(..., 3)` of IGSO3(eps): d/dxi log f(R exp(xi)) at xi = 0, R = exp(rotvec).

    The angle of R exp(xi) changes to first order by n . xi (n the unit axis of R), so the
    score is (d log f / dw) n: it points back towards the identity.
    """
    rotvec = np.asarray(rotvec, float)
    raw_angle = np.linalg.norm(rotvec, axis=-1)
    angle, eps = _as_arrays(raw_angle, eps)
    log_slope = _density_and_log_slope(angle, eps)[1]
    return (log_slope / angle)[..., None] * rotvec


def _angle_cdf_tables(eps: np.ndarray, grid: int) -> tuple[np.ndarray, np.ndarray]:
    """Angle grids and their CDFs, both `(n, grid)`, for each eps `(n,)` (trapezoid rule)."""
    upper = np.minimum(math.pi, 12 * np.sqrt(eps))  # the mass beyond lies under 1e-12
    angles = np.linspace(0.0, 1.0, grid)[None, :] * upper[:, None]
    pdf = igso3_angle_density(angles, eps[:, None])
    steps = 0.5 * (pdf[:, 1:] + pdf[:, :-1]) * np.diff(angles, axis=-1)
    cdf = np.concatenate([np.zeros((len(eps), 1)), np.cumsum(steps, -1)], -1)
    return angles, cdf / cdf[:, -1:]


def _inverse_cdf_angles(uniform: np.ndarray, eps: np.ndarray, grid: int) -> np.ndarray:
    """Angles `(n,)` whose CDF value under IGSO3(eps[i]) is `uniform[i]` (one table per eps)."""
    values, row = np.unique(eps, return_inverse=True)
    angles, cdf = _angle_cdf_tables(values, grid)
    angles, cdf = angles[row], cdf[row]
    above = np.clip((cdf < uniform[:, None]).sum(-1), 1, grid - 1)
    rows = np.arange(len(eps))
    low, high = cdf[rows, above - 1], cdf[rows, above]
    fraction = (uniform - low) / np.maximum(high - low, 1e-300)
    return angles[rows, above - 1] + fraction * (angles[rows, above] - angles[rows, above - 1])


def sample_igso3(eps: np.ndarray, rng: np.random.Generator, grid: int = 1024) -> np.ndarray:
    """Rotation vectors `(n, 3)` drawn from IGSO3(eps[i]) for each eps `(n,)`.

    The angle comes from the inverse of the numerically integrated angle CDF, the axis is
    uniform on the sphere.
    """
    eps = np.atleast_1d(np.asarray(eps, float))
    angle = _inverse_cdf_angles(rng.random(len(eps)), eps, grid)
    axis = rng.standard_normal((len(eps), 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * angle[:, None]
