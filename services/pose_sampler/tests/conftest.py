"""Shared fixtures: a tiny model configuration, float64 for equivariance tests."""

import pytest
import torch

from rebartie.pose_sampler.configuration import (
    DataConfig,
    ModelConfig,
    SamplerModelConfig,
    SamplingConfig,
    TrainConfig,
)


@pytest.fixture(scope="session")
def tiny_config() -> SamplerModelConfig:
    """A model small enough to build, train a few steps and sample in about a second
    (shared by the session: do not modify it, use dataclasses.replace)."""
    return SamplerModelConfig(
        name="node",
        model=ModelConfig(irreps_hidden="4x0e+2x1e+1x2e", irreps_key="4x0e+2x1e+1x2e",
                          radial_hidden=8, time_features=4, coarse_points=6),
        data=DataConfig(voxel_m=0.008, max_points=120),
        sampling=SamplingConfig(n_samples=3, n_steps=4, refine_steps=2),
        train=TrainConfig(demos=2, steps=2, demos_per_step=2, poses_per_demo=3),
    )  # fmt: skip


@pytest.fixture
def float64():
    """Run a test in float64 (equivariance to 1e-6 or better), then restore the default."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)
