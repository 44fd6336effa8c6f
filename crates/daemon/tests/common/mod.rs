//! The harness of the integration tests: the real `selfsensed` (built by cargo for this
//! package) and the real `selfsense` CLI (built next to it), a daemon config in a temporary
//! directory with its socket there, and waits that count loop ticks, never wall time.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use serde_json::Value;

/// One daemon at a time: each runs a 20 kHz loop, and the CI machine has two cores.
static SERIAL: Mutex<()> = Mutex::new(());

/// Takes the machine for one test.
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// The daemon binary cargo built for these tests.
pub fn selfsensed() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_selfsensed"))
}

/// The CLI binary: next to the daemon if the workspace was built, else built now with the
/// same cargo, profile and target directory.
pub fn selfsense() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let dir = selfsensed().parent().expect("bin dir").to_path_buf();
        let exe = dir.join("selfsense");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        // Always ask cargo: a stale CLI from an older build must not be tested. When the
        // binary is fresh this is a no-op.
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "--quiet",
            "-p",
            "selfsense-cli",
            "--bin",
            "selfsense",
        ]);
        if dir.file_name().is_some_and(|n| n == "release") {
            cmd.arg("--release");
        }
        // target/<profile>/ -> target/
        if let Some(target) = dir.parent() {
            cmd.env("CARGO_TARGET_DIR", target);
        }
        cmd.current_dir(env!("CARGO_MANIFEST_DIR"));
        let status = cmd.status().expect("running cargo build for the CLI");
        assert!(status.success(), "cargo build -p selfsense-cli failed");
        assert!(exe.exists(), "{} missing after the build", exe.display());
        exe
    })
    .clone()
}

/// The shipped actuator model.
pub fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/paper-actuator.toml")
        .canonicalize()
        .expect("config/paper-actuator.toml")
}

/// A running daemon in its own temporary directory.
pub struct Daemon {
    /// The temporary directory (socket, config, recordings, log).
    pub dir: tempfile::TempDir,
    /// The socket.
    pub socket: PathBuf,
    /// The process.
    pub child: Option<Child>,
    /// Loop rate.
    pub rate_hz: f64,
}

/// Options of a test daemon.
pub struct Opts {
    /// Channels (1 or 2).
    pub channels: usize,
    /// Extra `[daemon]` lines.
    pub daemon: String,
    /// Extra environment of the daemon.
    pub env: Vec<(String, String)>,
    /// `daemon.overrun_limit` (0 here by default: a loaded test machine must not fault).
    pub overrun_limit: u64,
    /// `daemon.stall_limit_ms` (0 here by default, for the same reason).
    pub stall_limit_ms: f64,
    /// `daemon.ring_frames`.
    pub ring_frames: usize,
    /// Shell commands run before the daemon is exec'd (`ulimit -f 64;`), if any.
    pub shell_prefix: Option<String>,
    /// Extra tables after `[backend.sim]` (a `[backend.sim.plant.faults]` table).
    pub sim: String,
    /// Set `$JOURNAL_STREAM` to the device and inode of the daemon's stderr (its log file),
    /// as systemd does for a service whose stderr is the journal.
    pub journal_stream: bool,
    /// `daemon.lock_memory` (false: the tests do not lock the daemon's memory).
    pub lock_memory: bool,
}

impl Default for Opts {
    fn default() -> Self {
        Self {
            channels: 1,
            daemon: String::new(),
            env: Vec::new(),
            overrun_limit: 0,
            stall_limit_ms: 0.0,
            ring_frames: 262_144,
            shell_prefix: None,
            sim: String::new(),
            journal_stream: false,
            lock_memory: false,
        }
    }
}

impl Daemon {
    /// Writes a config and starts `selfsensed`, then waits until it answers.
    pub fn start(opts: Opts) -> Daemon {
        let dir = tempfile::tempdir().expect("tempdir");
        let socket = dir.path().join("selfsensed.sock");
        let mut text = format!(
            "[daemon]\nsocket = {socket:?}\nrecording_dir = {rec:?}\nring_frames = {ring}\n\
             overrun_limit = {limit}\nstall_limit_ms = {stall:?}\nlock_memory = {lock}\nclient_idle_timeout_s = 2.0\n{extra}\n\
             [backend]\nkind = \"sim\"\n[backend.sim]\nseed = 3\n{sim}\n",
            rec = dir.path(),
            ring = opts.ring_frames,
            limit = opts.overrun_limit,
            stall = opts.stall_limit_ms,
            lock = opts.lock_memory,
            extra = opts.daemon,
            sim = opts.sim
        );
        for _ in 0..opts.channels {
            text.push_str(&format!("[[channel]]\nmodel = {:?}\n", model()));
        }
        let cfg = dir.path().join("selfsensed.toml");
        std::fs::write(&cfg, text).expect("writing the config");
        let log = std::fs::File::create(dir.path().join("selfsensed.log")).expect("log");
        let mut env = opts.env.clone();
        if opts.journal_stream {
            use std::os::unix::fs::MetadataExt;
            let m = log.metadata().expect("the log's metadata");
            env.push(("JOURNAL_STREAM".into(), format!("{}:{}", m.dev(), m.ino())));
        }
        let mut cmd = match &opts.shell_prefix {
            None => Command::new(selfsensed()),
            Some(prefix) => {
                // sh execs the daemon: the child's pid is the daemon's.
                let mut c = Command::new("sh");
                c.arg("-c")
                    .arg(format!("{prefix} exec \"$0\" \"$@\""))
                    .arg(selfsensed());
                c
            }
        };
        let child = cmd
            .envs(env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .arg("--config")
            .arg(&cfg)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("starting selfsensed");
        let mut d = Daemon {
            dir,
            socket,
            child: Some(child),
            rate_hz: 20_000.0,
        };
        d.wait_ready();
        d
    }

    fn wait_ready(&mut self) {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self
                .child
                .as_mut()
                .and_then(|c| c.try_wait().ok().flatten())
            {
                panic!("selfsensed exited at start ({st}):\n{}", self.log());
            }
            if self.socket.exists() && self.try_request(r#"{"v":1,"cmd":"status"}"#).is_ok() {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "selfsensed did not answer within 60 s:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The name `record start` takes for the recording at `path`: relative to the daemon's
    /// recording directory (this daemon's temporary directory).
    pub fn rec_name(&self, path: &Path) -> String {
        path.strip_prefix(self.dir.path())
            .expect("a recording inside the daemon's directory")
            .display()
            .to_string()
    }

    /// `selfsense record start` of a recording named `name` inside the daemon's directory;
    /// returns its path.
    pub fn record_start(&self, name: &str) -> PathBuf {
        let rec = self.dir.path().join(name);
        self.ok(&["record", "start", &self.rec_name(&rec)]);
        rec
    }

    /// The daemon's stderr so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("selfsensed.log")).unwrap_or_default()
    }

    /// Runs the CLI against this daemon.
    pub fn cli(&self, args: &[&str]) -> Output {
        Command::new(selfsense())
            .args(args)
            .env("SELFSENSE_SOCKET", &self.socket)
            .stdin(Stdio::null())
            .output()
            .expect("running selfsense")
    }

    /// Runs the CLI and asserts success; returns stdout.
    pub fn ok(&self, args: &[&str]) -> String {
        let out = self.cli(args);
        assert!(
            out.status.success(),
            "selfsense {args:?} failed: {}\n{}\ndaemon log:\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
            self.log()
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// Runs the CLI and asserts failure; returns stderr.
    pub fn fails(&self, args: &[&str]) -> String {
        let out = self.cli(args);
        assert!(
            !out.status.success(),
            "selfsense {args:?} should have failed: {}",
            String::from_utf8_lossy(&out.stdout)
        );
        String::from_utf8_lossy(&out.stderr).into_owned()
    }

    /// One raw request line on a fresh connection; the answer as JSON.
    pub fn try_request(&self, line: &str) -> std::io::Result<Value> {
        let mut s = UnixStream::connect(&self.socket)?;
        s.set_read_timeout(Some(Duration::from_secs(30)))?;
        s.write_all(line.as_bytes())?;
        s.write_all(b"\n")?;
        let mut r = BufReader::new(s);
        let mut answer = String::new();
        r.read_line(&mut answer)?;
        serde_json::from_str(&answer).map_err(|e| std::io::Error::other(format!("{e}: {answer}")))
    }

    /// The status result.
    pub fn status(&self) -> Value {
        let v = self
            .try_request(r#"{"v":1,"cmd":"status"}"#)
            .expect("status");
        v.get("result").cloned().expect("a status result")
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.status()["ticks"].as_u64().expect("ticks")
    }

    /// Polls the status until `pred` holds (bounded: 60 s of wall time); returns it.
    pub fn wait_status(&self, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let st = self.status();
            if pred(&st) {
                return st;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "waited 60 s for {what}; status {st}\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until the loop has run `n` more ticks (bounded: 120 s of wall time).
    pub fn run_ticks(&self, n: u64) {
        let target = self.ticks() + n;
        let t0 = Instant::now();
        while self.ticks() < target {
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "the loop did not advance {n} ticks:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// `selfsense shutdown`, then asserts that the daemon exits with status 0 (its log in
    /// the message when it does not).
    pub fn shutdown(&mut self) {
        self.ok(&["shutdown"]);
        let st = self.wait_exit();
        assert!(st.success(), "{st}\n{}", self.log());
    }

    /// Waits for the process to exit (bounded: 60 s).
    pub fn wait_exit(&mut self) -> ExitStatus {
        let mut child = self.child.take().expect("running");
        let t0 = Instant::now();
        loop {
            if let Some(st) = child.try_wait().expect("try_wait") {
                return st;
            }
            if t0.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                panic!("selfsensed did not exit within 60 s:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends a signal to the daemon.
    pub fn signal(&self, sig: nix::sys::signal::Signal) {
        let pid = self.child.as_ref().expect("running").id();
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig).expect("kill");
    }

    /// Sends a signal by the shell's name (`RTMIN+3`, `RTMAX`): the real-time signals, which
    /// nix's `Signal` cannot name, through `sh -c 'kill -s NAME PID'`.
    pub fn signal_named(&self, name: &str) {
        let pid = self.child.as_ref().expect("running").id();
        let st = std::process::Command::new("sh")
            .arg("-c")
            .arg(format!("kill -s {name} {pid}"))
            .status()
            .expect("sh");
        assert!(st.success(), "kill -s {name} {pid}: {st}");
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The frames of a recording, with the reader's warnings.
pub fn read_recording(csv: &Path) -> (Vec<selfsense_telemetry::Frame>, Vec<String>) {
    let mut r = selfsense_record::RecordingReader::open(csv).expect("open the recording");
    let mut frames = Vec::new();
    while let Some(f) = r.read_frame().expect("read a frame") {
        frames.push(f);
    }
    (frames, r.warnings().to_vec())
}

/// Every tick of every channel is in the recording or counted as dropped.
pub fn assert_ticks_accounted(frames: &[selfsense_telemetry::Frame], channels: usize) {
    assert!(!frames.is_empty(), "empty recording");
    let rows = frames.len() as u64;
    let dropped: u64 = frames.iter().map(|f| u64::from(f.dropped)).sum();
    let first = frames[0].tick;
    let last = frames[rows as usize - 1].tick;
    let expected = (last - first + 1) * channels as u64;
    // The first row's drop count may refer to frames before the recording started.
    let dropped_inside = dropped - u64::from(frames[0].dropped);
    assert_eq!(
        rows + dropped_inside,
        expected,
        "{rows} rows + {dropped_inside} dropped != {expected} frames of ticks {first}..={last}"
    );
    let mut prev: Option<&selfsense_telemetry::Frame> = None;
    for f in frames {
        if let Some(p) = prev {
            let gap = (f.tick * channels as u64 + f.channel as u64)
                - (p.tick * channels as u64 + p.channel as u64)
                - 1;
            assert_eq!(
                gap,
                u64::from(f.dropped),
                "gap before tick {} channel {} is not the dropped count",
                f.tick,
                f.channel
            );
        }
        prev = Some(f);
    }
}
