#!/usr/bin/env bash
# The daemon's tests on a loaded machine (issue 13, defect 9): `stress-ng --cpu N` keeps
# every core busy (N = the number of cores, 2 on the CI machine) while
# `cargo test -p selfsense-daemon` runs, RUNS times in a row (default 5); the first failure
# stops it. The tests must not fail on overruns they do not test: their daemons run with
# overrun_limit = 0 and stall_limit_ms = 0 unless the test is about those.
#
#   scripts/test-under-load.sh [RUNS] [extra cargo test args...]
#
# Needs stress-ng (scripts/deps.sh installs it). Builds first, without the load.
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-5}"
shift || true
command -v stress-ng >/dev/null || {
    echo "test-under-load.sh: stress-ng is missing (scripts/deps.sh installs it)" >&2
    exit 2
}
cores="$(nproc)"
cargo build --quiet -p selfsense-cli --bin selfsense
cargo test --quiet -p selfsense-daemon --no-run
stress_pid=""
stop_stress() {
    if [ -n "$stress_pid" ]; then
        kill "$stress_pid" 2>/dev/null || true
        wait "$stress_pid" 2>/dev/null || true
        stress_pid=""
    fi
}
trap stop_stress EXIT
for i in $(seq 1 "$runs"); do
    stress-ng --cpu "$cores" --quiet &
    stress_pid=$!
    echo "== run $i of $runs: cargo test -p selfsense-daemon under stress-ng --cpu $cores"
    start=$(date +%s)
    if ! cargo test --quiet -p selfsense-daemon "$@"; then
        echo "test-under-load.sh: run $i of $runs FAILED under load" >&2
        exit 1
    fi
    stop_stress
    echo "== run $i passed in $(( $(date +%s) - start )) s"
done
echo "test-under-load.sh: $runs of $runs runs passed under stress-ng --cpu $cores"
