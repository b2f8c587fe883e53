#!/usr/bin/env bash
# Scale-out figures of the compose stack (make scale-test; not in CI): with the images of
# `make compose-test` (built here first if absent), bring the stack up with 1 and then 2 CPU
# pose samplers (1 torch thread each) and measure the throughput of 12 identical 4-node
# jobs and the sampling time of one 36-node job; with 2, kill a sampler mid-batch (every
# job must succeed); then with two sequencers on PostgreSQL (deploy/compose.postgres.yaml)
# kill one with jobs in flight (every job must succeed, once); print each sampler's CPU.
#
# Environment as deploy/test-compose.sh (ENGINE, LOCAL_IMAGES, SKIP_BUILD, TEST_PORT).
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${VENV:-.venv}
port=${TEST_PORT:-18000}
project=rebartie-scale
work=$(mktemp -d /tmp/rebartie-scale-test.XXXXXX)
say() { printf '[scale] %s\n' "$*"; }
fail() { say "FAIL: $*"; exit 1; }

say "images: deploy/test-compose.sh builds or reuses them and checks the stack once"
SKIP_BUILD=${SKIP_BUILD:-1} bash deploy/test-compose.sh >"$work/compose-test.log" 2>&1 \
  || { tail -40 "$work/compose-test.log"; fail "deploy/test-compose.sh"; }
engine=$(sed -n 's/.*engine \([a-z]*\), compose.*/\1/p' "$work/compose-test.log" | head -1)
if [ "$engine" = podman ]; then
  socket=$work/podman.sock
  podman system service --time=0 "unix://$socket" >/dev/null 2>&1 &
  podman_service=$!
  for _ in $(seq 100); do [ -S "$socket" ] && break; sleep 0.1; done
  export DOCKER_HOST="unix://$socket"
  base=localhost/rebartie-base:bookworm
  export ZENOHD_IMAGE=localhost/rebartie/zenohd-local:$("$venv/bin/python" -c \
    "import importlib.metadata as m; print(m.version('eclipse-zenoh'))")
  export ZENOHD_HEALTHCHECK="/opt/rebartie/bin/python /opt/rebartie/router.py --check"
  export POSTGRES_IMAGE=localhost/rebartie/postgres:test
  podman image inspect "$POSTGRES_IMAGE" >/dev/null 2>&1 || podman build -q --network host \
    --format docker --build-arg "BASE_IMAGE=$base" -f deploy/postgres/Dockerfile \
    -t "$POSTGRES_IMAGE" . >/dev/null
fi
if docker compose version >/dev/null 2>&1; then compose_cmd=(docker compose); else compose_cmd=(docker-compose); fi
export REBARTIE_HTTP_PORT=$port REBARTIE_HTTP_PORT_B=$((port + 1)) ZENOH_PORT=${ZENOH_PORT:-17447}
export REBARTIE_TAG=test REBARTIE_REGISTRY=localhost/rebartie OMP_NUM_THREADS=1 SEQUENCER_CONCURRENCY=2
files=(-f deploy/compose.yaml)
compose() { "${compose_cmd[@]}" -p "$project" "${files[@]}" --profile cpu "$@"; }
cleanup() {
  compose down -v --remove-orphans >/dev/null 2>&1 || true
  [ -n "${podman_service:-}" ] && kill "$podman_service" 2>/dev/null
  rm -rf "$work"
}
trap cleanup EXIT

"$venv/bin/rebartie" generate --layout grid --rows 2 --columns 2 --out "$work/n4" >/dev/null
"$venv/bin/rebartie" generate --layout grid --rows 6 --columns 6 --out "$work/n36" >/dev/null
figures() { "$venv/bin/python" deploy/scale_figures.py "$@" | sed 's/^/    /'; }
up() {  # up SAMPLERS: the stack with SAMPLERS pose samplers, ready
  compose up -d --no-build --scale "pose_sampler=$1" >/dev/null 2>&1
  for _ in $(seq 150); do
    n=$(curl -s "http://127.0.0.1:$port/readyz" | "$venv/bin/python" -c \
      "import json,sys; print(len(json.load(sys.stdin).get('services',{}).get('pose_sampler',[])))" 2>/dev/null || echo 0)
    [ "$n" -ge "$1" ] && return 0
    sleep 2
  done
  fail "$1 pose samplers did not come up"
}
cpu() {  # each pose sampler's CPU seconds
  for container in $(compose ps -q pose_sampler); do
    "$engine" exec "$container" cat /proc/1/stat \
      | awk -v t="$(getconf CLK_TCK)" -v c="${container:0:12}" '{print "    sampler " c ": " ($14 + $15) / t " s CPU"}'
  done
}

for samplers in 1 2; do
  say "$samplers pose sampler(s): 12 identical 4-node jobs, then one 36-node job"
  up "$samplers"
  figures sampling --url "http://127.0.0.1:$port" "$work/n4/scene.ply" >/dev/null  # warm-up
  figures batch --url "http://127.0.0.1:$port" --jobs 12 "$work/n4/scene.ply" || fail "batch"
  figures sampling --url "http://127.0.0.1:$port" "$work/n36/scene.ply" || fail "36 nodes"
  cpu
done
say "a pose sampler killed mid-batch (2 samplers)"
victim=$(compose ps -q pose_sampler | head -1)
figures batch --url "http://127.0.0.1:$port" --jobs 12 --after 5 \
  --during "$engine kill $victim" "$work/n4/scene.ply" || fail "jobs lost with a sampler"
compose down -v >/dev/null 2>&1

say "two sequencers on PostgreSQL: one killed with jobs in flight"
files=(-f deploy/compose.yaml -f deploy/compose.postgres.yaml)
up 2
sequencer=$(compose ps -q sequencer)
figures batch --url "http://127.0.0.1:$port" --poll-url "http://127.0.0.1:$((port + 1))" \
  --jobs 12 --after 5 --during "$engine kill $sequencer && sleep 2 && $engine start $sequencer" \
  "$work/n4/scene.ply" || fail "jobs lost with a sequencer"
cpu
say "PASS"
