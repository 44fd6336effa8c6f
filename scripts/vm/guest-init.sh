#!/bin/sh
# /init of the comedi VM test's guest (busybox). Prints @@ lines that
# scripts/comedi-vm-test.sh reads; @@FAIL marks a failed check.
export PATH=/bin:/sbin:/usr/bin:/usr/sbin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
mount -t tmpfs tmpfs /tmp
mount -t tmpfs tmpfs /run
mkdir -p /dev/shm && mount -t tmpfs shm /dev/shm
. /etc/vm.env
FAIL=0
step() { echo "@@STEP $* (guest uptime $(cut -d' ' -f1 /proc/uptime) s)"; }
bad() { echo "@@FAIL $*"; FAIL=$((FAIL + 1)); }
DEV=/dev/comedi0

step "kernel"
echo "@@UNAME_V $(uname -r) $(uname -v)"
echo "@@REALTIME $(cat /sys/kernel/realtime 2>/dev/null || echo missing)"
echo "@@CPUS $(grep -c ^processor /proc/cpuinfo), clocksource $(cat /sys/devices/system/clocksource/clocksource0/current_clocksource)"

step "modules and attach"
modprobe comedi comedi_num_legacy_minors=4 || bad "modprobe comedi"
modprobe comedi_test || bad "modprobe comedi_test"
comedi_config $DEV comedi_test 1000000,100000 || bad "comedi_config $DEV comedi_test"
cat /proc/comedi
ls -l /dev/comedi*

step "probe"
if selfsense-comedi-probe $DEV > /tmp/probe.txt 2>&1; then
	cat /tmp/probe.txt
	grep -q 'driver comedi_test' /tmp/probe.txt || bad "probe: no driver line"
	grep -q 'subdevice 0: AI, 8 channels, maxdata 65535' /tmp/probe.txt || bad "probe: AI subdevice"
	grep -q 'subdevice 1: AO, 8 channels, maxdata 65535' /tmp/probe.txt || bad "probe: AO subdevice"
	grep -q '^\[\[backend.comedi.channel\]\]' /tmp/probe.txt || bad "probe: no suggested config"
else
	cat /tmp/probe.txt
	bad "probe exited non-zero"
fi

# A node without a board (legacy minor 1) is refused with the reason.
if selfsense-comedi-probe /dev/comedi1 > /tmp/unattached.txt 2>&1; then
	bad "probe of the unattached /dev/comedi1 succeeded"
else
	cat /tmp/unattached.txt
	grep -q 'no board attached' /tmp/unattached.txt || bad "unattached device message"
fi

step "permissions (non-root service user)"
# As loaded, the node is root-only: the user is told which key and what to do.
if su -s /bin/sh selfsense -c "selfsense-comedi-probe $DEV" > /tmp/perm.txt 2>&1; then
	bad "non-root probe succeeded on a root-only device node"
else
	cat /tmp/perm.txt
	grep -q 'permission denied' /tmp/perm.txt || bad "permission error message"
fi
# What systemd/99-selfsense-comedi.rules does under udev: group selfsense, mode 0660.
grep -v '^#' /etc/99-selfsense-comedi.rules | grep -q 'GROUP="selfsense", MODE="0660"' || bad "udev rule does not give group selfsense mode 0660"
chgrp selfsense /dev/comedi* && chmod 0660 /dev/comedi*
su -s /bin/sh selfsense -c "selfsense-comedi-probe $DEV" > /tmp/perm2.txt 2>&1 || { cat /tmp/perm2.txt; bad "non-root probe with the udev rule's permissions"; }
grep -q 'driver comedi_test' /tmp/perm2.txt && echo "@@OK the service user opens $DEV with the rule's permissions"

step "loopback through the safe backend (rate $RATE_HZ Hz, $LOOP_SECONDS s, SCHED_FIFO 80)"
selfsense-comedi-loopback $DEV "$RATE_HZ" "$LOOP_SECONDS" 80 || bad "loopback"

step "daemon"
if [ -x /usr/bin/selfsensed ] && [ -x /usr/bin/selfsense ]; then
	. /etc/guest-daemon.sh
else
	echo "@@SKIP daemon: selfsensed/selfsense not given (SELFSENSED_BIN, SELFSENSE_BIN, DAEMON_CONFIG)"
fi

step "cyclictest (period $PERIOD_US us, $CT_LOOPS loops, SCHED_FIFO 80, one thread per CPU)"
cyclictest -m -S -d 0 -p 80 -i "$PERIOD_US" -l "$CT_LOOPS" -q > /tmp/ct.txt 2>&1 || bad "cyclictest"
sed 's/^/@@CT /' /tmp/ct.txt

echo "@@DONE fail=$FAIL guest_uptime=$(cut -d' ' -f1 /proc/uptime)s"
sync
poweroff -f
