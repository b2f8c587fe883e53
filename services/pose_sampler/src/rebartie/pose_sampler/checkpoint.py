"""Checkpoints: `model.safetensors` (weights), `config.json`, `train_log.jsonl` in one folder."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from rebartie.pose_sampler.configuration import MODEL_NAMES, SamplerModelConfig
from rebartie.pose_sampler.score_model import ScoreModel
from rebartie.shared.errors import RebartieError

WEIGHTS_FILE, CONFIG_FILE, LOG_FILE = "model.safetensors", "config.json", "train_log.jsonl"


class CheckpointError(RebartieError):
    """A checkpoint folder is missing, incomplete, or does not fit its configuration."""


def committed_checkpoint(name: str) -> Path:
    """Folder of the committed checkpoint of model `name` (`node` or `predetect`)."""
    if name not in MODEL_NAMES:
        raise CheckpointError(f"unknown model {name!r}: choose one of {', '.join(MODEL_NAMES)}")
    return Path(__file__).parent / "checkpoints" / name


def save_checkpoint(
    folder: Path, model: ScoreModel, config: SamplerModelConfig, summary: dict | None = None
) -> None:
    """Write the weights and the config (with an optional training summary) to `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(weights, str(folder / WEIGHTS_FILE))
    document = {"config": config.to_dict(), "summary": summary or {}}
    (folder / CONFIG_FILE).write_text(json.dumps(document, indent=2) + "\n")


def read_config(folder: Path) -> tuple[SamplerModelConfig, dict]:
    """The configuration and training summary stored in a checkpoint folder."""
    path = Path(folder) / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"no {CONFIG_FILE} in checkpoint folder {folder}")
    document = json.loads(path.read_text())
    try:
        return SamplerModelConfig.from_dict(document["config"]), document.get("summary", {})
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"bad {path}: {error}") from error


def load_checkpoint(
    folder: Path, device: str | torch.device = "cpu"
) -> tuple[ScoreModel, SamplerModelConfig]:
    """The model (eval mode, float32, on `device`) and configuration of a checkpoint folder."""
    config, _ = read_config(folder)
    path = Path(folder) / WEIGHTS_FILE
    if not path.is_file():
        raise CheckpointError(f"no {WEIGHTS_FILE} in checkpoint folder {folder}")
    model = ScoreModel(config.model, config.diffusion).to(torch.float32)
    try:
        model.load_state_dict(load_file(str(path)))
    except RuntimeError as error:
        raise CheckpointError(f"weights in {path} do not fit its config: {error}") from error
    return model.to(device).eval(), config
