//! The connection to `selfsensed`: typed requests out, typed answers in. The protocol crate
//! encodes and decodes every line; nothing here spells the wire format.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use selfsense_proto::{Command, Payload, Request, ServerMessage, DEFAULT_SOCKET};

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

/// A connection to the daemon.
pub struct Client {
    stream: UnixStream,
    reader: BufReader<UnixStream>,
    next_id: u64,
}

impl Client {
    /// Connects to `path`.
    pub fn connect(path: &Path) -> Result<Self> {
        let stream = UnixStream::connect(path).map_err(|e| {
            anyhow!(
                "cannot connect to {}: {e} (is selfsensed running? `systemctl status \
                 selfsensed`, or give --socket)",
                path.display()
            )
        })?;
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
                ServerMessage::Frame(_) => continue,
                ServerMessage::Response { outcome, .. } => {
                    return outcome.map_err(|e| anyhow!("{}: {}", e.code.as_str(), e.message))
                }
            }
        }
    }

    /// The next decoded message.
    pub fn next_message(&mut self) -> Result<ServerMessage> {
        let mut line = String::new();
        let n = self
            .reader
            .read_line(&mut line)
            .context("reading the daemon's answer")?;
        if n == 0 {
            bail!("the daemon closed the connection");
        }
        ServerMessage::decode(line.trim_end().as_bytes()).map_err(|e| anyhow!("{e}"))
    }
}

/// Connects and subscribes to frames at `rate_hz`.
pub fn subscribe(path: &Path, rate_hz: f64) -> Result<Client> {
    let mut c = Client::connect(path)?;
    c.request(Command::Watch { rate_hz })?;
    Ok(c)
}
