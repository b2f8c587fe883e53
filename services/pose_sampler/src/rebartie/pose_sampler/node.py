"""The pose sampler on the bus: serves `rebartie/pose_sampler/sample`.

SampleRequest in, SampleReply out.
`rebartie pose-sampler` runs it as its own process; settings come from `REBARTIE_*`
(`REBARTIE_DEVICE=cuda` for a GPU). Both models load once, at start.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field

from rebartie.shared.codec import decode, encode
from rebartie.shared.schemas import (
    ModelInfo,
    ModelsReply,
    ModelsRequest,
    Pose,
    SampledPose,
    SampleReply,
    SampleRequest,
)
from rebartie.shared.service import UNKNOWN_JOB, ServiceRefusal, ServiceSettings, serve

if TYPE_CHECKING:  # torch loads with the sampler, not with the `rebartie` command
    from rebartie.pose_sampler.sampler import PoseEstimate, PoseSampler

SERVICE = "pose_sampler"
KEY = "rebartie/pose_sampler/sample"
MODELS_KEY = "rebartie/pose_sampler/models"
MODELS = ("predetect", "node")

log = logging.getLogger(__name__)


class PoseSamplerSettings(ServiceSettings):
    """The service's settings: the bus, and where the models run."""

    device: str = Field("cpu", description="torch device: cpu, cuda, cuda:1, ...")
    models_dir: Path = Field(
        Path("models"),
        description="folder of taught models (checkpoint folders from `rebartie train "
        "--demos-dir`), chosen by a job's `model` param by folder name",
    )
    torch_threads: int | None = Field(
        None,
        ge=1,
        le=256,
        description="CPU threads per torch op (default: torch's, one per core); 1 is faster "
        "where other processes share the cores: small ops stop waiting for a busy core",
    )


class SampleService:
    """Answers sample requests; each model is loaded once, on first use or by `load`.

    `checkpoints` maps a model name to a checkpoint folder (default: the committed one).
    One batch runs at a time: a batch already uses every core. All torch work runs on the
    service's one torch thread, whichever bus thread asked: torch's OpenMP keeps a team of
    threads per calling thread, and idle teams spinning beside the busy one made the node
    model 1.4x and the predetect model 1.7x slower on 2 cores.
    """

    def __init__(
        self,
        device: str = "cpu",
        checkpoints: dict[str, str] | None = None,
        models_dir: Path | None = None,
    ) -> None:
        self.device = device
        self.checkpoints = dict(checkpoints or {})
        self.models_dir = Path("models") if models_dir is None else Path(models_dir)
        self._samplers: dict[str, PoseSampler] = {}
        self._lock = threading.Lock()
        self._torch = ThreadPoolExecutor(max_workers=1, thread_name_prefix="torch")

    def _on_torch_thread(self, call: Callable, *args, **kwargs):
        """`call(*args, **kwargs)` run on the torch thread; its result or its exception."""
        return self._torch.submit(call, *args, **kwargs).result()

    def load(self, models: tuple[str, ...] = MODELS) -> None:
        """Load `models` now rather than at their first request; a model without a
        checkpoint is left out (its requests are refused as `model_unavailable`)."""
        for model in models:
            try:
                self.sampler(model)
            except ServiceRefusal as refusal:
                log.warning("%s", refusal)

    def sampler(
        self, model: str, job_id: str = UNKNOWN_JOB, name: str | None = None
    ) -> PoseSampler:
        """The loaded sampler of `model` (or of the taught model `name` of the model
        folder); ServiceRefusal if it has no checkpoint."""
        from rebartie.pose_sampler.checkpoint import CheckpointError
        from rebartie.pose_sampler.sampler import load_sampler

        key = model if name is None else f"{model}:{name}"
        with self._lock:
            if key not in self._samplers:
                try:
                    checkpoint = self.checkpoints.get(model)
                    if name is not None:
                        checkpoint = str(self._named_checkpoint(name, job_id))
                    self._samplers[key] = self._on_torch_thread(
                        load_sampler, model, self.device, checkpoint
                    )
                except CheckpointError as error:
                    message = f"no usable {name or model} model: {error}"
                    raise ServiceRefusal("model_unavailable", message, job_id) from None
            return self._samplers[key]

    def _named_checkpoint(self, name: str, job_id: str) -> Path:
        """The folder of model `name` in the model folder; ServiceRefusal naming the
        models there when it is not one of them."""
        folder = self.models_dir / name
        if not (folder / "config.json").is_file():
            known = ", ".join(m["name"] for m in self.models()) or "none"
            message = f"no model {name!r} in the model folder {self.models_dir} (models: {known})"
            raise ServiceRefusal("unknown_model", message, job_id)
        return folder

    def models(self) -> list[dict]:
        """The taught models of the model folder: name, demonstrations, training date."""
        from rebartie.pose_sampler.checkpoint import CheckpointError, read_config
        from rebartie.shared.tool import tool_from

        found = []
        for folder in sorted(self.models_dir.glob("*/config.json")):
            try:
                config, summary = read_config(folder.parent)
            except CheckpointError:
                continue
            found.append(
                {
                    "name": folder.parent.name,
                    "demonstrations": summary.get("demos", config.train.demos),
                    "trained_at": summary.get("trained_at"),
                    "demos_dir": config.train.demos_dir,
                    "taught": bool(config.sampling.taught_quats_xyzw),
                    "tool": tool_from(config.sampling.tool).name,
                }
            )
        return found

    def answer(self, payload: bytes) -> bytes:
        """The bus handler: decode a SampleRequest, respond, encode the reply."""
        return encode(self.respond(decode(payload, SampleRequest)))

    def answer_models(self, payload: bytes) -> bytes:
        """The bus handler of MODELS_KEY: the taught models of the model folder."""
        request = decode(payload, ModelsRequest)
        models = [ModelInfo(**info) for info in self.models()]
        return encode(ModelsReply(job_id=request.job_id, models=models))

    def respond(self, request: SampleRequest) -> SampleReply:
        """Sample a tying pose for every cloud of the request."""
        start = time.perf_counter()
        clouds = [np.array(cloud) for cloud in request.clouds]
        scenes = None
        if request.clearance_cloud is not None:
            scenes = [np.array(request.clearance_cloud)] * len(clouds)
        sampler = self.sampler(request.model, request.job_id, request.checkpoint)
        estimates = self._on_torch_thread(
            sampler.sample,
            clouds,
            n_samples=request.n_samples,
            seed=request.seed or 0,
            scenes=scenes,
            anchors=request.anchors,
            frames=request.frames,
            node_flags=request.node_flags,
        )
        return SampleReply(
            job_id=request.job_id,
            model=request.model,
            poses=[sampled_pose(estimate) for estimate in estimates],
            timings_ms={"sample": (time.perf_counter() - start) * 1e3},
            checkpoint=request.checkpoint,
            tool=sampler.tool.name,
        )


def sampled_pose(estimate: PoseEstimate) -> SampledPose:
    """The bus message of one pose estimate."""
    clearance = float(estimate.clearance_m)
    return SampledPose(
        pose=Pose.from_matrix(estimate.pose),
        samples=estimate.samples,
        scores=estimate.scores,
        confidence=float(np.clip(estimate.confidence, 0.0, 1.0)),
        clearance_m=clearance if np.isfinite(clearance) else None,  # inf: nothing near
        collides=bool(estimate.collides),
        refined=bool(estimate.refined),
        anchored=bool(estimate.anchored),
        flipped=bool(estimate.flipped),
        needs_review=estimate.needs_review,
        review_reasons=list(estimate.review_reasons),
        checks=list(estimate.checks),
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """`rebartie pose-sampler`: serve the pose sampler on the bus until Ctrl-C or SIGTERM."""
    parser = subparsers.add_parser(
        "pose-sampler",
        help="run the pose sampler service on the Zenoh bus",
        description="Serve rebartie/pose_sampler/sample on the bus (settings: REBARTIE_* env).",
    )
    parser.add_argument("--device", help="torch device (default: REBARTIE_DEVICE or cpu)")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    settings = PoseSamplerSettings(**({"device": args.device} if args.device else {}))
    if settings.torch_threads is not None:
        import torch  # here: the module itself stays light for in-process callers

        torch.set_num_threads(settings.torch_threads)
    service = SampleService(settings.device, models_dir=settings.models_dir)
    service.load()
    serve(settings, SERVICE, KEY, service.answer, extra={MODELS_KEY: service.answer_models})
    return 0
