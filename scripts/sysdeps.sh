#!/usr/bin/env bash
# Debian libraries the Python wheels need at run time:
#   open3d -> libusb-1.0-0, libgomp1; pymeshlab, pyrender -> libgl1;
#   pyrender offscreen -> libosmesa6 (OSMesa) or libegl1 + libegl-mesa0 + libgl1-mesa-dri (EGL).
# As root they are installed; otherwise the exact apt-get line is printed and we stop.
set -euo pipefail
pkgs=(libusb-1.0-0 libgomp1 libgl1 libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri)
if ! command -v dpkg-query >/dev/null 2>&1; then
  echo "sysdeps: not a Debian/Ubuntu system; make sure these libraries are installed: ${pkgs[*]}" >&2
  exit 0
fi
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ]; then
  echo "sysdeps: installing ${missing[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "sysdeps: missing system libraries. Run this, then try again:" >&2
  echo "  sudo apt-get install -y ${missing[*]}" >&2
  exit 1
fi
