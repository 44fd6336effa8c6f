#!/usr/bin/env python3
"""Peak memory of selfsensed under the worst request load its socket allows (issue 13).

Starts BINARY (selfsensed) on the simulated plant with the shipped defaults
(daemon.max_clients = 32, ring_frames = 65536, lock_memory = true: run as root or with
CAP_IPC_LOCK to lock it as the service does), records, holds 25 V, keeps a `watch` and a
`scope` subscriber, then has every other client slot send maximal request lines at once,
ROUNDS times: a 1 MiB line of `[0,0,...]` (the JSON whose parse tree is largest per byte)
and an inline `ref` table of 20,000 points. Prints VmRSS/VmHWM (/proc/PID/status) after
start ("normal operation": idle, recording, 25 V held) and after the load, in KiB.

    python3 scripts/memory-worst-case.py target/release/selfsensed [ROUNDS]

The daemon test `daemon/tests/daemon.rs::worst_case_requests_keep_the_daemon_under_its_
memory_bound` does the same with the debug build and checks the bound of docs/daemon.md.
"""
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time

MAX_LINE = 1 << 20
MAX_CLIENTS = 32
POINTS = 20_000


def vm(pid):
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            k, _, v = line.partition(":")
            if k in ("VmRSS", "VmHWM", "VmLck", "Threads"):
                out[k] = int(v.split()[0])
    return out


def request(path, line, timeout=30.0):
    s = socket.socket(socket.AF_UNIX)
    s.settimeout(timeout)
    s.connect(path)
    s.sendall(line.encode() + b"\n")
    buf = b""
    while not buf.endswith(b"\n"):
        b = s.recv(65536)
        if not b:
            break
        buf += b
    s.close()
    return buf.decode()


def pad_line():
    head = '{"v":1,"cmd":"status","pad":['
    n = (MAX_LINE - len(head) - 2) // 2
    return head + ",".join(["0"] * n) + "]}"


def table_line():
    t = [round(i * 1.234567e-3, 9) for i in range(POINTS)]
    u = [round(0.123456789 * (i % 7), 9) for i in range(POINTS)]
    return json.dumps(
        {"v": 1, "cmd": "ref", "ref": {"waveform": "table", "signal": "voltage", "t_s": t, "values": u}},
        separators=(",", ":"),
    )


def subscriber(path, line, stop):
    s = socket.socket(socket.AF_UNIX)
    s.connect(path)
    s.sendall(line.encode() + b"\n")
    s.settimeout(0.5)
    while not stop.is_set():
        try:
            if not s.recv(1 << 16):
                break
        except socket.timeout:
            pass
    s.close()


def main():
    binary = sys.argv[1]
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    d = tempfile.mkdtemp(prefix="selfsense-mem-")
    sock = os.path.join(d, "s.sock")
    cfg = os.path.join(d, "d.toml")
    with open(cfg, "w") as f:
        f.write(
            f'[daemon]\nsocket = "{sock}"\nrecording_dir = "{d}"\n'
            f'[backend]\nkind = "sim"\n[[channel]]\nmodel = "{root}/config/paper-actuator.toml"\n'
        )
    log = open(os.path.join(d, "log"), "w")
    p = subprocess.Popen([binary, "--config", cfg], stderr=log, stdout=log)
    try:
        for _ in range(600):
            if os.path.exists(sock):
                try:
                    request(sock, '{"v":1,"cmd":"status"}')
                    break
                except OSError:
                    pass
            time.sleep(0.1)
        print("start:", vm(p.pid))
        print(request(sock, '{"v":1,"cmd":"record-start","path":"mem","format":"csv"}').strip()[:120])
        print(request(sock, '{"v":1,"cmd":"ref","ref":"25V"}').strip()[:120])
        stop = threading.Event()
        subs = [
            threading.Thread(target=subscriber, args=(sock, '{"v":1,"cmd":"watch","rate_hz":50}', stop)),
            threading.Thread(target=subscriber, args=(sock, '{"v":1,"cmd":"scope","bucket_ticks":20}', stop)),
        ]
        for t in subs:
            t.start()
        time.sleep(3)
        print("normal operation (recording, 25 V, watch + scope):", vm(p.pid))
        lines = [pad_line(), table_line()]
        assert all(len(x) <= MAX_LINE for x in lines), [len(x) for x in lines]
        answers = {}

        def hostile(i):
            for r in range(rounds):
                a = request(sock, lines[(i + r) % 2])
                key = a[:60]
                answers[key] = answers.get(key, 0) + 1

        for r in range(rounds):
            ts = [threading.Thread(target=hostile, args=(i,)) for i in range(MAX_CLIENTS - 2)]
            for t in ts:
                t.start()
            for t in ts:
                t.join()
        print("answers:", answers)
        print("after the worst load:", vm(p.pid))
        stop.set()
        for t in subs:
            t.join()
        print(request(sock, '{"v":1,"cmd":"shutdown"}').strip()[:120])
        print("exit", p.wait(timeout=60))
    finally:
        if p.poll() is None:
            p.kill()
        log.close()
        print(open(os.path.join(d, "log")).read()[-2000:], file=sys.stderr)
        subprocess.run(["rm", "-rf", d])


if __name__ == "__main__":
    main()
