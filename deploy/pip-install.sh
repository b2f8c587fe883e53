#!/bin/sh
# Installs Python packages into the venv /opt/rebartie, pinned by /src/constraints.txt:
# from /wheelhouse alone when it holds wheels (offline builds), else from the registry
# pip is configured with (PIP_EXTRA_INDEX_URL adds PyTorch's index for CUDA wheels).
#   pip-install.sh deps DIR[EXTRAS]...   the third-party dependencies of the packages in
#                                        DIR..., read from their pyproject.toml alone (a
#                                        layer that source changes leave cached)
#   pip-install.sh wheels OUT DIR...     the packages themselves as wheels in OUT, no deps
#   pip-install.sh REQUIREMENT...        anything pip takes, with its dependencies
set -eu
[ -x /opt/rebartie/bin/pip ] || python3 -m venv /opt/rebartie
offline=""
if ls /wheelhouse/*.whl >/dev/null 2>&1; then
  offline="--no-index --find-links /wheelhouse"
fi
pip() { PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 /opt/rebartie/bin/pip "$@"; }
case "${1:-}" in
  deps)
    shift
    python3 /src/requirements.py "$@" >/tmp/requirements.txt
    pip install -q $offline -c /src/constraints.txt -r /tmp/requirements.txt
    rm /tmp/requirements.txt ;;
  wheels)
    out=$2
    shift 2
    pip wheel -q --no-deps $offline -c /src/constraints.txt -w "$out" "$@" ;;
  *)
    pip install -q $offline -c /src/constraints.txt "$@" ;;
esac
