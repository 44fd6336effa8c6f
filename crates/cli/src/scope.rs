//! `selfsense scope`: the live scope in a browser, served by this process (never by the
//! daemon). It subscribes to the daemon's `scope` stream (every tick's extrema in buckets,
//! `selfsense_proto::scope`), polls `status` four times a second (modes, contact, faults, loop
//! latency, dropped frames), and serves on a loopback address one self-contained page
//! (`scope.html`, embedded) and a Server-Sent Events stream that relays both to each browser.
//!
//! The HTTP server is a minimal one on `std` (three routes: `GET /`, `GET /events`,
//! `POST /control`): no async runtime and no new dependency in the package, and every limit
//! is explicit here: at most [`MAX_BROWSERS`] connections, a request head of at most
//! [`MAX_HEAD_BYTES`], a body of at most [`MAX_BODY_BYTES`], 5 s to send a request, and per
//! browser a queue of [`BROWSER_QUEUE`] messages: a browser that does not keep up loses
//! messages on its own queue (counted and shown in the page), never the daemon's telemetry.
//!
//! Read-only by default: `POST /control` is refused unless `--allow-control` was given; then
//! it takes `mode`, `ref`, `record-start` and `record-stop` only, each with the token this run
//! made (the page gets it from the stream), from a page of this origin (the `Host` and
//! `Origin` headers are checked: another site cannot post through the user's browser).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use selfsense_proto::request::{Mode, RecordFormat, Reference, Waveform};
use selfsense_proto::scope::{MAX_BUCKET_TICKS, MIN_BUCKET_TICKS};
use selfsense_proto::units::{parse_expect, Dimension};
use selfsense_proto::{Command, Payload, ServerMessage};

use crate::remote::{Client, Conn};

/// The page, self-contained (canvas drawing, no build step).
const PAGE: &str = include_str!("scope.html");
/// Browser connections served at once (the page holds one; the rest are page loads).
pub const MAX_BROWSERS: usize = 8;
/// The longest request head (request line and headers), bytes.
pub const MAX_HEAD_BYTES: usize = 16 * 1024;
/// The longest request body (`POST /control`), bytes.
pub const MAX_BODY_BYTES: usize = 4096;
/// Messages queued per browser before its own messages are dropped (about 5 s of batches).
pub const BROWSER_QUEUE: usize = 256;
/// How often the status is polled.
const STATUS_EVERY: Duration = Duration::from_millis(250);

/// `selfsense scope`.
#[derive(Debug, Clone, Args)]
pub struct ScopeArgs {
    /// Where to serve the page: a loopback address and port (`127.0.0.1:8765`, `[::1]:8765`);
    /// other addresses are refused.
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub listen: SocketAddr,
    /// The bucket: every tick's minimum and maximum within it are shown (1ms; 10 ticks to 1 s).
    #[arg(long, default_value = "1ms")]
    pub bucket: String,
    /// Accept the page's controls (mode, ref, record start/stop). Without it the page is
    /// read-only and this process refuses every control request.
    #[arg(long)]
    pub allow_control: bool,
    #[command(flatten)]
    pub conn: Conn,
}

/// One browser's queue.
struct Sink {
    tx: SyncSender<Arc<String>>,
    dropped: Arc<AtomicU64>,
}

/// The browsers' queues: every message is formatted once and offered to each.
#[derive(Default)]
struct Hub {
    sinks: Mutex<Vec<Sink>>,
    /// The last status event, sent first to a new browser.
    last_status: Mutex<Option<Arc<String>>>,
}

impl Hub {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Sink>> {
        self.sinks.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Offers an SSE event to every browser (never waits: a full queue drops and counts).
    fn broadcast(&self, event: &str, data: &str) {
        let msg = Arc::new(format!("event: {event}\ndata: {data}\n\n"));
        if event == "status" {
            *self.last_status.lock().unwrap_or_else(|p| p.into_inner()) = Some(msg.clone());
        }
        self.lock().retain(|s| match s.tx.try_send(msg.clone()) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                s.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        });
    }

    fn subscribe(&self) -> (Receiver<Arc<String>>, Arc<AtomicU64>) {
        let (tx, rx) = mpsc::sync_channel(BROWSER_QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        if let Some(s) = self
            .last_status
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
        {
            let _ = tx.try_send(s);
        }
        self.lock().push(Sink {
            tx,
            dropped: dropped.clone(),
        });
        (rx, dropped)
    }
}

/// What the page learns first (`event: hello`).
#[derive(serde::Serialize)]
struct Hello<'a> {
    controls: bool,
    token: &'a str,
    bucket_ticks: u32,
    sample_rate_hz: f64,
    channels: u8,
    backend: &'a str,
    version: &'a str,
}

struct Server {
    args: ScopeArgs,
    hub: Hub,
    hello: String,
    token: String,
    active: AtomicUsize,
}

/// Runs the scope until interrupted.
pub fn run(args: ScopeArgs) -> Result<()> {
    if !args.listen.ip().is_loopback() {
        bail!(
            "--listen {}: the scope serves on this machine only: give a loopback address \
             (127.0.0.1:PORT or [::1]:PORT); to look from elsewhere, forward the port over ssh \
             (ssh -L 8765:127.0.0.1:8765 bench-pc)",
            args.listen
        );
    }
    let socket = args.conn.path();
    let status = match Client::connect(&socket)?.request(Command::Status)? {
        Payload::Status(s) => s,
        other => bail!("the daemon answered status with {other:?}"),
    };
    let bucket_s = parse_expect("bucket", &args.bucket, Dimension::Time)
        .map_err(|e| anyhow!("--bucket: {e}"))?;
    let ticks = (bucket_s * status.sample_rate_hz).round();
    if !(f64::from(MIN_BUCKET_TICKS)..=f64::from(MAX_BUCKET_TICKS)).contains(&ticks) {
        bail!(
            "--bucket {}: that is {ticks} ticks at {} Hz; a bucket holds {MIN_BUCKET_TICKS} to \
             {MAX_BUCKET_TICKS} ticks",
            args.bucket,
            status.sample_rate_hz
        );
    }
    let bucket_ticks = ticks as u32;
    let mut args = args;
    let listener =
        TcpListener::bind(args.listen).with_context(|| format!("listening on {}", args.listen))?;
    // Port 0 picks a free port: the one bound is the one checked in Host headers.
    args.listen = listener.local_addr()?;
    let token = random_token()?;
    let hello = serde_json::to_string(&Hello {
        controls: args.allow_control,
        token: if args.allow_control { &token } else { "" },
        bucket_ticks,
        sample_rate_hz: status.sample_rate_hz,
        channels: status.channels.len() as u8,
        backend: &status.backend,
        version: env!("CARGO_PKG_VERSION"),
    })?;
    let server = Arc::new(Server {
        args,
        hub: Hub::default(),
        hello,
        token,
        active: AtomicUsize::new(0),
    });
    {
        let s = server.clone();
        std::thread::Builder::new()
            .name("scope-stream".into())
            .spawn(move || relay_scope(&s, &socket, bucket_ticks))?;
    }
    {
        let s = server.clone();
        let socket = s.args.conn.path();
        std::thread::Builder::new()
            .name("scope-status".into())
            .spawn(move || relay_status(&s, &socket))?;
    }
    println!(
        "selfsense scope: http://{}/ ({} buckets of {bucket_ticks} ticks, {}; Ctrl-C to stop)",
        server.args.listen,
        server.args.bucket,
        if server.args.allow_control {
            "controls enabled"
        } else {
            "read-only"
        }
    );
    for stream in listener.incoming() {
        let Ok(stream) = stream else { continue };
        if server.active.fetch_add(1, Ordering::AcqRel) >= MAX_BROWSERS {
            server.active.fetch_sub(1, Ordering::AcqRel);
            let mut stream = stream;
            let _ = respond(
                &mut stream,
                "503 Service Unavailable",
                "text/plain",
                b"too many connections to this scope\n",
            );
            continue;
        }
        let s = server.clone();
        let spawned = std::thread::Builder::new()
            .name("scope-http".into())
            .spawn(move || {
                let mut stream = stream;
                if let Err(e) = s.handle(&mut stream) {
                    tracing::debug!("scope: {e:#}");
                }
                s.active.fetch_sub(1, Ordering::AcqRel);
            });
        if spawned.is_err() {
            server.active.fetch_sub(1, Ordering::AcqRel);
        }
    }
    Ok(())
}

/// 128 random bits as hex, from the kernel.
fn random_token() -> Result<String> {
    let mut b = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .context("reading /dev/urandom for the control token")?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// The daemon's scope stream to the browsers, reconnecting every second when it is lost.
fn relay_scope(s: &Server, socket: &std::path::Path, bucket_ticks: u32) {
    loop {
        let result = (|| -> Result<()> {
            let mut c = Client::connect(socket)?;
            c.request(Command::Scope { bucket_ticks })?;
            s.hub.broadcast("daemon", r#"{"connected":true}"#);
            loop {
                let (line, msg) = c.next_raw()?;
                if let ServerMessage::Scope(_) = msg {
                    // Relayed as the daemon wrote it: one line of JSON, no newline inside.
                    let text = std::str::from_utf8(&line).unwrap_or_default();
                    s.hub.broadcast("scope", text.trim_end());
                }
            }
        })();
        if let Err(e) = result {
            let msg = serde_json::json!({ "connected": false, "error": format!("{e:#}") });
            s.hub.broadcast("daemon", &msg.to_string());
        }
        std::thread::sleep(Duration::from_secs(1));
    }
}

/// `status` four times a second to the browsers.
fn relay_status(s: &Server, socket: &std::path::Path) {
    let mut client: Option<Client> = None;
    loop {
        if client.is_none() {
            client = Client::connect(socket).ok();
        }
        if let Some(c) = client.as_mut() {
            match c.request(Command::Status) {
                Ok(Payload::Status(st)) => {
                    if let Ok(text) = serde_json::to_string(&st) {
                        s.hub.broadcast("status", &text);
                    }
                }
                _ => client = None,
            }
        }
        std::thread::sleep(STATUS_EVERY);
    }
}

/// A parsed request head.
struct Head {
    method: String,
    path: String,
    host: Option<String>,
    origin: Option<String>,
    token: Option<String>,
    content_length: usize,
}

fn read_head(reader: &mut impl BufRead) -> Result<Head> {
    let mut total = 0;
    let mut lines = Vec::new();
    loop {
        let mut line = String::new();
        let n = reader
            .by_ref()
            .take((MAX_HEAD_BYTES - total) as u64 + 1)
            .read_line(&mut line)?;
        if n == 0 {
            bail!("connection closed in the request head");
        }
        total += n;
        if total > MAX_HEAD_BYTES {
            bail!("request head longer than {MAX_HEAD_BYTES} bytes");
        }
        let line = line.trim_end_matches(['\r', '\n']).to_string();
        if line.is_empty() {
            break;
        }
        lines.push(line);
    }
    let first = lines.first().ok_or_else(|| anyhow!("empty request"))?;
    let mut parts = first.split(' ');
    let method = parts.next().unwrap_or_default().to_string();
    let path = parts.next().unwrap_or_default().to_string();
    let mut head = Head {
        method,
        path,
        host: None,
        origin: None,
        token: None,
        content_length: 0,
    };
    for l in &lines[1..] {
        let Some((k, v)) = l.split_once(':') else {
            continue;
        };
        let v = v.trim().to_string();
        match k.trim().to_ascii_lowercase().as_str() {
            "host" => head.host = Some(v),
            "origin" => head.origin = Some(v),
            "x-selfsense-token" => head.token = Some(v),
            "content-length" => {
                head.content_length = v.parse().map_err(|_| anyhow!("bad Content-Length"))?
            }
            _ => {}
        }
    }
    Ok(head)
}

fn respond(stream: &mut TcpStream, status: &str, ctype: &str, body: &[u8]) -> Result<()> {
    write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nCache-Control: \
         no-store\r\nX-Content-Type-Options: nosniff\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    stream.write_all(body)?;
    Ok(())
}

fn json_error(stream: &mut TcpStream, status: &str, msg: &str) -> Result<()> {
    let body = serde_json::json!({ "error": msg }).to_string();
    respond(stream, status, "application/json", body.as_bytes())
}

impl Server {
    /// The host names a request may carry (DNS rebinding: a page of another name that
    /// resolves to 127.0.0.1 is refused).
    fn host_ok(&self, host: Option<&str>) -> bool {
        let port = self.args.listen.port();
        host.is_some_and(|h| {
            [
                format!("127.0.0.1:{port}"),
                format!("localhost:{port}"),
                format!("[::1]:{port}"),
            ]
            .iter()
            .any(|a| a == h)
        })
    }

    fn handle(&self, stream: &mut TcpStream) -> Result<()> {
        stream.set_read_timeout(Some(Duration::from_secs(5)))?;
        stream.set_write_timeout(Some(Duration::from_secs(5)))?;
        let mut reader = BufReader::new(stream.try_clone()?);
        let head = read_head(&mut reader)?;
        if !self.host_ok(head.host.as_deref()) {
            return json_error(
                stream,
                "421 Misdirected Request",
                "this scope answers to 127.0.0.1, localhost or [::1] with its port only",
            );
        }
        match (head.method.as_str(), head.path.as_str()) {
            ("GET", "/") | ("GET", "/index.html") => respond(
                stream,
                "200 OK",
                "text/html; charset=utf-8",
                PAGE.as_bytes(),
            ),
            ("GET", "/events") => self.events(stream),
            ("POST", "/control") => {
                if head.content_length > MAX_BODY_BYTES {
                    return json_error(stream, "413 Payload Too Large", "body over 4096 bytes");
                }
                let mut body = vec![0u8; head.content_length];
                reader.read_exact(&mut body)?;
                match self.control(&head, &body) {
                    Ok(text) => {
                        let body = serde_json::json!({ "ok": text }).to_string();
                        respond(stream, "200 OK", "application/json", body.as_bytes())
                    }
                    Err((status, msg)) => json_error(stream, status, &msg),
                }
            }
            ("GET", _) | ("POST", _) => json_error(stream, "404 Not Found", "no such page"),
            _ => json_error(stream, "405 Method Not Allowed", "GET or POST only"),
        }
    }

    /// The SSE stream: `hello`, then `status`, `scope`, `daemon` and `relay` (this browser's
    /// dropped count) events.
    fn events(&self, stream: &mut TcpStream) -> Result<()> {
        stream.write_all(
            b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\n\
              Connection: close\r\n\r\n",
        )?;
        write!(stream, "event: hello\ndata: {}\n\n", self.hello)?;
        let (rx, dropped) = self.hub.subscribe();
        let mut reported = 0;
        loop {
            match rx.recv_timeout(Duration::from_secs(1)) {
                Ok(m) => stream.write_all(m.as_bytes())?,
                Err(RecvTimeoutError::Timeout) => stream.write_all(b": keep-alive\n\n")?,
                Err(RecvTimeoutError::Disconnected) => return Ok(()),
            }
            let d = dropped.load(Ordering::Relaxed);
            if d != reported {
                reported = d;
                write!(stream, "event: relay\ndata: {{\"dropped\":{d}}}\n\n")?;
            }
        }
    }

    /// One control from the page: `{"action":"mode","value":"control"}`, `ref` with a value
    /// as typed (`5um`, `2mN`, `20V`), `record-start` (value: an optional name), `record-stop`;
    /// `channel` optional. Refused without `--allow-control`.
    fn control(&self, head: &Head, body: &[u8]) -> Result<String, (&'static str, String)> {
        if !self.args.allow_control {
            return Err((
                "403 Forbidden",
                "this scope is read-only: start it with `selfsense scope --allow-control` to \
                 use the controls"
                    .into(),
            ));
        }
        let port = self.args.listen.port();
        let origin_ok = head.origin.as_deref().is_none_or(|o| {
            [
                format!("http://127.0.0.1:{port}"),
                format!("http://localhost:{port}"),
                format!("http://[::1]:{port}"),
            ]
            .iter()
            .any(|a| a == o)
        });
        if !origin_ok || head.token.as_deref() != Some(self.token.as_str()) {
            return Err((
                "403 Forbidden",
                "a control must come from this scope's page (token and origin checked)".into(),
            ));
        }
        let text = std::str::from_utf8(body)
            .map_err(|_| ("400 Bad Request", "the body is not UTF-8".to_string()))?;
        let v: serde_json::Value = selfsense_proto::strict::from_str(text)
            .map_err(|e| ("400 Bad Request", format!("the body is not JSON: {e}")))?;
        let bad = |m: String| ("400 Bad Request", m);
        let action = v["action"].as_str().unwrap_or_default();
        let value = v["value"].as_str();
        let channel = match &v["channel"] {
            serde_json::Value::Null => None,
            c => Some(
                c.as_u64()
                    .and_then(|c| u8::try_from(c).ok())
                    .ok_or_else(|| bad(format!("channel {c} is not a channel number")))?,
            ),
        };
        let command = match action {
            "mode" => {
                let m = value.unwrap_or_default();
                let mode = Mode::from_wire(m).ok_or_else(|| {
                    bad(format!("mode '{m}': use observe, control, force or off"))
                })?;
                Command::Mode { mode, channel }
            }
            "ref" => {
                let w = Waveform::hold_text(value.unwrap_or_default())
                    .map_err(|e| bad(e.error.message))?;
                Command::Ref(Reference {
                    waveform: w,
                    channel,
                })
            }
            "record-start" => Command::RecordStart {
                path: value.filter(|p| !p.is_empty()).map(str::to_string),
                format: RecordFormat::Csv,
            },
            "record-stop" => Command::RecordStop,
            other => {
                return Err(bad(format!(
                    "action '{other}': the page's controls are mode, ref, record-start, \
                     record-stop"
                )))
            }
        };
        let what = format!("{action} {}", value.unwrap_or_default());
        match self.args.conn.request(command) {
            Ok(Payload::Recording(r)) => Ok(format!("{what}: {}", r.path)),
            Ok(_) => Ok(what.trim_end().to_string()),
            Err(e) => Err(("502 Bad Gateway", format!("{e:#}"))),
        }
    }
}
