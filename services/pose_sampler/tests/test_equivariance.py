"""Equivariance by construction, in float64 with random rigid motions (seeded).

Moving the scene and the candidate poses by one rigid motion g must leave the body-frame
score unchanged; the field's features must turn with the Wigner-D matrices of g.
"""

import numpy as np
import pytest
import torch
from e3nn import o3

from rebartie.pose_sampler.configuration import ModelConfig
from rebartie.pose_sampler.diffusion import DiffusionSchedule
from rebartie.pose_sampler.field import ChannelwiseProduct
from rebartie.pose_sampler.graph import pad_clouds
from rebartie.pose_sampler.langevin import annealed_langevin
from rebartie.pose_sampler.score_model import ScoreModel
from rebartie.shared import se3

TOLERANCE = 1e-9  # float64; the acceptance bound is 1e-6
CPU = torch.device("cpu")


def crossing_cloud(rng: np.random.Generator, n: int = 200) -> np.ndarray:
    """Points `(n, 3)` in cm on the front halves of two crossing bars (a node crop)."""
    along = rng.uniform(-5, 5, n)
    angle = rng.uniform(-np.pi / 2, np.pi / 2, n)
    first = np.stack([along, np.sin(angle), -1 - np.cos(angle)], 1)
    second = np.stack([np.sin(angle), along, 1 - 2 - np.cos(angle) * 0.8], 1)
    return np.where((np.arange(n) % 2 == 0)[:, None], first, second)


@pytest.fixture(scope="module")
def net():
    """One small random model in float64 for the whole module (the default dtype restored)."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    torch.manual_seed(0)
    config = ModelConfig(irreps_hidden="6x0e+3x1e+2x2e", irreps_key="4x0e+2x1e+2x2e")
    yield ScoreModel(config, DiffusionSchedule())
    torch.set_default_dtype(previous)


def scores(net: ScoreModel, cloud: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    scene = net.encode(pad_clouds([cloud], torch.float64, CPU))
    return net(scene, torch.tensor(poses)[None], torch.tensor(t)[None])[0].detach().numpy()


def test_body_frame_score_is_invariant_under_rigid_motions(net):
    rng = np.random.default_rng(0)
    cloud = crossing_cloud(rng)
    poses = se3.random_transform(rng, 6, translation_scale=2.0)
    t = np.array([0.002, 0.01, 0.05, 0.2, 0.6, 1.0])
    before = scores(net, cloud, poses, t)
    assert np.abs(before).max() > 1e-4  # a zero field would pass trivially
    for _ in range(3):
        motion = se3.random_transform(rng, translation_scale=20.0)
        after = scores(net, se3.transform_points(motion, cloud), motion @ poses, t)
        np.testing.assert_allclose(after, before, rtol=0, atol=TOLERANCE)


def test_field_features_turn_with_wigner_d(net):
    rng = np.random.default_rng(1)
    cloud = crossing_cloud(rng)
    queries = rng.normal(0, 2, (1, 10, 3))
    motion = se3.random_transform(rng, translation_scale=5.0)
    context = torch.zeros(10, net.time.mlp[-1].out_features)

    def field(points, where):
        scene = net.encode(pad_clouds([points], torch.float64, CPU))
        return net.field(scene, torch.tensor(where), context).detach()

    before = field(cloud, queries)
    moved = se3.transform_points(motion, queries[0])[None]
    after = field(se3.transform_points(motion, cloud), moved)
    wigner = net.field.irreps_out.D_from_matrix(torch.tensor(motion[:3, :3]))
    torch.testing.assert_close(after, before @ wigner.T, rtol=0, atol=TOLERANCE)


def test_channelwise_product_is_equivariant(float64):
    torch.manual_seed(2)
    irreps = o3.Irreps("3x0e+2x1e+2x2e")
    product = ChannelwiseProduct(irreps, lmax=2)
    sh_irreps = o3.Irreps.spherical_harmonics(2, p=1)
    x, vectors = irreps.randn(7, -1), torch.randn(7, 3)
    weights = torch.randn(7, product.weight_numel)
    rotation = o3.rand_matrix()

    def apply(features, edge_vectors):
        sh = o3.spherical_harmonics(sh_irreps, edge_vectors, True, normalization="component")
        return product.arrange(product(features, sh, weights))

    turned = apply(x @ irreps.D_from_matrix(rotation).T, vectors @ rotation.T)
    expected = apply(x, vectors) @ product.irreps_out.D_from_matrix(rotation).T
    torch.testing.assert_close(turned, expected, rtol=0, atol=TOLERANCE)


def test_langevin_samples_move_with_the_scene(net, tiny_config):
    rng = np.random.default_rng(3)
    config = tiny_config
    cloud = crossing_cloud(rng)
    seeds = se3.random_transform(rng, 4, translation_scale=2.0)
    motion = se3.random_transform(rng, translation_scale=10.0)

    def sample(points, start):
        scene = net.encode(pad_clouds([points], torch.float64, CPU))
        generator = torch.Generator().manual_seed(5)
        out, _ = annealed_langevin(
            lambda poses, t: net(scene, poses, t), torch.tensor(start)[None],
            config.diffusion, config.sampling, generator, config.model.length_unit_m,
        )  # fmt: skip
        return out[0].detach().numpy()

    before = sample(cloud, seeds)
    after = sample(se3.transform_points(motion, cloud), motion @ seeds)
    np.testing.assert_allclose(after, motion @ before, rtol=0, atol=1e-7)
