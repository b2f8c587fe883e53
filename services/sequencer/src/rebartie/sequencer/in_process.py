"""The pipeline's services as plain function calls, in this process.

For tests and `rebartie plan`: the very handlers the bus services run
(`rebartie.perception.node.respond`, `rebartie.pose_sampler.node.SampleService.respond`),
called with messages instead of encoded payloads; their errors become `ServiceError`s.
"""

from __future__ import annotations

import re
from contextlib import contextmanager

from rebartie.sequencer.pipeline import ServiceError
from rebartie.shared.schemas import (
    ModelInfo,
    ModelsReply,
    PerceptionReply,
    PerceptionRequest,
    SampleReply,
    SampleRequest,
)
from rebartie.shared.service import UNKNOWN_JOB, ServiceRefusal


def error_code(error: Exception) -> str:
    """A snake_case code from an exception's class (`PerceptionParamsError` ->
    `perception_params_error`)."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", type(error).__name__).lower()


class InProcessServices:
    """`PipelineServices` calling the services' own handlers (without the bus codec).

    `checkpoints` maps a model name (`predetect`, `node`) to a checkpoint folder (default:
    the committed one); samplers are loaded on first use.
    """

    def __init__(
        self,
        device: str = "cpu",
        checkpoints: dict[str, str] | None = None,
        models_dir: str | None = None,
    ) -> None:
        from rebartie.pose_sampler.node import SampleService

        self._sampling = SampleService(device, checkpoints, models_dir)

    def models(self) -> ModelsReply:
        """The sampler's taught models."""
        models = [ModelInfo(**info) for info in self._sampling.models()]
        return ModelsReply(job_id=UNKNOWN_JOB, models=models)

    def predetect(self, request: SampleRequest) -> SampleReply:
        """The predetect model's pose for the whole scene."""
        return self.sample(request)

    def sample(self, request: SampleRequest) -> SampleReply:
        """The sampler's pose for every cloud of the request."""
        with _as_service_error("pose_sampler"):
            return self._sampling.respond(request)

    def perceive(self, request: PerceptionRequest) -> PerceptionReply:
        """Perception's ordered nodes, with its debug layers over the request's points."""
        from rebartie.perception.node import respond

        with _as_service_error("perception"):
            return respond(request)


@contextmanager
def _as_service_error(service: str):
    """Turn a service's failure into the pipeline's `ServiceError`, naming the service."""
    try:
        yield
    except ServiceRefusal as error:
        raise ServiceError(error.code, f"{service}: {error}", service) from error
    except Exception as error:
        raise ServiceError(error_code(error), f"{service}: {error}", service) from error
