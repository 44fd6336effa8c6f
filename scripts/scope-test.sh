#!/usr/bin/env bash
# The live scope in a real headless browser (Debian's chromium), against the real daemon on
# the simulated plant (two channels, config/selfsensed-gripper.toml):
#   1. the daemon alone for MEASURE_SECONDS: its CPU and the loop's latency (the baseline);
#   2. `selfsense scope` and chromium on its page: the same numbers with one scope open, then
#      the page loads, buckets arrive, a step series through the CLI moves the traces, a
#      screenshot shows each trace colour, the CSV export has the window, an injected ADC
#      fault shows the banner (scripts/scope-browser.py drives chromium over the DevTools
#      pipe, Python standard library only).
#
#   scripts/scope-test.sh [OUT_DIR]      (default: a temporary directory; screenshots, the
#                                         page's and the daemon's numbers are kept there)
# SCOPE_BIN=DIR uses the binaries in DIR (CI: the VM step's target/vm) instead of building
# the debug ones; MEASURE_SECONDS (default 10). Needs chromium and curl (apt-get install
# chromium curl; .ci/run does); without them the test is skipped, except in CI where it fails.
set -euo pipefail
cd "$(dirname "$0")/.."
for tool in "${CHROMIUM:-chromium}" curl python3; do
	if ! command -v "$tool" >/dev/null 2>&1; then
		if [ "${CI:-}" = true ]; then echo "scope-test: $tool is missing (apt-get install chromium curl)"; exit 1; fi
		echo "scope-test: SKIPPED (no $tool: apt-get install chromium curl)"
		exit 0
	fi
done
if [ -z "${SCOPE_BIN:-}" ]; then
	cargo build --locked -q -p selfsense-daemon -p selfsense-cli
	SCOPE_BIN=${CARGO_TARGET_DIR:-target}/debug
fi
bin=$(cd "$SCOPE_BIN" && pwd)
tmp=$(mktemp -d)
OUT=${1:-$tmp/out}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
secs=${MEASURE_SECONDS:-10}
dpid= spid=
cleanup() {
	[ -n "$spid" ] && kill "$spid" 2>/dev/null && wait "$spid" 2>/dev/null || true
	if [ -n "$dpid" ] && kill -0 "$dpid" 2>/dev/null; then kill -TERM "$dpid"; wait "$dpid" || true; fi
	rm -rf "$tmp"
}
trap cleanup EXIT
sock=$tmp/selfsensed.sock
# The gripper config, except that a loaded machine's overruns and stalls do not fault the loop
# (this test is about the scope; the fault it checks is the one it injects).
sed -e 's/^overrun_limit = .*/overrun_limit = 0/' -e "s|^model = \"paper-actuator.toml\"|model = \"$PWD/config/paper-actuator.toml\"|" \
	-e 's/^\[daemon\]/[daemon]\nstall_limit_ms = 0.0/' config/selfsensed-gripper.toml >"$tmp/gripper.toml"
"$bin/selfsensed" --config "$tmp/gripper.toml" --socket "$sock" --recording-dir "$tmp" \
	--allow-non-rt 2>"$OUT/selfsensed.log" &
dpid=$!
for _ in $(seq 200); do
	"$bin/selfsense" status --socket "$sock" >/dev/null 2>&1 && break
	kill -0 "$dpid" 2>/dev/null || { cat "$OUT/selfsensed.log"; exit 1; }
	sleep 0.05
done
"$bin/selfsense" status --socket "$sock" >/dev/null
# The same activity in both measurements: observe, a 10 V step (the 581 Hz ringing), held.
"$bin/selfsense" ref 10V --socket "$sock" >/dev/null
sleep 1
python3 scripts/scope-measure.py "$dpid" "$bin/selfsense" "$sock" "$secs" "without a scope" "$OUT/without-scope.json"

"$bin/selfsense" scope --socket "$sock" --listen 127.0.0.1:0 >"$OUT/scope.log" 2>&1 &
spid=$!
url=
for _ in $(seq 100); do
	url=$(sed -n 's/^selfsense scope: \(http[^ ]*\).*/\1/p' "$OUT/scope.log")
	[ -n "$url" ] && break
	kill -0 "$spid" 2>/dev/null || { cat "$OUT/scope.log"; exit 1; }
	sleep 0.05
done
[ -n "$url" ] || { echo "scope-test: selfsense scope printed no URL"; cat "$OUT/scope.log"; exit 1; }
# Bad requests get their error, not a crash (read-only scope: controls refused).
code=$(curl -s -o "$OUT/control.json" -w '%{http_code}' -X POST -H 'Content-Type: application/json' \
	-d '{"action":"mode","value":"off"}' "${url}control")
[ "$code" = 403 ] && grep -q "read-only" "$OUT/control.json" || { echo "scope-test: control not refused ($code)"; exit 1; }
code=$(curl -s -o /dev/null -w '%{http_code}' -H 'Host: example.com' "$url")
[ "$code" = 421 ] || { echo "scope-test: a foreign Host header got $code"; exit 1; }

MEASURE=$secs DAEMON_PID=$dpid SCOPE_PID=$spid python3 scripts/scope-browser.py "$url" "$OUT" "$bin/selfsense" "$sock"
kill -0 "$spid" || { echo "scope-test: selfsense scope died"; cat "$OUT/scope.log"; exit 1; }
kill "$spid"; wait "$spid" 2>/dev/null || true

# With --allow-control: a control needs the run's token (from the page's stream) and goes to
# the daemon through the CLI's checks.
"$bin/selfsense" scope --socket "$sock" --listen 127.0.0.1:0 --allow-control >"$OUT/scope-control.log" 2>&1 &
spid=$!
url=
for _ in $(seq 100); do
	url=$(sed -n 's/^selfsense scope: \(http[^ ]*\).*/\1/p' "$OUT/scope-control.log")
	[ -n "$url" ] && break
	sleep 0.05
done
token=$(curl -s -N -m 1 "${url}events" | sed -n 's/.*"token":"\([0-9a-f]*\)".*/\1/p' | head -1 || true)
[ ${#token} = 32 ] || { echo "scope-test: no control token in the stream"; exit 1; }
post() { curl -s -o "$OUT/control.json" -w '%{http_code}' -X POST -H 'Content-Type: application/json' "$@" "${url}control"; }
code=$(post -d '{"action":"mode","value":"observe"}')
[ "$code" = 403 ] || { echo "scope-test: a control without the token got $code"; exit 1; }
code=$(post -H "X-Selfsense-Token: $token" -H 'Origin: http://evil.example' -d '{"action":"mode","value":"observe"}')
[ "$code" = 403 ] || { echo "scope-test: a control from another origin got $code"; exit 1; }
code=$(post -H "X-Selfsense-Token: $token" -d '{"action":"ref","value":"5"}')
[ "$code" = 400 ] && grep -q "no unit" "$OUT/control.json" || { echo "scope-test: a bad ref got $code: $(cat "$OUT/control.json")"; exit 1; }
code=$(post -H "X-Selfsense-Token: $token" -d '{"action":"shutdown"}')
[ "$code" = 400 ] || { echo "scope-test: shutdown from the page got $code"; exit 1; }
code=$(post -H "X-Selfsense-Token: $token" -d '{"action":"mode","value":"observe"}')
[ "$code" = 200 ] || { echo "scope-test: a control with the token got $code: $(cat "$OUT/control.json")"; exit 1; }
code=$(post -H "X-Selfsense-Token: $token" -d '{"action":"ref","value":"12V"}')
[ "$code" = 200 ] || { echo "scope-test: ref 12V got $code: $(cat "$OUT/control.json")"; exit 1; }
"$bin/selfsense" status --socket "$sock" | grep -q "^0 *observe" || { echo "scope-test: the mode did not reach the daemon"; exit 1; }
echo "scope-test: ok (screenshots and numbers in $OUT)"
