"""The bi-equivariant score model of Diffusion-EDF: a body-frame twist for each candidate pose.

The tying gun is a static set of keypoints with learnt equivariant features (the original's
pick model). For a candidate pose T = (R, x) the keypoints are placed at R k + x, the scene
field is read there, the keypoint features are rotated by the Wigner-D matrices of R, and a
tensor product of the two gives, per keypoint, a linear velocity and a spin (vectors). Back
in the body frame (R^T), the twist is

    v = sum_q w_q R^T lin_q,    omega = sum_q w_q (R^T spin_q + (a / b) k_q x R^T lin_q),

the lever arm k_q x lin turning a keypoint's pull into a torque. Moving scene and pose by
one rigid motion leaves the twist unchanged (left equivariance); the gun's own frame is the
body frame (right equivariance). Outputs are time-normalised scores [omega, v].
"""

from __future__ import annotations

import math

import torch
from e3nn import o3

from rebartie.pose_sampler.configuration import ModelConfig
from rebartie.pose_sampler.diffusion import DiffusionSchedule
from rebartie.pose_sampler.field import DescriptorField, SceneFeatures
from rebartie.pose_sampler.graph import PointBatch


class TimeEmbedding(torch.nn.Module):
    """Embedding `(..., dim)` of diffusion times: Fourier features of normalised log t, an MLP."""

    def __init__(self, schedule: DiffusionSchedule, dim: int) -> None:
        super().__init__()
        self.log_min, self.log_max = math.log(schedule.t_min), math.log(schedule.t_max)
        self.register_buffer("frequencies", math.pi * torch.arange(1, dim // 2 + 1))
        self.mlp = torch.nn.Sequential(
            torch.nn.Linear(2 * (dim // 2), dim), torch.nn.SiLU(), torch.nn.Linear(dim, dim)
        )

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        """Embeddings `(..., dim)` of times `(...)`."""
        u = (torch.log(t) - self.log_min) / (self.log_max - self.log_min)
        phase = u[..., None] * self.frequencies
        return self.mlp(torch.cat([torch.sin(phase), torch.cos(phase)], -1))


class FeatureRotation(torch.nn.Module):
    """Features of `irreps` turned by rotations: D(R) f, D as e3nn's `D_from_matrix` builds it.

    The same Euler angles and matrix exponentials, but the generators are built once and
    each degree's D once per call, not once per copy: e3nn's call took 4 ms for the
    pre-detection's 4 rotations, a fifth of its Langevin step; this takes half that.
    """

    def __init__(self, irreps: o3.Irreps) -> None:
        super().__init__()
        self.irreps = o3.Irreps(irreps)
        for degree in sorted({ir.l for _, ir in self.irreps if ir.l > 0}):
            generators = o3.so3_generators(degree).to(torch.get_default_dtype())
            self.register_buffer(f"generators_{degree}", generators, persistent=False)

    def wigner(self, degree: int, angles: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """D `(N, 2l+1, 2l+1)` of `degree` l at Euler angles `(N,)` each (alpha, beta, gamma)."""
        x = getattr(self, f"generators_{degree}")
        alpha, beta, gamma = (a[:, None, None] % (2 * math.pi) for a in angles)
        first, second = torch.matrix_exp(alpha * x[1]), torch.matrix_exp(beta * x[0])
        return first @ second @ torch.matrix_exp(gamma * x[1])

    def forward(self, rotations: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Turned features `(N, Q, D)` of features `(Q, D)` by proper rotations `(N, 3, 3)`."""
        angles = o3.matrix_to_angles(rotations)
        n, q = len(rotations), len(features)
        wigner, out, start = {}, [], 0
        for mul, ir in self.irreps:
            block = features[:, start : start + mul * ir.dim]
            start += mul * ir.dim
            if ir.l == 0:
                out.append(block.expand(n, q, mul))
                continue
            if ir.l not in wigner:
                wigner[ir.l] = self.wigner(ir.l, angles)
            turned = torch.einsum("nij,quj->nqui", wigner[ir.l], block.reshape(q, mul, ir.dim))
            out.append(turned.reshape(n, q, mul * ir.dim))
        return torch.cat(out, -1)


class ScoreModel(torch.nn.Module):
    """Time-normalised body-frame scores `(B, P, 6)` of poses `(B, P, 4, 4)` in a batch of clouds.

    Lengths (points and pose translations) are in model units, `config.length_unit_m`.
    """

    def __init__(self, config: ModelConfig, schedule: DiffusionSchedule) -> None:
        super().__init__()
        unit = config.length_unit_m
        self.time = TimeEmbedding(schedule, config.time_features)
        self.field = DescriptorField(config, context_dim=config.time_features)
        self.register_buffer("keypoints", torch.tensor(config.keypoints_m) / unit)
        self.irreps_key = o3.Irreps(config.irreps_key)
        self.key_features = torch.nn.Parameter(self.irreps_key.randn(len(self.keypoints), -1))
        self.turn_keys = FeatureRotation(self.irreps_key)
        self.key_weights = torch.nn.Parameter(torch.zeros(len(self.keypoints)))
        self.head = o3.FullyConnectedTensorProduct(self.field.irreps_out, self.irreps_key, "2x1e")
        self.lever_scale = schedule.angular_scale / (schedule.linear_scale_m / unit)

    def encode(self, batch: PointBatch) -> SceneFeatures:
        """Field sources of a padded batch of clouds (computed once per cloud)."""
        return self.field.encode(batch)

    def forward(self, scene: SceneFeatures, poses: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Normalised scores `(B, P, 6)` [omega, v] of poses `(B, P, 4, 4)` at times `(B, P)`."""
        n_batch, n_poses = poses.shape[:2]
        n_keys = len(self.keypoints)
        rotation, translation = poses[..., :3, :3], poses[..., :3, 3]
        queries = (
            torch.einsum("bpij,qj->bpqi", rotation, self.keypoints) + translation[..., None, :]
        )
        time = self.time(t)
        context = time[:, :, None, :].expand(-1, -1, n_keys, -1).reshape(-1, time.shape[-1])
        values = self.field(scene, queries.reshape(n_batch, n_poses * n_keys, 3), context)
        keys = self.turn_keys(rotation.reshape(-1, 3, 3), self.key_features)
        keys = keys.reshape(-1, self.irreps_key.dim)
        pulls = self.head(values, keys).reshape(n_batch, n_poses, n_keys, 2, 3)
        body = torch.einsum("bpji,bpqkj->bpqki", rotation, pulls)  # R^T per vector
        linear, spin = body[..., 0, :], body[..., 1, :]
        lever = torch.linalg.cross(self.keypoints.expand_as(linear), linear, dim=-1)
        weights = torch.sigmoid(self.key_weights)[:, None]
        angular = ((spin + self.lever_scale * lever) * weights).sum(-2)
        return torch.cat([angular, (linear * weights).sum(-2)], -1)
