#!/usr/bin/env python3
"""Drives Debian's chromium (headless) through the DevTools protocol over a pipe
(--remote-debugging-pipe: no port, no websocket library), for scripts/scope-test.sh.

    scope-browser.py URL OUTDIR CLI SOCKET

Loads the scope page, checks that it receives buckets, runs a step series through the real
CLI (`selfsense ref ...`), checks that the traces move (the page's own data) and that a
screenshot shows non-empty traces (pixels of each trace colour), injects a persistent ADC
read error (`selfsense sim fault adc-read-error`) and waits for the fault banner; writes
OUTDIR/scope.png, OUTDIR/scope-fault.png and OUTDIR/page-stats.json (the page's update
rate and counters, for the report: nothing timed is asserted). Python standard library only.
"""
import base64
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib

URL, OUT, CLI, SOCKET = sys.argv[1:5]
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")


def fail(msg):
    print("scope-browser: FAIL: " + msg, file=sys.stderr)
    sys.exit(1)


class Cdp:
    """The DevTools protocol over chromium's fds 3 (in) and 4 (out), NUL-separated JSON."""

    def __init__(self):
        to_chrome_r, self.w = os.pipe()
        self.r, from_chrome_w = os.pipe()
        self.profile = tempfile.mkdtemp(prefix="scope-chromium-")
        args = [
            CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--user-data-dir=" + self.profile, "--remote-debugging-pipe",
            "--window-size=1200,1000", "about:blank",
        ]
        cmd = 'exec "$@" 3<&%d 4>&%d' % (to_chrome_r, from_chrome_w)
        self.proc = subprocess.Popen(
            ["bash", "-c", cmd, "chromium"] + args,
            pass_fds=(to_chrome_r, from_chrome_w),
            stdout=subprocess.DEVNULL,
            stderr=open(os.path.join(OUT, "chromium.log"), "wb"),
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self.next_id = 1
        self.results = {}
        self.cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        buf = b""
        while True:
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                with self.cond:
                    self.results["closed"] = True
                    self.cond.notify_all()
                return
            buf += chunk
            while b"\0" in buf:
                msg, buf = buf.split(b"\0", 1)
                m = json.loads(msg)
                if "id" in m:
                    with self.cond:
                        self.results[m["id"]] = m
                        self.cond.notify_all()

    def call(self, method, params=None, session=None, timeout=30):
        i = self.next_id
        self.next_id += 1
        m = {"id": i, "method": method, "params": params or {}}
        if session:
            m["sessionId"] = session
        os.write(self.w, json.dumps(m).encode() + b"\0")
        end = time.time() + timeout
        with self.cond:
            while i not in self.results:
                if "closed" in self.results:
                    fail("chromium closed the DevTools pipe (see chromium.log)")
                left = end - time.time()
                if left <= 0:
                    fail("no answer to " + method)
                self.cond.wait(left)
            r = self.results.pop(i)
        if "error" in r:
            fail("%s: %s" % (method, r["error"]))
        return r["result"]

    def close(self):
        try:
            self.call("Browser.close", timeout=5)
        except SystemExit:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def png_pixels(data):
    """(width, height, rows of RGBA bytes) of an 8-bit RGB or RGBA PNG."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        fail("the screenshot is not a PNG")
    pos, idat, w = 8, b"", 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype = struct.unpack(">IIBB", body[:10])
            if depth != 8 or ctype not in (2, 6):
                fail("unexpected PNG format depth %d type %d" % (depth, ctype))
            bpp = 4 if ctype == 6 else 3
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = w * bpp
    rows, prev = [], bytearray(stride)
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 1:
                line[x] = (line[x] + a) & 255
            elif f == 2:
                line[x] = (line[x] + b) & 255
            elif f == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pr = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[x] = (line[x] + pr) & 255
        rows.append(bytes(line))
        prev = line
    return w, h, bpp, rows


def count_colours(png, colours):
    w, h, bpp, rows = png_pixels(png)
    want = {bytes.fromhex(c[1:]): c for c in colours}
    counts = {c: 0 for c in colours}
    for row in rows:
        for x in range(0, w * bpp, bpp):
            c = want.get(row[x:x + 3])
            if c:
                counts[c] += 1
    return counts


def cli(*args):
    r = subprocess.run([CLI] + list(args) + ["--socket", SOCKET], capture_output=True, text=True)
    if r.returncode != 0:
        fail("selfsense %s: %s" % (" ".join(args), r.stderr.strip()))
    return r.stdout


cdp = Cdp()
try:
    target = cdp.call("Target.createTarget", {"url": "about:blank"})["targetId"]
    sess = cdp.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
    cdp.call("Page.enable", session=sess)
    cdp.call("Emulation.setDeviceMetricsOverride",
             {"width": 1100, "height": 1050, "deviceScaleFactor": 1, "mobile": False}, session=sess)
    cdp.call("Page.navigate", {"url": URL}, session=sess)

    def js(expr):
        r = cdp.call("Runtime.evaluate", {"expression": expr, "returnByValue": True}, session=sess)
        if "exceptionDetails" in r:
            fail("page: %s: %s" % (expr, r["exceptionDetails"].get("text")))
        return r["result"].get("value")

    def wait(what, expr, seconds=30):
        end = time.time() + seconds
        while time.time() < end:
            v = js(expr)
            if v:
                return v
            time.sleep(0.1)
        fail("the page did not show " + what + " within %d s" % seconds)

    wait("the page", "document.readyState === 'complete'")
    wait("the stream's hello", "!!(window.scopeStats && window.scopeStats.hello)")
    wait("buckets", "window.scopeStats.buckets > 200")
    print("scope-browser: page loaded, buckets arriving")
    measured = {}
    if os.environ.get("MEASURE"):
        # The daemon's cost and the loop's latency with this page open (same activity as the
        # shell's measurement without a scope), and the page's own update rate meanwhile.
        u0, b0, t0 = js("window.scopeStats.updates"), js("window.scopeStats.buckets"), time.time()
        subprocess.run([sys.executable, os.path.join(os.path.dirname(__file__), "scope-measure.py"),
                        os.environ["DAEMON_PID"], CLI, SOCKET, os.environ["MEASURE"],
                        "with one scope open", os.path.join(OUT, "with-scope.json"),
                        os.environ.get("SCOPE_PID", "")], check=True)
        u1, b1, t1 = js("window.scopeStats.updates"), js("window.scopeStats.buckets"), time.time()
        measured = {"page_updates_per_s_mean": round((u1 - u0) / (t1 - t0), 1),
                    "buckets_per_s": round((b1 - b0) / (t1 - t0), 1)}
        print("scope-browser: the page redrew %.1f times a second, %.0f buckets a second arrived"
              % (measured["page_updates_per_s_mean"], measured["buckets_per_s"]))
    # The step series, through the real CLI: control, then steps of the reference.
    cli("mode", "control")
    y_spans = []
    for level in ["2um", "8um", "4um", "10um"]:
        cli("ref", "step", level)
        time.sleep(0.4)
        span = js("""(() => { const d = windowData(latestTick(), spanTicks());
            let lo = Infinity, hi = -Infinity;
            d.ch[0].y_hat_m[0].forEach(v => { if (v < lo) lo = v; });
            d.ch[0].y_hat_m[1].forEach(v => { if (v > hi) hi = v; });
            return (hi - lo) * 1e6; })()""")
        y_spans.append(span)
    print("scope-browser: y_hat span in the 1 s window after each step (um):",
          ", ".join("%.2f" % s for s in y_spans))
    if not all(s > 1.0 for s in y_spans):
        fail("the traces do not move: y_hat spans %s um over the steps" % y_spans)
    # A trace at each step's level: the last buckets' y_ref is 10 um.
    last_ref = js("(() => { const d = windowData(latestTick(), spanTicks()); const r = d.ch[0].y_ref_m[1]; return r[r.length - 1] * 1e6; })()")
    if abs(last_ref - 10.0) > 1e-6:
        fail("the page's last y_ref is %s um, not 10 um" % last_ref)
    time.sleep(0.5)
    stats = js("""(() => { const s = window.scopeStats; return {updates_per_s: s.updatesPerS,
        batches: s.batches, buckets: s.buckets, frames_dropped_in_buckets: s.framesDropped,
        batches_dropped_by_daemon_queue: s.batchesDropped, relay_dropped: s.relayDropped,
        telemetry_dropped_status: s.status ? s.status.telemetry_dropped : null}; })()""")
    stats.update(measured)
    # A screenshot: every trace colour of the displacement, force and voltage plots present.
    shot = base64.b64decode(cdp.call("Page.captureScreenshot", {"format": "png"}, session=sess)["data"])
    with open(os.path.join(OUT, "scope.png"), "wb") as f:
        f.write(shot)
    colours = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd"]
    counts = count_colours(shot, colours)
    print("scope-browser: trace pixels in the screenshot:", counts)
    if not all(n >= 100 for n in counts.values()):
        fail("the screenshot's traces are empty: %s" % counts)
    # The CSV export of the window: a header and one row per bucket and channel.
    csv = js("windowCsv()")
    rows = csv.strip().split("\n")
    if not rows[1].startswith("t_s,tick,channel,mode,events,y_true_m_min") or len(rows) < 500:
        fail("the CSV export is short or malformed: %d lines" % len(rows))
    # Pause freezes the window while the buckets keep arriving; run resumes.
    js("document.getElementById('pause').click(), true")
    end0, n0 = js("[window.scopeStats.frozen.end, window.scopeStats.buckets]")
    wait("buckets while paused", "window.scopeStats.buckets > %d + 100" % n0)
    if js("window.scopeStats.frozen && window.scopeStats.frozen.end") != end0:
        fail("the paused window moved")
    js("document.getElementById('pause').click(), true")
    if js("window.scopeStats.frozen") is not None:
        fail("run did not resume")
    # The PNG export is the canvas as a PNG.
    if not js("document.getElementById('plot').toDataURL('image/png').startsWith('data:image/png;base64,')"):
        fail("the canvas does not export as PNG")
    # The trigger on a reference step: armed on channel 0, a step from 10 to 5 um freezes a
    # 0.1 s window with the step at a tenth of it (the README's screenshot).
    js("(() => { document.getElementById('window').value = '0.1'; const t = document.getElementById('trig');"
       "t.value = 'y_ref_m'; t.onchange(); return true; })()")
    time.sleep(0.3)
    if js("window.scopeStats.trig") != "arm":
        fail("the trigger did not arm")
    cli("ref", "step", "5um")
    wait("the triggered window", "!!window.scopeStats.frozen", 10)
    lo, hi = js("""(() => { const r = window.scopeStats.frozen.ch[0].y_ref_m;
        return [Math.min(...r[0].filter(v => v === v)) * 1e6, Math.max(...r[1].filter(v => v === v)) * 1e6]; })()""")
    if not (abs(lo - 5.0) < 1e-6 and abs(hi - 10.0) < 1e-6):
        fail("the triggered window does not hold the step: y_ref %.3f to %.3f um" % (lo, hi))
    print("scope-browser: triggered:", js("document.getElementById('trigstate').textContent"))
    shot = base64.b64decode(cdp.call("Page.captureScreenshot", {"format": "png"}, session=sess)["data"])
    with open(os.path.join(OUT, "scope-trigger.png"), "wb") as f:
        f.write(shot)
    # In observe, on a U step 0 to 20 V: the 581 Hz ringing of y_hat and y_true as an envelope
    # in a 50 ms window (the README's screenshot, docs/scope.png).
    cli("mode", "observe")
    cli("ref", "0V")
    time.sleep(1.0)
    js("(() => { document.getElementById('window').value = '0.05'; document.getElementById('trigthr').value = '1';"
       "const t = document.getElementById('trig'); t.value = 'u_v'; t.onchange(); return true; })()")
    time.sleep(0.3)
    cli("ref", "20V")
    wait("the window triggered on U", "!!window.scopeStats.frozen", 10)
    span = js("""(() => { const u = window.scopeStats.frozen.ch[0].u_v;
        return [Math.min(...u[0]), Math.max(...u[1])]; })()""")
    if not (span[0] < 1.0 and span[1] > 19.0):
        fail("the U-triggered window does not hold the 0 to 20 V step: %s" % span)
    time.sleep(0.2)
    shot = base64.b64decode(cdp.call("Page.captureScreenshot", {"format": "png"}, session=sess)["data"])
    with open(os.path.join(OUT, "scope-ringing.png"), "wb") as f:
        f.write(shot)
    js("(() => { const t = document.getElementById('trig'); t.value = 'off'; t.onchange(); "
       "document.getElementById('window').value = '1'; return true; })()")
    # The fault banner on an injected fault (a persistent ADC read error faults at the 11th).
    if not js("document.getElementById('fault').hidden"):
        fail("a fault banner is shown before any fault")
    cli("sim", "fault", "adc-read-error")
    banner = wait("the fault banner",
                  "(() => { const f = document.getElementById('fault'); return !f.hidden && f.textContent; })()", 20)
    print("scope-browser: banner:", banner)
    if "ADC" not in banner:
        fail("the banner does not say why: " + banner)
    wait("the fault in the buckets", "window.scopeStats.lastBucketMode[0] === 'fault'", 10)
    shot = base64.b64decode(cdp.call("Page.captureScreenshot", {"format": "png"}, session=sess)["data"])
    with open(os.path.join(OUT, "scope-fault.png"), "wb") as f:
        f.write(shot)
    red = count_colours(shot, ["#cc0000"])["#cc0000"]
    if red < 1000:
        fail("the screenshot shows no banner (%d banner pixels)" % red)
    cli("sim", "fault", "clear")
    cli("clear-fault")
    with open(os.path.join(OUT, "page-stats.json"), "w") as f:
        json.dump(stats, f, indent=1)
    print("scope-browser: page stats:", json.dumps(stats))
    print("scope-browser: ok")
finally:
    cdp.close()
