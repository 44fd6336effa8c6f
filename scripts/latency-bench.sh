#!/usr/bin/env bash
# Latency of selfsensed's 20 kHz loop next to cyclictest (rt-tests) on the same machine, at
# the same period and SCHED_FIFO priority: prints both wake-up latency distributions, their
# ratio per percentile, and the loop's compute time.
#
#   scripts/latency-bench.sh [SECONDS] [PRIORITY] [CPU]
#       SECONDS   each run's length (default 30)
#       PRIORITY  SCHED_FIFO priority of both (default 80)
#       CPU       pin both to this CPU (default: no pinning)
#   BENCH_CONCURRENT=1  run both at once instead of one after the other
#   BENCH_CHANNELS=2    the two-channel (microgripper) config
#
# The loop runs the full tick (simulated plant, complete observer, H-infinity controller,
# output stage, telemetry push) in observe mode with a 20 V open-loop step. Needs root (or
# CAP_SYS_NICE and a memlock limit) for real-time numbers; it runs without and says so.
# cyclictest: apt-get install rt-tests.
set -euo pipefail
cd "$(dirname "$0")/.."
SECS=${1:-30}
PRIO=${2:-80}
CPU=${3:-}
CHANNELS=${BENCH_CHANNELS:-1}
PERIOD_US=50
command -v cyclictest >/dev/null || { echo "latency-bench: cyclictest missing: apt-get install rt-tests" >&2; exit 1; }
cargo build --release --quiet -p selfsense-daemon -p selfsense-cli
bin=${CARGO_TARGET_DIR:-target}/release
tmp=$(mktemp -d)
trap 'kill $dpid 2>/dev/null || true; rm -rf "$tmp"' EXIT
dpid=

cpus="[]"; taskset=()
if [ -n "$CPU" ]; then cpus="[$CPU]"; taskset=(-a "$CPU"); fi
{
	echo "[daemon]"
	echo "socket = \"$tmp/s.sock\""
	echo "rt_priority = $PRIO"
	echo "cpus = $cpus"
	echo "overrun_limit = 0"
	echo "[backend]"
	echo "kind = \"sim\""
	for _ in $(seq "$CHANNELS"); do
		echo "[[channel]]"
		echo "model = \"$PWD/config/paper-actuator.toml\""
	done
} >"$tmp/bench.toml"

run_cyclictest() {
	cyclictest --mlockall --priority="$PRIO" --interval="$PERIOD_US" --duration="${SECS}s" \
		--threads=1 "${taskset[@]}" --quiet --histogram=20000 \
		>"$tmp/cyclictest.txt" 2>"$tmp/cyclictest.err" || {
		cat "$tmp/cyclictest.err" >&2
		return 1
	}
}

run_daemon() {
	"$bin/selfsensed" --config "$tmp/bench.toml" 2>"$tmp/daemon.log" &
	dpid=$!
	for _ in $(seq 100); do [ -S "$tmp/s.sock" ] && break; sleep 0.1; done
	export SELFSENSE_SOCKET="$tmp/s.sock"
	"$bin/selfsense" ref 20V >/dev/null
	sleep "$SECS"
	"$bin/selfsense" stats >"$tmp/stats.txt"
	"$bin/selfsense" status >"$tmp/status.txt"
	"$bin/selfsense" shutdown >/dev/null
	wait "$dpid"
	dpid=
}

echo "machine: $(uname -srvm)"
echo "cpu:     $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//') ($(nproc) CPUs)"
if [ "$(cat /sys/kernel/realtime 2>/dev/null)" = 1 ]; then rt=PREEMPT_RT; else rt="not PREEMPT_RT"; fi
echo "kernel:  $rt ($(uname -v))"
echo "run:     ${SECS} s each, period ${PERIOD_US} us, SCHED_FIFO $PRIO${CPU:+, CPU $CPU}, $CHANNELS channel(s)"
if [ "${BENCH_CONCURRENT:-0}" = 1 ]; then
	run_cyclictest & cpid=$!
	run_daemon
	wait $cpid
else
	run_cyclictest
	run_daemon
fi
grep -E "not real-time|NOT REAL-TIME" "$tmp/daemon.log" | sed 's/^/daemon: /' || true

# cyclictest histogram: "us count" per line; overflows are in "# Histogram Overflows".
read -r c_min c_p50 c_p99 c_p999 c_p9999 c_max c_n < <(awk '
	/^[0-9]/ { n = $1 + 0; c = $2 + 0; h[n] = c; tot += c; if (n > top) top = n; next }
	/Max Latencies/ { mx = $4 + 0 }
	/Min Latencies/ { mn = $4 + 0 }
	/Histogram Overflows/ { over = $4 + 0 }
	END {
		tot += over
		split("0.5 0.99 0.999 0.9999", q, " ")
		for (i = 1; i <= 4; i++) { want[i] = q[i] * tot; got[i] = -1 }
		acc = 0
		for (n = 0; n <= top; n++) { acc += h[n]; for (i = 1; i <= 4; i++) if (got[i] < 0 && acc >= want[i]) got[i] = n }
		for (i = 1; i <= 4; i++) if (got[i] < 0) got[i] = mx
		print mn, got[1], got[2], got[3], got[4], mx, tot
	}' "$tmp/cyclictest.txt")
# selfsense stats: "wake-up lateness  min X  p50 X  p99 X  p99.9 X  p99.99 X  max X us"
field() { awk -v k="$1" -v name="$2" '$0 ~ name { for (i = 1; i < NF; i++) if ($i == k) { print $(i + 1); exit } }' "$tmp/stats.txt"; }
w=()
t=()
for k in min p50 p99 p99.9 p99.99 max; do
	w[${#w[@]}]=$(field "$k" "wake-up lateness")
	t[${#t[@]}]=$(field "$k" "tick compute")
done
printf '\n%-26s %9s %9s %9s %9s %9s %9s\n' "latency (us)" min p50 p99 p99.9 p99.99 max
printf '%-26s %9s %9s %9s %9s %9s %9s\n' "cyclictest (samples $c_n)" "$c_min" "$c_p50" "$c_p99" "$c_p999" "$c_p9999" "$c_max"
printf '%-26s %9s %9s %9s %9s %9s %9s\n' "selfsensed wake-up" "${w[@]}"
ratio() { awk -v a="$1" -v b="$2" 'BEGIN { if (b > 0) printf "%.2f", a / b; else print "-" }'; }
printf '%-26s %9s %9s %9s %9s %9s %9s\n' "ratio selfsensed/cyclictest" \
	"$(ratio "${w[0]}" "$c_min")" "$(ratio "${w[1]}" "$c_p50")" "$(ratio "${w[2]}" "$c_p99")" \
	"$(ratio "${w[3]}" "$c_p999")" "$(ratio "${w[4]}" "$c_p9999")" "$(ratio "${w[5]}" "$c_max")"
printf '%-26s %9s %9s %9s %9s %9s %9s\n' "selfsensed tick compute" "${t[@]}"
echo
grep -E "^loop:" "$tmp/stats.txt"
echo "(cyclictest has 1 us resolution; selfsensed's histogram is better than 1 %)"
