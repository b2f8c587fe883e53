"""Load on the real stack: 50 submissions at once against a queue of 16. The queue never
holds more than its bound, a refusal is a 429 with `Retry-After`, a refused client that
waits that long gets in, and every accepted job finishes: none lost. Figures: throughput,
peak memory of each process, how many were refused. (`make reliability`; not in CI.)
"""

from __future__ import annotations

import contextlib
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import psutil
import pytest

from rebartie.shared.scan_io import write_scan

pytestmark = [pytest.mark.load, pytest.mark.reliability]

SUBMISSIONS = 50
QUEUE_SIZE = 16
RETRY_AFTER_S = 2


@pytest.fixture(scope="module")
def load_stack(tmp_path_factory, stack_factory):
    stack = stack_factory(
        tmp_path_factory.mktemp("load"),
        REBARTIE_QUEUE_SIZE=str(QUEUE_SIZE),
        REBARTIE_RETRY_AFTER_S=str(RETRY_AFTER_S),
        REBARTIE_CONCURRENCY="2",
    ).start()
    yield stack
    stack.stop()


class MemoryWatch:
    """Peak resident memory (bytes) of each process, sampled every `period_s`."""

    def __init__(self, pids: dict[str, int], period_s: float = 0.2) -> None:
        self.processes = {name: psutil.Process(pid) for name, pid in pids.items()}
        self.peak = {name: 0 for name in pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)

    def _run(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            for name, process in self.processes.items():
                with contextlib.suppress(psutil.Error):  # a process restarting
                    self.peak[name] = max(self.peak[name], process.memory_info().rss)

    def __enter__(self) -> MemoryWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def _submit_until_accepted(stack, scan_bytes: bytes, deadline: float) -> dict:
    """POST until accepted, waiting `Retry-After` after each 429; the outcome."""
    headers = {"Authorization": f"Bearer {stack.api_key}"}
    refusals = []
    while time.monotonic() < deadline:
        response = httpx.post(
            f"{stack.url}/jobs",
            files={"scan": ("grid2.ply", scan_bytes)},
            data={"params": '{"n_samples": 2}'},
            headers=headers,
            timeout=120,
        )
        if response.status_code == 202:
            return {"id": response.json()["id"], "refusals": refusals}
        assert response.status_code == 429, (response.status_code, response.text)
        refusals.append(int(response.headers["retry-after"]))
        time.sleep(refusals[-1])
    raise AssertionError("not accepted before the deadline")


def _queued(stack) -> int:
    return stack.client._send("GET", "/jobs?status=queued&limit=1").json()["count"]


def test_fifty_submissions_at_once(load_stack, make_grid, tmp_path, record_property):
    stack = load_stack
    scan = write_scan(tmp_path / "grid2.ply", *make_grid(rows=1, columns=2, points=8000))
    scan_bytes = scan.read_bytes()
    pids = {name: p.process.pid for name, p in stack.processes.items()}
    deadline = time.monotonic() + 900
    most_queued = 0
    with MemoryWatch(pids) as memory:
        start = time.monotonic()
        with ThreadPoolExecutor(SUBMISSIONS) as pool:
            futures = [
                pool.submit(_submit_until_accepted, stack, scan_bytes, deadline)
                for _ in range(SUBMISSIONS)
            ]
            while not all(f.done() for f in futures):
                most_queued = max(most_queued, _queued(stack))
                time.sleep(0.2)
        outcomes = [f.result() for f in futures]
        ends = [stack.final(o["id"], timeout_s=deadline - time.monotonic()) for o in outcomes]
        wall_s = time.monotonic() - start
    listed = stack.client._send("GET", "/jobs?limit=200").json()
    lost = {o["id"] for o in outcomes} - {job["id"] for job in listed["data"]}
    refused = [o for o in outcomes if o["refusals"]]
    assert not lost and listed["count"] == SUBMISSIONS
    assert all(end["status"] == "succeeded" for end in ends), [e["error"] for e in ends]
    assert most_queued <= QUEUE_SIZE
    assert refused and all(r == RETRY_AFTER_S for o in refused for r in o["refusals"])
    peak_mb = {name: round(rss / 2**20) for name, rss in memory.peak.items()}
    record_property("load_submissions", SUBMISSIONS)
    record_property("load_refused_429_first_try", len(refused))
    record_property("load_429_answers", sum(len(o["refusals"]) for o in outcomes))
    record_property("load_most_queued", most_queued)
    record_property("load_jobs_finished", len(ends))
    record_property("load_jobs_lost", len(lost))
    record_property("load_wall_s", round(wall_s, 1))
    record_property("load_throughput_jobs_per_min", round(60 * len(ends) / wall_s, 1))
    for name, mb in peak_mb.items():
        record_property(f"load_peak_rss_mb_{name}", mb)
    assert peak_mb["sequencer"] < 2048  # bounded: the intake holds at most a few scans
