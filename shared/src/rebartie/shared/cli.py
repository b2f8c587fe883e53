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


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The top-level parser with the installed packages' subcommands.

    When `argv` names a command (or `eval PART`), only that entry point is loaded, so a
    command pays for its own imports (torch, open3d) and not for every other package's.
    """
    argv = argv or []
    parser = argparse.ArgumentParser(
        prog="rebartie", description="Plan robotic rebar tying from a 3D scan."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    named = _register_group(subparsers, "rebartie.commands", argv[:1])
    evaluate = subparsers.add_parser("eval", help="evaluate a part against the paper")
    if not named:  # `eval PART`, or no command yet: the evaluations are wanted
        _register_group(
            evaluate.add_subparsers(dest="evaluation", metavar="PART"),
            "rebartie.evaluations",
            argv[1:2] if argv[:1] == ["eval"] else [],
        )
    return parser


def _register_group(subparsers: argparse._SubParsersAction, group: str, named: list[str]) -> bool:
    """Let the entry points of `group` add their subparsers: only the one `named` if there
    is one (then True), else all of them."""
    entries = sorted(entry_points(group=group), key=lambda e: e.name)
    chosen = [entry for entry in entries if [entry.name] == named]
    for entry in chosen or entries:
        entry.load()(subparsers)
    return bool(chosen)


def main(argv: list[str] | None = None) -> int:
    """Parse, dispatch, and turn rebartie errors into one-line messages."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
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
