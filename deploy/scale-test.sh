#!/usr/bin/env bash
# Scale-out figures of the compose stack (make scale-test; not in CI): build the images
# (deploy/stack.sh: layers cached, SKIP_BUILD=1 reuses them), bring the stack up with 1 and
# then 2 CPU pose samplers (1 torch thread each, the sequencer running 2 jobs at once) and
# measure the throughput of 12 identical 4-node jobs and the sampling time of one 36-node
# job, with each replica's CPU seconds, bytes received and share of the queries (the
# sequencer's GET /bus), and every container's CPU seconds over the batch and over the
# 36-node job (its cgroup, by service: where the 2 cores go); the same with 2 samplers and
# 2 perception replicas; with 2 samplers (1 perception), kill a sampler mid-batch
# (every job must succeed); then with two sequencers on PostgreSQL
# (deploy/compose.postgres.yaml) kill one with jobs in flight (every job must succeed, once).
# Prints every figure as JSON as it comes, then a table (deploy/scale_figures.py summary),
# also kept in out/scale-test/ (figures.jsonl, summary.md).
#
# Environment as deploy/test-compose.sh (ENGINE, LOCAL_IMAGES, SKIP_BUILD, TEST_PORT).
set -euo pipefail
cd "$(dirname "$0")/.."
port=${TEST_PORT:-18000}
project=rebartie-scale
work=$(mktemp -d /tmp/rebartie-scale-test.XXXXXX)
results=${SCALE_TEST_OUT:-out/scale-test}
started=$(date +%s)
say() { printf '[scale %4d s] %s\n' "$(( $(date +%s) - started ))" "$*"; }
fail() { say "FAIL: $*"; exit 1; }

source deploy/stack.sh
stack_engine "$work"
export REBARTIE_HTTP_PORT=$port REBARTIE_HTTP_PORT_B=$((port + 1)) ZENOH_PORT=${ZENOH_PORT:-17447}
export OMP_NUM_THREADS=1 REBARTIE_TORCH_THREADS=1 SEQUENCER_CONCURRENCY=2
files=(-f deploy/compose.yaml)
compose() { "${compose_cmd[@]}" -p "$project" "${files[@]}" --profile cpu "$@"; }
cleanup() {
  status=$?
  if [ $status -ne 0 ]; then
    say "logs of the failed run:"
    compose logs --no-color --tail=30 2>&1 | grep -v '"GET /' | sed 's/^/    /' || true
  fi
  compose down -v --remove-orphans >/dev/null 2>&1 || true
  stack_close
  rm -rf "$work"
  exit $status
}
trap cleanup EXIT
stack_images postgres

mkdir -p "$results"
figures_file=$results/figures.jsonl
printf '{"label": "machine", "cores": %d, "loadavg": "%s"}\n' "$(getconf _NPROCESSORS_ONLN)" \
  "$(cut -d' ' -f1-3 /proc/loadavg)" >"$figures_file"
"$venv/bin/rebartie" generate --layout grid --rows 2 --columns 2 --out "$work/n4" >/dev/null
"$venv/bin/rebartie" generate --layout grid --rows 6 --columns 6 --out "$work/n36" >/dev/null
api=http://127.0.0.1:$port
figures() {  # figures LABEL WHAT [ARGS...]: one figure, printed and kept
  local label=$1
  shift
  "$venv/bin/python" deploy/scale_figures.py "$@" --label "$label" | tee -a "$figures_file" \
    | sed 's/^/    /'
}
up() {  # up SAMPLERS [PERCEPTION]: the stack with SAMPLERS pose samplers (and PERCEPTION
  # perception replicas, default 1), ready: /readyz lists them all
  local perception=${2:-1}
  compose up -d --no-build --scale "pose_sampler=$1" --scale "perception=$perception" \
    >"$work/up.log" 2>&1 || { sed 's/^/    /' "$work/up.log"; fail "compose up"; }
  for _ in $(seq 150); do
    n=$(curl -s "$api/readyz" | "$venv/bin/python" -c "import json,sys
found = json.load(sys.stdin).get('services', {})
print(min(len(found.get('pose_sampler', [])) // $1, len(found.get('perception', [])) // $perception))" \
      2>/dev/null || echo 0)
    [ "$n" -ge 1 ] && return 0
    sleep 2
  done
  fail "$1 pose samplers and $perception perception replicas did not come up"
}
samplers_usage() {  # samplers_usage WHEN:RUN: each pose sampler's CPU, bytes and queries so far
  # shellcheck disable=SC2046
  figures "usage-$1" usage --engine "$ENGINE" $(compose ps -q pose_sampler)
  figures "queries-$1" queries --url "$api"
  figures "perception-queries-$1" queries --url "$api" --service perception
}
cpu() {  # cpu WHEN:RUN: every container's CPU seconds so far (the ids in $containers)
  # shellcheck disable=SC2086
  figures "cpu-$1" cpu --engine "$ENGINE" $containers
}

measure() {  # measure RUN SAMPLERS [PERCEPTION]: the batch and the 36-node job on that stack
  local run=$1
  up "$2" "${3:-1}"
  # warm-up: first use of every model, one job per perception replica (each query goes to
  # the replica sent the fewest so far)
  figures "warm-up:$run" batch --url "$api" --jobs "${3:-1}" "$work/n4/scene.ply" >/dev/null
  samplers_usage "before:$run"
  containers=$(compose ps -q)
  cpu "start:$run"
  figures "batch:$run" batch --url "$api" --jobs 12 "$work/n4/scene.ply" || fail "batch"
  cpu "batch:$run"
  figures "job36:$run" sampling --url "$api" "$work/n36/scene.ply" || fail "36 nodes"
  cpu "job36:$run"
  samplers_usage "after:$run"
}

say "1 pose sampler: 12 identical 4-node jobs, then one 36-node job"
measure 1 1
say "2 pose samplers: the same"
measure 2 2
say "2 pose samplers and 2 perception replicas: the same"
measure 2p2 2 2
up 2 1  # back to 1 perception replica for the kill
say "a pose sampler killed mid-batch (2 samplers)"
victim=$(compose ps -q pose_sampler | sed -n 1p)  # not head: SIGPIPE under pipefail
figures killed-sampler batch --url "$api" --jobs 12 --after 5 \
  --during "$ENGINE kill $victim >/dev/null" "$work/n4/scene.ply" || fail "jobs lost with a sampler"
# the sequencer logs each query it sends elsewhere because its sampler went away mid-query
resent=$(compose logs --no-color sequencer 2>&1 | grep -cE "went away (mid-query|after)" || true)
printf '{"label": "killed-sampler-resent", "queries_resent": %d}\n' "$resent" | tee -a "$figures_file" \
  | sed 's/^/    /'
compose down -v >/dev/null 2>&1

say "two sequencers on PostgreSQL: one killed with jobs in flight"
files=(-f deploy/compose.yaml -f deploy/compose.postgres.yaml)
up 2
sequencer=$(compose ps -q sequencer)
containers=$(compose ps -q)
cpu "start:pg"
figures killed-sequencer batch --url "$api" --poll-url "http://127.0.0.1:$((port + 1))" \
  --jobs 12 --after 5 "$work/n4/scene.ply" \
  --during "$ENGINE kill $sequencer >/dev/null && sleep 2 && $ENGINE start $sequencer >/dev/null" \
  || fail "jobs lost with a sequencer"
cpu "batch:pg"

"$venv/bin/python" - "$figures_file" <<'EOF'
import json, sys
with open(sys.argv[1], "a") as out:
    out.write(json.dumps({"label": "machine-end", "loadavg": " ".join(open("/proc/loadavg").read().split()[:3])}) + "\n")
EOF
"$venv/bin/python" deploy/scale_figures.py summary "$figures_file" | tee "$results/summary.md"
say "PASS (figures in $results/)"
