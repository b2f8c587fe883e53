# PostgreSQL for the several-sequencers stack where no registry image can be pulled: Debian's
# postgresql on the local base image, set up from POSTGRES_USER/PASSWORD/DB as the official
# image is. Build:  podman build --network host --build-arg BASE_IMAGE=... -f deploy/postgres/Dockerfile .
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends postgresql \
    && rm -rf /var/lib/apt/lists/* && mkdir -p /var/lib/postgresql/data \
    && chown -R postgres /var/lib/postgresql
COPY deploy/postgres/entrypoint.sh /usr/local/bin/rebartie-postgres
USER postgres
VOLUME ["/var/lib/postgresql/data"]
EXPOSE 5432
ENTRYPOINT ["sh", "/usr/local/bin/rebartie-postgres"]
