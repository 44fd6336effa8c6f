#!/usr/bin/env python3
"""The cost of the live scope, measured on a running daemon (scripts/scope-test.sh):

    scope-measure.py PID CLI SOCKET SECONDS LABEL OUT.json [RELAY_PID]

Over SECONDS: the daemon's CPU (utime + stime of /proc/PID/stat and of each thread in
/proc/PID/task, the RT thread apart from the rest), the loop's wake-up latency and compute
time of the ticks in that interval (two `selfsense stats --histograms` answers differenced),
the overruns and the telemetry frames dropped (`status`). Prints one line and writes
OUT.json; with RELAY_PID also the CPU of that process (`selfsense scope`). Numbers only:
nothing here is a pass or fail.
"""
import json
import os
import subprocess
import sys
import time

PID, CLI, SOCKET, SECONDS, LABEL, OUT = sys.argv[1:7]
RELAY = sys.argv[7] if len(sys.argv) > 7 else None
TCK = os.sysconf("SC_CLK_TCK")


def proc_ticks(pid):
    with open("/proc/%s/stat" % pid) as f:
        s = f.read()
    fields = s[s.rindex(")") + 2:].split()
    return int(fields[11]) + int(fields[12])


def cpu():
    """Ticks of CPU per thread name, and the process's total."""
    per = {}
    for tid in os.listdir("/proc/%s/task" % PID):
        try:
            with open("/proc/%s/task/%s/stat" % (PID, tid)) as f:
                s = f.read()
        except OSError:
            continue
        name = s[s.index("(") + 1:s.rindex(")")]
        fields = s[s.rindex(")") + 2:].split()
        per[name] = per.get(name, 0) + int(fields[11]) + int(fields[12])
    with open("/proc/%s/stat" % PID) as f:
        s = f.read()
    fields = s[s.rindex(")") + 2:].split()
    return per, int(fields[11]) + int(fields[12])


def cli_json(*args):
    out = subprocess.run([CLI] + list(args) + ["--socket", SOCKET], capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out)


def hist():
    return cli_json("stats", "--histograms")


def quantiles(a, b, key):
    """p50, p99, p99.9, max (ns) of the ticks between two histogram answers."""
    def buckets(h):
        return {(lo, hi): n for lo, hi, n in h[key]}
    ba, bb = buckets(a), buckets(b)
    diff = sorted((k, bb[k] - ba.get(k, 0)) for k in bb if bb[k] - ba.get(k, 0) > 0)
    total = sum(n for _, n in diff)
    out = {"ticks": total}
    for q, name in [(0.5, "p50_ns"), (0.99, "p99_ns"), (0.999, "p999_ns")]:
        acc = 0
        for (lo, hi), n in diff:
            acc += n
            if acc >= q * total:
                out[name] = hi
                break
    out["max_ns"] = diff[-1][0][1] if diff else 0
    return out


def status():
    return cli_json("status", "--json")


s0, h0, (c0, t0), w0 = status(), hist(), cpu(), time.monotonic()
r0 = proc_ticks(RELAY) if RELAY else 0
time.sleep(float(SECONDS))
s1, h1, (c1, t1), w1 = status(), hist(), cpu(), time.monotonic()
r1 = proc_ticks(RELAY) if RELAY else 0
wall = w1 - w0
threads = {k: 100.0 * (c1.get(k, 0) - c0.get(k, 0)) / TCK / wall for k in c1}
rt = sum(v for k, v in threads.items() if k == "selfsense-rt")
res = {
    "label": LABEL,
    "seconds": round(wall, 2),
    "cpu_percent_of_a_core": round(100.0 * (t1 - t0) / TCK / wall, 2),
    "cpu_percent_rt_thread": round(rt, 2),
    "cpu_percent_non_rt_threads": round(sum(threads.values()) - rt, 2),
    "cpu_percent_by_thread": {k: round(v, 2) for k, v in sorted(threads.items()) if v > 0},
    "wake_lateness": quantiles(h0, h1, "wake_lateness"),
    "compute": quantiles(h0, h1, "compute"),
    "overruns": h1["overruns"] - h0["overruns"],
    "telemetry_dropped": s1["telemetry_dropped"] - s0["telemetry_dropped"],
}
if RELAY:
    res["relay_cpu_percent_of_a_core"] = round(100.0 * (r1 - r0) / TCK / wall, 2)
with open(OUT, "w") as f:
    json.dump(res, f, indent=1)
w = res["wake_lateness"]
print("%s: daemon CPU %.2f %% of a core (RT thread %.2f %%, other threads %.2f %%), wake-up p50 %.1f us "
      "p99 %.1f us p99.9 %.1f us max %.1f us, compute p50 %.2f us p99 %.2f us, overruns %d, "
      "telemetry dropped %d, over %.1f s" % (
          LABEL, res["cpu_percent_of_a_core"], res["cpu_percent_rt_thread"],
          res["cpu_percent_non_rt_threads"], w.get("p50_ns", 0) / 1e3, w.get("p99_ns", 0) / 1e3,
          w.get("p999_ns", 0) / 1e3, w["max_ns"] / 1e3, res["compute"].get("p50_ns", 0) / 1e3,
          res["compute"].get("p99_ns", 0) / 1e3, res["overruns"], res["telemetry_dropped"], wall)
      + ("; selfsense scope %.2f %% of a core" % res["relay_cpu_percent_of_a_core"] if RELAY else ""))
