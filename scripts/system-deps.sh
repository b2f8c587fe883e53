#!/usr/bin/env bash
# Installs (or checks for) the system packages the project needs: open3d's wheel links
# libusb-1.0.so.0, libgomp.so.1, libEGL.so.1 and libGL.so.1 (a container image without them
# fails on `import open3d`); the PostgreSQL job store's tests start a real server; the
# operator console's browser test drives Debian's chromium.
set -euo pipefail
missing=()
for pkg in libusb-1.0-0 libgomp1 libegl1 libgl1 postgresql chromium; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
  echo "installing system packages: ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
else
  echo "missing system packages: ${missing[*]} (install them, e.g. sudo apt-get install ${missing[*]})" >&2
  exit 1
fi
