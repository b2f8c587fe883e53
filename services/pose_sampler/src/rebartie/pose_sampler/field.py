"""The equivariant descriptor field of a scene (e3nn), the EDF of Diffusion-EDF.

A scene encoder passes messages on a radius graph of the cloud; a coarse scale pools the
result onto farthest-point centres; the field at any query point gathers both scales by
point convolutions whose radial weights also see the diffusion time. Every block is a
tensor product with spherical harmonics of edge vectors and weights from edge lengths,
so the field is SE(3)-equivariant by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from e3nn import o3
from e3nn.math import soft_one_hot_linspace
from e3nn.nn import Gate

from rebartie.pose_sampler.graph import (
    Edges,
    PointBatch,
    farthest_point_indices,
    gather_points,
    radius_edges,
)

EDGE_CHUNK = 4096  # edges per pass of a convolution: about 3 MB of messages


def radial_embedding(lengths: torch.Tensor, radius: float, count: int) -> torch.Tensor:
    """Smooth compact radial basis `(E, count)` of edge lengths `(E,)`, zero beyond radius."""
    basis = soft_one_hot_linspace(lengths, 0.0, radius, count, basis="smooth_finite", cutoff=True)
    return basis * count**0.5


def linear_matrix(
    linear: o3.Linear, rows: torch.Tensor | None = None, scale: float = 1.0
) -> torch.Tensor:
    """`linear` as one matrix M `(D_in, D_out)`: x @ M is linear(x[:, rows] * scale) for x
    `(N, D_in)`, summed in another order (float rounding). Probed on the unit vectors."""
    weight = linear.weight
    probe = torch.eye(linear.irreps_in.dim, dtype=weight.dtype, device=weight.device)
    matrix = linear(probe * scale)  # row j: the image of the j-th input the linear sees
    return matrix if rows is None else torch.empty_like(matrix).index_copy_(0, rows, matrix)


class LinearMatrix:
    """The matrix of an e3nn `Linear` for inference, built again when its weights change
    (in place, by an optimizer step or a load, or moved to another device or dtype).

    e3nn's Linear runs one small product per pair of irreps blocks: a convolution's 15
    path blocks took 0.8 ms for the 44 queries of a pre-detection step, one matmul a
    twentieth of that. With gradients on (training), the Linear itself runs.
    """

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._matrix: torch.Tensor | None = None

    def __call__(
        self,
        linear: o3.Linear,
        x: torch.Tensor,
        rows: torch.Tensor | None = None,
        scale: float = 1.0,
    ) -> torch.Tensor:
        """linear(x[:, rows] * scale) `(N, D_out)` of x `(N, D_in)`."""  # fmt: skip
        if torch.is_grad_enabled():
            return linear((x if rows is None else x.index_select(-1, rows)) * scale)
        weight = linear.weight
        key = (weight.data_ptr(), weight._version, weight.dtype, weight.device)
        if key != self._key:
            self._matrix, self._key = linear_matrix(linear, rows, scale), key
        return x @ self._matrix


class ChannelwiseProduct(torch.nn.Module):
    """Channel-wise tensor product of features with spherical harmonics, per-edge weights.

    Each input channel u of degree l1 meets each harmonic degree l2 and yields degree l3
    (|l1 - l2| <= l3 <= min(l1 + l2, lmax)) through Clebsch-Gordan coefficients, scaled by
    its own weight w[e, u, path]. Far fewer weights than a fully connected product; the
    linear layer after the edge sum mixes channels. All paths of one input degree are one
    batched product (e3nn's sliced code fills a full-size zero tensor per path in its
    backward pass, which dominated training time); `arrange` reorders node sums into
    e3nn's layout of `irreps_out`.
    """

    def __init__(self, irreps_in: o3.Irreps, lmax: int) -> None:
        super().__init__()
        self.irreps_in = o3.Irreps(irreps_in)
        if any(ir.p != 1 for _, ir in self.irreps_in):
            raise ValueError(f"even irreps only, got {self.irreps_in}")
        self.lmax = lmax
        self.groups, irreps_out, layout, offset = [], [], [], 0
        for i, (mul, ir) in enumerate(self.irreps_in):
            paths = [(l2, l3) for l2 in range(lmax + 1)
                     for l3 in range(abs(ir.l - l2), min(ir.l + l2, lmax) + 1)]  # fmt: skip
            width = sum(2 * l3 + 1 for _, l3 in paths)
            self.register_buffer(f"cg_{i}", self._couplings(ir.l, paths, width))
            owner = torch.repeat_interleave(
                torch.arange(len(paths)), torch.tensor([2 * l3 + 1 for _, l3 in paths])
            )  # the path of each output column
            self.register_buffer(
                f"spread_{i}", torch.nn.functional.one_hot(owner).T.to(torch.get_default_dtype())
            )  # the same map as a 0/1 matrix, as the checkpoints hold it
            # weights go to their columns by `index_select`: 4x faster than a matmul by the
            # spread matrix for 3 paths, and exact
            self.register_buffer(f"owner_{i}", owner, persistent=False)
            start = 0
            for _, l3 in paths:  # node sums are (mul, width) per group: pick each path out
                columns = torch.arange(start, start + 2 * l3 + 1)
                layout.append((offset + torch.arange(mul)[:, None] * width + columns).reshape(-1))
                irreps_out.append((mul, (l3, 1)))
                start += 2 * l3 + 1
            self.groups.append((mul, ir.l, len(paths), width))
            offset += mul * width
        self.register_buffer("layout", torch.cat(layout))
        self.irreps_out = o3.Irreps(irreps_out)
        self.weight_numel = sum(mul * n_paths for mul, _, n_paths, _ in self.groups)

    def _couplings(self, l1: int, paths: list[tuple[int, int]], width: int) -> torch.Tensor:
        """Clebsch-Gordan tensor `(2l1+1, (lmax+1)^2, width)` of every path of degree l1."""
        cg = torch.zeros(2 * l1 + 1, (self.lmax + 1) ** 2, width)
        column = 0
        for l2, l3 in paths:
            block = o3.wigner_3j(l1, l2, l3) * (2 * l3 + 1) ** 0.5
            cg[:, l2 * l2 : (l2 + 1) ** 2, column : column + 2 * l3 + 1] = block
            column += 2 * l3 + 1
        return cg

    def forward(self, x: torch.Tensor, sh: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """Products `(E, D)` of x `(E, irreps_in)`, sh `(E, (lmax+1)^2)`, w `(E, weight_numel)`.

        The product with each edge's couplings is a sum of 2l1+1 broadcast products, not a
        batched matmul: `bmm` of E tiny (mul, 2l1+1) x (2l1+1, width) matrices took 60% of
        a sampling batch on the CPU, the sums half of that.
        """
        n = x.shape[0]
        out, x_start, w_start = [], 0, 0
        for i, (mul, l1, n_paths, width) in enumerate(self.groups):
            block = x[:, x_start : x_start + mul * (2 * l1 + 1)].reshape(n, mul, 2 * l1 + 1)
            coupling = torch.einsum("en,mnk->emk", sh, getattr(self, f"cg_{i}"))
            product = block[:, :, 0, None] * coupling[:, None, 0, :]
            for m in range(1, 2 * l1 + 1):
                product.addcmul_(block[:, :, m, None], coupling[:, None, m, :])
            scale = weights[:, w_start : w_start + mul * n_paths].reshape(n * mul, n_paths)
            spread = scale.index_select(1, getattr(self, f"owner_{i}")).view(n, mul, width)
            out.append((product * spread).reshape(n, mul * width))
            x_start, w_start = x_start + mul * (2 * l1 + 1), w_start + mul * n_paths
        return torch.cat(out, -1)

    def arrange(self, sums: torch.Tensor) -> torch.Tensor:
        """Node sums `(N, D)` of products reordered into e3nn's layout of `irreps_out`."""
        return sums.index_select(-1, self.layout)


def gate_for(irreps_out: o3.Irreps) -> Gate:
    """SiLU on the scalars, sigmoid gates on every other irrep of `irreps_out`."""
    scalars = o3.Irreps([(mul, ir) for mul, ir in irreps_out if ir.l == 0])
    gated = o3.Irreps([(mul, ir) for mul, ir in irreps_out if ir.l > 0])
    gates = o3.Irreps(f"{gated.num_irreps}x0e") if gated else o3.Irreps("")
    return Gate(scalars, [torch.nn.functional.silu], gates, [torch.sigmoid], gated)


class Convolution(torch.nn.Module):
    """Point convolution: sum over edges of TP(f_src, Y(dst - src); w(|dst - src|, context)).

    Output is gated into `irreps_out`; sums are divided by sqrt(typical neighbour count).
    """

    def __init__(
        self,
        irreps_in: o3.Irreps,
        irreps_out: o3.Irreps,
        *,
        sh_lmax: int,
        radius: float,
        radial_basis: int,
        radial_hidden: int,
        neighbors: float,
        context_dim: int = 0,
    ) -> None:
        super().__init__()
        self.irreps_sh = o3.Irreps.spherical_harmonics(sh_lmax, p=1)
        # built once: e3nn's functional form builds this module at every call (0.2 ms)
        self.harmonics = o3.SphericalHarmonics(self.irreps_sh, True, "component")
        self.product = ChannelwiseProduct(irreps_in, sh_lmax)
        self.gate = gate_for(o3.Irreps(irreps_out))
        self.linear = o3.Linear(self.product.irreps_out, self.gate.irreps_in)
        self.radial = torch.nn.Sequential(
            torch.nn.Linear(radial_basis + context_dim, radial_hidden),
            torch.nn.SiLU(),
            torch.nn.Linear(radial_hidden, self.product.weight_numel),
        )
        self.radius, self.radial_basis, self.norm = radius, radial_basis, neighbors**-0.5
        self.mixing = LinearMatrix()  # linear(arrange(sums) * norm), folded for inference

    def forward(
        self,
        source_features: torch.Tensor,
        edges: Edges,
        n_targets: int,
        context: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Gated features `(n_targets, irreps_out)` from sources `(N_src, irreps_in)`.

        `context (E, C)` is per edge. Messages are summed `EDGE_CHUNK` edges at a time: a
        chunk's intermediates stay in the CPU's cache, where all edges' at once (a few
        hundred MB for a batch of crops) made the products 3x slower; same sums.
        """
        summed = source_features.new_zeros(n_targets, self.product.irreps_out.dim)
        for start in range(0, len(edges.source), EDGE_CHUNK):
            chunk = edges.between(start, start + EDGE_CHUNK)
            part = None if context is None else context[start : start + EDGE_CHUNK]
            summed.index_add_(0, chunk.target, self.messages(source_features, chunk, part))
        return self.gate(self.mixing(self.linear, summed, self.product.layout, self.norm))

    def messages(
        self, source_features: torch.Tensor, edges: Edges, context: torch.Tensor | None
    ) -> torch.Tensor:
        """Messages `(E, D)`: TP(f_src, Y(dst - src); w(|dst - src|, context)) per edge."""
        radial = radial_embedding(edges.lengths, self.radius, self.radial_basis)
        if context is not None:
            radial = torch.cat([radial, context], -1)
        sh = self.harmonics(edges.vectors)
        return self.product(source_features[edges.source], sh, self.radial(radial))


@dataclass
class SceneFeatures:
    """A scene's field sources: fine points and features, coarse centres and features."""

    fine: PointBatch
    fine_features: torch.Tensor  # (B*N, F)
    coarse: PointBatch
    coarse_features: torch.Tensor  # (B*C, F)


class DescriptorField(torch.nn.Module):
    """Equivariant descriptor field: encode a scene once, then evaluate it at query points.

    Lengths are in model units (`length_unit_m`); `context` carries the time embedding.
    """

    def __init__(self, config, context_dim: int) -> None:  # config: ModelConfig
        super().__init__()
        unit = config.length_unit_m
        hidden = o3.Irreps(config.irreps_hidden)
        common = dict(
            sh_lmax=config.sh_lmax,
            radial_basis=config.radial_basis,
            radial_hidden=config.radial_hidden,
        )
        scene = dict(common, radius=config.scene_radius_m / unit, neighbors=config.scene_neighbors)
        irreps = [o3.Irreps("1x0e")] + [hidden] * config.scene_layers
        self.scene_layers = torch.nn.ModuleList(
            Convolution(irreps[i], irreps[i + 1], **scene) for i in range(config.scene_layers)
        )
        pool_radius = config.coarse_pool_radius_m / unit
        # clouds are surfaces: neighbour counts grow with the square of the radius
        pool_neighbors = (
            config.scene_neighbors * (config.coarse_pool_radius_m / config.scene_radius_m) ** 2
        )
        self.pool = Convolution(
            hidden, hidden, radius=pool_radius, neighbors=pool_neighbors, **common
        )
        self.fine_query = Convolution(
            hidden, hidden, radius=config.fine_radius_m / unit,
            neighbors=config.fine_neighbors, context_dim=context_dim, **common,
        )  # fmt: skip
        self.coarse_query = Convolution(
            hidden, hidden, radius=config.coarse_radius_m / unit,
            neighbors=config.coarse_neighbors, context_dim=context_dim, **common,
        )  # fmt: skip
        self.mix = o3.Linear(hidden + hidden, hidden)
        self.mixing = LinearMatrix()
        self.coarse_points = config.coarse_points
        self.irreps_out = hidden

    def encode(self, batch: PointBatch) -> SceneFeatures:
        """Features of every cloud point and of the coarse centres of a padded batch."""
        positions = batch.positions
        n_points = positions.shape[0] * positions.shape[1]
        edges = radius_edges(
            positions, batch, self.scene_layers[0].radius, batch.mask, exclude_self=True
        )
        features = batch.mask.reshape(-1, 1).to(positions.dtype)
        for i, layer in enumerate(self.scene_layers):
            update = layer(features, edges, n_points)
            features = update if i == 0 else features + update
        centres = gather_points(batch, farthest_point_indices(batch, self.coarse_points))
        pool_edges = radius_edges(centres.positions, batch, self.pool.radius, centres.mask)
        coarse_features = self.pool(features, pool_edges, centres.mask.numel())
        return SceneFeatures(batch, features, centres, coarse_features)

    def forward(
        self, scene: SceneFeatures, queries: torch.Tensor, context: torch.Tensor
    ) -> torch.Tensor:
        """Field values `(B*M, irreps_out)` at queries `(B, M, 3)`; context `(B*M, c)`."""
        n_queries = queries.shape[0] * queries.shape[1]
        fine_edges = radius_edges(queries, scene.fine, self.fine_query.radius)
        coarse_edges = radius_edges(queries, scene.coarse, self.coarse_query.radius)
        fine = self.fine_query(
            scene.fine_features, fine_edges, n_queries, context[fine_edges.target]
        )
        coarse = self.coarse_query(
            scene.coarse_features, coarse_edges, n_queries, context[coarse_edges.target]
        )
        return self.mixing(self.mix, torch.cat([fine, coarse], -1))
