#!/usr/bin/env bash
# Scale-out figures of the compose stack (make scale-test; not in CI): build the images
# (deploy/stack.sh: layers cached, SKIP_BUILD=1 reuses them), bring the stack up with 1 and
# then 2 CPU pose samplers (1 torch thread each, the sequencer running 2 jobs at once) and
# measure the throughput of 12 identical 4-node jobs and the sampling time of one 36-node
# job, with each replica's CPU seconds, bytes received and share of the queries (the
# sequencer's GET /bus); with 2, kill a sampler mid-batch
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
up() {  # up SAMPLERS: the stack with SAMPLERS pose samplers, ready
  compose up -d --no-build --scale "pose_sampler=$1" >"$work/up.log" 2>&1 \
    || { sed 's/^/    /' "$work/up.log"; fail "compose up"; }
  for _ in $(seq 150); do
    n=$(curl -s "$api/readyz" | "$venv/bin/python" -c \
      "import json,sys; print(len(json.load(sys.stdin).get('services',{}).get('pose_sampler',[])))" 2>/dev/null || echo 0)
    [ "$n" -ge "$1" ] && return 0
    sleep 2
  done
  fail "$1 pose samplers did not come up"
}
samplers_usage() {  # samplers_usage WHEN:N: each pose sampler's CPU, bytes and queries so far
  # shellcheck disable=SC2046
  figures "usage-$1" usage --engine "$ENGINE" $(compose ps -q pose_sampler)
  figures "queries-$1" queries --url "$api"
}

for samplers in 1 2; do
  say "$samplers pose sampler(s): 12 identical 4-node jobs, then one 36-node job"
  up "$samplers"
  "$venv/bin/python" deploy/scale_figures.py sampling --url "$api" "$work/n4/scene.ply" >/dev/null  # warm-up
  samplers_usage "before:$samplers"
  figures "batch:$samplers" batch --url "$api" --jobs 12 "$work/n4/scene.ply" || fail "batch"
  figures "job36:$samplers" sampling --url "$api" "$work/n36/scene.ply" || fail "36 nodes"
  samplers_usage "after:$samplers"
done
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
figures killed-sequencer batch --url "$api" --poll-url "http://127.0.0.1:$((port + 1))" \
  --jobs 12 --after 5 "$work/n4/scene.ply" \
  --during "$ENGINE kill $sequencer >/dev/null && sleep 2 && $ENGINE start $sequencer >/dev/null" \
  || fail "jobs lost with a sequencer"

"$venv/bin/python" - "$figures_file" <<'EOF'
import json, sys
with open(sys.argv[1], "a") as out:
    out.write(json.dumps({"label": "machine-end", "loadavg": " ".join(open("/proc/loadavg").read().split()[:3])}) + "\n")
EOF
"$venv/bin/python" deploy/scale_figures.py summary "$figures_file" | tee "$results/summary.md"
say "PASS (figures in $results/)"
