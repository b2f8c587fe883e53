"""The field's fast kernels against the plain formulas they replace (float64, seeded).

The channel-wise product sums broadcast products instead of a batched matmul, a
convolution sums its messages in chunks of edges, an e3nn Linear runs as one matrix for
inference, and the keypoint features turn by Wigner-D matrices built once per degree:
each must give what the plain formula gives.
"""

import pytest
import torch
from e3nn import o3

from rebartie.pose_sampler import field
from rebartie.pose_sampler.field import ChannelwiseProduct, Convolution, LinearMatrix
from rebartie.pose_sampler.graph import Edges
from rebartie.pose_sampler.score_model import FeatureRotation

TOLERANCE = 1e-12  # float64: only the order of the sums differs


def plain_product(product: ChannelwiseProduct, x, sh, weights) -> torch.Tensor:
    """The product as one batched matmul per input degree (the first implementation)."""
    n, out = x.shape[0], []
    blocks = torch.split(x, [mul * (2 * l1 + 1) for mul, l1, _, _ in product.groups], -1)
    group_weights = torch.split(weights, [mul * p for mul, _, p, _ in product.groups], -1)
    for i, (mul, l1, n_paths, width) in enumerate(product.groups):
        coupling = torch.einsum("en,mnk->emk", sh, getattr(product, f"cg_{i}"))
        block = torch.bmm(blocks[i].reshape(n, mul, 2 * l1 + 1), coupling)
        scale = group_weights[i].reshape(n, mul, n_paths) @ getattr(product, f"spread_{i}")
        out.append((block * scale).reshape(n, mul * width))
    return torch.cat(out, -1)


def test_channelwise_product_matches_the_batched_matmul(float64):
    torch.manual_seed(4)
    irreps = o3.Irreps("5x0e+3x1e+2x2e")
    product = ChannelwiseProduct(irreps, lmax=2)
    x, sh = irreps.randn(50, -1), torch.randn(50, 9)
    weights = torch.randn(50, product.weight_numel)
    expected = plain_product(product, x, sh, weights)
    torch.testing.assert_close(product(x, sh, weights), expected, rtol=0, atol=TOLERANCE)


def test_convolution_sums_chunks_as_all_edges_at_once(float64, monkeypatch):
    torch.manual_seed(5)
    hidden = o3.Irreps("4x0e+2x1e+1x2e")
    conv = Convolution(hidden, hidden, sh_lmax=2, radius=2.0, radial_basis=8,
                       radial_hidden=16, neighbors=8.0, context_dim=3)  # fmt: skip
    n_sources, n_targets, n_edges = 30, 20, 97
    sources = hidden.randn(n_sources, -1)
    edges = Edges(torch.randint(0, n_sources, (n_edges,)), torch.randint(0, n_targets, (n_edges,)),
                  torch.randn(n_edges, 3))  # fmt: skip
    context = torch.randn(n_edges, 3)
    monkeypatch.setattr(field, "EDGE_CHUNK", 10**6)
    whole = conv(sources, edges, n_targets, context)
    monkeypatch.setattr(field, "EDGE_CHUNK", 16)
    chunked = conv(sources, edges, n_targets, context)
    torch.testing.assert_close(chunked, whole, rtol=0, atol=TOLERANCE)


@pytest.mark.parametrize("irreps", ["3x0e+2x1e+2x2e", "1x1e+1x0e+2x2e+1x3e"])
def test_feature_rotation_is_e3nns_wigner_d(float64, irreps):
    torch.manual_seed(6)
    irreps = o3.Irreps(irreps)
    features, rotations = irreps.randn(7, -1), o3.rand_matrix(5)
    expected = torch.einsum("nij,qj->nqi", irreps.D_from_matrix(rotations), features)
    turned = FeatureRotation(irreps)(rotations, features)
    torch.testing.assert_close(turned, expected, rtol=0, atol=TOLERANCE)


def test_linear_matrix_is_the_linear_and_follows_its_weights(float64):
    torch.manual_seed(7)
    irreps_in, irreps_out = o3.Irreps("3x0e+2x1e+3x2e+1x1e"), o3.Irreps("4x0e+2x1e+1x2e")
    linear, folded = o3.Linear(irreps_in, irreps_out), LinearMatrix()
    x, rows = irreps_in.randn(6, -1), torch.randperm(irreps_in.dim)
    expected = linear(x.index_select(-1, rows) * 0.5)
    with torch.no_grad():
        torch.testing.assert_close(folded(linear, x, rows, 0.5), expected, rtol=0, atol=TOLERANCE)
        linear.weight.mul_(2.0)  # an optimizer step or a load changes the weights in place
        moved = folded(linear, x, rows, 0.5)
    torch.testing.assert_close(moved, 2.0 * expected.detach(), rtol=0, atol=TOLERANCE)
