#!/usr/bin/env bash
# Installs the system libraries lvrep builds against (Debian packages):
# libhdf5-dev for hdf5-metno, pkg-config to find it. Skips the install when
# they are already there; uses sudo when not root.
set -euo pipefail

if pkg-config --exists hdf5 2>/dev/null || [ -f /usr/include/hdf5/serial/hdf5.h ]; then
    exit 0
fi
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "setup-system: installing libhdf5-dev pkg-config" >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq libhdf5-dev pkg-config >/dev/null
