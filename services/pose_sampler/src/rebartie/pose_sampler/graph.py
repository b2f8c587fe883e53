"""Point sets for the score model: padded batches, brute-force radius graphs, FPS (torch).

Clouds of a batch are padded to one length with a validity mask, so every graph is built
with one distance matrix per batch; a few hundred points per cloud keep that cheap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class PointBatch:
    """Padded clouds: `positions (B, N, 3)`, `mask (B, N)` bool (True for real points)."""

    positions: torch.Tensor
    mask: torch.Tensor

    @property
    def flat_positions(self) -> torch.Tensor:
        """Positions `(B*N, 3)` in the order the flat node indices use."""
        return self.positions.reshape(-1, 3)


@dataclass
class Edges:
    """Edges from sources to destinations: flat indices `(E,)` and the vectors dst - src."""

    source: torch.Tensor
    target: torch.Tensor
    vectors: torch.Tensor

    @property
    def lengths(self) -> torch.Tensor:
        """Edge lengths `(E,)`."""
        return self.vectors.norm(dim=-1)

    def between(self, start: int, stop: int) -> Edges:
        """The edges `start:stop` of this list (views, no copy)."""
        return Edges(self.source[start:stop], self.target[start:stop], self.vectors[start:stop])


def pad_clouds(clouds: list[np.ndarray], dtype: torch.dtype, device: torch.device) -> PointBatch:
    """Pad clouds `[(N_i, 3)]` into one `PointBatch` (padding sits far away and is masked)."""
    size = max(len(c) for c in clouds)
    positions = torch.full((len(clouds), size, 3), 1e6, dtype=dtype)
    mask = torch.zeros((len(clouds), size), dtype=torch.bool)
    for i, cloud in enumerate(clouds):
        positions[i, : len(cloud)] = torch.as_tensor(np.asarray(cloud), dtype=dtype)
        mask[i, : len(cloud)] = True
    return PointBatch(positions.to(device), mask.to(device))


MAX_DISTANCES = 2**22  # distance-matrix entries per chunk: about 16 MB in float32


def radius_edges(
    targets: torch.Tensor,
    sources: PointBatch,
    radius: float,
    target_mask: torch.Tensor | None = None,
    exclude_self: bool = False,
) -> Edges:
    """Edges from every valid source point to each target `(B, M, 3)` within `radius`.

    Indices are flat: sources into `(B*N)`, targets into `(B*M)`. Brute force, one
    `(B, m, N)` distance matrix per chunk of targets, which is what clouds of a few
    hundred to a few thousand points afford.
    """
    n_batch, n_targets = targets.shape[:2]
    n_sources = sources.positions.shape[1]
    step = max(1, MAX_DISTANCES // max(n_batch * n_sources, 1))
    pieces = []
    for start in range(0, n_targets, step):
        stop = min(start + step, n_targets)
        close = torch.cdist(targets[:, start:stop], sources.positions) < radius
        close &= sources.mask[:, None, :]
        if target_mask is not None:
            close &= target_mask[:, start:stop, None]
        if exclude_self:
            rows = torch.arange(start, stop, device=close.device)[:, None]
            close &= rows != torch.arange(n_sources, device=close.device)[None, :]
        batch, target, source = close.nonzero(as_tuple=True)
        pieces.append((batch * n_sources + source, batch * n_targets + target + start))
    flat_source = torch.cat([p[0] for p in pieces])
    flat_target = torch.cat([p[1] for p in pieces])
    vectors = targets.reshape(-1, 3)[flat_target] - sources.flat_positions[flat_source]
    return Edges(flat_source, flat_target, vectors)


def farthest_point_indices(batch: PointBatch, count: int) -> torch.Tensor:
    """Indices `(B, count)` of farthest-point samples of each cloud.

    Starts from the point farthest from the cloud's mean, so the choice depends on the
    geometry only and moves with the cloud under rigid motions. Clouds with fewer points
    repeat their last pick.
    """
    positions, mask = batch.positions, batch.mask
    weights = mask.to(positions.dtype)[..., None]
    mean = (positions * weights).sum(1, keepdim=True) / weights.sum(1, keepdim=True)
    spread = torch.where(mask, (positions - mean).norm(dim=-1), -1.0)
    picks = [spread.argmax(dim=1)]
    nearest = torch.where(mask, torch.inf, -1.0)
    rows = torch.arange(len(positions), device=positions.device)
    for _ in range(count - 1):
        last = positions[rows, picks[-1]]
        nearest = torch.minimum(nearest, (positions - last[:, None]).norm(dim=-1))
        nearest = torch.where(mask, nearest, -1.0)
        picks.append(nearest.argmax(dim=1))
    return torch.stack(picks, 1)


def gather_points(batch: PointBatch, indices: torch.Tensor) -> PointBatch:
    """The sub-batch of points at `indices (B, C)` (repeats masked out)."""
    rows = torch.arange(len(indices), device=indices.device)[:, None]
    positions = batch.positions[rows, indices]
    same = indices[:, :, None] == indices[:, None, :]
    earlier = torch.tril(torch.ones_like(same[0]), diagonal=-1)
    first = ~(same & earlier).any(-1)
    return PointBatch(positions, first & batch.mask[rows, indices])
