"""`rebartie train`: the pose sampler's training subcommand (`rebartie plan` is the sequencer's)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from rebartie.pose_sampler.configuration import MODEL_NAMES, default_config


def register_train(subparsers: argparse._SubParsersAction) -> None:
    """Add `rebartie train`: train a pose-sampler model on demonstrations."""
    parser = subparsers.add_parser(
        "train",
        help="train a pose-sampler model (Diffusion-EDF) on demonstrations",
        description="Train the node or pre-detection model by denoising score matching on "
        "SE(3) and write a checkpoint folder (model.safetensors, config.json, "
        "train_log.jsonl): from a simulator suite, or (node model) from a folder of your "
        "own demonstrations, NAME.<scan> + NAME.json with the demonstrated tying poses.",
    )
    parser.add_argument("--model", choices=MODEL_NAMES, required=True)
    parser.add_argument(
        "--suite", help="simulator suite (default: train-2 node, train-1 predetect)"
    )
    parser.add_argument(
        "--demos-dir",
        type=Path,
        metavar="DIR",
        help='your demonstrations: NAME.<ply|pcd|xyz|npz|...> + NAME.json {"poses": '
        '[{"position": [x, y, z], "quat_xyzw": [x, y, z, w]}, ...]} (scan frame; with a '
        '"camera_to_robot" field, robot frame); 5-10 poses, at least 3',
    )
    parser.add_argument(
        "--context-m",
        type=float,
        help="with --demos-dir: the scan within this radius of a node is what the model sees "
        "(default 0.06, the node crop; larger where what makes the habit stands farther off)",
    )
    parser.add_argument(
        "--samples",
        type=int,
        help="with --demos-dir: samples the taught model draws per node (default 8; more "
        "where it must tell which side a habit goes to from what stands beside the node)",
    )
    parser.add_argument("--demos", type=int, help="number of suite demonstrations (default 10)")
    parser.add_argument("--steps", type=int, help="optimiser steps (default: the model's config)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="checkpoint folder (default checkpoints/MODEL)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    """Train as asked and print one JSON line with the checkpoint folder and timings."""
    from rebartie.pose_sampler.training import suite_demonstrations, train
    from rebartie.shared.errors import RebartieError

    if args.demos_dir is not None:
        if args.model != "node":
            raise RebartieError("--demos-dir teaches the node model: use --model node")
        if args.suite is not None or args.demos is not None:
            raise RebartieError("--demos-dir replaces --suite and --demos: give one or the other")
        config, demos = _folder_demonstrations(args)
    else:
        if args.samples is not None or args.context_m is not None:
            raise RebartieError("--samples and --context-m set a taught model: use --demos-dir")
        config = default_config(args.model)
        changes = {"seed": args.seed}
        for key in ("suite", "demos", "steps"):
            if getattr(args, key) is not None:
                changes[key] = getattr(args, key)
        config.train = dataclasses.replace(config.train, **changes)
        demos = suite_demonstrations(
            config.train.suite, config.train.demos, rebar_only=config.data.crop_radius_m is not None
        )
    out = args.out or Path("checkpoints") / args.model
    _, records = train(config, demos, out, device=args.device, progress=not args.quiet)
    print(json.dumps({"checkpoint": str(out), "demos": len(demos), **records[-1]}))
    return 0


def _folder_demonstrations(args: argparse.Namespace):
    """The config and demonstrations of `args.demos_dir`, checked (DemoFolderError)."""
    from rebartie.pose_sampler.demos import read_demo_folder, taught_config
    from rebartie.shared.errors import RebartieError

    demo_set = read_demo_folder(args.demos_dir)
    if args.context_m is not None and not 0.02 <= args.context_m <= 0.3:
        raise RebartieError(f"--context-m must be 0.02-0.3 m, got {args.context_m}")
    if args.samples is not None and not 1 <= args.samples <= 64:
        raise RebartieError(f"--samples must be 1-64, got {args.samples}")
    config = taught_config(
        demo_set, args.steps, args.seed, str(args.demos_dir), args.context_m, args.samples
    )
    return config, demo_set.demos
