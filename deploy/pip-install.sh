#!/bin/sh
# Installs the given packages into the venv /opt/rebartie, pinned by /src/constraints.txt;
# from /wheelhouse alone when it holds wheels (offline builds), else from the registry.
set -eu
python3 -m venv /opt/rebartie
if ls /wheelhouse/*.whl >/dev/null 2>&1; then
  set -- --no-index --find-links /wheelhouse "$@"
fi
PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
  /opt/rebartie/bin/pip install -q -c /src/constraints.txt "$@"
