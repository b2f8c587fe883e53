"""What bounds the work the API takes in: a gate on the uploads checked at once.

An upload is read into memory and parsed (a scan of millions of points takes hundreds of
megabytes), so only `slots` are in the intake at once; a request that finds no free slot
within `wait_s` is refused (the API answers 429 with `Retry-After`). The queue bound itself
is `Runtime.submit`'s (`QueueFullError`).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from rebartie.shared.errors import RebartieError


class IntakeBusyError(RebartieError):
    """Every intake slot stayed taken for the whole wait."""


class IntakeGate:
    """At most `slots` uploads in the intake at once; others wait up to `wait_s` seconds."""

    def __init__(self, slots: int, wait_s: float) -> None:
        self._slots = threading.BoundedSemaphore(slots)
        self.slots = slots
        self.wait_s = wait_s

    @contextmanager
    def slot(self) -> Iterator[None]:
        """Hold one slot for the block; IntakeBusyError if none frees up in time."""
        if not self._slots.acquire(timeout=self.wait_s):
            raise IntakeBusyError(
                f"all {self.slots} upload slots stayed busy for {self.wait_s:g} s"
            )
        try:
            yield
        finally:
            self._slots.release()
