#!/usr/bin/env bash
# Open3D does not import without the Debian package libusb-1.0-0. Install it when missing and root;
# otherwise say exactly what to run. Idempotent and quick when nothing is missing.
set -euo pipefail
if ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null; then  # no -q: with pipefail, an early exit would SIGPIPE ldconfig
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "setup: installing the Debian package libusb-1.0-0 (Open3D needs it)"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q libusb-1.0-0 >/dev/null \
    || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q libusb-1.0-0 >/dev/null; }
  exit 0
fi
echo "setup: Open3D needs libusb-1.0-0, which is missing; run: sudo apt-get install -y libusb-1.0-0" >&2
exit 1
