"""Annealed Langevin dynamics on SE(3) in the body frame (torch, float64 poses).

At time t the Langevin step is a fraction eta of the noise variance: for rotations
alpha = eta t a^2, for translations alpha = eta t b^2, and a pose moves along the body twist

    xi = alpha / 2 * score + temperature * sqrt(alpha) * N(0, I),

where the raw score is the model's normalised score divided by (scale sqrt(t)). Times fall
log-uniformly from t_max to t_min; noise-free steps at t_min then refine the samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from rebartie.pose_sampler.configuration import SamplingConfig
from rebartie.pose_sampler.diffusion import DiffusionSchedule

ScoreFunction = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def hat(omega: torch.Tensor) -> torch.Tensor:
    """Skew matrices `(..., 3, 3)` of vectors `(..., 3)`."""
    zero = torch.zeros_like(omega[..., 0])
    x, y, z = omega.unbind(-1)
    rows = [torch.stack(r, -1) for r in ((zero, -z, y), (z, zero, -x), (-y, x, zero))]
    return torch.stack(rows, -2)


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rotation matrices `(..., 3, 3)` of rotation vectors `(..., 3)` (Rodrigues, safe at 0)."""
    theta = omega.norm(dim=-1)[..., None, None]
    small = theta < 1e-6
    safe = torch.where(small, torch.ones_like(theta), theta)
    a = torch.where(small, 1 - theta**2 / 6, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta**2 / 24, (1 - torch.cos(safe)) / safe**2)
    k = hat(omega)
    return torch.eye(3, dtype=omega.dtype, device=omega.device) + a * k + b * (k @ k)


def apply_body_twist(poses: torch.Tensor, twist: torch.Tensor) -> torch.Tensor:
    """Poses `(..., 4, 4)` moved by body twists `(..., 6)` as (R exp(omega), x + R v)."""
    rotation = poses[..., :3, :3]
    out = poses.clone()
    out[..., :3, :3] = rotation @ so3_exp(twist[..., :3])
    out[..., :3, 3] = poses[..., :3, 3] + (rotation @ twist[..., 3:, None])[..., 0]
    return out


def random_rotations(shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
    """Uniform random rotations `(*shape, 3, 3)` float64 (normalised Gaussian quaternions)."""
    q = torch.randn(*shape, 4, generator=generator, dtype=torch.float64)
    x, y, z, w = (q / q.norm(dim=-1, keepdim=True)).unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def time_schedule(
    schedule: DiffusionSchedule, sampling: SamplingConfig
) -> list[tuple[float, float]]:
    """(time, temperature) per step: log-spaced annealing, then noise-free refinement."""
    steps = sampling.n_steps
    ratio = math.log(schedule.t_min / schedule.t_max) / max(steps - 1, 1)
    annealing = [(schedule.t_max * math.exp(ratio * i), sampling.temperature) for i in range(steps)]
    return annealing + [(schedule.t_min, 0.0)] * sampling.refine_steps


def annealed_langevin(
    score: ScoreFunction,
    seeds: torch.Tensor,
    schedule: DiffusionSchedule,
    sampling: SamplingConfig,
    generator: torch.Generator,
    length_unit_m: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Final poses `(B, K, 4, 4)` and last scores `(B, K, 6)` from seeds `(B, K, 4, 4)`.

    Poses are in model units.

    `score(poses, t)` returns normalised body-frame scores `(B, K, 6)`; noise is drawn on
    the CPU generator, so a seed gives the same samples on every device.
    """
    scale = torch.tensor(
        [schedule.angular_scale] * 3 + [schedule.linear_scale_m / length_unit_m] * 3,
        dtype=torch.float64,
        device=seeds.device,
    )
    poses, last = seeds.to(torch.float64), None
    for t, temperature in time_schedule(schedule, sampling):
        times = torch.full(poses.shape[:2], t, dtype=torch.float64, device=poses.device)
        last = score(poses, times).to(torch.float64)
        drift = 0.5 * sampling.step_fraction * math.sqrt(t) * scale * last
        noise = torch.randn((*poses.shape[:2], 6), generator=generator, dtype=torch.float64)
        spread = temperature * math.sqrt(sampling.step_fraction * t) * scale
        poses = apply_body_twist(poses, drift + spread * noise.to(poses.device))
    return poses, last
