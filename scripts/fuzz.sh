#!/usr/bin/env bash
# Runs each cargo-fuzz (libFuzzer) target of fuzz/ for SECONDS seconds (default 60).
#
#   scripts/fuzz.sh [SECONDS]            all targets, one after the other
#   FUZZ_TARGETS="proto_request" scripts/fuzz.sh 600
#
# Needs cargo-fuzz (`cargo install cargo-fuzz --locked`) and a C++ compiler (libfuzzer-sys
# builds libFuzzer). cargo-fuzz needs nightly rustc flags (-Zsanitizer=address); on a stable
# toolchain the script sets RUSTC_BOOTSTRAP=1, which lets the stable compiler accept them.
# The first build takes several minutes (every dependency instrumented, release + ASan).
#
# New inputs go to fuzz/corpus/<target>/ (ignored by git, except the committed seed-*
# files). A crash stops the run: its input is copied to fuzz/regressions/<target>/, which the
# normal test suite replays (crates/faults/tests/fuzz_corpus.rs) -- add a test named after the
# crash there once the parser is fixed. Exit code: 0 no crash, 1 a crash, 2 a setup error.
set -euo pipefail

seconds="${1:-60}"
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root/fuzz"
targets="${FUZZ_TARGETS:-proto_request config_actuator record_reader}"

if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz.sh: cargo-fuzz is missing: cargo install cargo-fuzz --locked" >&2
    exit 2
fi
if ! rustc --version | grep -q nightly; then
    export RUSTC_BOOTSTRAP=1
fi
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/fuzz/target}"

cargo fuzz build -O >&2

status=0
for t in $targets; do
    mkdir -p "corpus/$t" "artifacts/$t" "regressions/$t"
    log="$(mktemp)"
    echo "== $t: ${seconds} s" >&2
    set +e
    cargo fuzz run -O "$t" "corpus/$t" -- \
        -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
        >"$log" 2>&1
    rc=$?
    set -e
    runs="$(grep -E '^stat::number_of_executed_units' "$log" | awk '{print $2}' | tail -1)"
    cov="$(grep -E '#[0-9]+.*cov:' "$log" | tail -1 | sed -E 's/.*cov: ([0-9]+).*/\1/')"
    corpus="$(ls "corpus/$t" | wc -l)"
    echo "$t: ${runs:-?} execs in ${seconds} s, coverage ${cov:-?} edges, corpus $corpus files, exit $rc"
    if [ "$rc" -ne 0 ]; then
        status=1
        tail -40 "$log" >&2
        for a in artifacts/"$t"/*; do
            [ -e "$a" ] || continue
            cp "$a" "regressions/$t/"
            echo "$t: crash input saved as fuzz/regressions/$t/$(basename "$a")" >&2
        done
    fi
    rm -f "$log"
done
exit "$status"
