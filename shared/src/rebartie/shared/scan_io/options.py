"""Which cloud of a file holding several to read (bags, E57, LAS) and a depth image's camera."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ScanOptions:
    """How to pick a scan from a file: the bag `topic` (None: its only PointCloud2 topic),
    the `message` index on it (default 0) or the first message at or after `time_s`
    (seconds from the bag's start, or epoch seconds when above 1e9), the `scan` index of an
    E57 file (default 0), and the camera `intrinsics` file of a depth image."""

    topic: str | None = None
    message: int | None = None
    time_s: float | None = None
    scan: int = 0
    intrinsics: Path | None = None

    def __post_init__(self) -> None:
        if self.message is not None and self.time_s is not None:
            raise ValueError("give a message index or a time, not both")
        if self.message is not None and self.message < 0:
            raise ValueError(f"message index {self.message} is negative")
        if self.scan < 0:
            raise ValueError(f"scan index {self.scan} is negative")


def add_scan_options(parser: argparse.ArgumentParser) -> None:
    """Add --topic, --message, --time, --scan and --intrinsics to a command that reads scans."""
    group = parser.add_argument_group("scans in bags, E57 and depth images")
    group.add_argument("--topic", help="ROS bag: the PointCloud2 topic (default: the only one)")
    picks = group.add_mutually_exclusive_group()
    picks.add_argument("--message", type=int, help="ROS bag: message index on the topic (0)")
    picks.add_argument(
        "--time",
        type=float,
        dest="time_s",
        metavar="SECONDS",
        help="ROS bag: the first message at or after this time (from the bag's start, or epoch)",
    )
    group.add_argument("--scan", type=int, default=0, help="E57: which scan of the file (0)")
    group.add_argument(
        "--intrinsics",
        type=Path,
        metavar="FILE",
        help="depth image (.png/.npy, mm): camera JSON or ROS camera_info YAML",
    )


def scan_options(args: argparse.Namespace) -> ScanOptions:
    """The ScanOptions of parsed command-line arguments (see `add_scan_options`)."""
    return ScanOptions(args.topic, args.message, args.time_s, args.scan, args.intrinsics)
