#!/usr/bin/env bash
# The Python package's tests (python/tests) against the real selfsensed on the simulated plant.
#   SELFSENSED  the daemon (default ${CARGO_TARGET_DIR:-target}/debug/selfsensed, which
#               `cargo test --workspace` leaves built)
#   PYTHON      the interpreter (default the first of python3, /usr/bin/python3 that has
#               pytest, numpy and pandas)
# Extra arguments go to pytest. Without such a python3: skipped with a message, except in CI
# (CI=true), where it is an error (scripts/deps.sh installs Debian's packages).
set -euo pipefail
cd "$(dirname "$0")/.."

python=""
for p in ${PYTHON:-} python3 /usr/bin/python3; do
  if command -v "$p" >/dev/null 2>&1 && "$p" -c 'import pytest, numpy, pandas' 2>/dev/null; then
    python=$p
    break
  fi
done
if [ -z "$python" ]; then
  msg="no python3 with pytest, numpy and pandas (Debian: apt-get install python3-pytest python3-numpy python3-pandas python3-matplotlib python3-h5py)"
  if [ "${CI:-}" = true ]; then
    echo "ERROR: Python tests: $msg" >&2
    exit 1
  fi
  echo "SKIPPED: Python tests: $msg"
  exit 0
fi

SELFSENSED="${SELFSENSED:-${CARGO_TARGET_DIR:-target}/debug/selfsensed}"
if [ ! -x "$SELFSENSED" ]; then
  echo "ERROR: $SELFSENSED is missing: cargo build -p selfsense-daemon, or set SELFSENSED" >&2
  exit 1
fi
SELFSENSED="$(realpath "$SELFSENSED")"
export SELFSENSED
exec "$python" -m pytest python/tests -q -rs "$@"
