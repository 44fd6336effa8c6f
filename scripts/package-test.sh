#!/usr/bin/env bash
# CI test of the Debian package (root, on a machine without the package): build it
# (scripts/package.sh, lintian clean), install it with dpkg, check what went where (binaries,
# unit, udev rule, conffiles, user and group, state directory, man pages, completions), run
# `systemd-analyze verify` on the installed unit and `selfsensed --check` on the installed
# config as the service user, run the installed daemon on the simulated plant as that user
# and record into the state directory, reinstall over a changed conffile, remove (conffiles,
# user and recordings stay), purge, and check that nothing of the package is left.
#
#   sudo scripts/package-test.sh        # about 1 min once target/vm holds the binaries
#
# Environment: PROFILE (default vm), as scripts/package.sh. Needs the packages of
# scripts/deps.sh (dpkg-dev, lintian, systemd, man-db, libcomedi-dev, adduser).
set -euo pipefail
cd "$(dirname "$0")/.."
t0=$(date +%s)
step() { printf '  package-test: %s\n' "$*"; }
die() { echo "package-test.sh: FAIL: $*" >&2; exit 1; }
trap 'echo "package-test.sh: failed at line $LINENO" >&2' ERR

[ "$(id -u)" = 0 ] || die "needs root (it installs and purges the package)"
# dpkg's state of the package: empty or not-installed when it is not here.
state() { dpkg-query -W -f='${db:Status-Status}' selfsense 2>/dev/null || true; }
case $(state) in
'' | not-installed) ;;
*) die "the package selfsense is here already ($(state)): purge it first (dpkg --purge selfsense)" ;;
esac
if getent passwd selfsense >/dev/null || getent group selfsense >/dev/null; then
	die "a user or group selfsense exists (scripts/install.sh?): the purge test would delete it"
fi
for d in /etc/selfsense /var/lib/selfsense; do
	[ ! -e "$d" ] || die "$d exists (scripts/install.sh?): the purge test would delete it"
done

installed=0
work=$(mktemp -d)
cleanup() {
	if [ "$installed" = 1 ]; then
		echo "package-test.sh: purging the package after the failure" >&2
		dpkg --purge selfsense >/dev/null 2>&1 || true
	fi
	if [ -n "${daemon:-}" ]; then
		kill "$daemon" 2>/dev/null || true
	fi
	rm -rf "$work"
}
trap cleanup EXIT

step "build (scripts/package.sh, lintian)"
LINTIAN=1 scripts/package.sh "$work" >"$work/build.log" 2>&1 || { cat "$work/build.log" >&2; die "scripts/package.sh"; }
deb=$(tail -1 "$work/build.log")
[ -f "$deb" ] || die "no package: $deb"
# Every file (not directory) of the package, for the purge check.
dpkg-deb -c "$deb" | awk '$1 !~ /^d/ {print $6}' | sed 's#^\./#/#' >"$work/contents"
[ "$(wc -l <"$work/contents")" -gt 20 ] || die "the package holds $(wc -l <"$work/contents") files"

step "install $(basename "$deb") with dpkg"
installed=1
dpkg -i "$deb" >"$work/install.log" 2>&1 || { cat "$work/install.log" >&2; die "dpkg -i"; }
[ "$(state)" = installed ] || die "not installed: $(state)"

step "files in place"
for f in /usr/bin/selfsensed /usr/bin/selfsense; do
	[ -x "$f" ] || die "$f missing"
done
/usr/bin/selfsensed --version | grep -q '^selfsensed ' || die "selfsensed --version"
/usr/bin/selfsense --version | grep -q '^selfsense ' || die "selfsense --version"
unit=/lib/systemd/system/selfsensed.service
[ -f "$unit" ] || die "$unit missing"
grep -q '^ExecStart=/usr/bin/selfsensed --config /etc/selfsense/selfsensed.toml$' "$unit" || die "ExecStart of $unit"
! grep -v "^#" "$unit" | grep -q /usr/local || die "$unit names /usr/local"
grep -q '^ProtectSystem=strict$' "$unit" && grep -q '^StateDirectory=selfsense$' "$unit" || die "sandboxing of $unit"
[ -f /lib/udev/rules.d/99-selfsense-comedi.rules ] || die "udev rule missing"
for f in /etc/selfsense/selfsensed.toml /etc/selfsense/paper-actuator.toml; do
	dpkg-query -W -f='${Conffiles}\n' selfsense | grep -q " $f " || die "$f is not a conffile"
done
grep -q '^kind = "comedi"' /etc/selfsense/selfsensed.toml || die "/etc/selfsense/selfsensed.toml is not the bench (Comedi) config"
grep -q '^recording_dir = "/var/lib/selfsense/recordings"' /etc/selfsense/selfsensed.toml || die "recording_dir"
for f in copyright changelog.gz README.md daemon.md examples/selfsensed-sim.toml; do
	[ -f "/usr/share/doc/selfsense/$f" ] || die "/usr/share/doc/selfsense/$f missing"
done

step "user and group selfsense, state directory"
getent group selfsense >/dev/null || die "no group selfsense"
IFS=: read -r _ _ uid gid _ home shell < <(getent passwd selfsense)
[ "$uid" -lt 1000 ] || die "selfsense is not a system user (uid $uid)"
[ "$gid" = "$(getent group selfsense | cut -d: -f3)" ] || die "primary group of selfsense"
[ "$home" = /var/lib/selfsense ] && [ "$shell" = /usr/sbin/nologin ] || die "home $home, shell $shell"
for d in /var/lib/selfsense /var/lib/selfsense/recordings; do
	[ "$(stat -c %U:%G:%a "$d")" = selfsense:selfsense:750 ] || die "$d: $(stat -c %U:%G:%a "$d")"
done

step "man pages and completions"
for m in selfsensed selfsense selfsense-record-start; do
	f=/usr/share/man/man1/$m.1.gz
	[ -f "$f" ] || die "$f missing"
	MANWIDTH=80 man -l "$f" 2>/dev/null | grep -q "EXIT STATUS" || die "man -l $f has no EXIT STATUS"
done
MANWIDTH=80 man -l /usr/share/man/man1/selfsensed.1.gz 2>/dev/null | grep -q 'bad arguments' || die "selfsensed(1) lacks exit 64"
[ "$(man -w selfsensed)" = /usr/share/man/man1/selfsensed.1.gz ] || die "man -w selfsensed: $(man -w selfsensed)"
for b in selfsense selfsensed; do
	grep -q "complete -F _$b" "/usr/share/bash-completion/completions/$b" || die "bash completion of $b"
	head -1 "/usr/share/zsh/vendor-completions/_$b" | grep -q "#compdef $b" || die "zsh completion of $b"
	grep -q "complete -c $b" "/usr/share/fish/vendor_completions.d/$b.fish" || die "fish completion of $b"
done
# The bash completion works: it offers the subcommands.
out=$(bash -c 'source /usr/share/bash-completion/completions/selfsense
	COMP_WORDS=(selfsense rec); COMP_CWORD=1; COMP_LINE="selfsense rec"; COMP_POINT=${#COMP_LINE}
	_selfsense selfsense rec selfsense; echo "${COMPREPLY[@]}"')
[ "$out" = record ] || die "bash completion of 'selfsense rec' gave '$out'"

step "systemd-analyze verify $unit"
if ! systemd-analyze verify "$unit" >"$work/verify.log" 2>&1; then
	cat "$work/verify.log" >&2
	die "systemd-analyze verify"
fi
! grep -q selfsensed "$work/verify.log" || { cat "$work/verify.log" >&2; die "systemd-analyze verify warns"; }

step "selfsensed --check on the installed configs, as the service user"
for c in /etc/selfsense/selfsensed.toml /usr/share/doc/selfsense/examples/selfsensed-sim.toml \
	/usr/share/doc/selfsense/examples/selfsensed-gripper.toml; do
	runuser -u selfsense -- selfsensed --check --config "$c" >"$work/check.log" 2>&1 ||
		{ cat "$work/check.log" >&2; die "selfsensed --check --config $c"; }
	grep -q "config OK" "$work/check.log" || die "--check $c: no 'config OK'"
done
rc=0
selfsensed --bogus >/dev/null 2>&1 || rc=$?
[ $rc = 64 ] || die "selfsensed --bogus exited $rc, not 64"

step "the installed daemon on the simulated plant, as the service user, recording"
run=$work/run
install -d -o selfsense -g selfsense -m 0750 "$run"
sock=$run/selfsensed.sock
runuser -u selfsense -- selfsensed --config /usr/share/doc/selfsense/examples/selfsensed-sim.toml \
	--socket "$sock" >"$work/daemon.log" 2>&1 &
daemon=$!
for _ in $(seq 100); do
	[ -S "$sock" ] && break
	kill -0 "$daemon" 2>/dev/null || { cat "$work/daemon.log" >&2; die "the daemon exited at start"; }
	sleep 0.1
done
[ -S "$sock" ] || { cat "$work/daemon.log" >&2; die "no socket after 10 s"; }
cli() { runuser -u selfsense -- selfsense "$@" --socket "$sock"; }
cli status >/dev/null || die "selfsense status"
cli record start >"$work/rec.log" || die "record start into recording_dir"
sleep 0.5
cli record stop >>"$work/rec.log" || die "record stop"
ls /var/lib/selfsense/recordings/*.csv >/dev/null 2>&1 || { cat "$work/rec.log" >&2; die "no recording in /var/lib/selfsense/recordings"; }
cli shutdown >/dev/null || die "selfsense shutdown"
rc=0
wait "$daemon" || rc=$?
daemon=
[ $rc = 0 ] || { cat "$work/daemon.log" >&2; die "the daemon exited $rc"; }

step "reinstall over a changed conffile, enable the unit"
echo "# changed by the administrator" >>/etc/selfsense/selfsensed.toml
dpkg -i --force-confold "$deb" >"$work/install.log" 2>&1 || { cat "$work/install.log" >&2; die "dpkg -i (reinstall)"; }
tail -1 /etc/selfsense/selfsensed.toml | grep -q "changed by the administrator" || die "the changed conffile was replaced"
systemctl enable selfsensed.service >/dev/null 2>&1 || true
wants=/etc/systemd/system/multi-user.target.wants/selfsensed.service
[ -L "$wants" ] || ln -s "$unit" "$wants"

step "remove: binaries go, conffiles, user and recordings stay"
dpkg -r selfsense >"$work/remove.log" 2>&1 || { cat "$work/remove.log" >&2; die "dpkg -r"; }
[ ! -e /usr/bin/selfsensed ] && [ ! -e "$unit" ] || die "files left after remove"
[ "$(state)" = config-files ] || die "after remove: $(state)"
[ -f /etc/selfsense/selfsensed.toml ] && getent passwd selfsense >/dev/null || die "remove took the config or the user"
ls /var/lib/selfsense/recordings/*.csv >/dev/null 2>&1 || die "remove took the recordings"

step "purge: nothing of the package is left"
dpkg --purge selfsense >"$work/purge.log" 2>&1 || { cat "$work/purge.log" >&2; die "dpkg --purge"; }
installed=0
case $(state) in
'' | not-installed) ;;
*) die "dpkg still has the package: $(state)" ;;
esac
while read -r f; do
	[ ! -e "$f" ] || die "$f left after purge"
done <"$work/contents"
for p in /etc/selfsense /var/lib/selfsense /usr/share/doc/selfsense "$wants"; do
	[ ! -e "$p" ] && [ ! -L "$p" ] || die "$p left after purge"
done
getent passwd selfsense >/dev/null && die "user selfsense left after purge"
getent group selfsense >/dev/null && die "group selfsense left after purge"
left=$(find /etc /var/lib /lib/systemd /lib/udev /usr/bin /usr/share/man /usr/share/doc \
	/usr/share/bash-completion /usr/share/zsh /usr/share/fish -name '*selfsense*' 2>/dev/null || true)
[ -z "$left" ] || die "left after purge: $left"

step "passed in $(($(date +%s) - t0)) s"
