"""Print the third-party requirements of the given packages, one a line, from their
pyproject.toml alone (the project's own `rebartie-*` packages left out), so an image can
install its dependencies in a layer that only pyproject.toml and constraints.txt change.

    requirements.py /src/shared "/src/services/sequencer[postgres]"

Runs on the image's Python (3.11: tomllib is in the standard library).
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

OWN = re.compile(r"^rebartie[-_]", re.IGNORECASE)


def requirements(package: str) -> list[str]:
    """The dependencies of `package` (a folder, optionally `[extra,...]`) and its extras."""
    folder, _, extras = package.partition("[")
    project = tomllib.loads((Path(folder) / "pyproject.toml").read_text())["project"]
    found = list(project.get("dependencies", []))
    optional = project.get("optional-dependencies", {})
    for extra in filter(None, extras.rstrip("]").split(",")):
        if extra.strip() not in optional:
            raise SystemExit(f"{folder}: no extra {extra.strip()!r} in pyproject.toml")
        found += optional[extra.strip()]
    return [line for line in found if not OWN.match(line)]


def main() -> int:
    """Print the union of every argument's requirements, in first-seen order."""
    seen: dict[str, None] = {}
    for package in sys.argv[1:]:
        seen.update(dict.fromkeys(requirements(package)))
    print("\n".join(seen))
    return 0


if __name__ == "__main__":
    sys.exit(main())
