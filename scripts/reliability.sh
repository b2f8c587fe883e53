#!/usr/bin/env bash
# make reliability: bad input (scans of every format, requests), faults, security and load against the real stack, then the
# figures. Part 1 is what CI runs too (plain pytest); part 2, the load test, is left out
# of CI for its time. Results: out/reliability/*.xml (junit, with each test's figures).
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/reliability}
py=.venv/bin/python
mkdir -p "$out"
status=0

echo "== 1. bad input, faults, rogue services, API keys, API fuzzing (real stack, real Zenoh)"
$py -m pytest -q -m "not load" \
  tests/reliability \
  services/sequencer/tests/test_security.py \
  services/sequencer/tests/test_api_fuzz.py \
  services/sequencer/tests/test_integration.py \
  services/sequencer/tests/test_api.py \
  shared/tests/test_scan_io.py shared/tests/test_codec.py \
  -o junit_family=xunit1 --junitxml "$out/checks.xml" || status=1

echo "== 2. load: 50 submissions at once against a queue of 16"
$py -m pytest -q -m load tests/reliability/test_load.py -o junit_family=xunit1 --junitxml "$out/load.xml" || status=1

echo "== figures"
$py scripts/reliability_figures.py "$out/checks.xml" "$out/load.xml" || status=1
exit $status
