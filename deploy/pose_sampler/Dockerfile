# rebartie pose sampler: Diffusion-EDF tying-gun poses, serving rebartie/pose_sampler/sample.
# Build from the repository root:
#   CPU:  docker build -f deploy/pose_sampler/Dockerfile .
#   CUDA: docker build -f deploy/pose_sampler/Dockerfile \
#           --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 \
#           --build-arg DEVICE=cuda .
#         (torch's CUDA wheels bring the CUDA runtime; the host gives the driver through
#         the NVIDIA container toolkit, so the base image stays plain Python)
# Offline (no registry inside the build): --build-arg WHEELHOUSE=out/wheelhouse
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ARG WHEELHOUSE=deploy/no-wheelhouse
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
COPY ${WHEELHOUSE} /wheelhouse/
COPY deploy/pip-install.sh deploy/requirements.py constraints.txt /src/
# the dependencies first, from the pyproject files alone: a change to the source keeps
# this layer (the longest step) cached
COPY shared/pyproject.toml /src/shared/
COPY services/pose_sampler/pyproject.toml /src/services/pose_sampler/
RUN PIP_EXTRA_INDEX_URL="${TORCH_INDEX_URL}" \
    sh /src/pip-install.sh deps /src/shared /src/services/pose_sampler
COPY shared /src/shared
COPY services/pose_sampler /src/services/pose_sampler
RUN sh /src/pip-install.sh wheels /dist /src/shared /src/services/pose_sampler

FROM ${BASE_IMAGE}
ARG SYSTEM_PACKAGES="libusb-1.0-0 libgomp1 libegl1 libgl1"
ARG DEVICE=cpu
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
    REBARTIE_DEVICE=${DEVICE} \
    REBARTIE_BUS__MODE=client \
    REBARTIE_BUS__CONNECT='["tcp/zenohd:7447"]'
USER rebartie
HEALTHCHECK --interval=30s --timeout=15s --start-period=120s --retries=3 \
    CMD ["python", "/opt/rebartie/healthcheck.py", "bus", "pose_sampler"]
ENTRYPOINT ["rebartie", "pose-sampler"]
