#!/usr/bin/env bash
# The project's test command: formatting, lints, every test of the workspace, the Comedi
# backend against the real comedilib, the Python package against the real daemon
# (python/run-tests.sh), and (in CI, or with SELFSENSE_VM_TEST=1) the Comedi
# backend and the daemon against the real comedi_test kernel driver in a PREEMPT_RT VM, then
# a short soak of the daemon (scripts/soak.sh, 60 s), the 1-hour drift check (simulated time) and
# the Debian package built, installed, checked and purged (scripts/package-test.sh, root).
#
# Needs Debian's libcomedi-dev for the Comedi tests; as root it installs what is missing
# (scripts/deps.sh), otherwise it says what it skips.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ "$(id -u)" = 0 ]; then
  scripts/deps.sh
fi

step() { printf '\n==> %s\n' "$*"; }

step "cargo fmt --check"
cargo fmt --all -- --check
step "cargo clippy (workspace, all targets, -D warnings)"
cargo clippy --workspace --all-targets --locked -- -D warnings
step "cargo test (workspace)"
cargo test --workspace --locked
step "cargo doc (workspace, no broken links: -D warnings)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked --quiet

if pkg-config --exists comedilib 2>/dev/null || [ -e /usr/include/comedilib.h ]; then
  step "Comedi backend against comedilib (feature hardware)"
  cargo clippy -p selfsense-comedi --all-targets --features hardware --locked -- -D warnings
  cargo test -p selfsense-comedi --features hardware --locked
else
  step "SKIPPED: Comedi backend tests (install libcomedi-dev, or run as root)"
fi

if pkg-config --exists hdf5 2>/dev/null || [ -e /usr/include/hdf5/serial/hdf5.h ]; then
  step "HDF5 recordings against libhdf5 (feature hdf5 of selfsense-record and selfsense-daemon)"
  cargo clippy -p selfsense-record -p selfsense-daemon --all-targets --features hdf5 --locked -- -D warnings
  cargo test -p selfsense-record --features hdf5 --locked
  cargo test -p selfsense-daemon --features hdf5 --locked
else
  step "SKIPPED: HDF5 recording tests (install libhdf5-dev, or run as root)"
fi

# After the HDF5 step, target/debug/selfsensed has the feature (when libhdf5 is there), so the
# Python tests read an HDF5 recording of the real daemon too. Skipped without python3 and
# pytest, numpy, pandas, except in CI.
step "Python package against selfsensed on the simulated plant (python/run-tests.sh)"
SELFSENSED="${CARGO_TARGET_DIR:-target}/debug/selfsensed" python/run-tests.sh

if [ "${CI:-}" = true ] || [ "${SELFSENSE_VM_TEST:-0}" = 1 ]; then
  step "PREEMPT_RT VM with the comedi_test driver"
  bash scripts/comedi-vm-test.sh
  # The short soak reuses the VM step's optimised binaries (profile vm, which also run the
  # simulated plant): 60 s at 20 kHz, recording, schedule, 100 flooding clients, the report.
  step "short soak: selfsensed on the simulated plant at 20 kHz for 60 s (scripts/soak.sh)"
  SOAK_SHORT=1 SOAK_BIN="${CARGO_TARGET_DIR:-target}/vm" bash scripts/soak.sh
  # The live scope in headless chromium against the VM step's binaries (profile vm): page,
  # moving traces, screenshot pixels, trigger, CSV, fault banner, and the daemon's CPU and
  # latency with and without the scope (printed, not asserted). About 40 s.
  step "live scope in headless chromium (scripts/scope-test.sh)"
  SCOPE_BIN="${CARGO_TARGET_DIR:-target}/vm" bash scripts/scope-test.sh
  step "charge-amplifier drift: one simulated hour of observation at 40 V, drift within 20 nm"
  cargo build --profile vm --locked -q -p selfsense-faults --example drift
  "${CARGO_TARGET_DIR:-target}/vm/examples/drift" 1 40 20 | tail -2
  # The package reuses the VM step's binaries (profile vm, Comedi backend): about 30 s.
  step "Debian package: build (lintian), install, systemd-analyze verify, --check, purge (scripts/package-test.sh)"
  bash scripts/package-test.sh
  # The README's lab workflow as written (identify with the 10-minute hold, synth --into,
  # simulate --model, replay) on the VM step's binaries: about 3 minutes.
  step "the README's lab workflow, run from the README (scripts/workflow-test.sh)"
  WORKFLOW_BIN="${CARGO_TARGET_DIR:-target}/vm" bash scripts/workflow-test.sh
  # Each fuzz target for a bounded time besides the corpus replay of the test suite (about
  # 3 min to build instrumented, 60 s a target); a crash fails CI, its input printed and
  # copied to fuzz/regressions/<target>/.
  step "fuzzing: each cargo-fuzz target for ${FUZZ_SECONDS:-60} s (scripts/fuzz.sh)"
  if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked --quiet
  fi
  bash scripts/fuzz.sh "${FUZZ_SECONDS:-60}"
else
  step "SKIPPED: PREEMPT_RT VM test (runs in CI; locally: sudo SELFSENSE_VM_TEST=1 scripts/test.sh)"
fi
step "all tests passed"
