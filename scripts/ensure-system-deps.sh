#!/usr/bin/env bash
# Installs the system packages this project needs when this machine lacks them:
#   libusb-1.0  open3d's shared library needs it
#   chromium    the viewer test and scripts/viewer-screenshots.py open rerun's web viewer in
#               headless Chromium (what a user sees, not our own decoding)
set -euo pipefail
missing=()
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
  missing+=(libusb-1.0-0)
fi
if ! command -v chromium >/dev/null 2>&1; then
  missing+=(chromium)
fi
if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi
echo "installing ${missing[*]} (libusb: open3d; chromium: the web-viewer test)" >&2
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
else
  echo "error: ${missing[*]} missing and apt-get is not available; install them with" \
       "your system's package manager" >&2
  exit 1
fi
