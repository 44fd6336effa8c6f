#!/usr/bin/env bash
# Install selfsense on a bench PC from source: the binaries (release, with the Comedi backend),
# the systemd unit, a config, the service user and group, the udev rule for /dev/comedi*, the
# man pages and the shell completions. The Debian package (scripts/package.sh) installs the
# same under /usr; use one or the other.
#
#   scripts/install.sh            # Comedi bench: /etc/selfsense/selfsensed.toml from
#                                 # config/selfsensed-comedi.toml (edit it, then start)
#   scripts/install.sh --sim      # no card: the simulated plant config, no libcomedi
#
# Run it as yourself: it builds with your cargo, then runs its install part with sudo.
# Environment: PREFIX (default /usr/local). Existing files in /etc/selfsense are kept.
# Build needs: cargo; with Comedi also libcomedi-dev (Debian). Run it from the repository.
set -euo pipefail
self="$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
cd "$(dirname "$0")/.."
PREFIX=${PREFIX:-/usr/local}
SIM=0
BUILT=0
for a in "$@"; do
	case $a in
	--sim) SIM=1 ;;
	--built) BUILT=1 ;;
	-h | --help) sed -n '2,13p' "$self"; exit 0 ;;
	*) echo "install.sh: unknown option $a" >&2; exit 2 ;;
	esac
done
if [ "$(dpkg-query -W -f='${db:Status-Status}' selfsense 2>/dev/null || true)" = installed ]; then
	echo "install.sh: the Debian package selfsense is installed: remove it first (apt-get remove selfsense)" >&2
	exit 1
fi
features=()
if [ $SIM = 0 ]; then
	if ! pkg-config --exists comedilib 2>/dev/null && [ ! -e /usr/include/comedilib.h ]; then
		echo "install.sh: libcomedi-dev is missing (apt-get install libcomedi-dev), or use --sim" >&2
		exit 1
	fi
	features=(--features selfsense-daemon/comedi,selfsense-cli/comedi)
fi
target=${CARGO_TARGET_DIR:-target}/release
if [ $BUILT = 0 ]; then
	command -v cargo >/dev/null || { echo "install.sh: cargo not found: run it as the user who has Rust (it calls sudo itself)" >&2; exit 1; }
	cargo build --release --locked -p selfsense-daemon -p selfsense-cli "${features[@]}"
	if [ "$(id -u)" != 0 ]; then
		exec sudo env PREFIX="$PREFIX" CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-}" "$self" --built "$@"
	fi
fi
[ "$(id -u)" = 0 ] || { echo "install.sh: the install part needs root" >&2; exit 1; }
[ -x "$target/selfsensed" ] || { echo "install.sh: $target/selfsensed missing" >&2; exit 1; }

install -d "$PREFIX/bin" "$PREFIX/share/doc/selfsense"
install -m 0755 "$target/selfsensed" "$target/selfsense" "$PREFIX/bin/"
install -m 0644 docs/daemon.md docs/comedi.md "$PREFIX/share/doc/selfsense/"
# Man pages and completions from the binaries' clap definitions (bash-completion, Debian's
# zsh and fish search these directories under /usr/local too).
man1=$PREFIX/share/man/man1
install -d "$man1" "$PREFIX/share/bash-completion/completions" "$PREFIX/share/zsh/site-functions" \
	"$PREFIX/share/fish/vendor_completions.d"
pages=$(mktemp -d)
"$target/selfsense" man "$pages" >/dev/null
"$target/selfsensed" --man "$pages" >/dev/null
for m in "$pages"/*.1; do gzip -9n <"$m" >"$man1/$(basename "$m").gz"; done
rm -rf "$pages"
. scripts/completions.sh
write_completions "$target" "$PREFIX/share/bash-completion/completions" "$PREFIX/share/zsh/site-functions" \
	"$PREFIX/share/fish/vendor_completions.d"

getent group selfsense >/dev/null || groupadd --system selfsense
id -u selfsense >/dev/null 2>&1 ||
	useradd --system --gid selfsense --home-dir /var/lib/selfsense --shell /usr/sbin/nologin selfsense
install -d -o selfsense -g selfsense -m 0750 /var/lib/selfsense /var/lib/selfsense/recordings

install -d -m 0755 /etc/selfsense
src=config/selfsensed-comedi.toml
[ $SIM = 1 ] && src=config/selfsensed.toml
for f in "$src:selfsensed.toml" "config/paper-actuator.toml:paper-actuator.toml"; do
	from=${f%%:*}; to=/etc/selfsense/${f##*:}
	if [ -e "$to" ]; then
		echo "kept $to (new version: $to.dist)"
		install -m 0644 "$from" "$to.dist"
	else
		install -m 0644 "$from" "$to"
	fi
done
if [ $SIM = 1 ]; then
	# The sim config names no group: let the service group reach the socket.
	grep -q '^socket_group' /etc/selfsense/selfsensed.toml ||
		sed -i 's/^# socket_group = "selfsense".*/socket_group = "selfsense"/' /etc/selfsense/selfsensed.toml
fi

# -D: a machine without udev yet (a minimal image) has no rules directory.
install -D -m 0644 systemd/99-selfsense-comedi.rules /etc/udev/rules.d/99-selfsense-comedi.rules
if command -v udevadm >/dev/null; then
	udevadm control --reload || true
	udevadm trigger --subsystem-match=comedi || true
fi
install -d -m 0755 /etc/systemd/system
sed "s#/usr/local/#$PREFIX/#g" systemd/selfsensed.service >/etc/systemd/system/selfsensed.service
chmod 0644 /etc/systemd/system/selfsensed.service
command -v systemctl >/dev/null && systemctl daemon-reload || true

"$PREFIX/bin/selfsensed" --config /etc/selfsense/selfsensed.toml --check ||
	echo "install.sh: the config does not validate yet: edit /etc/selfsense/selfsensed.toml" >&2
cat <<TXT

Installed. Next:
  - edit /etc/selfsense/selfsensed.toml (card channels, gains; see $PREFIX/share/doc/selfsense/comedi.md)
  - add yourself to the group: usermod -aG selfsense \$USER (log in again)
  - systemctl enable --now selfsensed && selfsense status
TXT
