#!/usr/bin/env bash
# The main job on the simulated plant, as one command: build, start selfsensed (no root, no
# hardware; socket in a temporary directory), drive an experiment through the real CLI,
# then summarise and plot the recording.
#
#   scripts/demo.sh [OUT_DIR]       (default: demo-out)
#
# The experiment: observe with a 10 V open-loop step, switch to control (bumpless), steps of
# the displacement reference to 2 and 10 um, an object at 8 um pressed by the tip (the
# observer detects the contact itself from F_hat; the force is estimated live), released, a
# ramp down to 2 um, back to observe, then shutdown (the outputs ramp to 0 V). Prints the
# live view for a moment, a status, a table of step and estimation metrics, and writes
# OUT_DIR/demo.csv (+ .meta.json, .timing.json),
# OUT_DIR/summary.json and the PNG plots.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-demo-out}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
echo "== building (release)"
cargo build --release --quiet -p selfsense-daemon -p selfsense-cli
bin=${CARGO_TARGET_DIR:-target}/release
tmp=$(mktemp -d)
dpid=
cleanup() {
	if [ -n "$dpid" ] && kill -0 "$dpid" 2>/dev/null; then kill -TERM "$dpid"; wait "$dpid" || true; fi
	rm -rf "$tmp"
}
trap cleanup EXIT
export SELFSENSE_SOCKET=$tmp/selfsensed.sock
rm -f "$OUT/demo.csv" "$OUT/demo.meta.json" "$OUT/demo.timing.json"

conf=config/selfsensed.toml
if [ "$(cat /sys/kernel/realtime 2>/dev/null || true)" != 1 ]; then
	# Not a PREEMPT_RT kernel: the 50 us loop wakes late every few ticks (the daemon's
	# latency report says how late), and a 1 ms hiccup of the machine is 20 overruns in a row,
	# the bench config's fault. The simulated plant steps per tick, so a late tick harms
	# nothing here: the demo counts overruns (in that report) instead of faulting on them.
	conf=$tmp/selfsensed.toml
	sed -e 's/^overrun_limit = [0-9]*/overrun_limit = 0/' \
		-e "s#^model = \"paper-actuator.toml\"#model = \"$PWD/config/paper-actuator.toml\"#" \
		config/selfsensed.toml >"$conf"
fi
echo "== starting selfsensed on the simulated plant (config/selfsensed.toml$([ "$conf" = config/selfsensed.toml ] || echo ', overruns not faulted: not a PREEMPT_RT kernel'))"
"$bin/selfsensed" --config "$conf" --socket "$SELFSENSE_SOCKET" --recording-dir "$OUT" 2>"$OUT/selfsensed.log" &
dpid=$!
for _ in $(seq 200); do
	"$bin/selfsense" status >/dev/null 2>&1 && break
	kill -0 "$dpid" 2>/dev/null || { cat "$OUT/selfsensed.log"; exit 1; }
	sleep 0.05
done
sed 's/^/   /' "$OUT/selfsensed.log"
s() { echo "\$ selfsense $*"; "$bin/selfsense" "$@"; }

echo "== the experiment"
s record start demo.csv                 # under --recording-dir "$OUT"
s contact-mode auto                     # the observer detects contact from F_hat (default)
s ref 10V                               # observe: open-loop voltage step
sleep 0.5
s mode control                          # bumpless: holds the present estimate
sleep 0.2
s ref step 2um
sleep 0.5
s ref step 10um
sleep 0.5
s sim contact 8um --stiffness 2000N/m  # an object at 8 um: the tip at 10 um presses it
sleep 0.3
s watch --plain --rate 20 --count 6     # y_hat, F_hat and U, live
s sim contact off
sleep 0.3
s ref ramp 2um --duration 300ms
sleep 0.5
s mode observe
sleep 0.3
s status
s record stop
s shutdown
wait "$dpid" && echo "selfsensed exited 0" || { echo "selfsensed failed"; exit 1; }
dpid=
tail -4 "$OUT/selfsensed.log" | sed 's/^/   /'

echo "== summary"
"$bin/selfsense" metrics "$OUT/demo.csv" --json "$OUT/summary.json"
echo "== plots"
"$bin/selfsense" plot "$OUT/demo.csv" --out "$OUT"
echo
echo "recording: $OUT/demo.csv (+ demo.meta.json, demo.timing.json), summary: $OUT/summary.json"
