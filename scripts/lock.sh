#!/bin/sh
# Re-resolve every dependency of pyproject.toml (runtime + dev extra) in a scratch venv and pin
# the result in environment.lock.  torch stays at exactly 2.13.0 (the CPU build).
set -eu
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$PYTHON" -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install --quiet --disable-pip-version-check --upgrade pip
"$tmp/venv/bin/pip" install --quiet --disable-pip-version-check "torch==2.13.0" ".[dev]"
{
  echo "# leafkit environment: every package pinned. Regenerate with 'make lock' (scripts/lock.sh)."
  echo "# torch is pinned to 2.13.0, the CPU build (pip takes it as 2.13.0+cpu where that wheel is offered)."
  "$tmp/venv/bin/pip" freeze --all --exclude-editable --disable-pip-version-check | grep -v -e "^leafkit" -e "^pip==" | sed 's/^torch==2.13.0+cpu$/torch==2.13.0/'
} > environment.lock.tmp
mv environment.lock.tmp environment.lock
echo "environment.lock: $(grep -vc '^#' environment.lock) packages"
