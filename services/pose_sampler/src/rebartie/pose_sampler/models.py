"""Both pose-sampler models loaded together, for the evaluation and the benchmark."""

from __future__ import annotations

import logging

from rebartie.pose_sampler.checkpoint import CheckpointError
from rebartie.pose_sampler.sampler import PoseSampler, load_sampler

log = logging.getLogger(__name__)


class LoadedModels:
    """The `node` sampler and, when its checkpoint exists, the `predetect` one (else None:
    perception then picks the rebar cloud without T_prev, and says so)."""

    def __init__(self, device: str = "cpu") -> None:
        self.node: PoseSampler = load_sampler("node", device)
        self.predetect: PoseSampler | None
        try:
            self.predetect = load_sampler("predetect", device)
        except CheckpointError as error:
            log.warning("no predetect model (%s): perception runs without T_prev", error)
            self.predetect = None
