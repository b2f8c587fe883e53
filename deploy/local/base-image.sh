#!/usr/bin/env bash
# Makes a local Debian base image without a registry (debootstrap, then `podman import`):
# Python 3.11 and the system libraries the services need (open3d: libusb, libgomp, EGL,
# GL), for `--build-arg BASE_IMAGE=...`.
#
# Usage: deploy/local/base-image.sh [IMAGE]   (default localhost/rebartie-base:bookworm)
#
# The packages come from the Debian mirror this machine's apt uses (`apt-get indextargets`),
# or DEBIAN_MIRROR. The root file system is kept as a tarball in CACHE_DIR (default
# out/images), so a wiped image store re-imports it in seconds instead of running
# debootstrap again; it is remade when the package list changes.
set -euo pipefail
cd "$(dirname "$0")/../.."
image=${1:-localhost/rebartie-base:bookworm}
engine=${CONTAINER_ENGINE:-podman}
suite=bookworm
packages=python3,python3-venv,ca-certificates,libusb-1.0-0,libgomp1,libegl1,libgl1
cache=${CACHE_DIR:-out/images}
tarball="$cache/$(basename "${image%%:*}")-$suite.tar"
key="$suite:$packages"  # the image's label: remade when it changes

if "$engine" image exists "$image" 2>/dev/null \
  && [ "$("$engine" image inspect --format '{{index .Labels "rebartie.base"}}' "$image" 2>/dev/null)" = "$key" ]; then
  echo "base image $image already there"
  exit 0
fi
if [ ! -f "$tarball" ] || [ "$(cat "$tarball.key" 2>/dev/null)" != "$key" ]; then
  mirror=${DEBIAN_MIRROR:-$(apt-get indextargets --format '$(SITE) $(ORIGIN) $(CODENAME)' \
    'Created-By: Packages' 2>/dev/null | awk -v s="$suite" '$2 == "Debian" && $3 == s {print $1; exit}')}
  [ -n "$mirror" ] || { echo "no Debian $suite mirror in apt's sources: set DEBIAN_MIRROR" >&2; exit 1; }
  rootfs=$(mktemp -d /tmp/rebartie-rootfs.XXXXXX)
  trap 'rm -rf "$rootfs"' EXIT
  echo "debootstrap $suite from $mirror (apt's sources, or DEBIAN_MIRROR)"
  started=$(date +%s)
  debootstrap --variant=minbase --include="$packages" "$suite" "$rootfs" "$mirror" >/dev/null
  rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
  mkdir -p "$cache"
  tar -C "$rootfs" -c . >"$tarball.part"
  mv "$tarball.part" "$tarball"
  echo "$key" >"$tarball.key"
  echo "root file system $tarball: $(du -sh "$tarball" | cut -f1), $(( $(date +%s) - started )) s"
fi
"$engine" import -q --change "LABEL rebartie.base=$key" --change 'CMD ["/bin/bash"]' \
  "$tarball" "$image" >/dev/null
echo "base image $image imported from $tarball"
