#!/usr/bin/env bash
# Prints the benchmark figures of every part that has a benchmark script.
set -euo pipefail
cd "$(dirname "$0")/.."
for script in shared/bench/bench_*.py services/*/bench/bench_*.py; do
  [ -e "$script" ] || continue
  echo "== $script"
  .venv/bin/python "$script" "$@"
done
