"""Wall-clock timing of named stages, in milliseconds."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager


class StageTimer:
    """Collects the duration of each `with timer("stage"):` block; `total` spans them all."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.timings_ms: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        began = time.perf_counter()
        try:
            yield
        finally:
            elapsed = (time.perf_counter() - began) * 1000
            self.timings_ms[stage] = self.timings_ms.get(stage, 0.0) + elapsed

    def finish(self) -> dict[str, float]:
        """Stage timings plus `total` (ms since the timer was made), rounded to 0.01 ms."""
        total = (time.perf_counter() - self.start) * 1000
        return {"total": round(total, 2), **{k: round(v, 2) for k, v in self.timings_ms.items()}}
