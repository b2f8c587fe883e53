"""Diffusion on SE(3) in the body frame: perturbed poses and their analytic scores (NumPy).

The forward process moves a target pose T0 by a body-frame displacement
dT = (R, x): R ~ IGSO3(eps(t)), x ~ N(0, sigma(t)^2 I), T = T0 dT, with
eps(t) = t a^2 / 2 (rad^2) and sigma(t) = sqrt(t) b (metres). The score of T is the
derivative of log p(T) along body-frame twists xi = [omega, v] acting as
T -> (R_T exp(omega), x_T + R_T v); it does not depend on T0 beyond dT:

    score_omega = IGSO3 score of R,     score_v = R^T (-x / sigma^2).

Training targets are time-normalised, [a sqrt(t) score_omega, b sqrt(t) score_v], which are
of order one at every t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rebartie.pose_sampler.igso3 import igso3_log_density, igso3_score, sample_igso3
from rebartie.shared import se3


@dataclass(frozen=True)
class DiffusionSchedule:
    """Noise scales of the SE(3) diffusion over times t in [t_min, t_max].

    `angular_scale` is a (rad), `linear_scale_m` is b (metres, about the size of what the
    model sees): eps(t) = t a^2 / 2 and sigma(t) = sqrt(t) b.
    """

    angular_scale: float = 2.0
    linear_scale_m: float = 0.03
    t_min: float = 0.002
    t_max: float = 1.0

    def __post_init__(self) -> None:
        if not self.angular_scale > 0:
            raise ValueError(f"angular_scale must be positive, got {self.angular_scale}")
        if not self.linear_scale_m > 0:
            raise ValueError(f"linear_scale_m must be positive, got {self.linear_scale_m}")
        if not 0 < self.t_min < self.t_max:
            raise ValueError(f"need 0 < t_min < t_max, got {self.t_min}, {self.t_max}")

    def eps(self, t: np.ndarray) -> np.ndarray:
        """IGSO3 parameter `(...)` at times t `(...)`: t a^2 / 2."""
        return np.asarray(t, float) * self.angular_scale**2 / 2

    def sigma_m(self, t: np.ndarray) -> np.ndarray:
        """Translation standard deviation in metres `(...)` at times t: sqrt(t) b."""
        return np.sqrt(np.asarray(t, float)) * self.linear_scale_m

    def normaliser(self, t: np.ndarray) -> np.ndarray:
        """Factors `(..., 6)` that turn raw body-frame scores into time-normalised ones."""
        root = np.sqrt(np.asarray(t, float))[..., None]
        scale = np.array([self.angular_scale] * 3 + [self.linear_scale_m] * 3)
        return root * scale

    def sample_times(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """Training times `(size,)`, log-uniform on [t_min, t_max] so fine scales are seen."""
        low, high = math.log(self.t_min), math.log(self.t_max)
        return np.exp(rng.uniform(low, high, size))


def sample_displacements(
    schedule: DiffusionSchedule, t: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Body-frame noise displacements dT `(n, 4, 4)` at times t `(n,)`."""
    t = np.atleast_1d(np.asarray(t, float))
    rotation = se3.so3_exp(sample_igso3(schedule.eps(t), rng))
    translation = rng.standard_normal((len(t), 3)) * schedule.sigma_m(t)[:, None]
    return se3.make_transform(rotation, translation)


def displacement_score(
    schedule: DiffusionSchedule, displacement: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Raw body-frame score `(..., 6)` [omega, v] of displacements dT `(..., 4, 4)` at t `(...)`."""
    rotation = displacement[..., :3, :3]
    translation = displacement[..., :3, 3]
    angular = igso3_score(se3.so3_log(rotation), schedule.eps(t))
    world_linear = -translation / schedule.sigma_m(t)[..., None] ** 2
    linear = (np.swapaxes(rotation, -1, -2) @ world_linear[..., None])[..., 0]
    return np.concatenate([angular, linear], -1)


def displacement_log_density(
    schedule: DiffusionSchedule, displacement: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """log density `(...)` of displacements dT `(..., 4, 4)` (Haar x Lebesgue, metres)."""
    sigma = schedule.sigma_m(t)
    translation = displacement[..., :3, 3]
    gaussian = -0.5 * np.sum(translation**2, -1) / sigma**2 - 1.5 * np.log(2 * math.pi * sigma**2)
    return igso3_log_density(se3.so3_log(displacement[..., :3, :3]), schedule.eps(t)) + gaussian


def perturb_poses(
    schedule: DiffusionSchedule, target: np.ndarray, t: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy poses `(n, 4, 4)` = target `(n, 4, 4)` @ dT and their normalised scores `(n, 6)`."""
    displacement = sample_displacements(schedule, t, rng)
    score = displacement_score(schedule, displacement, t) * schedule.normaliser(t)
    return np.asarray(target, float) @ displacement, score


def apply_body_twist(pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Poses `(..., 4, 4)` moved along body twists `(..., 6)` as (R exp(omega), x + R v)."""
    rotation = pose[..., :3, :3] @ se3.so3_exp(twist[..., :3])
    translation = pose[..., :3, 3] + (pose[..., :3, :3] @ twist[..., 3:, None])[..., 0]
    return se3.make_transform(rotation, translation)
