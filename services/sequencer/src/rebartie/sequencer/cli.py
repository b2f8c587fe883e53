"""The sequencer's commands: `rebartie sequencer` (the API and the job runner, a bus client
of the services), `rebartie submit SCAN` (a client with progress) and `rebartie serve` (the
whole stack on this machine)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from rebartie.sequencer.settings import SequencerSettings
from rebartie.shared.errors import RebartieError
from rebartie.shared.scan_io.options import add_scan_options, scan_options
from rebartie.shared.scan_io.units import UNIT_CHOICES

DEFAULT_URL = "http://127.0.0.1:8000"


# ----------------------------------------------------------------------------- sequencer


def _add_server_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by `sequencer` and `serve`; unset ones keep the environment's value."""
    parser.add_argument("--host", help="HTTP address (default 127.0.0.1, REBARTIE_HOST)")
    parser.add_argument("--port", type=int, help="HTTP port (default 8000, REBARTIE_PORT)")
    parser.add_argument(
        "--data-dir", type=Path, help="jobs.sqlite3, scans/, recordings/ (default: .)"
    )
    parser.add_argument("--rerun-connect", metavar="URL", help="stream jobs to a live viewer")
    parser.add_argument("--concurrency", type=int, help="jobs run at once (default 1)")


def settings_from(args: argparse.Namespace) -> SequencerSettings:
    """The environment's settings with the command line's options on top."""
    base = SequencerSettings()
    options = {
        "host": args.host,
        "port": args.port,
        "data_dir": args.data_dir,
        "rerun_connect": args.rerun_connect,
        "concurrency": args.concurrency,
    }
    changes = {name: value for name, value in options.items() if value is not None}
    bus = {
        name: value
        for name, value in (("listen", args.bus_listen), ("connect", args.bus_connect))
        if value
    }
    if bus:
        changes["bus"] = base.bus.model_copy(update=bus)
    return SequencerSettings.model_validate({**base.model_dump(), **changes})


def register_sequencer(subparsers: argparse._SubParsersAction) -> None:
    """`rebartie sequencer`: serve the job API and run jobs over the bus."""
    parser = subparsers.add_parser(
        "sequencer", help="serve the job API and run jobs on the services over the bus"
    )
    _add_server_options(parser)
    parser.add_argument("--bus-listen", action="append", metavar="ENDPOINT", help="tcp/HOST:PORT")
    parser.add_argument("--bus-connect", action="append", metavar="ENDPOINT", help="tcp/HOST:PORT")
    parser.set_defaults(func=run_sequencer)


def run_sequencer(args: argparse.Namespace) -> int:
    """Run the API (uvicorn) until SIGINT or SIGTERM."""
    import uvicorn

    from rebartie.sequencer.main import create_app

    settings = settings_from(args)
    print(
        f"rebartie sequencer: http://{settings.host}:{settings.port} "
        f"(data in {settings.data_dir.resolve()}, bus {settings.bus.mode})",
        flush=True,
    )
    # an open event stream must not hold a shutdown for longer than this (seconds)
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level="info",
        timeout_graceful_shutdown=5,
    )
    return 0


# ----------------------------------------------------------------------------- submit


def register_submit(subparsers: argparse._SubParsersAction) -> None:
    """`rebartie submit SCAN`: send a scan to the job API."""
    parser = subparsers.add_parser("submit", help="submit a scan to a running sequencer")
    parser.add_argument(
        "scan_path", type=Path, metavar="SCAN", help="any scan the API takes (rebartie plan --help)"
    )
    parser.add_argument("--url", default=DEFAULT_URL, help=f"the job API (default {DEFAULT_URL})")
    parser.add_argument(
        "--api-key",
        default=os.environ.get("REBARTIE_API_KEY"),
        help="bearer token, if the sequencer requires one (default: REBARTIE_API_KEY)",
    )
    parser.add_argument("--wait", action="store_true", help="follow the job and print its poses")
    parser.add_argument("--params", help="job params as JSON (see POST /jobs in /docs)")
    parser.add_argument("--order", help="tying order, e.g. paper or serpentine")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--n-samples", type=int, help="candidate poses per node")
    parser.add_argument(
        "--units",
        choices=UNIT_CHOICES,
        help="the scan's length unit (default auto: recognised from its extent and bars)",
    )
    parser.add_argument("--camera-to-robot", metavar="JSON", help='{"position", "quat_xyzw"}')
    parser.add_argument("--idempotency-key", help="resubmitting with it returns the same job")
    parser.add_argument("--recording", type=Path, help="with --wait: save the .rrd here")
    parser.add_argument("--json", action="store_true", help="print the final job as JSON")
    add_scan_options(parser)
    parser.set_defaults(func=run_submit)


def job_params(args: argparse.Namespace) -> dict:
    """The params of the job from `--params` and the single options."""
    try:
        params = json.loads(args.params) if args.params else {}
        if args.camera_to_robot:
            params["camera_to_robot"] = json.loads(args.camera_to_robot)
    except json.JSONDecodeError as error:
        raise RebartieError(f"bad JSON in the params: {error}") from None
    for name in ("order", "seed", "n_samples", "units"):
        if getattr(args, name) is not None:
            params[name] = getattr(args, name)
    selection = _scan_selection(args)
    if selection:
        params["scan_options"] = selection
    return params


def _scan_selection(args: argparse.Namespace) -> dict:
    """The job's `scan_options` from --topic, --message, --time and --scan (the set ones)."""
    options = scan_options(args)
    picked = {
        "topic": options.topic,
        "message": options.message,
        "time_s": options.time_s,
        "scan": options.scan or None,  # 0, the default, is not sent
    }
    return {name: value for name, value in picked.items() if value is not None}


def _finished(client, job_id: str, timeout_s: float = 30.0) -> dict:
    """The job once the store shows it ended (its last event may come a moment before)."""
    deadline = time.monotonic() + timeout_s
    job = client.job(job_id)
    while job["status"] in ("queued", "running") and time.monotonic() < deadline:
        time.sleep(0.1)
        job = client.job(job_id)
    return job


def run_submit(args: argparse.Namespace) -> int:
    """Submit; with --wait follow the events and print the plan. 0 if it succeeded."""
    from rebartie.sequencer.client import SequencerClient

    client = SequencerClient(args.url, api_key=args.api_key)
    try:
        job = client.submit(
            args.scan_path, job_params(args), args.idempotency_key, intrinsics=args.intrinsics
        )
        say = _stderr if args.json else print
        link = f"{args.url}/jobs/{job['id']}"
        say(f"job {job['id']} {job['status']} ({job['scan']['points']} points): {link}")
        if not args.wait:
            return 0
        _follow(client, job["id"], say)
        job = _finished(client, job["id"])
        if args.recording and job["status"] != "queued":
            say(f"recording saved to {client.download_recording(job['id'], args.recording)}")
        if args.json:
            print(json.dumps(job, indent=2))
        else:
            print(format_plan(job))
        return 0 if job["status"] == "succeeded" else 1
    finally:
        client.close()


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _follow(client, job_id: str, say) -> None:
    """Print one line per event until the job ends."""
    start = time.monotonic()
    for event in client.events(job_id):
        say(f"[{time.monotonic() - start:6.1f} s] {describe_event(event)}")


def describe_event(event: dict) -> str:
    """One line for a job event."""
    if event["kind"] == "stage":
        if event["state"] == "finished":
            return f"{event['stage']}: done in {event['elapsed_ms']:.0f} ms"
        return f"{event['stage']}: started"
    if event["kind"] == "status":
        error = event.get("error")
        reason = f": {error['code']}: {error['message']}" if error else ""
        message = f" ({event['message']})" if event.get("message") else ""
        return f"job {event['status']}{message}{reason}"
    if event["kind"] == "review":
        flagged = "; ".join(
            f"node {node['index']}: {', '.join(node['reasons'])}" for node in event["needs_review"]
        )
        return f"review: {event['flagged']} of {event['nodes']} poses to check" + (
            f" ({flagged})" if flagged else ""
        )
    return event["kind"].replace("_", " ")


def format_plan(job: dict) -> str:
    """The result of a job as a table of tying poses, or its error."""
    if job["status"] != "succeeded":
        error = job.get("error") or {}
        where = f" in {error['stage']}" if error.get("stage") else ""
        return f"job {job['status']}{where}: {error.get('message', '')}"
    result = job["result"]
    lines = [
        f"{len(result['nodes'])} nodes in tying order, {result['frame_id']} frame (metres), "
        f"path {result['path_length_m']:.3f} m",
        f"{'#':>3}  {'center':>26}  {'position':>26}  {'quat_xyzw':>31}  conf  review",
    ]
    for node in result["nodes"]:
        center = " ".join(f"{v:8.4f}" for v in node["center"])
        position = " ".join(f"{v:8.4f}" for v in node["pose"]["position"])
        quat = " ".join(f"{v:7.4f}" for v in node["pose"]["quat_xyzw"])
        review = "; ".join(node.get("review_reasons", [])) or "-"  # absent from older jobs
        lines.append(
            f"{node['index']:3d}  {center}  {position}  {quat}  {node['confidence']:.2f}  {review}"
        )
    flagged = sum(bool(node.get("needs_review")) for node in result["nodes"])
    lines.append(f"{flagged} of {len(result['nodes'])} poses need review")
    stages = job["timings"]["stages_ms"]
    lines.append("stages (ms): " + ", ".join(f"{k} {v:.0f}" for k, v in stages.items()))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- serve


def register_serve(subparsers: argparse._SubParsersAction) -> None:
    """`rebartie serve`: perception, pose sampler and sequencer as local processes."""
    parser = subparsers.add_parser(
        "serve", help="start the perception, pose sampler and sequencer processes here"
    )
    _add_server_options(parser)
    parser.add_argument("--ready-timeout", type=float, default=180.0, help="seconds (default 180)")
    parser.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    """Run the local stack until Ctrl-C or SIGTERM."""
    from rebartie.sequencer.stack import (
        LocalStack,
        default_processes,
        free_loopback_port,
        run_stack,
    )

    forwarded = []
    for option in ("host", "port", "data_dir", "rerun_connect", "concurrency"):
        value = getattr(args, option)
        if value is not None:
            forwarded += [f"--{option.replace('_', '-')}", str(value)]
    base = SequencerSettings()
    url = f"http://{args.host or base.host}:{args.port or base.port}"
    stack = LocalStack(default_processes(forwarded, free_loopback_port()), url)
    return run_stack(stack, args.ready_timeout)
