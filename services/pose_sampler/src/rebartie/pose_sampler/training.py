"""Training by denoising score matching on SE(3) from a few demonstrations.

A demonstration is a scene's points with one node's center and tying pose. Each step cuts
a fresh view of every demonstration (crop around a jittered center, random point dropout
and jitter, a random voxel grid after a random rotation: the model is equivariant, the
voxel grid is not), diffuses the target pose at log-uniform times, and regresses the
time-normalised analytic scores.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rebartie.pose_sampler.checkpoint import LOG_FILE, save_checkpoint
from rebartie.pose_sampler.configuration import SamplerModelConfig
from rebartie.pose_sampler.diffusion import perturb_poses
from rebartie.pose_sampler.graph import pad_clouds
from rebartie.pose_sampler.preprocess import crop_ball, model_input
from rebartie.pose_sampler.score_model import ScoreModel
from rebartie.shared import se3

LOG_EVERY = 10


@dataclass
class Demonstration:
    """One demonstration: scene `points (N, 3)`, the node `center (3,)` and its `pose (4, 4)`."""

    points: np.ndarray
    center: np.ndarray
    pose: np.ndarray


def suite_demonstrations(suite: str, count: int, rebar_only: bool) -> list[Demonstration]:
    """The first node of each of the first `count` scenes of a simulator suite."""
    from rebartie.shared.scene import LABEL_REBAR, generate_scene
    from rebartie.shared.scene.suites import suite_specs

    demos = []
    for spec in suite_specs(suite, count):
        scene = generate_scene(spec)
        points = scene.points[scene.labels == LABEL_REBAR] if rebar_only else scene.points
        node = scene.nodes[0]
        demos.append(Demonstration(points, node.center.copy(), node.pose.copy()))
    return demos


def training_view(
    demo: Demonstration, config: SamplerModelConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A randomised model input `(M, 3)` and target pose `(4, 4)`, centred on the input's mean.

    Both are in metres; the caller scales to model units.
    """
    train, data = config.train, config.data
    rotation = se3.random_rotation(rng)
    motion = se3.make_transform(rotation, -rotation @ demo.center)  # node center to the origin
    points = se3.transform_points(motion, demo.points)
    pose = motion @ demo.pose
    if data.crop_radius_m is not None:
        center = rng.normal(0.0, train.center_jitter_m, 3)
        points = crop_ball(points, center, data.crop_radius_m)
    keep = rng.random(len(points)) >= rng.uniform(0, train.max_dropout)
    points = points[keep] + rng.normal(0.0, train.point_jitter_m, (keep.sum(), 3))
    cloud = model_input(points, data, rng)
    mean = cloud.mean(0)
    pose = pose.copy()
    pose[:3, 3] -= mean
    return cloud - mean, pose


def _learning_rate(config: SamplerModelConfig, step: int) -> float:
    """Cosine decay from `learning_rate` to `final_learning_rate` over the run."""
    train = config.train
    progress = step / max(train.steps - 1, 1)
    cosine = 0.5 * (1 + math.cos(math.pi * progress))
    return train.final_learning_rate + (train.learning_rate - train.final_learning_rate) * cosine


def initial_weights(config: SamplerModelConfig) -> dict:
    """The committed checkpoint's weights of `config.train.init_from`; CheckpointError when
    its architecture is not `config.model`'s."""
    from safetensors.torch import load_file

    from rebartie.pose_sampler.checkpoint import CheckpointError, committed_checkpoint, read_config

    folder = committed_checkpoint(config.train.init_from)
    committed, _ = read_config(folder)
    if committed.model != config.model or committed.diffusion != config.diffusion:
        raise CheckpointError(f"cannot start from {folder}: its model or diffusion differs")
    return load_file(str(folder / "model.safetensors"))


class Trainer:
    """Denoising score matching of a `ScoreModel` on demonstrations (float32, one device)."""

    def __init__(
        self,
        config: SamplerModelConfig,
        demos: list[Demonstration],
        device: str | torch.device = "cpu",
    ) -> None:
        if not demos:
            raise ValueError("training needs at least one demonstration")
        torch.manual_seed(config.train.seed)
        self.rng = np.random.default_rng(config.train.seed)
        self.config, self.demos, self.device = config, demos, torch.device(device)
        self.model = ScoreModel(config.model, config.diffusion).to(torch.float32)
        if config.train.init_from is not None:
            self.model.load_state_dict(initial_weights(config))
        self.model = self.model.to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.train.learning_rate)

    def batch(self) -> tuple[list[np.ndarray], torch.Tensor, torch.Tensor, torch.Tensor]:
        """Clouds (model units), noisy poses `(B, P, 4, 4)`, times `(B, P)`, targets `(B, P, 6)`."""
        config, unit = self.config, self.config.model.length_unit_m
        count = min(config.train.demos_per_step, len(self.demos))
        chosen = self.rng.choice(len(self.demos), count, replace=False)
        views = [training_view(self.demos[i], config, self.rng) for i in chosen]
        count = config.train.poses_per_demo
        targets = np.repeat(np.stack([pose for _, pose in views]), count, axis=0)
        t = config.diffusion.sample_times(self.rng, len(targets))
        noisy, scores = perturb_poses(config.diffusion, targets, t, self.rng)
        noisy[:, :3, 3] /= unit
        shape = (len(views), count)

        def tensor(a: np.ndarray, *tail: int) -> torch.Tensor:
            return torch.as_tensor(a, dtype=torch.float32).reshape(*shape, *tail).to(self.device)

        clouds = [cloud / unit for cloud, _ in views]
        return clouds, tensor(noisy, 4, 4), tensor(t), tensor(scores, 6)

    def step(self, step: int) -> dict:
        """One optimiser step; returns the step's losses."""
        clouds, poses, t, targets = self.batch()
        scene = self.model.encode(pad_clouds(clouds, torch.float32, self.device))
        error = (self.model(scene, poses, t) - targets) ** 2
        angular, linear = error[..., :3].sum(-1).mean(), error[..., 3:].sum(-1).mean()
        loss = angular + linear
        for group in self.optimizer.param_groups:
            group["lr"] = _learning_rate(self.config, step)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 10.0)
        self.optimizer.step()
        return {"loss": loss.item(), "angular": angular.item(), "linear": linear.item()}


def train(
    config: SamplerModelConfig,
    demos: list[Demonstration],
    out_dir: Path | None = None,
    device: str = "cpu",
    progress: bool = True,
    on_log: Callable[[dict], None] | None = None,
) -> tuple[ScoreModel, list[dict]]:
    """Train a model for `config.train.steps` steps; write a checkpoint folder if `out_dir`.

    Returns the model and the log records (every `LOG_EVERY` steps: mean losses, learning
    rate, elapsed wall and CPU seconds), which also go to `train_log.jsonl`.
    """
    trainer = Trainer(config, demos, device)
    records, window, start, cpu_start = [], [], time.perf_counter(), time.process_time()
    bar = tqdm(range(config.train.steps), desc=f"train {config.name}", disable=not progress)
    for step in bar:
        window.append(trainer.step(step))
        if len(window) == LOG_EVERY or step == config.train.steps - 1:
            record = {"step": step + 1, "lr": _learning_rate(config, step)}
            record |= {k: float(np.mean([w[k] for w in window])) for k in window[0]}
            record["seconds"] = round(time.perf_counter() - start, 2)
            # CPU time of all threads: wall time on idle cores is about this / threads
            record["cpu_seconds"] = round(time.process_time() - cpu_start, 2)
            records.append(record)
            bar.set_postfix(loss=f"{record['loss']:.3f}")
            if on_log is not None:
                on_log(record)
            window = []
    if out_dir is not None:
        summary = {"train_seconds": records[-1]["seconds"], "final_loss": records[-1]["loss"]}
        summary["train_cpu_seconds"] = records[-1]["cpu_seconds"]
        summary |= {"demos": len(demos), "torch_threads": torch.get_num_threads()}
        summary["trained_at"] = datetime.now(UTC).isoformat(timespec="seconds")
        save_checkpoint(out_dir, trainer.model, config, summary)
        lines = "".join(json.dumps(r) + "\n" for r in records)
        (Path(out_dir) / LOG_FILE).write_text(lines)
    return trainer.model.eval(), records
