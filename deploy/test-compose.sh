#!/usr/bin/env bash
# End-to-end test of deploy/compose.yaml (make compose-test): build the images, bring the
# stack up for real (router, perception, CPU pose sampler, sequencer), plan a generated
# 4-node scan over HTTP and check its result and recording, kill the pose sampler and check
# that the next job fails with a clear reason, start it again and check that a job then
# succeeds, and tear everything down.
#
# With Docker (an engine that can pull python:3.11-slim and eclipse/zenoh) it builds the
# standard images. With podman and no registry (runc, docker-compose on podman's socket:
# README, "Testing the stack") it builds a debootstrap base image, an offline wheelhouse and
# a local router image first, and passes them as build args / ZENOHD_IMAGE (deploy/stack.sh).
#
# Environment: ENGINE=docker|podman (default: docker if its daemon answers), LOCAL_IMAGES=1|0
# (default 1 with podman), SKIP_BUILD=1 (reuse the images), TEST_PORT (default 18000),
# REPLICAS=N (pose samplers, default 1), THROUGHPUT_JOBS=N (then time a batch of N jobs
# submitted at once; SEQUENCER_CONCURRENCY=N lets the sequencer run N jobs at a time).
set -euo pipefail
cd "$(dirname "$0")/.."
port=${TEST_PORT:-18000}
replicas=${REPLICAS:-1}
project=rebartie-test
work=$(mktemp -d /tmp/rebartie-compose-test.XXXXXX)
started=$(date +%s)
say() { printf '[%4d s] %s\n' "$(( $(date +%s) - started ))" "$*"; }
fail() { say "FAIL: $*"; exit 1; }

# ------------------------------------------------------------------ engine and images
source deploy/stack.sh
stack_engine "$work"
export REBARTIE_HTTP_PORT=$port ZENOH_PORT=${ZENOH_PORT:-17447}
compose() { "${compose_cmd[@]}" -p "$project" -f deploy/compose.yaml --profile cpu "$@"; }

cleanup() {
  status=$?
  if [ $status -ne 0 ]; then
    say "logs of the failed run:"
    compose logs --no-color --tail=40 2>&1 | sed 's/^/    /' || true
  fi
  compose down -v --remove-orphans >/dev/null 2>&1 || true
  stack_close
  say "torn down"
  rm -rf "$work"
  exit $status
}
trap cleanup EXIT
stack_images

# ------------------------------------------------------------------ up
say "compose up (pose_sampler x $replicas)"
compose up -d --no-build --scale "pose_sampler=$replicas" 2>&1 | sed 's/^/    /'
api=http://127.0.0.1:$port
wait_ready() {  # wait_ready SECONDS: until /readyz shows every service, $replicas samplers
  "$venv/bin/python" - "$api" "$1" "$replicas" <<'EOF'
import sys, time, httpx
api, limit, samplers = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
deadline, last = time.monotonic() + limit, "no answer"
while time.monotonic() < deadline:
    try:
        answer = httpx.get(f"{api}/readyz", timeout=5)
        last = answer.text
        alive = answer.json().get("services", {}).get("pose_sampler", [])
        if answer.status_code == 200 and len(alive) >= samplers:
            print(f"    ready: {last}")
            sys.exit(0)
    except httpx.HTTPError as error:
        last = repr(error)
    time.sleep(2)
sys.exit(f"not ready within {limit:g} s: {last}")
EOF
}
wait_ready 300 || fail "the stack did not become ready"
compose ps 2>&1 | sed 's/^/    /'

# ------------------------------------------------------------------ jobs
"$venv/bin/rebartie" generate --suite test-2 --count 1 --out "$work/scenes" >/dev/null
scan=$(ls "$work"/scenes/*.ply | head -1)
truth=${scan%.ply}.json
submit() {  # submit NAME: run one job to its end; its JSON in $work/NAME.json
  "$venv/bin/rebartie" submit "$scan" --url "$api" --wait --json --seed 0 \
    --recording "$work/$1.rrd" >"$work/$1.json" 2>"$work/$1.log" || true
  sed 's/^/    /' "$work/$1.log"
}
check_job() {  # check_job NAME succeeded|failed
  "$venv/bin/python" - "$work/$1.json" "$2" "$truth" <<'EOF'
import json, sys
job, expected, truth = json.load(open(sys.argv[1])), sys.argv[2], json.load(open(sys.argv[3]))
status, error = job["status"], job.get("error") or {}
print(f"    job {job['id']}: {status}" + (f" ({error.get('code')}: {error.get('message')})" if error else ""))
if status != expected:
    sys.exit(f"expected {expected}, got {status}")
if expected == "succeeded":
    nodes = job["result"]["nodes"]
    if len(nodes) != len(truth["nodes"]) or not all(n.get("pose") for n in nodes):
        sys.exit(f"{len(nodes)} nodes with poses, the scene has {len(truth['nodes'])}")
    print(f"    {len(nodes)} nodes with tying poses, stages (ms): "
          + ", ".join(f"{k} {v:.0f}" for k, v in job["timings"]["stages_ms"].items()))
else:
    text = f"{error.get('code')} {error.get('message')}"
    if error.get("code") != "service_unavailable" or "pose_sampler" not in text:
        sys.exit(f"the failure does not name the missing pose sampler: {text}")
EOF
}

say "job 1: a 4-node scan (suite test-2)"
submit job1
check_job job1 succeeded || fail "job 1"
"$venv/bin/rebartie" score "$work/job1.json" "$truth" | sed 's/^/    /'
"$venv/bin/rerun" rrd verify "$work/job1.rrd" >/dev/null 2>&1 || fail "the recording does not verify"
job1=$("$venv/bin/python" -c "import json,sys; print(json.load(open(sys.argv[1]))['id'])" "$work/job1.json")
"$ENGINE" exec "$(compose ps -q sequencer)" test -s "/var/lib/rebartie/recordings/$job1.rrd" \
  || fail "the recording is not in the recordings volume"
say "recording $job1.rrd: $(stat -c %s "$work/job1.rrd") bytes, verified, in the volume"

say "kill the pose sampler"
for container in $(compose ps -q pose_sampler); do "$ENGINE" kill "$container" >/dev/null; done
sleep 3
say "job 2: must fail, naming the missing service"
submit job2
check_job job2 failed || fail "job 2"

say "start the pose sampler again"
compose start pose_sampler 2>&1 | sed 's/^/    /'
wait_ready 300 || fail "the pose sampler did not come back"
say "job 3: must succeed again"
submit job3
check_job job3 succeeded || fail "job 3"
if [ -n "${THROUGHPUT_JOBS:-}" ]; then
  say "throughput: $THROUGHPUT_JOBS jobs at once, $replicas pose sampler(s)," \
    "sequencer concurrency ${SEQUENCER_CONCURRENCY:-1}"
  "$venv/bin/python" deploy/throughput.py "$scan" --url "$api" --jobs "$THROUGHPUT_JOBS" \
    | sed 's/^/    /' || fail "a job of the batch failed"
  ticks=$(getconf CLK_TCK)
  for container in $(compose ps -q pose_sampler); do  # which replicas did the work
    cpu=$("$ENGINE" exec "$container" cat /proc/1/stat | awk -v t="$ticks" '{print ($14 + $15) / t}')
    say "pose sampler ${container:0:12}: ${cpu} s of CPU"
  done
fi
say "PASS: compose stack up, job planned and recorded, sampler loss reported, recovery planned"
