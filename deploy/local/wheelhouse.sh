#!/usr/bin/env bash
# Builds an offline wheelhouse of every package the images install (pinned by
# constraints.txt), for `--build-arg WHEELHOUSE=...` where pip cannot reach a registry
# inside a container build. Usage: deploy/local/wheelhouse.sh [DIR]  (default out/wheelhouse)
#
# pip runs here, on the host, with this machine's own pip configuration (pip.conf, PIP_*
# variables: set PIP_INDEX_URL or PIP_EXTRA_INDEX_URL to use another index). The wheelhouse
# is kept between runs and remade only when constraints.txt or a package's requirements
# change (pip then fetches only the wheels it lacks).
set -euo pipefail
cd "$(dirname "$0")/../.."
dir=${1:-out/wheelhouse}
python=${PYTHON:-.venv/bin/python}
packages=(./shared ./services/perception ./services/pose_sampler "./services/sequencer[postgres]")
key=$( { cat constraints.txt; "$python" deploy/requirements.py "${packages[@]}"; } | sha256sum | cut -c1-16)
stamp="$dir/.complete"
if [ "$(cat "$stamp" 2>/dev/null)" = "$key" ]; then
  echo "wheelhouse $dir already there ($(ls "$dir" | wc -l) files, $(du -sh "$dir" | cut -f1))"
  exit 0
fi
mkdir -p "$dir"
rm -f "$stamp"
started=$(date +%s)
# (pip's notes about this machine's extra local indexes are left out)
"$python" -m pip wheel -q -w "$dir" -c constraints.txt \
  setuptools wheel pip "${packages[@]}" \
  2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
# the project's own wheels are rebuilt from source in the images
rm -f "$dir"/rebartie_*.whl
echo "$key" >"$stamp"
echo "wheelhouse $dir: $(ls "$dir" | wc -l) files, $(du -sh "$dir" | cut -f1), $(( $(date +%s) - started )) s"
