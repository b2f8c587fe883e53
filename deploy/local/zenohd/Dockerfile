# A local router image for machines where eclipse/zenoh cannot be pulled: the same Zenoh
# router (eclipse-zenoh's Rust core in router mode, see router.py), same port, same config
# file, same `-c FILE` command line. compose.yaml uses it when ZENOHD_IMAGE names it.
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
ARG WHEELHOUSE=deploy/no-wheelhouse
COPY ${WHEELHOUSE} /wheelhouse/
COPY deploy/pip-install.sh constraints.txt /src/
RUN sh /src/pip-install.sh eclipse-zenoh

FROM ${BASE_IMAGE}
RUN useradd --uid 10001 --create-home --shell /usr/sbin/nologin zenoh
COPY --from=build /opt/rebartie /opt/rebartie
COPY deploy/local/zenohd/router.py /opt/rebartie/router.py
USER zenoh
EXPOSE 7447
ENTRYPOINT ["/opt/rebartie/bin/python", "/opt/rebartie/router.py"]
