//! The connection to `selfsensed`: typed requests out, typed answers in. The protocol crate
//! encodes and decodes every line; nothing here spells the wire format.

use std::io::{BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use selfsense_proto::{Command, Payload, Request, ServerMessage, DEFAULT_SOCKET};

/// A `--channel` value: 0 to 7 (the daemon's at most 8 channels). A negative number is
/// taken as a value (`--channel -1` is refused as out of range, not as an unknown option).
pub fn channel_arg() -> clap::builder::RangedI64ValueParser<u8> {
    clap::value_parser!(u8).range(0..8)
}

/// Where the daemon listens.
#[derive(Debug, Clone, Args)]
pub struct Conn {
    /// The daemon's control socket (default: $SELFSENSE_SOCKET, else
    /// /run/selfsense/selfsensed.sock).
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
}

impl Conn {
    /// `--socket`, else `$SELFSENSE_SOCKET`, else [`DEFAULT_SOCKET`].
    pub fn path(&self) -> PathBuf {
        self.socket
            .clone()
            .or_else(|| std::env::var_os("SELFSENSE_SOCKET").map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from(DEFAULT_SOCKET))
    }

    /// Connects, sends `command` and returns the daemon's typed answer.
    pub fn request(&self, command: Command) -> Result<Payload> {
        Client::connect(&self.path())?.request(command)
    }
}

/// The longest answer line read from the daemon, bytes (a status with histograms is far
/// smaller): a peer that never ends its line cannot grow the CLI without bound.
pub const MAX_ANSWER_BYTES: usize = 16 << 20;

/// The longest path a Unix socket address holds on Linux (`sun_path` is 108 bytes with its
/// terminating NUL).
pub const MAX_SOCKET_PATH_BYTES: usize = 107;

/// The user the installed daemon runs as (the unit's `User=`), unless
/// `$SELFSENSE_DAEMON_USER` names another.
pub const DAEMON_USER: &str = "selfsense";

/// Whether the process at the other end of the socket may be trusted as the daemon: it runs
/// as root, as the CLI's own user, or as the daemon's user ([`DAEMON_USER`] or
/// `$SELFSENSE_DAEMON_USER`). Anyone else who answers on the socket has replaced it.
pub fn trusted_peer(peer_uid: u32, own_uid: u32, daemon_uid: Option<u32>) -> bool {
    peer_uid == 0 || peer_uid == own_uid || Some(peer_uid) == daemon_uid
}

/// Checks the credentials of the process listening on `stream` (SO_PEERCRED) before
/// anything is sent to it or read from it.
fn check_peer(stream: &UnixStream, path: &Path) -> Result<()> {
    let cred = nix::sys::socket::getsockopt(stream, nix::sys::socket::sockopt::PeerCredentials)
        .with_context(|| format!("reading the credentials of the peer on {}", path.display()))?;
    let peer = cred.uid();
    let own = nix::unistd::getuid().as_raw();
    let user = std::env::var("SELFSENSE_DAEMON_USER").unwrap_or_else(|_| DAEMON_USER.into());
    let daemon = nix::unistd::User::from_name(&user)
        .ok()
        .flatten()
        .map(|u| u.uid.as_raw());
    if trusted_peer(peer, own, daemon) {
        return Ok(());
    }
    let name = nix::unistd::User::from_uid(nix::unistd::Uid::from_raw(peer))
        .ok()
        .flatten()
        .map_or_else(|| "?".to_string(), |u| u.name);
    bail!(
        "refusing the process on {} (pid {}): it runs as uid {peer} ({name}), which is neither \
         root, you (uid {own}) nor the daemon's user '{user}' ($SELFSENSE_DAEMON_USER): someone \
         else may have replaced the socket. Nothing was sent",
        path.display(),
        cred.pid()
    )
}

/// A connection to the daemon.
pub struct Client {
    stream: UnixStream,
    reader: BufReader<UnixStream>,
    next_id: u64,
}

impl Client {
    /// Connects to `path`.
    pub fn connect(path: &Path) -> Result<Self> {
        let len = path.as_os_str().len();
        if len > MAX_SOCKET_PATH_BYTES {
            bail!(
                "the socket path {} is {len} bytes long: a Unix socket's path holds at most \
                 {MAX_SOCKET_PATH_BYTES} bytes (sun_path); give a shorter --socket or \
                 $SELFSENSE_SOCKET (a relative path counts from the working directory)",
                path.display()
            );
        }
        let stream = UnixStream::connect(path).map_err(|e| {
            anyhow!(
                "cannot connect to {}: {e} (is selfsensed running? `systemctl status \
                 selfsensed`, or give --socket)",
                path.display()
            )
        })?;
        check_peer(&stream, path)?;
        stream.set_read_timeout(Some(Duration::from_secs(60)))?;
        stream.set_write_timeout(Some(Duration::from_secs(10)))?;
        let reader = BufReader::new(stream.try_clone()?);
        Ok(Self {
            stream,
            reader,
            next_id: 1,
        })
    }

    /// Sends a typed request and returns the typed result (watch frames in between are
    /// skipped); a daemon error is an error with its code.
    pub fn request(&mut self, command: Command) -> Result<Payload> {
        let id = self.next_id;
        self.next_id += 1;
        let req = Request {
            id: Some(id),
            command,
        };
        let line = req.encode_line();
        if line.len() > selfsense_proto::MAX_LINE_BYTES {
            bail!(
                "the request is {} bytes long, more than the protocol's {} per line (a reference \
                 table of fewer points, or shorter numbers, fits)",
                line.len(),
                selfsense_proto::MAX_LINE_BYTES
            );
        }
        self.stream
            .write_all(line.as_bytes())
            .context("sending the request")?;
        loop {
            match self.next_message()? {
                ServerMessage::Frame(_) | ServerMessage::Scope(_) => continue,
                ServerMessage::Response { outcome, .. } => {
                    return outcome.map_err(|e| anyhow!("{}: {}", e.code.as_str(), e.message))
                }
            }
        }
    }

    /// The next line as the daemon sent it, and its decoded message (the scope relays the
    /// line itself).
    pub fn next_raw(&mut self) -> Result<(Vec<u8>, ServerMessage)> {
        self.read_message("stream")
    }

    /// The next decoded message.
    pub fn next_message(&mut self) -> Result<ServerMessage> {
        self.read_message("answer").map(|(_, msg)| msg)
    }

    /// Reads and decodes one line; `what` (stream, answer) names it in the error.
    fn read_message(&mut self, what: &str) -> Result<(Vec<u8>, ServerMessage)> {
        let mut line = Vec::new();
        let got = selfsense_proto::reader::read_line_limited(
            &mut self.reader,
            &mut line,
            MAX_ANSWER_BYTES,
        )
        .with_context(|| format!("reading the daemon's {what}"))?;
        if !got {
            bail!("the daemon closed the connection");
        }
        let msg = ServerMessage::decode(&line).map_err(|e| anyhow!("{e}"))?;
        Ok((line, msg))
    }
}

/// Connects and subscribes to frames at `rate_hz`.
pub fn subscribe(path: &Path, rate_hz: f64) -> Result<Client> {
    let mut c = Client::connect(path)?;
    c.request(Command::Watch { rate_hz })?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::trusted_peer;

    #[test]
    fn only_root_yourself_or_the_daemons_user_are_trusted() {
        assert!(trusted_peer(0, 1000, None));
        assert!(trusted_peer(1000, 1000, None));
        assert!(trusted_peer(998, 1000, Some(998)));
        assert!(!trusted_peer(1001, 1000, Some(998)));
        assert!(!trusted_peer(65534, 0, None));
    }
}
