"""`rebartie perceive`: ordered rebar nodes of scan files, as JSON lines or a table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rebartie.perception.ordering import parse_order
from rebartie.perception.params import PerceptionParams, PerceptionParamsError
from rebartie.perception.pipeline import perceive
from rebartie.perception.result import PerceptionResult
from rebartie.perception.t_prev import T_PREV_SOURCES, TPrevProvider
from rebartie.shared.errors import RebartieError
from rebartie.shared.scan_io import read_scan
from rebartie.shared.scan_io.options import add_scan_options, scan_options
from rebartie.shared.scan_io.units import (
    UNIT_CHOICES,
    ScanUnits,
    UnitsError,
    resolve_units,
    to_metres,
)
from rebartie.shared.se3 import matrix_to_pose


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `perceive` subcommand to the `rebartie` parser."""
    parser = subparsers.add_parser(
        "perceive",
        help="find, check and order the rebar nodes of scans",
        description="Detect the rebar nodes of each scan (.ply, .pcd, .xyz, .npz) and print "
        "them in tying order: one JSON line per scan with --json, else a table.",
    )
    parser.add_argument("scans", nargs="+", type=Path, metavar="SCAN", help="scan files")
    parser.add_argument("--json", action="store_true", help="one JSON line per scan")
    parser.add_argument(
        "--t-prev-source",
        choices=T_PREV_SOURCES,
        default="auto",
        help="pre-detection pose: the model if installed (auto), the model, none (fallback), "
        "or a true node's pose from the scan's truth file <scan>.json (truth)",
    )
    parser.add_argument(
        "--order", default="paper", help="paper, serpentine, or signed axes such as -y,+x,+z"
    )
    parser.add_argument("--up", type=_vector, default=(0.0, 0.0, 1.0), help="vertical x,y,z")
    parser.add_argument(
        "--units",
        choices=UNIT_CHOICES,
        default="auto",
        help="the scans' length unit: recognised from extent and bars (auto), or m, cm, mm",
    )
    parser.add_argument(
        "--bar-diameter", type=float, help="bar diameter in metres (else estimated)"
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="any PerceptionParams field, e.g. --param cluster_eps_m=0.015 (repeatable)",
    )
    add_scan_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Perceive every scan and print its nodes."""
    parse_order(args.order)  # refuse a bad order before reading any scan
    params = _params(args)
    provider = TPrevProvider.create(args.t_prev_source)
    for path in args.scans:  # each scan on its own: nothing carries over from the one before
        scan = read_scan(path, options=scan_options(args))
        try:
            units = resolve_units(scan.points, args.units)
        except UnitsError as error:
            raise UnitsError(f"{path}: {error}") from None
        points = to_metres(scan.points, units)
        t_prev = provider.t_prev(points, _truth_poses(path, provider))
        result = perceive(points, scan.colors, t_prev, args.up, params, args.order)
        if args.json:
            print(json.dumps(result_record(str(path), result, provider.source, units, t_prev)))
        else:
            print(result_table(str(path), result, provider.source, units))
    return 0


def result_record(
    scan: str,
    result: PerceptionResult,
    t_prev_source: str,
    units: ScanUnits | None = None,
    t_prev: np.ndarray | None = None,
) -> dict:
    """The JSON record of one scan: nodes in tying order, timings, what was used (units
    assumed, T-prev `(4, 4)` and its source), and the diagnosis of each stage."""
    diagnosis = result.diagnosis
    return {
        "scan": scan,
        "nodes": [node.to_dict() for node in result.nodes],
        "timings_ms": result.timings_ms,
        "t_prev": _pose_record(t_prev),
        "t_prev_source": t_prev_source if t_prev_source != "fallback" else result.t_prev_source,
        "bar_diameter_m": round(result.bar_diameter_m, 5),
        "units": None if units is None else units.to_dict(),
        "diagnosis": None if diagnosis is None else diagnosis.model_dump(mode="json"),
    }


def result_table(
    scan: str, result: PerceptionResult, t_prev_source: str, units: ScanUnits | None = None
) -> str:
    """A readable table of one scan's nodes (millimetres), the units assumed and, with no
    node, why."""
    lines = [
        f"{scan}: {len(result.nodes)} nodes, bar diameter {result.bar_diameter_m * 1000:.1f} mm, "
        f"T-prev {t_prev_source}, {result.timings_ms['total']:.0f} ms"
    ]
    if units is not None:
        lines.append(f"units: {units.unit} ({units.reason})")
    if result.diagnosis is not None and not result.nodes:
        lines.append(f"no node: {result.diagnosis.summary()}")
    lines.append(f"{'#':>3}  {'x mm':>8} {'y mm':>8} {'z mm':>8}  {'crop':>6}  flags")
    for node in result.nodes:
        x, y, z = node.center * 1000
        flags = ",".join(node.flags) or "-"
        lines.append(f"{node.index:>3}  {x:8.1f} {y:8.1f} {z:8.1f}  {len(node.crop):>6}  {flags}")
    return "\n".join(lines)


def _pose_record(transform: np.ndarray | None) -> dict | None:
    """A rigid transform `(4, 4)` as position and xyzw quaternion, or None."""
    if transform is None:
        return None
    position, quat = matrix_to_pose(transform)
    return {"position": position.tolist(), "quat_xyzw": quat.tolist()}


def _params(args: argparse.Namespace) -> PerceptionParams:
    """PerceptionParams from --bar-diameter and the --param NAME=VALUE pairs."""
    values: dict = {}
    for item in args.param:
        name, sep, text = item.partition("=")
        if not sep:
            raise PerceptionParamsError(f"--param {item!r}: expected NAME=VALUE")
        values[name.strip()] = _value(text.strip())
    if args.bar_diameter is not None:
        values["bar_diameter_m"] = args.bar_diameter
    return PerceptionParams.from_dict(values)


def _value(text: str):
    """A --param value: a number, true/false, none, or the text itself."""
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered == "none":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _vector(text: str) -> tuple[float, float, float]:
    """Three comma-separated numbers, a non-zero vector."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not three numbers: {text!r}") from None
    if len(values) != 3 or np.linalg.norm(values) == 0:
        raise argparse.ArgumentTypeError(f"need a non-zero x,y,z vector, got {text!r}")
    return values  # type: ignore[return-value]


def _truth_poses(path: Path, provider: TPrevProvider) -> list[np.ndarray] | None:
    """The true tying poses from `<scan>.json` beside a scan, for the truth source only."""
    if provider.source != "truth":
        return None
    from rebartie.shared.scene.files import load_truth

    truth_path = path.with_suffix(".json")
    if not truth_path.exists():
        raise RebartieError(f"{path}: --t-prev-source truth needs {truth_path}")
    return [node.pose for node in load_truth(truth_path).nodes]
