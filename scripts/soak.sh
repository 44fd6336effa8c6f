#!/usr/bin/env bash
# Soak test: selfsensed on the simulated plant at 20 kHz, recording, while the CLI switches
# modes and references on a schedule; then a report, and a non-zero exit if a check fails.
#
#   scripts/soak.sh DURATION          DURATION in seconds (3600 for the README's 1-hour run)
#   SOAK_SHORT=1 scripts/soak.sh      CI's short version: 60 s unless DURATION is given
#
# Environment: SOAK_DIR (keep the run there instead of a temporary directory), SOAK_BIN (a
# directory holding release selfsensed and selfsense; default: build them with cargo),
# SOAK_RSS_GROWTH_KIB (allowed RSS growth from the first to the last quarter, default 4096).
#
# Midway, 100 clients flood the socket for SOAK_FLOOD_S seconds (default min(10, DURATION/4)):
# status requests as fast as they are answered, plus clients that connect and never read.
# The report compares overrun ticks inside and outside the flood's tick window, and the
# wake-up lateness percentiles of the ticks during the flood with those of the others, from
# the loop's own histograms (`selfsense stats --histograms` before and after the flood,
# differenced bucket by bucket): the loop must not notice the flood.
#
# Checks: frames dropped by the telemetry ring = 0 (the `dropped` column); ticks recorded =
# ticks expected (consecutive tick numbers, one row per channel and tick, from the first row
# to the last); no RSS growth; the recording reads end to end with the project's own reader
# (`selfsense summary`). Reported: the loop's latency distribution (`selfsense stats`),
# overruns, RSS over time (rss.tsv), the schedule's commands and their answers.
set -euo pipefail

root="$(cd "$(dirname "$0")/.." && pwd)"
duration="${1:-}"
if [ -z "$duration" ]; then
    if [ "${SOAK_SHORT:-0}" = 1 ]; then duration=60; else duration=600; fi
fi
case "$duration" in ''|*[!0-9]*) echo "soak.sh: DURATION must be whole seconds" >&2; exit 2;; esac
growth_kib="${SOAK_RSS_GROWTH_KIB:-4096}"

if [ -n "${SOAK_BIN:-}" ]; then
    bin="$SOAK_BIN"
else
    export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/target}"
    (cd "$root" && cargo build --release --quiet -p selfsense-daemon -p selfsense-cli)
    bin="$CARGO_TARGET_DIR/release"
fi
for b in selfsensed selfsense; do
    [ -x "$bin/$b" ] || { echo "soak.sh: $bin/$b missing" >&2; exit 2; }
done

dir="${SOAK_DIR:-$(mktemp -d /tmp/selfsense-soak.XXXXXX)}"
mkdir -p "$dir"
sock="$dir/selfsensed.sock"
rec="$dir/soak.csv"
cat > "$dir/selfsensed.toml" <<CFG
[daemon]
socket = "$sock"
recording_dir = "$dir"
start_mode = "observe"
lock_memory = false
ring_frames = 262144
overrun_limit = 0
client_idle_timeout_s = 30.0

[backend]
kind = "sim"

[backend.sim]
seed = 7

[[channel]]
model = "$root/config/paper-actuator.toml"
CFG

export SELFSENSE_SOCKET="$sock"
cli() { "$bin/selfsense" "$@"; }

"$bin/selfsensed" --config "$dir/selfsensed.toml" </dev/null >"$dir/selfsensed.out" 2>"$dir/selfsensed.log" &
pid=$!
cleanup() { kill "$pid" 2>/dev/null || true; }
trap cleanup EXIT
for _ in $(seq 1 600); do
    cli status >/dev/null 2>&1 && break
    kill -0 "$pid" 2>/dev/null || { echo "soak.sh: selfsensed exited at start:"; cat "$dir/selfsensed.log"; exit 1; }
    sleep 0.1
done
cli record start soak.csv >>"$dir/schedule.log"   # under recording_dir = $dir

# The schedule: one step every 2 s, cycling.
steps=(
    "mode observe"
    "ref 20V"
    "mode control"
    "ref 5um"
    "ref step 10um --at 100ms"
    "ref sine --amplitude 2um --frequency 5Hz"
    "ref ramp 0um --rate 10um/s"
    "reset-charge-amp"
    "mode observe"
    "ref 40V"
    "mode off"
)
rss_of() { awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null || echo 0; }
echo -e "t_s\trss_kib" > "$dir/rss.tsv"
flood_s="${SOAK_FLOOD_S:-$(( duration / 4 < 10 ? duration / 4 : 10 ))}"
flood() {
    python3 - "$sock" "$1" "$dir/hist-flood.json" <<'PY'
import json, socket, sys, threading, time
path, secs, hist = sys.argv[1], float(sys.argv[2]), sys.argv[3]
def ask(line):
    s = socket.socket(socket.AF_UNIX); s.settimeout(30); s.connect(path)
    s.sendall((line + "\n").encode()); f = s.makefile()
    v = json.loads(f.readline()); s.close(); return v
h0 = ask('{"v":1,"cmd":"latency-histograms"}')["result"]
tick0 = h0["ticks"]
stop = time.time() + secs
answered = refused = 0
lock = threading.Lock()
def worker(k):
    global answered, refused
    while time.time() < stop:
        try:
            s = socket.socket(socket.AF_UNIX); s.settimeout(5); s.connect(path)
            if k % 10 == 9:          # a silent client: connects, never reads
                time.sleep(min(1.0, max(0.0, stop - time.time()))); s.close(); continue
            f = s.makefile("rw")
            while time.time() < stop:
                f.write('{"v":1,"cmd":"status"}\n'); f.flush()
                line = f.readline()
                if not line: break
                with lock:
                    if '"error"' in line: refused += 1
                    else: answered += 1
            s.close()
        except OSError:
            with lock: refused += 1
            time.sleep(0.01)
threads = [threading.Thread(target=worker, args=(k,)) for k in range(100)]
for t in threads: t.start()
for t in threads: t.join()
h1 = ask('{"v":1,"cmd":"latency-histograms"}')["result"]
tick1 = h1["ticks"]
with open(hist, "w") as out:
    json.dump({"flood_start": h0, "flood_end": h1}, out)
print(f"{tick0} {tick1} {answered} {refused}")
PY
}
start=$(date +%s)
i=0
failed_cmds=0
flooded=""
while :; do
    now=$(date +%s)
    t=$((now - start))
    [ "$t" -ge "$duration" ] && break
    kill -0 "$pid" 2>/dev/null || { echo "soak.sh: selfsensed died at t = $t s"; tail -20 "$dir/selfsensed.log"; exit 1; }
    echo -e "$t\t$(rss_of)" >> "$dir/rss.tsv"
    step="${steps[$((i % ${#steps[@]}))]}"
    # shellcheck disable=SC2086
    if ! cli $step >>"$dir/schedule.log" 2>&1; then
        failed_cmds=$((failed_cmds + 1))
        echo "t=$t: '$step' failed" >> "$dir/schedule.log"
    fi
    i=$((i + 1))
    if [ -z "$flooded" ] && [ "$t" -ge $((duration / 2)) ] && [ "$flood_s" -gt 0 ]; then
        flooded="$(flood "$flood_s")"
        echo "flood: $flooded (tick0 tick1 answered refused)" >> "$dir/schedule.log"
        continue
    fi
    sleep 2
done
cli stats > "$dir/stats.txt" 2>&1 || true
cli stats --histograms > "$dir/hist-end.json" 2>&1 || true
cli status --json > "$dir/status.json" 2>&1 || true
cli record stop >>"$dir/schedule.log" 2>&1
cli shutdown >>"$dir/schedule.log" 2>&1 || true
set +e
wait "$pid"
rc=$?
set -e
trap - EXIT

# The recording, read independently (python) and with the project's reader.
set +e
python3 - "$rec" "$dir/rss.tsv" "$growth_kib" "$rc" "$failed_cmds" "${flooded:-0 0 0 0}" "$dir" <<'PY' | tee "$dir/report.txt"
import csv, json, os, sys, statistics
rec, rss_path, growth_kib, rc, failed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
f0, f1, answered, refused = (int(x) for x in sys.argv[6].split())
in_flood = out_flood = 0
ok = True
rows = dropped = gaps = 0
first = last = prev = None
channels = set()
events_overrun = 0
with open(rec, newline="") as f:
    r = csv.reader(f)
    head = next(r)
    ti, di, ci, ei = head.index("tick"), head.index("dropped"), head.index("channel"), head.index("events")
    for row in r:
        if len(row) != len(head):
            continue  # a truncated last line
        rows += 1
        tick = int(row[ti]); channels.add(row[ci])
        dropped += int(row[di])
        if int(row[ei]) & (1 << 9):
            events_overrun += 1
            if f0 <= tick <= f1:
                in_flood += 1
            else:
                out_flood += 1
        if first is None:
            first = tick
        if prev is not None and row[ci] == min(channels) and tick != prev + 1:
            gaps += 1
        if row[ci] == min(channels):
            prev = tick
        last = tick
expected = (last - first + 1) * len(channels) if rows else 0
print(f"recording: {rows} rows, ticks {first}..{last} on {len(channels)} channel(s): "
      f"{expected} expected, {gaps} gaps, {dropped} frames dropped, {events_overrun} overrun ticks")
if f1 > f0:
    n_in = f1 - f0 + 1
    print(f"flood of 100 clients over ticks {f0}..{f1} ({n_in / 20000:.1f} s): {answered} requests "
          f"answered, {refused} refused; overrun ticks {in_flood} inside "
          f"({in_flood / n_in:.2e} per tick), {out_flood} outside")
# Wake-up lateness during the flood against the rest of the run, from the loop's own
# histograms (bucket counts only grow: end - start of the flood is the flood's ticks).
def buckets(h):
    return {(b[0], b[1]): b[2] for b in h["wake_lateness"]}
def pct(bs, qs):
    total = sum(bs.values())
    if total == 0:
        return None
    out, cum, items = [], 0, sorted(bs.items())
    for q in qs:
        rank, cum = max(1, -(-q * total // 1)), 0
        for (lo, hi), n in items:
            cum += n
            if cum >= rank:
                out.append(hi if hi < 2**63 else lo)
                break
    return total, out
run_dir = sys.argv[7]
try:
    fl = json.load(open(os.path.join(run_dir, "hist-flood.json")))
    end = json.load(open(os.path.join(run_dir, "hist-end.json")))
    a, b, e = buckets(fl["flood_start"]), buckets(fl["flood_end"]), buckets(end)
    inside = {k: b.get(k, 0) - a.get(k, 0) for k in b}
    outside = {k: e.get(k, 0) - inside.get(k, 0) for k in e}
    qs = [0.5, 0.99, 0.999, 0.9999]
    for name, bs in (("during the flood", inside), ("outside the flood", outside)):
        r = pct(bs, qs)
        if r:
            n, (p50, p99, p999, p9999) = r
            print(f"wake-up lateness {name}: {n} ticks, p50 {p50 / 1e3:.1f} us, p99 "
                  f"{p99 / 1e3:.1f} us, p99.9 {p999 / 1e3:.1f} us, p99.99 {p9999 / 1e3:.1f} us")
except (OSError, ValueError, KeyError) as err:
    print(f"(no flood latency comparison: {err})")
if dropped != 0 or rows != expected or gaps != 0:
    ok = False
    print("FAIL: frames were dropped or ticks are missing")
t, rss = [], []
with open(rss_path) as f:
    next(f)
    for line in f:
        a, b = line.split()
        t.append(int(a)); rss.append(int(b))
if len(rss) >= 8:
    q = len(rss) // 4
    early, late = statistics.median(rss[q:2 * q]), statistics.median(rss[-q:])
    print(f"RSS: {rss[0]} kiB at start, median {early:.0f} kiB (2nd quarter) -> {late:.0f} kiB "
          f"(last quarter), max {max(rss)} kiB, {len(rss)} samples")
    if late - early > growth_kib:
        ok = False
        print(f"FAIL: RSS grew by {late - early:.0f} kiB (> {growth_kib})")
else:
    print(f"RSS: {rss} (too few samples for a trend)")
print(f"daemon exit code {rc}, {failed} schedule commands failed")
if rc != 0 or failed != 0:
    ok = False
    print("FAIL: the daemon did not exit cleanly or a command failed")
print("SOAK OK" if ok else "SOAK FAILED")
sys.exit(0 if ok else 1)
PY
status=${PIPESTATUS[0]}
set -e
echo "--- selfsense stats" | tee -a "$dir/report.txt"
tee -a "$dir/report.txt" < "$dir/stats.txt"
echo "--- selfsense summary (the project's reader, end to end)" | tee -a "$dir/report.txt"
if ! "$bin/selfsense" summary "$rec" > "$dir/summary.txt" 2>&1; then
    echo "FAIL: selfsense summary could not read the recording" | tee -a "$dir/report.txt"
    cat "$dir/summary.txt"
    status=1
else
    head -30 "$dir/summary.txt" | tee -a "$dir/report.txt"
fi
echo "run directory: $dir"
exit "$status"
