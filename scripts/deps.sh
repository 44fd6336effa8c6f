#!/usr/bin/env bash
# Installs the Debian packages selfsense builds and tests with (root; idempotent).
#   libcomedi-dev libcomedi0     the Comedi backend (comedilib)
#   qemu-system-x86 busybox-static cpio kmod xz-utils   the PREEMPT_RT VM test
#   rt-tests                     cyclictest, for the latency comparison
#   stress-ng                    loads every core for scripts/test-under-load.sh
#   fonts-dejavu-core            the font of the PNG plots
#   libhdf5-dev                  HDF5 recordings (features hdf5 of selfsense-record/-daemon)
#   pkg-config                   locating comedilib and libhdf5
#   python3-pytest python3-numpy python3-pandas python3-matplotlib python3-h5py
#                                the Python package's tests (python/run-tests.sh)
#   dpkg-dev binutils lintian    building and checking the Debian package (scripts/package.sh)
#   adduser systemd man-db       installing it and checking the installed unit and man pages
#                                (scripts/package-test.sh)
#   tmux                         a real terminal for the test of `selfsense watch`
set -euo pipefail
pkgs=(pkg-config libcomedi-dev libcomedi0 libhdf5-dev qemu-system-x86 busybox-static cpio kmod xz-utils rt-tests stress-ng fonts-dejavu-core
  python3-pytest python3-numpy python3-pandas python3-matplotlib python3-h5py
  dpkg-dev binutils lintian adduser systemd man-db tmux)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${missing[@]}"
fi
