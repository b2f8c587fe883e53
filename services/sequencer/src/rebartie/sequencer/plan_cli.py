"""`rebartie plan`: the whole pipeline in one process, on scan files.

The same `plan_job` the sequencer runs, over `InProcessServices` (the services' own
handlers called as functions: DESIGN.md's first mode), one JSON line per scan; `--out`
also writes the plan as a file for a robot or a viewer (JSON, CSV or MCAP, by extension),
`--camera-to-robot` a hand-eye calibration file that puts the plan in the robot frame.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rebartie.sequencer.jobs import JobParams
from rebartie.sequencer.pipeline import JobFailedError, ScanInput, plan_job
from rebartie.shared.calibration import load_camera_to_robot
from rebartie.shared.errors import RebartieError
from rebartie.shared.plan_export import PLAN_FORMATS, export_plan, format_for_path
from rebartie.shared.scan_io import read_scan
from rebartie.shared.scan_io.options import add_scan_options, scan_options
from rebartie.shared.scan_io.units import UNIT_CHOICES
from rebartie.shared.schemas import Pose


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `plan` subcommand."""
    parser = subparsers.add_parser(
        "plan",
        help="plan the tying poses of every node of scans (the whole pipeline, in process)",
        description="Run pre-detection, perception and the node model on each scan and print "
        "one JSON line per scan: nodes in tying order with center, frame and pose.",
    )
    parser.add_argument("scans", nargs="+", type=Path, metavar="SCAN")
    parser.add_argument("--json", action="store_true", help="JSON lines (the only output form)")
    parser.add_argument("--device", default="cpu", help="torch device: cpu or cuda")
    parser.add_argument(
        "--samples", type=int, help="candidate poses per node (default: the model's own)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--order", default="paper", help="paper, serpentine, or signed axes")
    parser.add_argument(
        "--units",
        choices=UNIT_CHOICES,
        default="auto",
        help="the scans' length unit: recognised from extent and bars (auto), or m, cm, mm",
    )
    extensions = ", ".join(f.extension for f in PLAN_FORMATS.values())
    parser.add_argument(
        "--out",
        type=Path,
        metavar="FILE",
        help=f"also write the plan of the (single) scan to FILE, format by its extension "
        f"({extensions})",
    )
    parser.add_argument(
        "--camera-to-robot",
        type=Path,
        metavar="FILE",
        help="hand-eye calibration (4x4 JSON matrix or translation + quaternion YAML): "
        "plan in the robot base frame",
    )
    parser.add_argument(
        "--model",
        type=Path,
        metavar="CHECKPOINT",
        help="node model checkpoint folder (from `rebartie train --demos-dir`; default: "
        "the committed one)",
    )
    add_scan_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Plan every scan and print its JSON line; a failed job stops with its reason. Each
    scan is planned on its own: its plan depends on it and the options alone."""
    from rebartie.sequencer.in_process import InProcessServices

    if args.out is not None:
        if len(args.scans) != 1:
            raise RebartieError(f"--out writes one plan: give one scan, not {len(args.scans)}")
        out_format = format_for_path(str(args.out))
    camera_to_robot = (
        None if args.camera_to_robot is None else load_camera_to_robot(args.camera_to_robot)
    )
    checkpoints = None
    if args.model is not None:
        if not (args.model / "config.json").is_file():
            raise RebartieError(f"--model {args.model}: not a checkpoint folder (no config.json)")
        checkpoints = {"node": str(args.model)}
    services = InProcessServices(device=args.device, checkpoints=checkpoints)
    params = JobParams(
        order=args.order,
        n_samples=args.samples,
        seed=args.seed,
        units=args.units,
        camera_to_robot=None if camera_to_robot is None else Pose.from_matrix(camera_to_robot),
    )
    for number, path in enumerate(args.scans):
        scan = read_scan(path, options=scan_options(args))
        try:
            result, timings = plan_job(
                f"plan-{number}", ScanInput(scan.points, scan.colors, path.name), params, services
            )
        except JobFailedError as failure:
            error = failure.error
            raise RebartieError(f"{path}: {error.stage}: {error.message}") from None
        record = {
            "scan": str(path),
            "nodes": [node.model_dump(mode="json") for node in result.nodes],
            "scan_frame_id": scan.frame_id,
            "t_prev_source": result.t_prev_source,
            "node_model": str(args.model) if args.model is not None else "node",
            "tool": result.tool,
            "units": None if result.units is None else result.units.model_dump(mode="json"),
            "timings_ms": {name: round(ms, 1) for name, ms in timings.stages_ms.items()},
        }
        print(json.dumps(record), flush=True)
        if args.out is not None:
            scale = 1.0 if result.units is None else result.units.scale_to_m
            plan = export_plan(
                result.model_dump(mode="json"),
                out_format,
                scan_points=scan.points * scale,
                camera_to_robot=camera_to_robot,
            )
            write_plan_file(args.out, plan)
    return 0


def write_plan_file(path: Path, plan: bytes) -> None:
    """Write an exported plan; RebartieError naming the path when it cannot be written."""
    try:
        path.write_bytes(plan)
    except OSError as error:
        raise RebartieError(f"{path}: cannot write the plan ({error.strerror})") from None
