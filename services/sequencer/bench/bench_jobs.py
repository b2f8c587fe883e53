"""End-to-end benchmark: jobs of 4, 16 and 36 nodes through the real stack, per stage.

Starts `rebartie serve` (perception, pose sampler and sequencer as separate processes on
a Zenoh bus, the API on a loopback port), submits one generated scan per size over HTTP
(suites test-2, test-8 and test-11, each at its own point count), waits, and prints each
job's stage times as the sequencer measured them, the services' own compute, and the
bus's share: encoding, decoding and the round trips less the services' compute. The
first job of each size is a warm-up (model loading, lazy initialisation) unless
`--no-warm-up`. `make bench` runs it.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rebartie.sequencer.client import ApiError, SequencerClient
from rebartie.sequencer.stack import free_loopback_port, rebartie_command

SIZES = (("test-2", 4), ("test-8", 16), ("test-11", 36))
SERVICE_COMPUTE = {"predetect": "sample", "perception": "total", "sampling": "sample"}


def generate_scan(suite: str, folder: Path) -> Path:
    """The first scene of `suite` as a .ply file in `folder`."""
    out = folder / suite
    subprocess.run(
        rebartie_command("generate", "--suite", suite, "--count", "1", "--out", str(out)),
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return next(out.glob("*.ply"))


def wait_ready(client: SequencerClient, server: subprocess.Popen, timeout_s: float) -> None:
    """Poll /readyz until every service is seen, or fail naming why."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"rebartie serve exited with {server.returncode}")
        try:
            client.ready()
            return
        except ApiError:
            time.sleep(1.0)
    raise SystemExit(f"the stack was not ready within {timeout_s:.0f} s")


def run_job(client: SequencerClient, scan: Path, timeout_s: float) -> dict:
    """Submit `scan`, wait for its end, return the finished job."""
    job = client.submit(scan)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.job(job["id"])
        if job["status"] in ("succeeded", "failed", "cancelled"):
            return job
        time.sleep(0.2)
    raise SystemExit(f"job {job['id']} did not end within {timeout_s:.0f} s")


def bus_share_ms(timings: dict) -> float:
    """Milliseconds the bus took in a job: encoding, decoding and transport (round trips
    less what the services measured for their own work)."""
    total = 0.0
    for stage, steps in timings.get("services_ms", {}).items():
        if "bus_round_trip" not in steps:
            continue  # in-process stage
        compute = steps.get(SERVICE_COMPUTE.get(stage, "total"), 0.0)
        transport = max(steps["bus_round_trip"] - compute, 0.0)
        total += steps.get("bus_encode", 0.0) + steps.get("bus_decode", 0.0) + transport
    return total


def report(suite: str, nodes: int, job: dict) -> None:
    """One block of figures for a finished job."""
    timings = job.get("timings") or {}
    stages = timings.get("stages_ms", {})
    total = stages.get("total", float("nan"))
    result = job.get("result") or {}
    found, points = len(result.get("nodes", [])), result.get("scan_points", 0)
    print(f"{suite} ({points} points, {nodes} nodes, {found} planned, {job['status']}): "
          f"total {total / 1000:.2f} s")  # fmt: skip
    for stage, ms in stages.items():
        if stage != "total":
            print(f"    {stage:12s} {ms / 1000:7.2f} s  {100 * ms / total:5.1f}%")
    bus = bus_share_ms(timings)
    share = 100 * bus / total
    print(f"    bus (encode + transport + decode) {bus:.0f} ms, {share:.2f}% of the job")
    if found:
        print(f"    sampling per node {stages.get('sampling', 0) / 1000 / found:.3f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="4,16,36", help="node counts to run (4, 16, 36)")
    parser.add_argument("--no-warm-up", action="store_true")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per job")
    args = parser.parse_args()
    wanted = {int(n) for n in args.sizes.split(",")}
    with tempfile.TemporaryDirectory(prefix="rebartie-bench-") as folder:
        folder = Path(folder)
        scans = [(s, n, generate_scan(s, folder)) for s, n in SIZES if n in wanted]
        port = free_loopback_port()
        log = (folder / "serve.log").open("w")
        server = subprocess.Popen(
            rebartie_command("serve", "--port", str(port), "--data-dir", str(folder / "data")),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        client = SequencerClient(f"http://127.0.0.1:{port}", timeout_s=60.0)
        try:
            wait_ready(client, server, 300.0)
            if not args.no_warm_up:
                run_job(client, scans[0][2], args.timeout)
            for suite, nodes, scan in scans:
                report(suite, nodes, run_job(client, scan, args.timeout))
        finally:
            client.close()
            server.terminate()
            server.wait(60)
            log.close()
    sys.stdout.flush()


if __name__ == "__main__":
    main()
