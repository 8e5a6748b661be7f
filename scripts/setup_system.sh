#!/bin/sh
# System packages leafkit needs beyond Python: venv support (Debian ships it apart), open3d loads
# libusb-1.0 at import, and the firmware tests compile the end-effector core with g++.  As root, install what is missing with apt-get;
# otherwise say what to install.
set -e
# ldconfig lives in /sbin, which a non-root user's PATH on Debian does not hold
PATH="$PATH:/usr/sbin:/sbin"
missing=""
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || missing="$missing libusb-1.0-0"
command -v g++ >/dev/null 2>&1 || missing="$missing g++"
PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
"$PY" -c 'import ensurepip, venv' 2>/dev/null || missing="$missing python3-venv"
[ -z "$missing" ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing system packages:$missing"
  DEBIAN_FRONTEND=noninteractive apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
else
  echo "leafkit needs these Debian packages:$missing  (run: sudo apt-get install$missing)" >&2
  case "$missing" in *libusb*|*venv*) exit 1 ;; esac
  echo "(going on without g++: the firmware tests are skipped)" >&2
fi
