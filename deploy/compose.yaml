# The rebartie stack: a Zenoh router and one container per service.
#
#   docker compose -f deploy/compose.yaml --profile cpu up -d     # pose sampler on CPU
#   docker compose -f deploy/compose.yaml --profile gpu up -d     # pose sampler on a GPU
#   docker compose -f deploy/compose.yaml --profile cpu up -d --scale pose_sampler=2
#
# The job API is on http://localhost:${REBARTIE_HTTP_PORT:-8000} (OpenAPI at /docs). Every
# service joins the router as a Zenoh client (multicast scouting off, it does not cross
# container networks); the router's port is published so pose samplers on other machines
# can join (README: "Several machines"). Nothing depends on a profiled service, so any
# profile starts cleanly; the sequencer's /readyz says when the services are on the bus.
#
# Overrides for machines without a registry (deploy/test-compose.sh sets them):
#   BASE_IMAGE   base of every image (default python:3.11-slim)
#   WHEELHOUSE   a folder of wheels, relative to the repository root, for offline pip
#   ZENOHD_IMAGE, ZENOHD_HEALTHCHECK   another router image and its healthcheck command

x-build-args: &build-args
  BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim}
  WHEELHOUSE: ${WHEELHOUSE:-deploy/no-wheelhouse}

x-bus: &bus
  REBARTIE_BUS__MODE: client
  REBARTIE_BUS__CONNECT: '["tcp/zenohd:7447"]'
  REBARTIE_BUS__MULTICAST_SCOUTING: "false"

x-service-health: &service-health
  interval: 30s
  timeout: 15s
  retries: 3
  start_period: 120s

services:
  zenohd:
    image: ${ZENOHD_IMAGE:-eclipse/zenoh:1.10.2}  # the router of eclipse-zenoh==1.10.2
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    volumes:
      - ./zenoh/zenohd.json5:/etc/zenoh/zenohd.json5:ro
    ports:
      - "${ZENOH_PORT:-7447}:7447"
    environment:
      RUST_LOG: ${ZENOH_LOG:-info}
    restart: unless-stopped
    healthcheck:
      test: ["CMD-SHELL", "${ZENOHD_HEALTHCHECK:-wget -q -O /dev/null http://127.0.0.1:8000/@/*/router}"]
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 10s

  perception:
    build:
      context: ..
      dockerfile: deploy/perception/Dockerfile
      args: *build-args
    image: ${REBARTIE_REGISTRY:-rebartie}/perception:${REBARTIE_TAG:-0.1.0}
    environment:
      <<: *bus
      REBARTIE_WORKERS: ${PERCEPTION_WORKERS:-1}
    depends_on: [zenohd]
    restart: unless-stopped
    healthcheck:
      <<: *service-health
      test: ["CMD", "python", "/opt/rebartie/healthcheck.py", "bus", "perception"]

  pose_sampler:
    profiles: [cpu]
    build:
      context: ..
      dockerfile: deploy/pose_sampler/Dockerfile
      args:
        <<: *build-args
        TORCH_INDEX_URL: https://download.pytorch.org/whl/cpu
        DEVICE: cpu
    image: ${REBARTIE_REGISTRY:-rebartie}/pose-sampler:${REBARTIE_TAG:-0.1.0}-cpu
    environment:
      <<: *bus
      REBARTIE_DEVICE: cpu
      OMP_NUM_THREADS:  # torch threads per sampler, from the shell; unset: one per core
      REBARTIE_TORCH_THREADS:  # the same, set by the sampler itself (deploy/scale-test.sh: 1)
    depends_on: [zenohd]
    restart: unless-stopped
    healthcheck:
      <<: *service-health
      test: ["CMD", "python", "/opt/rebartie/healthcheck.py", "bus", "pose_sampler"]

  pose_sampler_gpu:
    profiles: [gpu]
    build:
      context: ..
      dockerfile: deploy/pose_sampler/Dockerfile
      args:
        <<: *build-args
        TORCH_INDEX_URL: https://download.pytorch.org/whl/cu128
        DEVICE: cuda
    image: ${REBARTIE_REGISTRY:-rebartie}/pose-sampler:${REBARTIE_TAG:-0.1.0}-cuda
    environment:
      <<: *bus
      REBARTIE_DEVICE: cuda
    depends_on: [zenohd]
    restart: unless-stopped
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1  # a literal: docker-compose 1.29 refuses an interpolated count
              capabilities: [gpu]
    healthcheck:
      <<: *service-health
      test: ["CMD", "python", "/opt/rebartie/healthcheck.py", "bus", "pose_sampler"]

  sequencer:
    build:
      context: ..
      dockerfile: deploy/sequencer/Dockerfile
      args: *build-args
    image: ${REBARTIE_REGISTRY:-rebartie}/sequencer:${REBARTIE_TAG:-0.1.0}
    environment:
      <<: *bus
      REBARTIE_HOST: 0.0.0.0
      REBARTIE_PORT: "8000"
      REBARTIE_DATA_DIR: /var/lib/rebartie
      REBARTIE_CONCURRENCY: ${SEQUENCER_CONCURRENCY:-1}
    ports:
      - "${REBARTIE_HTTP_PORT:-8000}:8000"
    volumes:
      - jobs:/var/lib/rebartie                   # jobs.sqlite3 and the uploaded scans
      - recordings:/var/lib/rebartie/recordings  # one Rerun .rrd per job
    depends_on: [zenohd]
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "/opt/rebartie/healthcheck.py", "http", "/healthz"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

volumes:
  jobs:
  recordings:
