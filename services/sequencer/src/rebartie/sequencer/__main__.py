"""`python -m rebartie.sequencer sequencer|submit|serve ...`: the sequencer's commands
without loading every installed package's (the same as `rebartie sequencer ...`)."""

from __future__ import annotations

import argparse
import sys

from rebartie.sequencer.cli import register_sequencer, register_serve, register_submit
from rebartie.shared.errors import RebartieError


def main(argv: list[str] | None = None) -> int:
    """Parse and run one of the sequencer's commands; an exit code."""
    parser = argparse.ArgumentParser(prog="python -m rebartie.sequencer")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in (register_sequencer, register_serve, register_submit):
        register(subparsers)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RebartieError as error:
        print(f"rebartie {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
