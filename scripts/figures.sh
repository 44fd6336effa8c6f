#!/usr/bin/env bash
# Runs every experiment that reproduces a figure of the paper on the simulated plant, writes
# out/<experiment>/{recording.csv,summary.json,*.png} and prints each summary table.
# Usage: scripts/figures.sh [OUT_DIR] [EXPERIMENT.toml ...]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out}
shift || true
cargo build --release --locked -q -p selfsense-cli
bin=${CARGO_TARGET_DIR:-target}/release/selfsense
exps=("$@")
[ ${#exps[@]} -gt 0 ] || exps=(experiments/fig*.toml)
for e in "${exps[@]}"; do
  name=$(basename "$e" .toml)
  "$bin" simulate "$e" --out "$out/$name" --plot
  echo
done
