# Sourced by guest-init.sh when /usr/bin/selfsensed and /usr/bin/selfsense exist.
# The real daemon with the Comedi backend against comedi_test's loopback.
#
# ==================== DAEMON HOOK: the lead completes the CLI commands below ====================
# Inputs: /etc/selfsense/selfsense.toml (DAEMON_CONFIG on the host, with
#   [backend.comedi] device = "/dev/comedi0", AO 1/0 -> AI 0/0 loopback, sample_rate_hz = $RATE_HZ
#   or the daemon's own rate option), /etc/selfsense/paper-actuator.toml.
# Helpers: bad "msg" marks a failure; selfsense-comedi-probe DEV --read-ai 0 prints the AI code
#   of channel 0 (= the last AO code written, via the loopback) without writing anything.
# Runs as the service user, like the systemd unit would. The CLI verbs below follow the
# protocol crate's requests (status, mode observe|control|off, record, shutdown); adjust the
# spelling to the final CLI. Only the lines marked ADJUST are guesses.
FAIL_BEFORE_DAEMON=$FAIL
# What the systemd unit gives the service: RuntimeDirectory, StateDirectory, LimitRTPRIO,
# LimitMEMLOCK (rlimits are inherited through su).
mkdir -p /run/selfsense /var/lib/selfsense && chown selfsense:selfsense /run/selfsense /var/lib/selfsense
ulimit -r 90 2>/dev/null || echo "@@INFO ulimit -r not supported by this shell"
ulimit -l unlimited 2>/dev/null || true
D="su -s /bin/sh selfsense -c"
$D "selfsensed --config /etc/selfsense/selfsense.toml > /tmp/selfsensed.log 2>&1" &  # ADJUST
DPID=$!
i=0
until $D "selfsense status" > /tmp/status.txt 2>&1; do
	i=$((i + 1)); [ $i -ge 50 ] && { bad "daemon: no answer to 'selfsense status' after 10 s"; break; }
	sleep 0.2
done
cat /tmp/status.txt
$D "selfsense probe $DEV" > /tmp/cli-probe.txt 2>&1 || bad "daemon: selfsense probe"
grep -q 'driver comedi_test' /tmp/cli-probe.txt || bad "daemon: selfsense probe output"
# Observation, then control, recording across both.
$D "selfsense mode observe" || bad "daemon: mode observe"
$D "selfsense record start /tmp/rec" || bad "daemon: record start"  # ADJUST
sleep 2
$D "selfsense mode control" || bad "daemon: mode control"
sleep 2
$D "selfsense record stop" || bad "daemon: record stop"
ls -l /tmp/rec* 2>/dev/null || bad "daemon: no recording written"
# ADJUST: the loop's latency statistics, as the CLI shows them.
$D "selfsense stats" 2>&1 | sed 's/^/@@DAEMON stats /'
$D "selfsense shutdown" || bad "daemon: shutdown"
wait $DPID; rc=$?
[ $rc = 0 ] || bad "daemon: exit status $rc"
sed 's/^/@@DAEMON log /' /tmp/selfsensed.log | tail -20
# 0 V at the piezo after shutdown: AO 0 holds the mid-scale code, seen on AI 0.
selfsense-comedi-probe $DEV --read-ai 0 | tee /tmp/after.txt
grep -q '@@AI ch0=32768' /tmp/after.txt || bad "daemon: AO 0 not at the 0 V code after shutdown"
if [ "$FAIL" = "$FAIL_BEFORE_DAEMON" ]; then echo "@@DAEMON PASS"; else echo "@@DAEMON FAIL"; fi
# ================================== end of DAEMON HOOK ==================================
