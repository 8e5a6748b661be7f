#!/bin/sh
# Re-resolve every dependency of pyproject.toml (runtime + dev extra) in a scratch venv and pin
# the result in environment.lock.  torch stays at exactly 2.13.0 (the CPU build).  Every pin must
# install on Python 3.11.0 and later (Debian 12 has 3.11.2), whatever Python resolves it: soupsieve
# 3.0.2 and later need 3.11.5, so it stays below 3; the check after the install names any other such pin.
set -eu
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$PYTHON" -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install --quiet --disable-pip-version-check --upgrade pip
"$tmp/venv/bin/pip" install --quiet --disable-pip-version-check "torch==2.13.0" "soupsieve<3" ".[dev]"
"$tmp/venv/bin/python" - <<'EOF'
import sys
from importlib.metadata import distributions

try:
    from packaging.specifiers import SpecifierSet
except ImportError:
    from pip._vendor.packaging.specifiers import SpecifierSet

bad = [f"{d.metadata['Name']}=={d.version} (Requires-Python {d.metadata['Requires-Python']})"
       for d in distributions()
       if d.metadata["Name"] != "pip" and d.metadata.get("Requires-Python") and not SpecifierSet(d.metadata["Requires-Python"]).contains("3.11.0", prereleases=True)]
if bad:
    sys.exit("lock.sh: these need a later Python than 3.11.0 (Debian 12 has 3.11.2); bound each on the pip install line "
             "of scripts/lock.sh (as soupsieve<3):\n  " + "\n  ".join(bad))
EOF
# pip freeze into a file of its own first: in a pipeline its failure would go unnoticed (sh has no
# pipefail) and leave a lock of comment lines only
"$tmp/venv/bin/pip" freeze --all --exclude-editable --disable-pip-version-check > "$tmp/freeze.txt"
grep -q '^torch==' "$tmp/freeze.txt" || { echo "lock.sh: pip freeze lists no torch; environment.lock left as it was" >&2; exit 1; }
{
  echo "# leafkit environment: every package pinned. Regenerate with 'make lock' (scripts/lock.sh)."
  echo "# torch is pinned to 2.13.0, the CPU build (pip takes it as 2.13.0+cpu where that wheel is offered)."
  grep -v -e "^leafkit" -e "^pip==" "$tmp/freeze.txt" | sed 's/^torch==2.13.0+cpu$/torch==2.13.0/'
} > environment.lock.tmp
mv environment.lock.tmp environment.lock
echo "environment.lock: $(grep -vc '^#' environment.lock) packages"
