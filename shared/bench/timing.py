"""What the shared benchmarks time with (imported by the scripts beside it)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def best_of(n: int, run: Callable[[], object]) -> float:
    """Best wall time in seconds of `n` calls of `run()`."""
    best = np.inf
    for _ in range(n):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best
