# rebartie sequencer: the HTTP job API (port 8000); runs each job over the Zenoh bus.
# Build from the repository root:  docker build -f deploy/sequencer/Dockerfile .
# Offline (no registry inside the build): --build-arg WHEELHOUSE=out/wheelhouse
# Data (job store jobs.sqlite3, scans/, recordings/) lives in the volume /var/lib/rebartie;
# REBARTIE_DATABASE_URL=postgresql://... moves the job store to PostgreSQL.
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ARG WHEELHOUSE=deploy/no-wheelhouse
COPY ${WHEELHOUSE} /wheelhouse/
COPY deploy/pip-install.sh deploy/requirements.py constraints.txt /src/
# the dependencies first, from the pyproject files alone: a change to the source keeps
# this layer (the longest step) cached
COPY shared/pyproject.toml /src/shared/
COPY services/sequencer/pyproject.toml /src/services/sequencer/
RUN sh /src/pip-install.sh deps /src/shared "/src/services/sequencer[postgres]"
COPY shared /src/shared
COPY services/sequencer /src/services/sequencer
RUN sh /src/pip-install.sh wheels /dist /src/shared /src/services/sequencer

FROM ${BASE_IMAGE}
ARG SYSTEM_PACKAGES="libusb-1.0-0 libgomp1 libegl1 libgl1"
COPY deploy/system-packages.sh /tmp/
RUN sh /tmp/system-packages.sh ${SYSTEM_PACKAGES} && rm /tmp/system-packages.sh \
    && useradd --uid 10001 --create-home --shell /usr/sbin/nologin rebartie \
    && mkdir -p /var/lib/rebartie/recordings && chown -R rebartie /var/lib/rebartie
COPY --from=build /opt/rebartie /opt/rebartie
COPY --from=build /dist /tmp/dist
RUN /opt/rebartie/bin/pip install -q --no-deps --no-index --no-cache-dir /tmp/dist/*.whl \
    && rm -rf /tmp/dist
COPY deploy/healthcheck.py /opt/rebartie/healthcheck.py
ENV PATH=/opt/rebartie/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    REBARTIE_HOST=0.0.0.0 \
    REBARTIE_PORT=8000 \
    REBARTIE_DATA_DIR=/var/lib/rebartie \
    REBARTIE_BUS__MODE=client \
    REBARTIE_BUS__CONNECT='["tcp/zenohd:7447"]'
USER rebartie
VOLUME ["/var/lib/rebartie"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=10s --start-period=30s --retries=3 \
    CMD ["python", "/opt/rebartie/healthcheck.py", "http", "/healthz"]
ENTRYPOINT ["rebartie", "sequencer"]
