//! The daemon-facing subcommands of `selfsense`: each sends one request over the control
//! socket (line-delimited JSON, protocol v1, see `docs/daemon.md`) and prints the answer, or
//! the daemon's precise error (exit code 1).
//!
//! The socket is `--socket PATH`, else `$SELFSENSE_SOCKET`, else
//! `/run/selfsense/selfsensed.sock`.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use clap::{Args, Subcommand};
use selfsense_proto::status::{LatencySummary, LoopState, LoopTiming, StatusReport};
use selfsense_proto::units::{parse_expect, Dimension};
use selfsense_proto::{Payload, ServerMessage};
use serde_json::{json, Map, Value};

/// The default control socket.
pub const DEFAULT_SOCKET: &str = "/run/selfsense/selfsensed.sock";

/// Where the daemon listens.
#[derive(Debug, Clone, Args)]
pub struct Conn {
    /// The daemon's control socket (default: $SELFSENSE_SOCKET, else
    /// /run/selfsense/selfsensed.sock).
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
}

impl Conn {
    pub fn path(&self) -> PathBuf {
        self.socket
            .clone()
            .or_else(|| std::env::var_os("SELFSENSE_SOCKET").map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from(DEFAULT_SOCKET))
    }
}

/// Options shared by the `ref` forms.
#[derive(Debug, Clone, Args)]
pub struct RefCommon {
    /// Channel (default: all).
    #[arg(long)]
    pub channel: Option<u8>,
    #[command(flatten)]
    conn: Conn,
}

/// `ref` waveforms.
#[derive(Debug, Clone, Subcommand)]
pub enum RefWave {
    /// Step to TO after --at (default now).
    Step {
        /// The level after the step, with its unit (10um, 20V).
        to: String,
        /// Delay before the step (100ms).
        #[arg(long)]
        at: Option<String>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// Ramp from the present value to TO, at --rate or over --duration.
    Ramp {
        /// The final level (10um, 50V).
        to: String,
        /// Rate (5um/s, 100V/s).
        #[arg(long, conflicts_with = "duration")]
        rate: Option<String>,
        /// Duration (2s).
        #[arg(long)]
        duration: Option<String>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// offset + amplitude sin(2 pi f t), for --cycles periods (default forever).
    Sine {
        /// Amplitude (2um, 10V).
        #[arg(long)]
        amplitude: String,
        /// Frequency (5Hz).
        #[arg(long)]
        frequency: String,
        /// Offset (5um).
        #[arg(long)]
        offset: Option<String>,
        /// Number of periods.
        #[arg(long)]
        cycles: Option<f64>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// A table file: header `t [s], y [um]` (or `U [V]`), then `time, value` lines.
    File {
        /// The file (sent to the daemon as an absolute path).
        path: PathBuf,
        #[command(flatten)]
        common: RefCommon,
    },
}

/// `ref VALUE` or `ref step|ramp|sine|file ...`.
#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct RefArgs {
    /// Hold this value from now on: a displacement for control (5um) or a voltage for
    /// observe mode (20V).
    #[arg(required = true)]
    pub value: Option<String>,
    #[command(flatten)]
    common: RefCommon,
    #[command(subcommand)]
    wave: Option<RefWave>,
}

/// `record start|stop`.
#[derive(Debug, Clone, Subcommand)]
pub enum RecordCmd {
    /// Start recording: PATH.csv, a file in directory PATH, or the daemon's recording_dir.
    Start {
        /// Where (made absolute; `x` and `x.csv` both write x.csv and x.meta.json).
        path: Option<PathBuf>,
        /// `csv`: the CSV and its sidecar. `hdf5`: the CSV as always plus x.h5 next to it
        /// (chunked datasets, the config and versions as attributes); needs a daemon built
        /// with `--features hdf5` (Debian libhdf5-dev).
        #[arg(long, default_value = "csv", value_parser = ["csv", "hdf5"])]
        format: String,
        #[command(flatten)]
        conn: Conn,
    },
    /// Stop recording (the file is flushed, fsynced and its sidecar completed).
    Stop {
        #[command(flatten)]
        conn: Conn,
    },
}

/// `sim ...`: the simulated plant's scenario (backend sim only).
#[derive(Debug, Clone, Subcommand)]
pub enum SimCmd {
    /// Put an object at the tip at POSITION (8um), or remove it (`off`).
    Contact {
        /// The surface position with its unit, or `off`.
        position: String,
        /// The object's stiffness, N/m.
        #[arg(long, default_value_t = 2000.0)]
        stiffness: f64,
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Inject the simulated plant's faults into the running loop (the table of
    /// `[backend.sim.plant] faults`): `sim fault adc-read-error --ticks 20`,
    /// `sim fault uo-at-rail --rail negative --ticks 20`, `sim fault noise-burst --rms 50mV
    /// --ticks 2000`, `sim fault table 'uo_stuck = { start_tick = 0 }'`, `sim fault clear`.
    /// Each call replaces the channel's whole fault table. Windows count from the tick that
    /// applies the command (`--from-start`: from tick 0, the recording's tick column).
    Fault(FaultArgs),
}

/// `sim fault KIND ...`.
#[derive(Debug, Clone, Args)]
pub struct FaultArgs {
    /// What to inject: adc-read-error, dac-write-error, uo-stuck, uo-at-rail, noise-burst;
    /// `table` (a whole fault table, TOML); `clear` (no fault).
    #[arg(value_parser = ["adc-read-error", "dac-write-error", "uo-stuck", "uo-at-rail",
        "noise-burst", "table", "clear"])]
    pub kind: String,
    /// With `table`: the table in the config's TOML form, e.g.
    /// 'adc_read_error = { start_tick = 0, ticks = 20 }', or a file holding it.
    pub table: Option<String>,
    /// First tick of the fault, counted from now (or from tick 0 with --from-start).
    #[arg(long, default_value_t = 0)]
    pub start: u64,
    /// Length in ticks (20 kHz: 20 ticks = 1 ms); absent: persistent.
    #[arg(long)]
    pub ticks: Option<u64>,
    /// Repeat every this many ticks (needs --ticks).
    #[arg(long, requires = "ticks")]
    pub every: Option<u64>,
    /// Count --start from tick 0 (the recording's tick column), not from now.
    #[arg(long)]
    pub from_start: bool,
    /// uo-at-rail: which rail.
    #[arg(long, value_parser = ["positive", "negative"])]
    pub rail: Option<String>,
    /// noise-burst: the added noise, rms, with its unit (50mV).
    #[arg(long)]
    pub rms: Option<String>,
    /// Channel (default: all).
    #[arg(long)]
    pub channel: Option<u8>,
    #[command(flatten)]
    conn: Conn,
}

/// `debug ...`: the daemon's test switches (need `daemon.debug_commands = true`).
#[derive(Debug, Clone, Subcommand)]
pub enum DebugCmd {
    /// Spin this long inside every tick (80us; 0 ends it): a delay beyond the period
    /// (50 us at 20 kHz) overruns every tick, and after daemon.overrun_limit overruns in a row
    /// the outputs ramp to 0 V (fault).
    Delay {
        /// The delay per tick with its unit, at most 10ms.
        delay: String,
        #[command(flatten)]
        conn: Conn,
    },
    /// Make the logger thread sleep this long after every batch it writes (200ms; 0 ends
    /// it): the telemetry ring fills and the loop counts the frames it drops.
    LoggerStall {
        /// The sleep per batch with its unit, at most 10s.
        stall: String,
        #[command(flatten)]
        conn: Conn,
    },
}

/// The subcommands that talk to `selfsensed`.
#[derive(Debug, Clone, Subcommand)]
pub enum DaemonCmd {
    /// The daemon's state: lifecycle, channels, real-time grants, loop latency, recording.
    Status {
        /// Print the raw JSON answer.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        conn: Conn,
    },
    /// The loop's latency statistics (wake-up lateness, compute time, overruns).
    Stats {
        /// Print the raw histograms instead (JSON: every non-empty bucket as [lowest ns,
        /// highest ns, count]; two answers taken apart difference to the ticks between them).
        #[arg(long)]
        histograms: bool,
        #[command(flatten)]
        conn: Conn,
    },
    /// Switch mode (bumpless): observe, control or off.
    Mode {
        /// observe | control | off
        #[arg(value_parser = ["observe", "control", "off"])]
        mode: String,
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Set the reference: `ref 5um`, `ref 20V`, `ref step 10um --at 100ms`,
    /// `ref ramp 10um --rate 5um/s`, `ref sine --amplitude 2um --frequency 5Hz`,
    /// `ref file traj.csv`.
    Ref(RefArgs),
    /// Record to CSV (plus HDF5 with `--format hdf5`): `record start [PATH]`, `record stop`.
    #[command(subcommand)]
    Record(RecordCmd),
    /// Discharge the charge amplifier's feedback capacitor.
    ResetChargeAmp {
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// The configured limits of a channel (read only; they come from its model file).
    Limits {
        /// The channel (default 0).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// A live view of y_hat, F_hat and U.
    Watch {
        /// Frames per second, 1 to 50.
        #[arg(long, default_value_t = 20.0)]
        rate: f64,
        /// Stop after this many frames.
        #[arg(long)]
        count: Option<u64>,
        /// One line per frame instead of the terminal view.
        #[arg(long)]
        plain: bool,
        #[command(flatten)]
        conn: Conn,
    },
    /// Declare the contact state of the observer: auto (detect), free or contact.
    ContactMode {
        /// auto | free | contact
        #[arg(value_parser = ["auto", "free", "contact"])]
        mode: String,
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Leave the fault state (channels go to off).
    ClearFault {
        #[command(flatten)]
        conn: Conn,
    },
    /// The free-motion self-calibration: show its parameters and their confidence, enable
    /// or disable learning, reset it, or save it as a model-file fragment.
    Calibration(crate::calibration::CalibrationArgs),
    /// The simulated plant's scenario.
    #[command(subcommand)]
    Sim(SimCmd),
    /// Test switches of the daemon (compute delay, logger stall); they need
    /// daemon.debug_commands = true.
    #[command(subcommand)]
    Debug(DebugCmd),
    /// Ramp the outputs to 0 V and stop the daemon.
    Shutdown {
        #[command(flatten)]
        conn: Conn,
    },
    /// The metrics of a daemon recording, found in the recording itself: every reference
    /// step it contains (overshoot, 2 % settling, static error) and the estimation errors of
    /// each mode segment, as tables.
    Metrics {
        /// The recording (.csv).
        recording: PathBuf,
        /// Also write the summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Print what a Comedi device offers and a [backend.comedi] section to start from.
    Probe {
        /// The device node.
        #[arg(default_value = "/dev/comedi0")]
        device: PathBuf,
    },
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

    /// Sends `cmd` with `fields`; returns the raw result object, or the daemon's error.
    pub fn call(&mut self, cmd: &str, fields: Map<String, Value>) -> Result<Value> {
        let id = self.next_id;
        self.next_id += 1;
        let mut m = Map::new();
        m.insert("v".into(), json!(selfsense_proto::PROTOCOL_VERSION));
        m.insert("id".into(), json!(id));
        m.insert("cmd".into(), json!(cmd));
        m.extend(fields);
        let line = Value::Object(m).to_string() + "\n";
        self.stream
            .write_all(line.as_bytes())
            .context("sending the request")?;
        loop {
            let raw = self.read_line()?;
            let v: Value = serde_json::from_str(&raw)
                .with_context(|| format!("the daemon sent malformed JSON: {raw}"))?;
            if v.get("frame").is_some() {
                continue;
            }
            if let Some(e) = v.get("error") {
                let code = e.get("code").and_then(Value::as_str).unwrap_or("error");
                let msg = e.get("message").and_then(Value::as_str).unwrap_or("");
                bail!("{code}: {msg}");
            }
            return v
                .get("result")
                .cloned()
                .ok_or_else(|| anyhow!("the daemon's answer has no result: {raw}"));
        }
    }

    /// The next line from the daemon.
    pub fn read_line(&mut self) -> Result<String> {
        let mut s = String::new();
        let n = self
            .reader
            .read_line(&mut s)
            .context("reading the daemon's answer")?;
        if n == 0 {
            bail!("the daemon closed the connection");
        }
        Ok(s)
    }

    /// Sends a typed request (the protocol crate encodes it) and returns the typed result
    /// (watch frames in between are skipped); a daemon error is an error with its code.
    pub fn request(&mut self, command: selfsense_proto::Command) -> Result<Payload> {
        let id = self.next_id;
        self.next_id += 1;
        let req = selfsense_proto::Request {
            id: Some(id),
            command,
        };
        self.stream
            .write_all(req.encode_line().as_bytes())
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
        let line = self.read_line()?;
        ServerMessage::decode(line.trim_end().as_bytes()).map_err(|e| anyhow!("{e}"))
    }
}

fn fields(pairs: &[(&str, Option<Value>)]) -> Map<String, Value> {
    pairs
        .iter()
        .filter_map(|(k, v)| v.clone().map(|v| ((*k).to_string(), v)))
        .collect()
}

fn opt_str(s: &Option<String>) -> Option<Value> {
    s.as_ref().map(|s| json!(s))
}

fn absolute(p: &Path) -> Result<String> {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .context("the current directory")?
            .join(p)
    };
    Ok(abs.display().to_string())
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn latency(name: &str, s: &LatencySummary) -> String {
    format!(
        "  {name:<17} min {:>8.2}  p50 {:>8.2}  p99 {:>8.2}  p99.9 {:>8.2}  p99.99 {:>8.2}  max {:>9.2} us",
        us(s.min_ns),
        us(s.p50_ns),
        us(s.p99_ns),
        us(s.p999_ns),
        us(s.p9999_ns),
        us(s.max_ns)
    )
}

/// The timing block of `status` and `stats`.
pub fn timing_text(t: &LoopTiming) -> String {
    format!(
        "loop: {} ticks, period {} us, {} overruns, {} periods skipped, {} in a row now (max {})\n{}\n{}",
        t.ticks,
        t.period_ns as f64 / 1000.0,
        t.overruns,
        t.skipped_periods,
        t.consecutive_overruns,
        t.max_consecutive_overruns,
        latency("wake-up lateness", &t.wake_lateness),
        latency("tick compute", &t.compute)
    )
}

fn num(v: f64, scale: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{:.*}", prec, v * scale)
    } else {
        "-".into()
    }
}

fn status_text(r: &StatusReport, raw: &Value) -> String {
    let mut out = String::new();
    let state = match &r.loop_state {
        LoopState::Configured => "configured".to_string(),
        LoopState::Inactive => "inactive (outputs at 0 V)".to_string(),
        LoopState::Active => "active".to_string(),
        LoopState::Fault { reason } => format!("FAULT: {reason}"),
    };
    out.push_str(&format!(
        "selfsensed: {state}; {} Hz, backend {}, {} ticks\n",
        r.sample_rate_hz,
        raw.get("backend").and_then(Value::as_str).unwrap_or("?"),
        raw.get("ticks").and_then(Value::as_u64).unwrap_or(0)
    ));
    if let Some(g) = &r.realtime {
        out.push_str(&format!(
            "real-time: SCHED_FIFO {}, memory {}, PREEMPT_RT {}{}\n",
            g.sched_fifo_priority
                .map_or("refused".into(), |p| format!("priority {p}")),
            if g.memory_locked {
                "locked"
            } else {
                "NOT locked"
            },
            if g.preempt_rt { "yes" } else { "no" },
            g.cpus
                .as_ref()
                .map_or(String::new(), |c| format!(", CPUs {c:?}"))
        ));
        for reason in &g.refusals {
            out.push_str(&format!("  not real-time: {reason}\n"));
        }
    }
    out.push_str(&format!(
        "{:<3} {:<8} {:<8} {:>10} {:>10} {:>10} {:>9} {:>8}  fault\n",
        "ch", "mode", "contact", "y_ref[um]", "y_hat[um]", "F_hat[mN]", "U[V]", "Uo[V]"
    ));
    let modes = raw.get("modes").and_then(Value::as_array);
    for c in &r.channels {
        let mode = modes
            .and_then(|m| m.get(c.channel as usize))
            .and_then(Value::as_str)
            .unwrap_or(c.mode.as_str());
        out.push_str(&format!(
            "{:<3} {:<8} {:<8} {:>10} {:>10} {:>10} {:>9} {:>8}  {}\n",
            c.channel,
            mode,
            match c.contact {
                selfsense_proto::status::ContactState::Contact => "contact",
                selfsense_proto::status::ContactState::Free => "free",
            },
            c.y_ref_m.map_or("-".into(), |v| num(v, 1e6, 3)),
            num(c.y_hat_m, 1e6, 3),
            num(c.f_hat_n, 1e3, 3),
            num(c.u_v, 1.0, 2),
            num(c.uo_v, 1.0, 3),
            c.fault.as_deref().unwrap_or("-")
        ));
    }
    if let Some(t) = &r.timing {
        out.push_str(&timing_text(t));
        out.push('\n');
    }
    out.push_str(&format!(
        "telemetry: {} frames dropped (ring full)\n",
        r.telemetry_dropped
    ));
    match &r.recording {
        Some(rec) => out.push_str(&format!(
            "recording: {} ({})\n",
            rec.path,
            rec.format.as_str()
        )),
        None => out.push_str("recording: no\n"),
    }
    if let Some(h5) = raw.get("recording_hdf5").and_then(Value::as_str) {
        out.push_str(&format!("recording HDF5: {h5}\n"));
    }
    if let Some(e) = raw.get("recording_error").and_then(Value::as_str) {
        out.push_str(&format!("recording ERROR: {e}\n"));
    }
    if let Some(cals) = raw.get("calibration").and_then(Value::as_array) {
        for (ch, c) in cals.iter().enumerate() {
            if c.get("configured").and_then(Value::as_bool) != Some(true) {
                continue;
            }
            out.push_str(&format!(
                "calibration channel {ch}: {} ({}), {} updates (`selfsense calibration show`)\n",
                if c.get("enabled").and_then(Value::as_bool) == Some(true) {
                    "learning"
                } else {
                    "not learning"
                },
                c.get("learns").and_then(Value::as_str).unwrap_or("?"),
                c.get("updates").and_then(Value::as_u64).unwrap_or(0)
            ));
        }
    }
    if let Some(us) = raw.get("compute_delay_us").and_then(Value::as_u64) {
        if us > 0 {
            out.push_str(&format!("DEBUG: compute delay of {us} us in every tick\n"));
        }
    }
    if let Some(tables) = raw.get("sim_faults").and_then(Value::as_array) {
        for (ch, t) in tables.iter().enumerate() {
            match t.get("source").and_then(Value::as_str) {
                Some("config") => out.push_str(&format!(
                    "SIM FAULT channel {ch}: the config's [backend.sim.plant] faults\n"
                )),
                Some(_) => out.push_str(&format!(
                    "SIM FAULT channel {ch}: {} (windows from {}, asked at tick {})\n",
                    t.get("faults").unwrap_or(&Value::Null),
                    if t.get("origin").and_then(Value::as_str) == Some("start") {
                        "tick 0"
                    } else {
                        "that tick"
                    },
                    t.get("at_tick").and_then(Value::as_u64).unwrap_or(0)
                )),
                None => {}
            }
        }
    }
    if let Some(ms) = raw.get("logger_stall_ms").and_then(Value::as_u64) {
        if ms > 0 {
            out.push_str(&format!(
                "DEBUG: the logger sleeps {ms} ms after every batch\n"
            ));
        }
    }
    out
}

/// The request fields of `sim fault`.
pub fn fault_fields(a: &FaultArgs) -> Result<Map<String, Value>> {
    let kind = a.kind.as_str();
    let single = !matches!(kind, "table" | "clear");
    if !single && (a.start != 0 || a.ticks.is_some() || a.from_start) {
        bail!("sim fault {kind}: --start, --ticks, --every and --from-start apply to a single fault (adc-read-error, ...), not to {kind}");
    }
    if a.rail.is_some() && kind != "uo-at-rail" {
        bail!("sim fault {kind}: --rail applies to uo-at-rail only");
    }
    if a.rms.is_some() && kind != "noise-burst" {
        bail!("sim fault {kind}: --rms applies to noise-burst only");
    }
    if a.table.is_some() && kind != "table" {
        bail!(
            "sim fault {kind} takes no table: give the fault's window with --start/--ticks, or use `sim fault table '...'`"
        );
    }
    let mut window = Map::new();
    window.insert("start_tick".into(), json!(a.start));
    if let Some(n) = a.ticks {
        window.insert("ticks".into(), json!(n));
    }
    if let Some(n) = a.every {
        window.insert("repeat_every_ticks".into(), json!(n));
    }
    let window = Value::Object(window);
    let faults = match kind {
        "clear" => None,
        "table" => {
            let text = a.table.as_deref().ok_or_else(|| {
                anyhow!("sim fault table: give the table, e.g. 'adc_read_error = {{ start_tick = 0, ticks = 20 }}', or a file holding it")
            })?;
            let text = if Path::new(text).is_file() {
                std::fs::read_to_string(text).with_context(|| format!("reading {text}"))?
            } else {
                text.to_string()
            };
            let t: toml::Table = toml::from_str(&text)
                .map_err(|e| anyhow!("sim fault table: not a TOML table: {e}"))?;
            Some(serde_json::to_value(t)?)
        }
        "adc-read-error" => Some(json!({ "adc_read_error": window })),
        "dac-write-error" => Some(json!({ "dac_write_error": window })),
        "uo-stuck" => Some(json!({ "uo_stuck": window })),
        "uo-at-rail" => Some(json!({ "uo_at_rail": {
            "window": window,
            "rail": a.rail.as_deref().unwrap_or("positive"),
        }})),
        _ => {
            let rms = a
                .rms
                .as_deref()
                .ok_or_else(|| anyhow!("sim fault noise-burst needs --rms, e.g. --rms 50mV"))?;
            let rms_v =
                parse_expect("--rms", rms, Dimension::Voltage).map_err(|e| anyhow!("{e}"))?;
            Some(json!({ "noise_burst": { "window": window, "rms_v": rms_v } }))
        }
    };
    Ok(fields(&[
        ("faults", faults),
        ("clear", (kind == "clear").then_some(json!(true))),
        ("origin", a.from_start.then(|| json!("start"))),
        ("channel", a.channel.map(|c| json!(c))),
    ]))
}

/// `80us` -> 80 (us), bounded by `max` in `unit`s.
fn duration_in(text: &str, what: &str, unit_s: f64, unit: &str, max: u64) -> Result<u64> {
    let s = if text.trim() == "0" {
        0.0
    } else {
        parse_expect(what, text, Dimension::Time).map_err(|e| anyhow!("{e}"))?
    };
    let n = (s / unit_s).round();
    if !(n >= 0.0 && n <= max as f64) {
        bail!("{what} {text} is out of range: 0 to {max} {unit}");
    }
    Ok(n as u64)
}

fn status_of(v: &Value) -> Result<StatusReport> {
    match serde_json::from_value::<Payload>(v.clone()) {
        Ok(Payload::Status(s)) => Ok(*s),
        Ok(other) => bail!("expected a status, got {other:?}"),
        Err(e) => bail!("malformed status: {e}"),
    }
}

fn simple(conn: &Conn, cmd: &str, f: Map<String, Value>) -> Result<Value> {
    Client::connect(&conn.path())?.call(cmd, f)
}

fn print_ack(what: &str) {
    println!("ok: {what}");
}

/// Runs one daemon subcommand.
pub fn run(cmd: DaemonCmd) -> Result<()> {
    match cmd {
        DaemonCmd::Status { json, conn } => {
            let v = simple(&conn, "status", Map::new())?;
            if json {
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print!("{}", status_text(&status_of(&v)?, &v));
            }
        }
        DaemonCmd::Stats {
            histograms: true,
            conn,
        } => {
            let v = simple(&conn, "latency-histograms", Map::new())?;
            println!("{}", serde_json::to_string(&v)?);
        }
        DaemonCmd::Stats {
            histograms: false,
            conn,
        } => {
            let v = simple(&conn, "status", Map::new())?;
            let s = status_of(&v)?;
            match s.timing {
                Some(t) => println!("{}", timing_text(&t)),
                None => println!("the loop has not run"),
            }
        }
        DaemonCmd::Mode {
            mode,
            channel,
            conn,
        } => {
            simple(
                &conn,
                "mode",
                fields(&[
                    ("mode", Some(json!(mode))),
                    ("channel", channel.map(|c| json!(c))),
                ]),
            )?;
            print_ack(&format!("mode {mode}"));
        }
        DaemonCmd::Ref(r) => {
            let (wave, common): (Value, RefCommon) = match r.wave {
                None => (
                    json!(r
                        .value
                        .ok_or_else(|| anyhow!("ref: give a value, e.g. 5um"))?),
                    r.common,
                ),
                Some(RefWave::Step { to, at, common }) => (
                    Value::Object(fields(&[
                        ("waveform", Some(json!("step"))),
                        ("to", Some(json!(to))),
                        ("at", opt_str(&at)),
                    ])),
                    common,
                ),
                Some(RefWave::Ramp {
                    to,
                    rate,
                    duration,
                    common,
                }) => (
                    Value::Object(fields(&[
                        ("waveform", Some(json!("ramp"))),
                        ("to", Some(json!(to))),
                        ("rate", opt_str(&rate)),
                        ("duration", opt_str(&duration)),
                    ])),
                    common,
                ),
                Some(RefWave::Sine {
                    amplitude,
                    frequency,
                    offset,
                    cycles,
                    common,
                }) => (
                    Value::Object(fields(&[
                        ("waveform", Some(json!("sine"))),
                        ("amplitude", Some(json!(amplitude))),
                        ("frequency", Some(json!(frequency))),
                        ("offset", opt_str(&offset)),
                        ("cycles", cycles.map(|c| json!(c))),
                    ])),
                    common,
                ),
                Some(RefWave::File { path, common }) => (
                    Value::Object(fields(&[
                        ("waveform", Some(json!("file"))),
                        ("path", Some(json!(absolute(&path)?))),
                    ])),
                    common,
                ),
            };
            simple(
                &common.conn,
                "ref",
                fields(&[
                    ("ref", Some(wave)),
                    ("channel", common.channel.map(|c| json!(c))),
                ]),
            )?;
            print_ack("reference set");
        }
        DaemonCmd::Record(RecordCmd::Start { path, format, conn }) => {
            let path = path.as_deref().map(absolute).transpose()?;
            let v = simple(
                &conn,
                "record-start",
                fields(&[
                    ("format", Some(json!(format))),
                    ("path", path.map(|p| json!(p))),
                ]),
            )?;
            let csv = v.get("path").and_then(Value::as_str).unwrap_or("?");
            if v.get("format").and_then(Value::as_str) == Some("hdf5") {
                let h5 = Path::new(csv).with_extension("h5");
                println!("recording to {csv} and {}", h5.display());
            } else {
                println!("recording to {csv}");
            }
        }
        DaemonCmd::Record(RecordCmd::Stop { conn }) => {
            let v = simple(&conn, "record-stop", Map::new())?;
            println!(
                "recording closed: {}",
                v.get("path").and_then(Value::as_str).unwrap_or("?")
            );
        }
        DaemonCmd::ResetChargeAmp { channel, conn } => {
            simple(
                &conn,
                "reset-charge-amp",
                fields(&[("channel", channel.map(|c| json!(c)))]),
            )?;
            print_ack("charge amplifier reset");
        }
        DaemonCmd::Limits { channel, conn } => {
            let v = simple(
                &conn,
                "limits",
                fields(&[("channel", channel.map(|c| json!(c)))]),
            )?;
            let f = |k: &str| v.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
            println!("|U| at most        {} V", f("u_max_v"));
            println!("slew at most       {} V/s", f("slew_v_per_s"));
            println!(
                "reference range    {} to {} um",
                f("y_ref_min_m") * 1e6,
                f("y_ref_max_m") * 1e6
            );
            println!("ramp down          {} V/s", f("ramp_down_v_per_s"));
            println!("(read only: the hard limits are set in the model file alone)");
        }
        DaemonCmd::Watch {
            rate,
            count,
            plain,
            conn,
        } => crate::watch::run(&conn.path(), rate, count, plain)?,
        DaemonCmd::ContactMode {
            mode,
            channel,
            conn,
        } => {
            simple(
                &conn,
                "contact-mode",
                fields(&[
                    ("mode", Some(json!(mode))),
                    ("channel", channel.map(|c| json!(c))),
                ]),
            )?;
            print_ack(&format!("contact mode {mode}"));
        }
        DaemonCmd::Calibration(a) => crate::calibration::run(a)?,
        DaemonCmd::ClearFault { conn } => {
            simple(&conn, "clear-fault", Map::new())?;
            print_ack("fault cleared (channels off)");
        }
        DaemonCmd::Sim(SimCmd::Contact {
            position,
            stiffness,
            channel,
            conn,
        }) => {
            let pos = if position == "off" {
                None
            } else {
                Some(json!(position))
            };
            let off = pos.is_none();
            simple(
                &conn,
                "sim-contact",
                fields(&[
                    ("position", Some(pos.unwrap_or(Value::Null))),
                    ("k_env_n_per_m", Some(json!(stiffness))),
                    ("channel", channel.map(|c| json!(c))),
                ]),
            )?;
            if off {
                print_ack("object removed");
            } else {
                print_ack(&format!("object at {position}, {stiffness} N/m"));
            }
        }
        DaemonCmd::Sim(SimCmd::Fault(a)) => {
            let f = fault_fields(&a)?;
            let what = match a.kind.as_str() {
                "clear" => "faults cleared".to_string(),
                _ => format!(
                    "fault table set: {}",
                    f.get("faults").map(Value::to_string).unwrap_or_default()
                ),
            };
            simple(&a.conn, "sim-fault", f)?;
            print_ack(&what);
        }
        DaemonCmd::Debug(DebugCmd::Delay { delay, conn }) => {
            let us = duration_in(&delay, "delay", 1e-6, "us", 10_000)?;
            simple(
                &conn,
                "debug-delay",
                fields(&[("compute_delay_us", Some(json!(us)))]),
            )?;
            print_ack(&format!("compute delay {us} us per tick"));
        }
        DaemonCmd::Debug(DebugCmd::LoggerStall { stall, conn }) => {
            let ms = duration_in(&stall, "stall", 1e-3, "ms", 10_000)?;
            simple(
                &conn,
                "debug-logger-stall",
                fields(&[("stall_ms", Some(json!(ms)))]),
            )?;
            print_ack(&format!("logger stall {ms} ms per batch"));
        }
        DaemonCmd::Shutdown { conn } => {
            simple(&conn, "shutdown", Map::new())?;
            print_ack("shutting down (outputs ramp to 0 V)");
        }
        DaemonCmd::Metrics { recording, json } => {
            let spec = selfsense_analysis::spec_from_recording(&recording)
                .with_context(|| format!("reading {}", recording.display()))?;
            let summary = selfsense_analysis::summarize_recording(&recording, spec, 0.0)
                .with_context(|| format!("summarising {}", recording.display()))?;
            print!("{}", selfsense_analysis::summary_text(&summary));
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&summary)? + "\n")
                    .with_context(|| format!("writing {}", p.display()))?;
            }
        }
        DaemonCmd::Probe { device } => match selfsense_comedi::probe(&device) {
            Ok(report) => print!("{report}"),
            Err(e) => bail!("probe {}: {e}", device.display()),
        },
    }
    Ok(())
}

/// Connects and subscribes to frames at `rate_hz`.
pub fn subscribe(path: &Path, rate_hz: f64) -> Result<Client> {
    let mut c = Client::connect(path)?;
    c.call("watch", fields(&[("rate_hz", Some(json!(rate_hz)))]))?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use selfsense_proto::request::{Command, FaultOrigin, Request};

    fn args(kind: &str) -> FaultArgs {
        FaultArgs {
            kind: kind.into(),
            table: None,
            start: 0,
            ticks: None,
            every: None,
            from_start: false,
            rail: None,
            rms: None,
            channel: None,
            conn: Conn { socket: None },
        }
    }

    /// What the daemon would decode from the CLI's fields.
    fn decoded(f: Map<String, Value>) -> Command {
        let mut m = Map::new();
        m.insert("v".into(), json!(1));
        m.insert("cmd".into(), json!("sim-fault"));
        m.extend(f);
        Request::from_value(&Value::Object(m)).unwrap().command
    }

    fn table(c: Command) -> (Value, FaultOrigin, Option<u8>) {
        match c {
            Command::SimFault {
                faults,
                origin,
                channel,
            } => (faults.map_or(Value::Null, Value::Object), origin, channel),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn sim_fault_forms_send_the_config_table() {
        let a = FaultArgs {
            start: 100,
            ticks: Some(20),
            every: Some(1000),
            channel: Some(1),
            ..args("adc-read-error")
        };
        let (t, origin, channel) = table(decoded(fault_fields(&a).unwrap()));
        assert_eq!(
            t,
            json!({"adc_read_error": {"start_tick": 100, "ticks": 20, "repeat_every_ticks": 1000}})
        );
        assert_eq!((origin, channel), (FaultOrigin::Now, Some(1)));
        let a = FaultArgs {
            from_start: true,
            ..args("uo-stuck")
        };
        let (t, origin, _) = table(decoded(fault_fields(&a).unwrap()));
        assert_eq!(t, json!({"uo_stuck": {"start_tick": 0}}));
        assert_eq!(origin, FaultOrigin::Start);
        let a = FaultArgs {
            rail: Some("negative".into()),
            ticks: Some(20),
            ..args("uo-at-rail")
        };
        let (t, _, _) = table(decoded(fault_fields(&a).unwrap()));
        assert_eq!(
            t,
            json!({"uo_at_rail": {"window": {"start_tick": 0, "ticks": 20}, "rail": "negative"}})
        );
        let a = FaultArgs {
            rms: Some("50mV".into()),
            ticks: Some(2000),
            ..args("noise-burst")
        };
        let (t, _, _) = table(decoded(fault_fields(&a).unwrap()));
        let rms = t["noise_burst"]["rms_v"].as_f64().unwrap();
        assert!((rms - 0.05).abs() < 1e-15, "{t}");
        let (t, _, _) = table(decoded(fault_fields(&args("dac-write-error")).unwrap()));
        assert_eq!(t, json!({"dac_write_error": {"start_tick": 0}}));
        let a = FaultArgs {
            table: Some(
                "adc_read_error = { start_tick = 5, ticks = 2 }\nnoise_burst = { window = { \
                 start_tick = 0 }, rms_v = 0.01 }"
                    .into(),
            ),
            ..args("table")
        };
        let (t, _, _) = table(decoded(fault_fields(&a).unwrap()));
        assert_eq!(
            t,
            json!({"adc_read_error": {"start_tick": 5, "ticks": 2},
                   "noise_burst": {"window": {"start_tick": 0}, "rms_v": 0.01}})
        );
        let (t, _, _) = table(decoded(fault_fields(&args("clear")).unwrap()));
        assert_eq!(t, Value::Null);
    }

    #[test]
    fn sim_fault_bad_arguments_say_what_is_wrong() {
        let e = |a: FaultArgs| fault_fields(&a).unwrap_err().to_string();
        assert!(e(args("noise-burst")).contains("needs --rms"));
        assert!(e(FaultArgs {
            rms: Some("50".into()),
            ..args("noise-burst")
        })
        .contains("no unit"));
        assert!(e(FaultArgs {
            rms: Some("5um".into()),
            ..args("noise-burst")
        })
        .contains("voltage"));
        assert!(e(FaultArgs {
            rail: Some("negative".into()),
            ..args("uo-stuck")
        })
        .contains("--rail applies to uo-at-rail only"));
        assert!(e(FaultArgs {
            ticks: Some(3),
            ..args("clear")
        })
        .contains("not to clear"));
        assert!(e(args("table")).contains("give the table"));
        assert!(e(FaultArgs {
            table: Some("x = ".into()),
            ..args("table")
        })
        .contains("not a TOML table"));
        assert!(e(FaultArgs {
            table: Some("a = 1".into()),
            ..args("uo-stuck")
        })
        .contains("takes no table"));
    }

    #[test]
    fn debug_durations_take_units_and_bounds() {
        assert_eq!(
            duration_in("80us", "delay", 1e-6, "us", 10_000).unwrap(),
            80
        );
        assert_eq!(duration_in("0", "delay", 1e-6, "us", 10_000).unwrap(), 0);
        assert_eq!(
            duration_in("0.2 s", "stall", 1e-3, "ms", 10_000).unwrap(),
            200
        );
        let e = duration_in("20ms", "delay", 1e-6, "us", 10_000).unwrap_err();
        assert!(e.to_string().contains("0 to 10000 us"), "{e}");
        let e = duration_in("80", "delay", 1e-6, "us", 10_000).unwrap_err();
        assert!(e.to_string().contains("no unit"), "{e}");
    }
}
