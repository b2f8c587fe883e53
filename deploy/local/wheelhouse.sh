#!/usr/bin/env bash
# Builds an offline wheelhouse of every package the images install (pinned by
# constraints.txt), for `--build-arg WHEELHOUSE=...` where pip cannot reach a registry
# inside a container build. Usage: deploy/local/wheelhouse.sh [DIR]  (default out/wheelhouse)
set -euo pipefail
cd "$(dirname "$0")/../.."
dir=${1:-out/wheelhouse}
stamp="$dir/.complete"
if [ -f "$stamp" ] && [ "$stamp" -nt constraints.txt ]; then
  echo "wheelhouse $dir already there"
  exit 0
fi
mkdir -p "$dir"
python=${PYTHON:-.venv/bin/python}
# (pip's notes about this machine's extra local indexes are left out)
"$python" -m pip wheel -q -w "$dir" -c constraints.txt \
  setuptools wheel pip \
  ./shared ./services/perception ./services/pose_sampler "./services/sequencer[postgres]" \
  2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
# the project's own wheels are rebuilt from source in the images
rm -f "$dir"/rebartie_*.whl
touch "$stamp"
echo "wheelhouse $dir: $(ls "$dir" | wc -l) files, $(du -sh "$dir" | cut -f1)"
