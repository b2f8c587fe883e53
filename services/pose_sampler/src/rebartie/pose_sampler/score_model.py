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


def spiral_directions(count: int) -> torch.Tensor:
    """`count` unit vectors `(count, 3)` float64 spread over the sphere (a Fibonacci spiral)."""
    index = torch.arange(count, dtype=torch.float64)
    z = 1 - (2 * index + 1) / count
    azimuth = index * math.pi * (3 - math.sqrt(5))
    ring = torch.sqrt(1 - z * z)
    return torch.stack([ring * torch.cos(azimuth), ring * torch.sin(azimuth), z], -1)


class FeatureRotation(torch.nn.Module):
    """Features of `irreps` turned by rotations: D(R) f, D in e3nn's convention.

    e3nn's harmonics turn with D: Y(R x) = D(R) Y(x). For 2(2l+1) fixed directions X,
    D(R) = Y(R X) Y(X)^+ (least squares, condition number under 5), and Y(X)^+ is folded
    into the features, so a call is one evaluation of harmonics and one product per
    degree. e3nn's `D_from_matrix` (Euler angles, three matrix exponentials per degree
    and copy) took 4 ms for the pre-detection's 4 rotations, a fifth of its step.
    """

    def __init__(self, irreps: o3.Irreps) -> None:
        super().__init__()
        self.irreps = o3.Irreps(irreps)
        dtype = torch.get_default_dtype()
        self.harmonics = torch.nn.ModuleDict()  # e3nn builds one at every functional call
        for degree in sorted({ir.l for _, ir in self.irreps if ir.l > 0}):
            self.harmonics[str(degree)] = o3.SphericalHarmonics(degree, False, "component")
            directions = spiral_directions(2 * (2 * degree + 1))
            harmonics = self.harmonics[str(degree)](directions)  # (P, 2l+1)
            self.register_buffer(f"directions_{degree}", directions.to(dtype), persistent=False)
            self.register_buffer(
                f"unmix_{degree}", torch.linalg.pinv(harmonics.T).to(dtype), persistent=False
            )  # (P, 2l+1): Y(X)^+

    def forward(self, rotations: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Turned features `(N, Q, D)` of features `(Q, D)` by proper rotations `(N, 3, 3)`."""
        n, q = len(rotations), len(features)
        moved, out, start = {}, [], 0
        for mul, ir in self.irreps:
            block = features[:, start : start + mul * ir.dim].reshape(q, mul, ir.dim)
            start += mul * ir.dim
            if ir.l == 0:
                out.append(block.reshape(1, q, mul).expand(n, q, mul))
                continue
            if ir.l not in moved:  # Y(R X) `(N, P, 2l+1)`
                directions = getattr(self, f"directions_{ir.l}")
                turned = torch.einsum("nij,pj->npi", rotations, directions)
                moved[ir.l] = self.harmonics[str(ir.l)](turned)
            unmixed = block @ getattr(self, f"unmix_{ir.l}").T  # (Q, mul, P)
            turned = torch.einsum("npi,qup->nqui", moved[ir.l], unmixed)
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
