#!/usr/bin/env bash
# Regenerates tests/golden/*.json from scripts/golden/paper-defaults.toml (generate.py's
# options pass through: --config PATH, --only observer).
# Run by hand (not by CI): creates a private venv with the pinned versions, then runs
# generate.py. Needs python3.11 (the pins are manylinux wheels for CPython 3.11).
#   scripts/golden/run.sh            venv in scripts/golden/.venv (gitignored)
#   GOLDEN_VENV=/tmp/v scripts/golden/run.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${GOLDEN_VENV:-$here/.venv}"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null || py=python3
"$py" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' \
  || { echo "run.sh: needs CPython 3.11 (set PYTHON=...)" >&2; exit 1; }
if [ ! -x "$venv/bin/python" ]; then
  "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --only-binary=:all: \
  -r "$here/requirements.txt"
exec "$venv/bin/python" "$here/generate.py" "$@"
