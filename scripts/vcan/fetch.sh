#!/usr/bin/env bash
# Fetches what the vcan test guest needs into $BENTHIC_VCAN_DIR (default /var/tmp/benthic-vcan):
# Debian's User-Mode-Linux kernel (a Linux kernel that runs as an ordinary process, with the
# SocketCAN stack as modules) and a static busybox (insmod/poweroff in the guest, which boots
# on the host's own root filesystem where there may be no kmod). Nothing is installed:
# `apt-get download` + `dpkg-deb`, unpacking only the files the guest uses (~12 MB on disk of a
# ~42 MB download). Idempotent; runs `apt-get update` once if the package lists are missing.
set -euo pipefail
DIR=${BENTHIC_VCAN_DIR:-/var/tmp/benthic-vcan}
UML=$DIR/uml/usr/bin/linux.uml
BB=$DIR/busybox/bin/busybox

if [ -x "$UML" ] && [ -x "$BB" ]; then
  exit 0
fi
command -v apt-get >/dev/null && command -v dpkg-deb >/dev/null || {
  echo "fetch.sh: needs apt-get and dpkg-deb (a Debian/Ubuntu host)" >&2
  exit 1
}
mkdir -p "$DIR/debs"
cd "$DIR/debs"

download() { # pkg: apt-get download, with one `apt-get update` if the lists do not know it
  local pkg=$1
  ls "$pkg"_*.deb >/dev/null 2>&1 && return 0
  if ! apt-get download -q "$pkg" 2>/dev/null; then
    echo "fetch.sh: $pkg not in the package lists; running apt-get update" >&2
    apt-get update -q >/dev/null
    apt-get download -q "$pkg"
  fi
}

unpack() { # pkg dest pattern...: extract matching paths of pkg's .deb into dest (atomically)
  local pkg=$1 dest=$2
  shift 2
  [ -d "$dest" ] && return 0
  rm -rf "$dest.part"
  mkdir -p "$dest.part"
  dpkg-deb --fsys-tarfile "$pkg"_*.deb | tar -x -C "$dest.part" --wildcards "$@"
  mv "$dest.part" "$dest"
}

download busybox-static
download user-mode-linux
unpack busybox-static "$DIR/busybox" './bin/busybox'
M='./usr/lib/uml/modules/*/kernel'
unpack user-mode-linux "$DIR/uml" ./usr/bin/linux.uml \
  "$M/net/can/can.ko" "$M/net/can/can-raw.ko" "$M/drivers/net/can/dev/can-dev.ko" \
  "$M/drivers/net/can/vcan.ko" "$M/fs/overlayfs/overlay.ko"
[ -x "$UML" ] && [ -x "$BB" ] || { echo "fetch.sh: unpacking failed in $DIR" >&2; exit 1; }
echo "fetch.sh: User-Mode Linux and busybox ready in $DIR" >&2
