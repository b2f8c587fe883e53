# The container engine, compose client and images of deploy/test-compose.sh and
# deploy/scale-test.sh; sourced (bash), from the repository root, after `say` and `fail`
# are defined.
#
#   stack_engine WORK   pick the engine (ENGINE=docker|podman; default docker if its daemon
#                       answers, else podman), start podman's API socket in WORK for the
#                       compose client (DOCKER_HOST), set compose_cmd and LOCAL_IMAGES
#   stack_images        build the images (base image, wheelhouse and router image first
#                       with LOCAL_IMAGES=1), or reuse them with SKIP_BUILD=1
#   stack_close         stop what stack_engine started
#
# With podman and no registry (LOCAL_IMAGES=1, the default with podman) the base image is
# made with debootstrap from apt's own Debian mirror (deploy/local/base-image.sh), the
# wheels with the host's pip configuration (deploy/local/wheelhouse.sh), both kept under
# out/ between runs; every image then builds offline. Tags: $REBARTIE_REGISTRY/*:test.

venv=${VENV:-.venv}
export REBARTIE_TAG=test REBARTIE_REGISTRY=localhost/rebartie
podman_service=""

stack_engine() {
  local work=$1
  if [ -z "${ENGINE:-}" ]; then
    if command -v docker >/dev/null && docker info >/dev/null 2>&1; then ENGINE=docker; else ENGINE=podman; fi
  fi
  command -v "$ENGINE" >/dev/null || fail "no container engine ($ENGINE) installed"
  if [ "$ENGINE" = podman ]; then
    local runtime
    runtime=$(podman info --format '{{.Host.OCIRuntime.Name}}')
    [ "$runtime" = runc ] || say "note: podman runs $runtime; crun failed on rlimits here, runc works"
    local socket=$work/podman.sock  # our own API socket, gone with the run
    podman system service --time=0 "unix://$socket" >"$work/podman-service.log" 2>&1 &
    podman_service=$!
    for _ in $(seq 100); do [ -S "$socket" ] && break; sleep 0.1; done
    export DOCKER_HOST="unix://$socket"
  fi
  if docker compose version >/dev/null 2>&1; then
    compose_cmd=(docker compose)
  elif command -v docker-compose >/dev/null; then
    compose_cmd=(docker-compose)
  else
    fail "no compose client (docker compose or docker-compose) installed"
  fi
  LOCAL_IMAGES=${LOCAL_IMAGES:-$([ "$ENGINE" = podman ] && echo 1 || echo 0)}
  build_args=()
  if [ "$LOCAL_IMAGES" = 1 ]; then
    base=localhost/rebartie-base:bookworm
    build_args=(--build-arg "BASE_IMAGE=$base" --build-arg WHEELHOUSE=out/wheelhouse)
    local zenoh_version
    zenoh_version=$("$venv/bin/python" -c "import importlib.metadata as m; print(m.version('eclipse-zenoh'))")
    export ZENOHD_IMAGE=localhost/rebartie/zenohd-local:$zenoh_version
    export ZENOHD_HEALTHCHECK="/opt/rebartie/bin/python /opt/rebartie/router.py --check"
    export POSTGRES_IMAGE=localhost/rebartie/postgres:test
  fi
  say "engine $ENGINE, compose ${compose_cmd[*]}, local images $LOCAL_IMAGES"
}

stack_close() {
  if [ -n "$podman_service" ]; then kill "$podman_service" 2>/dev/null || true; fi
  podman_service=""
}

build_image() {  # build_image IMAGE DOCKERFILE [ARGS...]
  local image=$1 dockerfile=$2
  shift 2
  if [ "${SKIP_BUILD:-0}" = 1 ] && "$ENGINE" image inspect "$image" >/dev/null 2>&1; then
    say "reusing $image"
    return
  fi
  local t0 format=()  # podman's default OCI format drops HEALTHCHECK
  t0=$(date +%s)
  [ "$ENGINE" = podman ] && format=(--format docker)
  "$ENGINE" build -q "${format[@]}" -f "$dockerfile" -t "$image" "${build_args[@]}" "$@" . >/dev/null \
    || fail "building $image"
  say "built $image in $(( $(date +%s) - t0 )) s"
}

stack_images() {  # stack_images [postgres]: the stack's images (and PostgreSQL's)
  if [ "$LOCAL_IMAGES" = 1 ]; then
    local t0
    t0=$(date +%s)
    CONTAINER_ENGINE=$ENGINE deploy/local/base-image.sh "$base" | sed 's/^/    /'
    deploy/local/wheelhouse.sh out/wheelhouse | sed 's/^/    /'
    say "base image and wheelhouse ready in $(( $(date +%s) - t0 )) s"
    build_image "$ZENOHD_IMAGE" deploy/local/zenohd/Dockerfile
    # apt inside this build: its base image's sources are the mirror debootstrap used
    [ "${1:-}" = postgres ] && build_image "$POSTGRES_IMAGE" deploy/postgres/Dockerfile --network host
  fi
  build_image "$REBARTIE_REGISTRY/perception:test" deploy/perception/Dockerfile
  build_image "$REBARTIE_REGISTRY/sequencer:test" deploy/sequencer/Dockerfile
  build_image "$REBARTIE_REGISTRY/pose-sampler:test-cpu" deploy/pose_sampler/Dockerfile --build-arg DEVICE=cpu
  "$ENGINE" images --format '{{.Repository}}:{{.Tag}} {{.Size}}' | grep -E "rebartie/.*:test|zenohd-local" \
    | sed 's/^/    /'
}
