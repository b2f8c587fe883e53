#!/usr/bin/env bash
# Makes a local Debian base image without a registry (debootstrap, then `podman import`):
# Python 3.11 and the system libraries the services need (open3d: libusb, libgomp, EGL,
# GL), for `--build-arg BASE_IMAGE=...`.
# Usage: deploy/local/base-image.sh [IMAGE]   (default localhost/rebartie-base:bookworm)
set -euo pipefail
image=${1:-localhost/rebartie-base:bookworm}
engine=${CONTAINER_ENGINE:-podman}
if "$engine" image exists "$image" 2>/dev/null; then
  echo "base image $image already there"
  exit 0
fi
mirror=${DEBIAN_MIRROR:-$(cat /etc/apt/sources.list.d/*.sources /etc/apt/sources.list 2>/dev/null \
  | grep -oE 'https?://[^ ]+/debian/?$' | head -1 || true)}
mirror=${mirror:-http://deb.debian.org/debian}
rootfs=$(mktemp -d /tmp/rebartie-rootfs.XXXXXX)
trap 'rm -rf "$rootfs"' EXIT
echo "debootstrap bookworm from $mirror into $rootfs"
debootstrap --variant=minbase \
  --include=python3,python3-venv,ca-certificates,libusb-1.0-0,libgomp1,libegl1,libgl1 \
  bookworm "$rootfs" "$mirror" >/dev/null
rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
tar -C "$rootfs" -c . | "$engine" import -q - "$image" >/dev/null
echo "base image $image made"
