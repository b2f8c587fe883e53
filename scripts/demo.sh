#!/usr/bin/env bash
# The main job on the embedded default: a generated 16-node scan with 4 obstacles,
# run through every part of the pipeline that is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/demo}
rebartie=.venv/bin/rebartie
has() { $rebartie --help | grep -qE "^\s+$1\b"; }
truth_flag() { $rebartie "$1" --help | grep -q -- --truth && echo "--truth $truth"; }
rm -rf "$out" && mkdir -p "$out"
echo "== 1. a 16-node scan with 4 obstacles (suite test-8, scene 0), with its ground truth"
$rebartie generate --suite test-8 --count 1 --out "$out" --rerun "$out/scene.rrd"
scan=$(ls "$out"/*.ply | head -n 1)
truth=${scan%.ply}.json
if has plan; then
  echo "== 2. the whole pipeline in one process: pre-detection, perception, node poses"
  $rebartie plan "$scan" $(truth_flag plan)
elif has perceive; then
  echo "== 2. perception: nodes found and ordered"
  $rebartie perceive "$scan" $(truth_flag perceive)
fi
echo "== done: scan $scan, truth $truth"
echo "   look at the scene and its truth: .venv/bin/rerun $out/scene.rrd"
