# Several sequencers on one PostgreSQL job store, beside deploy/compose.yaml:
#
#   docker compose -f deploy/compose.yaml -f deploy/compose.postgres.yaml --profile cpu up -d
#
# `sequencer` (port REBARTIE_HTTP_PORT, 8000) and `sequencer_b` (REBARTIE_HTTP_PORT_B, 8001)
# share the database, the scans and the recordings; each job is claimed by one of them, and
# a restarted sequencer requeues only the jobs of a sequencer whose connection is gone.
# POSTGRES_IMAGE: where no registry image can be pulled, deploy/scale-test.sh builds one
# from the local Debian base (deploy/postgres/Dockerfile).

x-database: &database
  REBARTIE_DATABASE_URL: postgresql://rebartie:${POSTGRES_PASSWORD:-rebartie}@postgres:5432/rebartie

services:
  postgres:
    image: ${POSTGRES_IMAGE:-postgres:16-bookworm}
    environment:
      POSTGRES_USER: rebartie
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-rebartie}
      POSTGRES_DB: rebartie
    volumes:
      - postgres:/var/lib/postgresql/data
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "rebartie", "-d", "rebartie"]
      interval: 5s
      timeout: 5s
      retries: 10

  sequencer:
    environment:
      <<: *database
    depends_on: [zenohd, postgres]

  sequencer_b:
    image: ${REBARTIE_REGISTRY:-rebartie}/sequencer:${REBARTIE_TAG:-0.1.0}
    environment:
      <<: *database
      REBARTIE_BUS__MODE: client
      REBARTIE_BUS__CONNECT: '["tcp/zenohd:7447"]'
      REBARTIE_BUS__MULTICAST_SCOUTING: "false"
      REBARTIE_HOST: 0.0.0.0
      REBARTIE_PORT: "8000"
      REBARTIE_DATA_DIR: /var/lib/rebartie
      REBARTIE_CONCURRENCY: ${SEQUENCER_CONCURRENCY:-1}
    ports:
      - "${REBARTIE_HTTP_PORT_B:-8001}:8000"
    volumes:
      - jobs:/var/lib/rebartie
      - recordings:/var/lib/rebartie/recordings
    depends_on: [zenohd, postgres]
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "/opt/rebartie/healthcheck.py", "http", "/healthz"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

volumes:
  postgres:
