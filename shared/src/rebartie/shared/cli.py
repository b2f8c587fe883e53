"""The `rebartie` command: each package contributes subcommands by entry point.

A package registers `name = "module:register"` in the entry-point group
`rebartie.commands`; `register(subparsers)` adds its subparser and sets
`func` (called with the parsed arguments, returns an exit code). Evaluations
register the same way in the group `rebartie.evaluations` and appear as
`rebartie eval NAME`.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

from rebartie.shared.errors import RebartieError


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every installed package's subcommands."""
    parser = argparse.ArgumentParser(
        prog="rebartie", description="Plan robotic rebar tying from a 3D scan."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    _register_group(subparsers, "rebartie.commands")
    evaluate = subparsers.add_parser("eval", help="evaluate a part against the paper")
    _register_group(
        evaluate.add_subparsers(dest="evaluation", metavar="PART"), "rebartie.evaluations"
    )
    return parser


def _register_group(subparsers: argparse._SubParsersAction, group: str) -> None:
    """Let every installed entry point of `group` add its subparser."""
    for entry in sorted(entry_points(group=group), key=lambda e: e.name):
        entry.load()(subparsers)


def main(argv: list[str] | None = None) -> int:
    """Parse, dispatch, and turn rebartie errors into one-line messages."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except RebartieError as error:
        print(f"rebartie {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
