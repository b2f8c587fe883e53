# rebartie perception: node detection and ordering, serving rebartie/perception/nodes.
# Build from the repository root:  docker build -f deploy/perception/Dockerfile .
# Offline (no registry inside the build): --build-arg WHEELHOUSE=out/wheelhouse
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ARG WHEELHOUSE=deploy/no-wheelhouse
COPY ${WHEELHOUSE} /wheelhouse/
COPY deploy/pip-install.sh deploy/requirements.py constraints.txt /src/
# the dependencies first, from the pyproject files alone: a change to the source keeps
# this layer (the longest step) cached
COPY shared/pyproject.toml /src/shared/
COPY services/perception/pyproject.toml /src/services/perception/
RUN sh /src/pip-install.sh deps /src/shared /src/services/perception
COPY shared /src/shared
COPY services/perception /src/services/perception
RUN sh /src/pip-install.sh wheels /dist /src/shared /src/services/perception

FROM ${BASE_IMAGE}
ARG SYSTEM_PACKAGES="libusb-1.0-0 libgomp1 libegl1 libgl1"
COPY deploy/system-packages.sh /tmp/
RUN sh /tmp/system-packages.sh ${SYSTEM_PACKAGES} && rm /tmp/system-packages.sh \
    && useradd --uid 10001 --create-home --shell /usr/sbin/nologin rebartie
COPY --from=build /opt/rebartie /opt/rebartie
COPY --from=build /dist /tmp/dist
RUN /opt/rebartie/bin/pip install -q --no-deps --no-index --no-cache-dir /tmp/dist/*.whl \
    && rm -rf /tmp/dist
COPY deploy/healthcheck.py /opt/rebartie/healthcheck.py
ENV PATH=/opt/rebartie/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    REBARTIE_BUS__MODE=client \
    REBARTIE_BUS__CONNECT='["tcp/zenohd:7447"]'
USER rebartie
HEALTHCHECK --interval=30s --timeout=15s --start-period=60s --retries=3 \
    CMD ["python", "/opt/rebartie/healthcheck.py", "bus", "perception"]
ENTRYPOINT ["rebartie", "perception"]
