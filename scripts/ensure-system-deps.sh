#!/usr/bin/env bash
# Installs the system library open3d needs (libusb-1.0) when this machine lacks it.
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  exit 0
fi
echo "installing libusb-1.0-0 (needed by open3d)" >&2
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
else
  echo "error: libusb-1.0 is missing and apt-get is not available; install libusb-1.0 with" \
       "your system's package manager" >&2
  exit 1
fi
