# Sourced by guest-init.sh when /usr/bin/selfsensed and /usr/bin/selfsense exist.
# The real daemon with the Comedi backend against comedi_test's loopback.
#
# Inputs: /etc/selfsense/selfsense.toml (scripts/vm/selfsensed-vm.toml with sample_rate_hz =
#   $RATE_HZ: [backend.comedi] device /dev/comedi0, AO 1/0 -> AI 0/0 loopback, overrun_limit 0),
#   /etc/selfsense/paper-actuator.toml. DAEMON_OBS_S / DAEMON_CTL_S: seconds in each mode.
# Helpers: bad "msg" marks a failure; selfsense-comedi-probe DEV --read-ai 0 prints the AI code
#   of channel 0 (= the last AO code written, via the loopback) without writing anything.
# Runs as the service user, like the systemd unit would. comedi_test's loopback makes U_o the
# DAC's own output: the observer's estimates are meaningless, only function is checked.
FAIL_BEFORE_DAEMON=$FAIL
OBS_S=${DAEMON_OBS_S:-2}
CTL_S=${DAEMON_CTL_S:-2}
# What the systemd unit gives the service: RuntimeDirectory, StateDirectory, LimitRTPRIO,
# LimitMEMLOCK (rlimits are inherited through su).
mkdir -p /run/selfsense /var/lib/selfsense && chown selfsense:selfsense /run/selfsense /var/lib/selfsense
ulimit -r 90 2>/dev/null || echo "@@INFO ulimit -r not supported by this shell"
ulimit -l unlimited 2>/dev/null || true
D="su -s /bin/sh selfsense -c"
# One CLI call as the service user; its output is kept in /tmp/cli.txt and shown.
cli() { # what args...
	local what=$1; shift
	if $D "selfsense $*" > /tmp/cli.txt 2>&1; then sed 's/^/  /' /tmp/cli.txt; return 0; fi
	sed 's/^/  /' /tmp/cli.txt; bad "daemon: $what (selfsense $*)"; return 1
}
$D "selfsensed --config /etc/selfsense/selfsense.toml --check" || bad "daemon: selfsensed --check refuses the config"
$D "exec selfsensed --config /etc/selfsense/selfsense.toml > /tmp/selfsensed.log 2>&1" &
DPID=$!
# Running and not yet a zombie (kill -0 succeeds on an unreaped child).
alive() { [ -e /proc/$DPID ] && [ "$(cut -d' ' -f3 /proc/$DPID/stat 2>/dev/null)" != Z ]; }
i=0
until $D "selfsense status" > /tmp/status.txt 2>&1; do
	i=$((i + 1))
	if [ $i -ge 100 ] || ! alive; then bad "daemon: no answer to 'selfsense status' (daemon alive: $(alive && echo yes || echo no))"; break; fi
	sleep 0.2
done
sed 's/^/  /' /tmp/status.txt
grep -q '^selfsensed: active' /tmp/status.txt || bad "daemon: status does not report active"
grep -q 'backend comedi' /tmp/status.txt || bad "daemon: status does not name the comedi backend"
cli probe probe $DEV && { grep -q 'driver comedi_test' /tmp/cli.txt || bad "daemon: selfsense probe output"; }

# Observation (open-loop voltage), then control (a 1 um step), recorded across both.
REC=/var/lib/selfsense/recordings/vm-rec   # daemon.recording_dir of selfsensed-vm.toml
cli "record start" record start vm-rec
cli "mode observe" mode observe
cli "ref 2V" ref 2V
sleep "$OBS_S"
cli status status
grep -qE '^0 +observe ' /tmp/cli.txt || bad "daemon: channel 0 not in observe mode"
cli "mode control" mode control
cli "ref step 1um" ref step 1um
sleep "$CTL_S"
cli status status
cp /tmp/cli.txt /tmp/status-control.txt
grep -qE '^0 +control ' /tmp/cli.txt || bad "daemon: channel 0 not in control mode"
grep -q '^selfsensed: active' /tmp/cli.txt || bad "daemon: not active after the control run"
# The simulated plant's commands are refused on the card, and the loop goes on.
if $D "selfsense sim fault adc-read-error --ticks 5" > /tmp/simfault.txt 2>&1; then
	bad "daemon: sim fault was accepted on the comedi backend"
elif grep -q "this daemon drives the comedi backend" /tmp/simfault.txt; then
	echo "  sim fault refused: $(tail -1 /tmp/simfault.txt)"
else
	cat /tmp/simfault.txt; bad "daemon: sim fault refused without naming the backend"
fi
cli "record stop" record stop
ls -l $REC.csv $REC.meta.json || bad "daemon: no recording written"

# The recording: header, one row per tick (a gap only where the dropped column counts it),
# both modes, the 2 V command and its loopback (U_o = U / hv_gain on the card's AI 0).
if [ -s $REC.csv ]; then
	awk -F, -v rate="$RATE_HZ" '
		NR == 1 { for (i = 1; i <= NF; i++) c[$i] = i
			if (!("tick" in c) || !("mode" in c) || !("dropped" in c) || !("u_v" in c) || !("uo_v" in c)) { print "@@FAIL daemon: recording header: " $0; bad = 1 }
			next }
		{ n++; t = $c["tick"]; d = $c["dropped"]; m = $c["mode"]
			if (n > 1 && t - prev - 1 != d + 0) { gaps++ }
			drops += d; prev = t; seen[m]++
			u = $c["u_v"]; is2 = (u - 2 < 1e-3 && 2 - u < 1e-3)
			# Sample first, then write: tick k reads tick k-1 output, so check rows after a 2 V row.
			if (m == "observe" && is2) { at2++; if (was2 && ($c["uo_v"] * 20 - 2 > 0.02 || 2 - $c["uo_v"] * 20 > 0.02)) lb++ }
			was2 = is2 }
		END {
			printf "@@DAEMON recording %d rows, ticks %d..%d, %d dropped, %d uncounted gaps, observe %d rows (%d at 2 V, %d with U_o != U/20), control %d rows\n", n, first, prev, drops, gaps, seen["observe"], at2, lb, seen["control"]
			if (bad) exit 1
			if (n < rate) { print "@@FAIL daemon: recording has only " n " rows"; exit 1 }
			if (gaps) { print "@@FAIL daemon: recording has " gaps " tick gaps not counted as dropped"; exit 1 }
			if (!seen["observe"] || !seen["control"]) { print "@@FAIL daemon: recording lacks observe or control rows"; exit 1 }
			if (at2 < 1) { print "@@FAIL daemon: no observe row at U = 2 V"; exit 1 }
			if (lb) { print "@@FAIL daemon: U_o is not the looped-back U/20 in " lb " rows"; exit 1 }
		}
		NR == 2 { first = $c["tick"] }' $REC.csv > /tmp/rec-check.txt
	arc=$?
	cat /tmp/rec-check.txt
	grep -q '@@FAIL' /tmp/rec-check.txt && FAIL=$((FAIL + 1))
	[ $arc = 0 ] || grep -q '@@FAIL' /tmp/rec-check.txt || bad "daemon: recording check exited $arc"
else
	bad "daemon: recording $REC.csv is empty"
fi

# The loop's latency statistics, next to cyclictest's below.
if $D "selfsense stats" > /tmp/stats.txt 2>&1; then sed 's/^/@@DAEMON stats /' /tmp/stats.txt; else cat /tmp/stats.txt; bad "daemon: selfsense stats"; fi
grep -q '^loop: [1-9][0-9]* ticks' /tmp/stats.txt || bad "daemon: stats show no ticks"
grep '^real-time' /tmp/status-control.txt | sed 's/^/@@DAEMON /'
cli shutdown shutdown
i=0
while alive && [ $i -lt 100 ]; do sleep 0.1; i=$((i + 1)); done
if alive; then bad "daemon: still running 10 s after shutdown"; kill -9 $DPID; fi
wait $DPID; rc=$?
[ $rc = 0 ] || bad "daemon: exit status $rc after shutdown"
sed 's/^/@@DAEMON log /' /tmp/selfsensed.log | tail -20
# 0 V at the piezo after shutdown: AO 0 holds the mid-scale code, seen on AI 0.
selfsense-comedi-probe $DEV --read-ai 0 | tee /tmp/after.txt
grep -q '@@AI ch0=32768' /tmp/after.txt || bad "daemon: AO 0 not at the 0 V code after shutdown"
if [ "$FAIL" = "$FAIL_BEFORE_DAEMON" ]; then echo "@@DAEMON PASS"; else echo "@@DAEMON FAIL"; fi
