#!/usr/bin/env bash
# The README's lab workflow ("From a new actuator to a working loop"), run as written: the
# shell block of that section is extracted from README.md and executed line by line in a
# scratch directory (with experiments/ and config/ linked in), so that a README that no
# longer works fails here. The block's `cargo build` and `export PATH` lines are replaced by
# the binaries in WORKFLOW_BIN (CI: the VM step's target/vm; default: builds the release
# ones). Then the identified model must load, differ from the shipped one where identify
# writes, and the closed loop on it must have run.
#   scripts/workflow-test.sh            (about 3 minutes; 2 GB of scratch for the 10-minute hold)
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
if [ -z "${WORKFLOW_BIN:-}" ]; then
  cargo build --release --locked -q -p selfsense-cli -p selfsense-daemon
  WORKFLOW_BIN=${CARGO_TARGET_DIR:-target}/release
fi
bin=$(cd "$WORKFLOW_BIN" && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
ln -s "$repo/experiments" "$repo/config" "$tmp/"
# The first ```sh block after the section's heading, continuation lines joined.
awk '/^## From a new actuator to a working loop/ { s = 1 }
     s && /^```sh/ { b = 1; next }
     b && /^```/ { exit }
     b { print }' README.md >"$tmp/workflow.sh"
if ! grep -q "selfsense identify" "$tmp/workflow.sh"; then
  echo "workflow-test: no workflow block found in README.md" >&2
  exit 1
fi
sed -i -e '/^cargo build/d' -e '/^export PATH/d' "$tmp/workflow.sh"
echo "workflow-test: running the README's workflow ($(grep -c . "$tmp/workflow.sh") lines) in $tmp"
(cd "$tmp" && PATH="$bin:$PATH" bash -euo pipefail workflow.sh >"$tmp/workflow.log" 2>&1) || {
  echo "workflow-test: the README's workflow failed:" >&2
  tail -40 "$tmp/workflow.log" >&2
  exit 1
}
# The identified model loads as a channel of a daemon config, and identify changed it.
printf '[daemon]\nsocket = "%s/s.sock"\n[backend]\nkind = "sim"\n[[channel]]\nmodel = "%s/my-actuator.toml"\n' \
  "$tmp" "$tmp" >"$tmp/d.toml"
"$bin/selfsensed" --config "$tmp/d.toml" --check >"$tmp/check.log" 2>&1 || {
  echo "workflow-test: the identified model does not load:" >&2
  cat "$tmp/check.log" >&2
  exit 1
}
if cmp -s "$tmp/my-actuator.toml" config/paper-actuator.toml; then
  echo "workflow-test: identify and synth left my-actuator.toml as the shipped model" >&2
  exit 1
fi
for f in out/fig13/summary.json out/replay; do
  [ -e "$tmp/$f" ] || { echo "workflow-test: $f missing after the workflow" >&2; exit 1; }
done
echo "workflow-test: OK (identify, synth --into, simulate --model and replay on the identified model)"
