#!/usr/bin/env bash
# Fetches the pieces of the vcan test guest into $BENTHIC_VCAN_DIR (default /var/tmp/benthic-vcan):
# Debian's user-mode-linux (a Linux kernel that runs as an ordinary process, with the CAN and
# vcan modules) and a static busybox (insmod/poweroff in the guest). Nothing is installed
# system-wide: packages are downloaded with `apt-get download` and unpacked with dpkg-deb.
# Idempotent; runs `apt-get update` once if the package lists are empty.
set -euo pipefail
dir=${BENTHIC_VCAN_DIR:-/var/tmp/benthic-vcan}
mkdir -p "$dir/debs"
chmod 755 "$dir" "$dir/debs"
cd "$dir/debs"

unpack() { # package destination [tar patterns...]
  local pkg=$1 dest=$2
  shift 2
  [ -d "$dest" ] && return 0
  rm -f "$pkg"_*.deb
  if ! apt-get download -q "$pkg" 2>/dev/null; then
    apt-get update -q >/dev/null
    apt-get download -q "$pkg"
  fi
  rm -rf "$dest.part"
  mkdir -p "$dest.part"
  dpkg-deb --fsys-tarfile "$pkg"_*.deb | tar -x -C "$dest.part" --wildcards "${@:-.}"
  mv "$dest.part" "$dest"
}

unpack busybox-static "$dir/busybox" ./bin/busybox
unpack user-mode-linux "$dir/uml" ./usr/bin/linux.uml \
  './usr/lib/uml/modules/*/kernel/net/can/*' \
  './usr/lib/uml/modules/*/kernel/drivers/net/can/*' \
  './usr/lib/uml/modules/*/kernel/fs/overlayfs/*'
echo "vcan guest ready in $dir"
