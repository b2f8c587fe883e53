"""Throughput of a running stack: submit a batch of jobs at once, wait for all, report.

    throughput.py --url http://127.0.0.1:8000 --jobs 8 SCAN

Every job plans the same scan with the same seed (the same work). Prints jobs per minute
over the batch's wall time, the median and longest job latency, and the sampling stage's
median time; exits 1 if a job did not succeed. The sequencer must run jobs concurrently
(REBARTIE_CONCURRENCY >= replicas) for more pose samplers to make a difference.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from datetime import datetime
from pathlib import Path

import httpx

FINAL = ("succeeded", "failed", "cancelled")


def submit(client: httpx.Client, scan: Path, seed: int) -> str:
    """Queue one job; its id."""
    files = {"scan": (scan.name, scan.read_bytes(), "application/octet-stream")}
    answer = client.post("/jobs", files=files, data={"params": json.dumps({"seed": seed})})
    answer.raise_for_status()
    return answer.json()["id"]


def wait_all(client: httpx.Client, ids: list[str], timeout_s: float) -> dict[str, dict]:
    """Every job once it has ended (polling), keyed by id."""
    done: dict[str, dict] = {}
    deadline = time.monotonic() + timeout_s
    while len(done) < len(ids) and time.monotonic() < deadline:
        for job_id in ids:
            if job_id not in done:
                job = client.get(f"/jobs/{job_id}").json()
                if job["status"] in FINAL:
                    done[job_id] = job
        time.sleep(0.5)
    return done


def _seconds(stamp: str) -> float:
    """Unix seconds of an ISO 8601 time from the API."""
    return datetime.fromisoformat(stamp).timestamp()


def main() -> int:
    """Run the batch and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scan", type=Path)
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--jobs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0, help="the seed of every job")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds for the batch")
    args = parser.parse_args()
    with httpx.Client(base_url=args.url, timeout=60) as client:
        start = time.monotonic()
        ids = [submit(client, args.scan, args.seed) for _ in range(args.jobs)]
        jobs = wait_all(client, ids, args.timeout)
        wall_s = time.monotonic() - start
    ok = [job for job in jobs.values() if job["status"] == "succeeded"]
    latency = [_seconds(job["finished_at"]) - _seconds(job["created_at"]) for job in ok]
    sampling = [job["timings"]["stages_ms"].get("sampling", 0.0) / 1e3 for job in ok]
    print(
        f"{len(ok)}/{args.jobs} jobs succeeded in {wall_s:.1f} s: "
        f"{60 * len(ok) / wall_s:.2f} jobs/min; latency median {statistics.median(latency):.1f} s,"
        f" max {max(latency):.1f} s; sampling stage median {statistics.median(sampling):.1f} s"
        if ok
        else f"0/{args.jobs} jobs succeeded in {wall_s:.1f} s"
    )
    for job in jobs.values():
        if job["status"] != "succeeded":
            error = job.get("error") or {}
            print(f"job {job['id']} {job['status']}: {error.get('code')}: {error.get('message')}")
    if len(jobs) < len(ids):
        print(f"{len(ids) - len(jobs)} jobs had not ended after {args.timeout:g} s")
    return 0 if len(ok) == args.jobs else 1


if __name__ == "__main__":
    sys.exit(main())
