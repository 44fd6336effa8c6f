#!/usr/bin/env bash
# comedi-vm-test.sh: the Comedi backend against the real kernel driver, in Debian's PREEMPT_RT
# kernel under QEMU.
#
# Boots linux-image-rt-amd64 (downloaded, not installed) with a busybox initramfs that holds
# comedilib, cyclictest and the project's binaries; loads comedi + comedi_test, attaches the
# device (comedi_test loops each AO channel back to the AI channel of the same number on
# synchronous reads), and runs inside the guest (scripts/vm/guest-init.sh):
#   probe            the backend's probe report of /dev/comedi0 (example `probe`)
#   permissions      a non-root user is refused with the config-key message, then allowed
#                    once the device has the mode/group the udev rule gives it
#   loopback         the safe backend end to end (example `loopback`): open errors, codes
#                    vs comedilib, sample-then-write in one insn list, clamp, periodic loop
#                    at RATE_HZ with latency statistics, 0 V code on drop and on panic
#   daemon           the real selfsensed (feature comedi) as the service user, driven by the
#                    selfsense CLI (scripts/vm/guest-daemon.sh, config scripts/vm/selfsensed-vm.toml):
#                    status active, probe, observe at 2 V, control with a 1 um step, a CSV
#                    recording with a row per tick, stats, shutdown exit 0 and AO 0 at 0 V
#   cyclictest       the guest's own latency figures
# and prints one verdict line; exit status 0 only if everything passed.
#
# Run as root (apt-get for missing packages, /dev/kvm). Env knobs:
#   ACCEL=auto|kvm|tcg   auto: KVM only if /dev/kvm is usable and the CPU has vmx/svm
#   RATE_HZ              loop rate in the guest (default 20000 with KVM, 1000 under TCG)
#   LOOP_SECONDS=4       length of the periodic loopback run
#   CT_LOOPS             cyclictest loops (default 4 s worth at the loop period)
#   SMP=2 MEM=512        guest CPUs / MiB
#   VM_TIMEOUT=240       hard limit of the guest run, seconds
#   BUILD=1              build the examples, selfsensed and selfsense in one cargo run
#                        (profile $PROFILE, features hardware/comedi); 0: use the *_BIN below
#   PROFILE=vm           cargo profile (root Cargo.toml: release without the single-unit LTO)
#   PROBE_BIN, LOOPBACK_BIN        the examples (default: $CARGO_TARGET_DIR/$PROFILE/examples)
#   DAEMON=1             run the daemon step; 0: skip it
#   SELFSENSED_BIN, SELFSENSE_BIN  the daemon and the CLI, both with feature comedi
#                                  (default: $CARGO_TARGET_DIR/$PROFILE/)
#   DAEMON_CONFIG        the daemon's config (default scripts/vm/selfsensed-vm.toml; its
#                        sample_rate_hz is set to RATE_HZ); DAEMON_OBS_S=2 DAEMON_CTL_S=2
#                        seconds in observe and in control
#   CACHE=/var/cache/selfsense-vm   kernel package and its unpacked kernel and comedi modules
#   KEEP=0               keep the work directory
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

ACCEL=${ACCEL:-auto}
LOOP_SECONDS=${LOOP_SECONDS:-4}
SMP=${SMP:-2}
MEM=${MEM:-512}
VM_TIMEOUT=${VM_TIMEOUT:-240}
BUILD=${BUILD:-1}
PROFILE=${PROFILE:-vm}
DAEMON=${DAEMON:-1}
DAEMON_OBS_S=${DAEMON_OBS_S:-2}
DAEMON_CTL_S=${DAEMON_CTL_S:-2}
CACHE=${CACHE:-/var/cache/selfsense-vm}
KEEP=${KEEP:-0}

T0=$(date +%s.%N)
el() { awk -v a="$T0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
log() { echo "[vm-test +$(el)s] $*" >&2; }
verdict() { # PASS|FAIL text
	echo "VERDICT: $1: $2 (accel=${ACCEL}, rate=${RATE_HZ:-?} Hz, wall $(el) s)"
	[ "$1" = PASS ] && exit 0
	exit 1
}

[ "$(id -u)" = 0 ] || verdict FAIL "run as root"

# ------------------------------------------------------------------ packages
PKGS="qemu-system-x86 busybox-static rt-tests libcomedi0 libcomedi-dev cpio kmod xz-utils"
missing=""
for p in $PKGS; do
	dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
	log "installing:$missing"
	export DEBIAN_FRONTEND=noninteractive
	apt-get update -qq
	# shellcheck disable=SC2086
	apt-get install -y -qq --no-install-recommends $missing >/dev/null
fi

# ------------------------------------------------------------------ accelerator and rate
if [ "$ACCEL" = auto ]; then
	if [ -r /dev/kvm ] && [ -w /dev/kvm ] && grep -qwE 'vmx|svm' /proc/cpuinfo; then ACCEL=kvm; else ACCEL=tcg; fi
fi
case $ACCEL in
kvm) QACCEL=(-enable-kvm -cpu host); RATE_HZ=${RATE_HZ:-20000} ;;
tcg) QACCEL=(-accel tcg,thread=multi -cpu max); RATE_HZ=${RATE_HZ:-1000} ;;
*) verdict FAIL "ACCEL must be auto, kvm or tcg" ;;
esac
PERIOD_US=$((1000000 / RATE_HZ))
CT_LOOPS=${CT_LOOPS:-$((4000000 / PERIOD_US))}
log "accelerator $ACCEL, loop rate $RATE_HZ Hz"
[ "$ACCEL" = tcg ] && log "software emulation: latency figures are reported, not judged"

# ------------------------------------------------------------------ binaries
if [ "$BUILD" = 1 ]; then
	command -v cargo >/dev/null || verdict FAIL "cargo not found (BUILD=1 needs the Rust toolchain)"
	if [ "$DAEMON" = 1 ]; then
		log "building the examples, selfsensed and selfsense (profile $PROFILE, features hardware, comedi)"
		cargo build --profile "$PROFILE" --locked -q -p selfsense-comedi -p selfsense-daemon -p selfsense-cli \
			--features selfsense-comedi/hardware,selfsense-daemon/comedi,selfsense-cli/comedi --bins --examples \
			|| verdict FAIL "cargo build of the VM binaries failed"
	else
		log "building the examples (profile $PROFILE, feature hardware)"
		cargo build --profile "$PROFILE" --locked -q -p selfsense-comedi --features hardware --examples \
			|| verdict FAIL "cargo build of the comedi examples failed"
	fi
	log "build done"
fi
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
PDIR=$TARGET/$PROFILE
[ "$PROFILE" = dev ] && PDIR=$TARGET/debug
PROBE_BIN=${PROBE_BIN:-$PDIR/examples/probe}
LOOPBACK_BIN=${LOOPBACK_BIN:-$PDIR/examples/loopback}
if [ "$DAEMON" = 1 ]; then
	SELFSENSED_BIN=${SELFSENSED_BIN:-$PDIR/selfsensed}
	SELFSENSE_BIN=${SELFSENSE_BIN:-$PDIR/selfsense}
	DAEMON_CONFIG=${DAEMON_CONFIG:-$ROOT/scripts/vm/selfsensed-vm.toml}
	[ -f "$DAEMON_CONFIG" ] || verdict FAIL "daemon config $DAEMON_CONFIG not found"
	[ -f "$ROOT/config/paper-actuator.toml" ] || verdict FAIL "config/paper-actuator.toml not found"
else
	SELFSENSED_BIN="" SELFSENSE_BIN="" DAEMON_CONFIG=""
fi
for b in "$PROBE_BIN" "$LOOPBACK_BIN" ${SELFSENSED_BIN:+"$SELFSENSED_BIN"} ${SELFSENSE_BIN:+"$SELFSENSE_BIN"}; do
	[ -x "$b" ] || verdict FAIL "binary $b not found"
done

# ------------------------------------------------------------------ work dir and kernel
W=$(mktemp -d /tmp/selfsense-vm.XXXXXX)
[ "$KEEP" = 1 ] || trap 'rm -rf "$W"' EXIT
mkdir -p "$CACHE"
KPKG=$(apt-cache depends linux-image-rt-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ { print $2; exit }')
[ -n "$KPKG" ] || { apt-get update -qq; KPKG=$(apt-cache depends linux-image-rt-amd64 | awk '/Depends: linux-image-[0-9]/ { print $2; exit }'); }
[ -n "$KPKG" ] || verdict FAIL "cannot resolve linux-image-rt-amd64 to a kernel package"
KVER=${KPKG#linux-image-}
if ! ls "$CACHE/${KPKG}"_*.deb >/dev/null 2>&1; then
	log "downloading $KPKG"
	(cd "$CACHE" && apt-get download -qq -o APT::Sandbox::User=root "$KPKG") || verdict FAIL "apt-get download $KPKG failed"
fi
# Unpack only what the guest needs (kernel, config, the comedi modules), once per kernel.
KX=$CACHE/$KVER
if [ ! -f "$KX/.complete" ]; then
	rm -rf "$KX" && mkdir -p "$KX"
	dpkg-deb --fsys-tarfile "$(ls "$CACHE/${KPKG}"_*.deb | tail -1)" |
		tar -x -C "$KX" --wildcards "./boot/vmlinuz-$KVER" "./boot/config-$KVER" \
			"./lib/modules/$KVER/kernel/drivers/comedi/*" "./lib/modules/$KVER/modules.*" ||
		verdict FAIL "cannot unpack $KPKG"
	# Boot the uncompressed vmlinux through QEMU's PVH entry: saves the in-guest
	# decompression (seconds under TCG). The bzImage payload is one xz stream.
	KZ=$KX/boot/vmlinuz-$KVER
	off=$(LC_ALL=C grep -obUaP '\xfd7zXZ\x00' "$KZ" | head -1 | cut -d: -f1)
	if [ -n "$off" ] && { tail -c +$((off + 1)) "$KZ" | xz -dc >"$KX/vmlinux" 2>/dev/null || true; } &&
		[ "$(head -c4 "$KX/vmlinux" | od -An -tx1 | tr -d ' ')" = 7f454c46 ]; then
		:
	else
		rm -f "$KX/vmlinux"
	fi
	touch "$KX/.complete"
fi
grep -q '^CONFIG_PREEMPT_RT=y' "$KX/boot/config-$KVER" || verdict FAIL "$KPKG is not a PREEMPT_RT kernel"
KIMG=$KX/vmlinux
[ -f "$KIMG" ] || { KIMG=$KX/boot/vmlinuz-$KVER; log "no vmlinux extracted, booting the bzImage"; }
log "kernel $KVER"

# ------------------------------------------------------------------ initramfs
R=$W/root
mkdir -p "$R"/{bin,sbin,usr/bin,usr/sbin,dev,proc,sys,tmp,etc/selfsense,run,var/lib/selfsense}
cp /bin/busybox "$R/bin/busybox"
for a in $("$R/bin/busybox" --list); do [ -e "$R/bin/$a" ] || ln -s busybox "$R/bin/$a"; done
copy_bin() { # host-path guest-path: the program and the shared objects ldd lists
	install -D -m755 "$1" "$R$2"
	{ ldd "$1" 2>/dev/null || true; } | awk '/=> \//{ print $3 } /^[ \t]*\/[^ ]+ \(/{ print $1 }' | while read -r lib; do
		[ -e "$R$lib" ] || install -D -m755 "$(readlink -f "$lib")" "$R$lib"
	done
}
copy_bin /usr/bin/cyclictest /usr/bin/cyclictest
copy_bin /usr/sbin/comedi_config /usr/sbin/comedi_config
copy_bin "$PROBE_BIN" /usr/bin/selfsense-comedi-probe
copy_bin "$LOOPBACK_BIN" /usr/bin/selfsense-comedi-loopback
[ -n "${SELFSENSED_BIN:-}" ] && copy_bin "$SELFSENSED_BIN" /usr/bin/selfsensed
[ -n "${SELFSENSE_BIN:-}" ] && copy_bin "$SELFSENSE_BIN" /usr/bin/selfsense
if [ -n "${DAEMON_CONFIG:-}" ]; then
	# The loop rate of this run; the rest of the config as committed.
	sed -E "s/^sample_rate_hz *= *[0-9.eE+]+/sample_rate_hz = $RATE_HZ.0/" "$DAEMON_CONFIG" >"$W/selfsense.toml"
	grep -q "^sample_rate_hz = $RATE_HZ.0" "$W/selfsense.toml" || verdict FAIL "$DAEMON_CONFIG has no [daemon] sample_rate_hz line to set"
	install -D -m644 "$W/selfsense.toml" "$R/etc/selfsense/selfsense.toml"
	# libcomedi must come along (copy_bin follows ldd): a daemon without it is a stub build.
	ldd "$SELFSENSED_BIN" | grep -q 'libcomedi\.so' || verdict FAIL "$SELFSENSED_BIN does not link libcomedi (build with --features comedi)"
	[ -n "$(find "$R" -name 'libcomedi.so*' -print -quit)" ] || verdict FAIL "libcomedi.so not copied into the initramfs"
fi
[ -f "$ROOT/config/paper-actuator.toml" ] && install -D -m644 "$ROOT/config/paper-actuator.toml" "$R/etc/selfsense/paper-actuator.toml"
# The service user of the udev rule, for the permission step.
printf 'root:x:0:0:root:/:/bin/sh\nselfsense:x:990:990:selfsense:/var/lib/selfsense:/bin/sh\n' >"$R/etc/passwd"
printf 'root:x:0:\nselfsense:x:990:\n' >"$R/etc/group"
install -m644 "$ROOT/systemd/99-selfsense-comedi.rules" "$R/etc/99-selfsense-comedi.rules"

MODSRC=$KX/lib/modules/$KVER
mods=""
add_mod() {
	local f d
	f=$(find "$MODSRC" -name "$1.ko*" | head -1)
	[ -n "$f" ] || verdict FAIL "module $1 not in $KPKG"
	case " $mods " in *" $1 "*) return ;; esac
	for d in $(modinfo -F depends "$f" | tr ',' ' '); do add_mod "$d"; done
	mods="$mods $1"
	install -D -m644 "$f" "$R/lib/modules/$KVER/${f#"$MODSRC"/}"
}
add_mod comedi_test
cp "$MODSRC"/modules.{order,builtin,builtin.modinfo} "$R/lib/modules/$KVER/" 2>/dev/null || true
depmod -b "$R" "$KVER"

cat >"$R/etc/vm.env" <<EOF_ENV
RATE_HZ=$RATE_HZ
PERIOD_US=$PERIOD_US
LOOP_SECONDS=$LOOP_SECONDS
CT_LOOPS=$CT_LOOPS
ACCEL=$ACCEL
DAEMON_OBS_S=$DAEMON_OBS_S
DAEMON_CTL_S=$DAEMON_CTL_S
EOF_ENV
install -m755 "$ROOT/scripts/vm/guest-init.sh" "$R/init"
install -m755 "$ROOT/scripts/vm/guest-daemon.sh" "$R/etc/guest-daemon.sh"
(cd "$R" && find . | cpio -o -H newc --quiet | gzip -1) >"$W/initrd.gz"
log "initramfs $(du -h "$W/initrd.gz" | cut -f1), modules:$mods"

# ------------------------------------------------------------------ run
log "booting the guest"
set +e
timeout --kill-after=10 "$VM_TIMEOUT" qemu-system-x86_64 "${QACCEL[@]}" -smp "$SMP" -m "$MEM" \
	-nographic -no-reboot -nodefaults -serial stdio -monitor none \
	-kernel "$KIMG" -initrd "$W/initrd.gz" \
	-append "console=ttyS0,115200 loglevel=4 panic=-1" </dev/null 2>&1 |
	tr -d '\r' | sed -u 's/^/[vm] /' | tee "$W/vm.log"
qrc=${PIPESTATUS[0]}
set -e
log "guest finished (qemu status $qrc)"

# ------------------------------------------------------------------ verdict
L=$W/vm.log
echo "---------------------------------------------------------------- summary"
grep -E '@@(UNAME|REALTIME|LOOP |CT |DAEMON|SKIP)' "$L" | sed 's/^\[vm\] //' || true
[ "$qrc" = 124 ] || [ "$qrc" = 137 ] && verdict FAIL "guest timed out after ${VM_TIMEOUT}s"
grep -q '@@UNAME_V.*PREEMPT_RT' "$L" || verdict FAIL "guest kernel is not PREEMPT_RT"
grep -q '@@REALTIME 1' "$L" || verdict FAIL "/sys/kernel/realtime is not 1 in the guest"
grep -q '@@DONE' "$L" || verdict FAIL "guest did not finish its steps"
if grep -q '@@FAIL' "$L"; then
	verdict FAIL "$(grep -c '@@FAIL' "$L") guest checks failed: $(grep '@@FAIL' "$L" | head -3 | sed 's/^\[vm\] @@FAIL //' | paste -sd ';')"
fi
grep -q '@@LOOPBACK PASS' "$L" || verdict FAIL "loopback test did not pass"
if [ "$DAEMON" = 1 ]; then grep -q '@@DAEMON PASS' "$L" || verdict FAIL "daemon step did not pass"; fi
grep -q '@@DONE fail=0' "$L" || verdict FAIL "a guest step failed"
verdict PASS "probe, permissions, loopback$(grep -q '@@DAEMON PASS' "$L" && echo ', daemon'), cyclictest on $KVER"
