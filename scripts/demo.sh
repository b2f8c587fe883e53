#!/usr/bin/env bash
# The main job on the embedded default: a generated 16-node scan with 4 obstacles.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/demo}
rebartie=.venv/bin/rebartie
mkdir -p "$out"
echo "== generating a 16-node scan with 4 obstacles (suite test-8, scene 0) into $out"
$rebartie generate --suite test-8 --count 1 --out "$out"
scan=$(ls "$out"/*.ply | head -n 1)
echo "== scan: $scan"
