"""Training a tiny model a few steps, saving it, and reloading identical outputs."""

import json

import numpy as np
import pytest
import torch

from rebartie.pose_sampler.checkpoint import (
    CheckpointError,
    committed_checkpoint,
    load_checkpoint,
    read_config,
)
from rebartie.pose_sampler.configuration import MODEL_NAMES, SamplerModelConfig, default_config
from rebartie.pose_sampler.graph import pad_clouds
from rebartie.pose_sampler.sampler import PoseSampler
from rebartie.pose_sampler.training import suite_demonstrations, train


@pytest.fixture(scope="module")
def demos():
    return suite_demonstrations("train-2", 2, rebar_only=True)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_config, demos):
    folder = tmp_path_factory.mktemp("tiny") / "ckpt"
    model, records = train(tiny_config, demos, folder, progress=False)
    return model, records, folder


def test_training_writes_weights_config_and_log(trained, tiny_config):
    _, records, folder = trained
    assert {p.name for p in folder.iterdir()} == {
        "model.safetensors", "config.json", "train_log.jsonl"
    }  # fmt: skip
    lines = (folder / "train_log.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [r["step"] for r in records]
    assert records[-1]["step"] == tiny_config.train.steps
    assert np.isfinite(records[-1]["loss"])
    config, summary = read_config(folder)
    assert config == tiny_config
    assert summary["demos"] == 2


def test_reloaded_model_gives_identical_scores(trained):
    model, _, folder = trained
    reloaded, _ = load_checkpoint(folder)
    rng = np.random.default_rng(0)
    cloud = rng.normal(0, 2.0, (80, 3))
    poses = torch.eye(4).repeat(1, 5, 1, 1)
    poses[..., :3, 3] = torch.tensor(rng.normal(0, 1.0, (1, 5, 3)), dtype=torch.float32)
    t = torch.full((1, 5), 0.1)
    outputs = []
    for net in (model, reloaded):
        with torch.no_grad():
            scene = net.encode(pad_clouds([cloud], torch.float32, torch.device("cpu")))
            outputs.append(net(scene, poses, t))
    torch.testing.assert_close(outputs[1], outputs[0], rtol=0, atol=0)


def test_sampling_is_deterministic_under_a_seed(trained, demos):
    _, _, folder = trained
    model, config = load_checkpoint(folder)
    sampler = PoseSampler(model, config)
    crop = demos[0].points[np.linalg.norm(demos[0].points - demos[0].center, axis=1) < 0.06]
    first = sampler.sample([crop], seed=3)[0]
    again = sampler.sample([crop], seed=3)[0]
    other = sampler.sample([crop], seed=4)[0]
    np.testing.assert_array_equal(first.samples, again.samples)
    assert not np.allclose(first.samples, other.samples)
    assert first.samples.shape == (config.sampling.n_samples, 4, 4)
    np.testing.assert_allclose(first.pose[:3, :3] @ first.pose[:3, :3].T, np.eye(3), atol=1e-9)


def test_config_round_trip_and_unknown_keys():
    config = default_config("predetect")
    assert SamplerModelConfig.from_dict(config.to_dict()) == config
    data = config.to_dict()
    data["model"]["irreps_extra"] = "1x0e"
    with pytest.raises(ValueError, match="irreps_extra"):
        SamplerModelConfig.from_dict(data)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match=r"config\.json"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_committed_checkpoints_hold_the_default_configuration(name):
    config, _ = read_config(committed_checkpoint(name))
    expected = default_config(name)
    for part in ("model", "diffusion", "data", "sampling", "train"):
        assert getattr(config, part) == getattr(expected, part), part
