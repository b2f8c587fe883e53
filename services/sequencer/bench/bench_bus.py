"""Prints the bus's share of a job: codec and Zenoh transport of the sequencer's three
queries on loopback peers, for scans of 200k points and 4, 16 and 36 node crops, and the
cost of a job's Rerun recording.

The services here only decode the request and encode a prepared reply of realistic size,
so every millisecond measured is bus cost: sequencer encode + service decode + service
encode + sequencer decode + transport (the round trip less the service's codec time).
"""

from __future__ import annotations

import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from rebartie.sequencer.bus_services import PERCEPTION_KEY, SAMPLE_KEY, BusServices
from rebartie.sequencer.jobs import JobParams
from rebartie.sequencer.pipeline import ScanInput, assemble_result
from rebartie.sequencer.recording import JobRecording
from rebartie.shared.bus import BusSettings, Queryable, open_session
from rebartie.shared.codec import decode, encode
from rebartie.shared.schemas import (
    DebugLayers,
    PerceivedNode,
    PerceptionReply,
    PerceptionRequest,
    Pose,
    SampledPose,
    SampleReply,
    SampleRequest,
)

SCAN_POINTS = 200_000
CROP_POINTS = 1_500
N_SAMPLES = 32
REPEATS = 5
IDENTITY = Pose(position=(0.0, 0.0, 0.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0))


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def sampled(rng: np.random.Generator) -> SampledPose:
    """A sampler answer for one cloud with N_SAMPLES candidates."""
    samples = np.repeat(np.eye(4)[None], N_SAMPLES, axis=0)
    samples[:, :3, 3] = rng.normal(size=(N_SAMPLES, 3))
    return SampledPose(pose=IDENTITY, samples=samples, scores=rng.random(N_SAMPLES), confidence=1.0)


def perception_reply(job_id: str, points: np.ndarray, nodes: int, rng) -> PerceptionReply:
    """Nodes with crops of CROP_POINTS points and debug layers over the whole scan."""
    crops = [
        PerceivedNode(
            index=i, center=(0.0, 0.0, 0.0), frame=IDENTITY, crop=rng.normal(size=(CROP_POINTS, 3))
        )
        for i in range(nodes)
    ]
    debug = DebugLayers(
        points=points,
        cluster_labels=np.zeros(len(points), np.int32),
        rebar_mask=np.ones(len(points), bool),
        filter_mask=np.zeros(len(points), bool),
        node_labels=np.full(len(points), -1, np.int32),
    )
    return PerceptionReply(job_id=job_id, nodes=crops, debug=debug)


class CodecTimedService:
    """Answers `reply` to every query, timing its own decode and encode."""

    def __init__(self, request_type) -> None:
        self.request_type = request_type
        self.reply = None
        self.codec_ms = 0.0

    def __call__(self, payload: bytes) -> bytes:
        start = time.perf_counter()
        decode(payload, self.request_type)
        answer = encode(self.reply)
        self.codec_ms = (time.perf_counter() - start) * 1e3
        return answer


def best(run, repeats: int = REPEATS) -> dict[str, float]:
    """The timings of the fastest of `repeats` runs of `run()` (a dict of ms)."""
    runs = [run() for _ in range(repeats)]
    return min(runs, key=lambda t: t["total"])


def measure(services: BusServices, call, request, handler: CodecTimedService) -> dict:
    """One query's bus cost split into its parts, ms."""
    start = time.perf_counter()
    reply = call(request)
    total = (time.perf_counter() - start) * 1e3
    t = reply.timings_ms
    transport = t["bus_round_trip"] - handler.codec_ms
    return {
        "total": total,
        "encode": t["bus_encode"],
        "service_codec": handler.codec_ms,
        "transport": transport,
        "decode": t["bus_decode"],
    }


def print_row(name: str, request_mb: float, reply_mb: float, timing: dict) -> None:
    print(
        f"  {name:22s} {request_mb:6.1f} MB -> {reply_mb:5.1f} MB   total {timing['total']:6.1f} ms"
        f" (encode {timing['encode']:5.1f}, service codec {timing['service_codec']:5.1f},"
        f" transport {timing['transport']:6.1f}, decode {timing['decode']:5.1f})"
    )


def bench_bus(nodes_list=(4, 16, 36)) -> None:
    rng = np.random.default_rng(0)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = open_session(BusSettings(listen=[endpoint]))
    client = open_session(BusSettings(connect=[endpoint]))
    perception = CodecTimedService(PerceptionRequest)
    sampler = CodecTimedService(SampleRequest)
    queryables = [
        Queryable(server, PERCEPTION_KEY, perception, lambda e: b""),
        Queryable(server, SAMPLE_KEY, sampler, lambda e: b""),
    ]
    services = BusServices(client)
    points = rng.uniform(-1, 1, size=(SCAN_POINTS, 3))
    colors = rng.uniform(size=(SCAN_POINTS, 3)).astype(np.float32)
    time.sleep(0.5)  # let the peers connect
    print(f"bus: real Zenoh peers on loopback, best of {REPEATS}, {SCAN_POINTS} scan points")
    try:
        predetect = SampleRequest(job_id="bench", model="predetect", clouds=[points])
        sampler.reply = SampleReply(job_id="bench", model="predetect", poses=[sampled(rng)])
        measure(services, services.predetect, predetect, sampler)  # warm up
        timing = best(lambda: measure(services, services.predetect, predetect, sampler))
        print_row(
            "predetect", len(encode(predetect)) / 1e6, len(encode(sampler.reply)) / 1e6, timing
        )
        request = PerceptionRequest(job_id="bench", points=points, colors=colors)
        for nodes in nodes_list:
            perception.reply = perception_reply("bench", points, nodes, rng)
            timing = best(lambda: measure(services, services.perceive, request, perception))
            reply_mb = len(encode(perception.reply)) / 1e6
            print_row(f"perception, {nodes} nodes", len(encode(request)) / 1e6, reply_mb, timing)
            crops = [node.crop for node in perception.reply.nodes]
            batch = SampleRequest(job_id="bench", model="node", clouds=crops, n_samples=N_SAMPLES)
            poses = [sampled(rng) for _ in crops]
            sampler.reply = SampleReply(job_id="bench", model="node", poses=poses)
            timing = best(lambda b=batch: measure(services, services.sample, b, sampler))
            reply_mb = len(encode(sampler.reply)) / 1e6
            print_row(f"sampling, {nodes} crops", len(encode(batch)) / 1e6, reply_mb, timing)
    finally:
        for queryable in queryables:
            queryable.close()
        client.close()
        server.close()


def bench_recording(nodes: int = 16) -> None:
    """Time to record a whole job: 200k-point scan, debug layers, crops, poses."""
    rng = np.random.default_rng(1)
    points = rng.uniform(-1, 1, size=(SCAN_POINTS, 3))
    colors = rng.uniform(size=(SCAN_POINTS, 3)).astype(np.float32)
    perception = perception_reply("bench", points, nodes, rng)
    predetect = SampleReply(job_id="bench", model="predetect", poses=[sampled(rng)])
    poses = [sampled(rng) for _ in range(nodes)]
    result = assemble_result(perception, poses, IDENTITY, JobParams(), SCAN_POINTS)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.rrd"
        start = time.perf_counter()
        recording = JobRecording("0" * 32, path)
        recording.scan_loaded(ScanInput(points, colors, "bench.ply"))
        recording.predetected(predetect)
        recording.perceived(perception)
        recording.sampled(perception, poses)
        recording.planned(result)
        recording.close()
        elapsed = (time.perf_counter() - start) * 1e3
        size = path.stat().st_size / 1e6
    print(f"recording: {nodes}-node job, {SCAN_POINTS} points: {elapsed:.0f} ms, {size:.1f} MB")


if __name__ == "__main__":
    bench_bus()
    bench_recording()
