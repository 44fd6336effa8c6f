//! The daemon's config file (`selfsensed --config FILE`): raw TOML, then a validated
//! [`DaemonPlan`], built entirely before any hardware is touched.
//!
//! ```toml
//! [daemon]
//! socket = "/run/selfsense/selfsensed.sock"   # mode 0660
//! socket_group = "selfsense"                  # optional: chgrp of the socket
//! start_mode = "observe"                      # observe (default), off, or control
//! rt_priority = 80                            # SCHED_FIFO priority, 1 to 99
//! cpus = [3]                                  # pin the RT thread (isolcpus)
//! ring_frames = 65536                         # telemetry ring, frames
//! overrun_limit = 20                          # consecutive overruns -> fault (0: never)
//! stall_event_ms = 10.0                       # a gap between two ticks beyond this: event STALL
//! stall_limit_ms = 100.0                      # ... beyond this: fault (0: never)
//! recording_dir = "/var/lib/selfsense/recordings"
//! calibration_state = "/var/lib/selfsense/calibration.toml"  # optional: keep what the
//!                                             # self-calibration learnt across restarts
//! log_level = "info"                          # $SELFSENSE_LOG / $RUST_LOG win over it
//!
//! [backend]
//! kind = "sim"                                # or "comedi"
//! [backend.sim]
//! seed = 7
//! [backend.sim.plant]                         # selfsense_plant::PlantParams overrides
//! substeps_per_tick = 4
//!
//! [[channel]]
//! model = "paper-actuator.toml"               # relative to this file
//! overrides = ["observer.contact.mode=\"auto\""]
//! ```
//!
//! Every error names the file and the key (`daemon.rt_priority`, `channel[1].model`).

use std::path::{Path, PathBuf};
use std::time::Duration;

use selfsense_comedi::ComediConfig;
use selfsense_config::{load_actuator, ActuatorPlan, ConfigError, FileError};
use selfsense_engine::{EngineOptions, LeaveControl};
use selfsense_hal::MAX_CHANNELS;
use selfsense_plant::PlantParams;
use selfsense_rt::RtConfig;
use selfsense_telemetry::Mode;
use serde::Deserialize;

/// The default socket path (the protocol's, which the CLI uses too).
pub use selfsense_proto::DEFAULT_SOCKET;
/// The default directory of recordings started without a path.
pub const DEFAULT_RECORDING_DIR: &str = "/var/lib/selfsense/recordings";

/// Why the config was refused.
#[derive(Debug, thiserror::Error)]
pub enum DaemonConfigError {
    /// Unreadable, malformed, or a value refused.
    #[error(transparent)]
    File(#[from] FileError),
    /// An actuator model named by a `[[channel]]`.
    #[error("{path}: channel[{channel}].model: {source}")]
    Model {
        /// The daemon config.
        path: PathBuf,
        /// Which channel.
        channel: usize,
        /// The model's error.
        source: ConfigError,
    },
}

fn default_socket() -> PathBuf {
    PathBuf::from(DEFAULT_SOCKET)
}
fn default_start_mode() -> String {
    "observe".into()
}
fn default_priority() -> u8 {
    80
}
fn default_true() -> bool {
    true
}
fn default_prefault() -> usize {
    256
}
fn default_ring() -> usize {
    65_536
}
fn default_overrun_limit() -> u64 {
    20
}
fn default_stall_event_ms() -> f64 {
    10.0
}
fn default_stall_limit_ms() -> f64 {
    100.0
}
fn default_recording_dir() -> PathBuf {
    PathBuf::from(DEFAULT_RECORDING_DIR)
}
fn default_max_clients() -> usize {
    32
}
fn default_idle() -> f64 {
    30.0
}
fn default_leave() -> String {
    "hold".into()
}
fn default_auto_reset() -> Option<f64> {
    Some(0.9)
}
fn default_reset_ms() -> f64 {
    2.0
}

/// `[daemon]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDaemon {
    /// Control socket path.
    #[serde(default = "default_socket")]
    pub socket: PathBuf,
    /// Group given to the socket (mode 0660), by name.
    #[serde(default)]
    pub socket_group: Option<String>,
    /// Mode at start: `observe`, `off` or `control`.
    #[serde(default = "default_start_mode")]
    pub start_mode: String,
    /// SCHED_FIFO priority of the loop, 1 to 99.
    #[serde(default = "default_priority")]
    pub rt_priority: u8,
    /// CPUs the loop is pinned to (empty: no pinning).
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// `mlockall` the process.
    #[serde(default = "default_true")]
    pub lock_memory: bool,
    /// Stack pre-faulted on the RT thread, KiB.
    #[serde(default = "default_prefault")]
    pub prefault_stack_kib: usize,
    /// Telemetry ring capacity, frames (one frame per channel and tick).
    #[serde(default = "default_ring")]
    pub ring_frames: usize,
    /// Consecutive overruns after which the outputs ramp to 0 V and the loop is in fault
    /// (0: never).
    #[serde(default = "default_overrun_limit")]
    pub overrun_limit: u64,
    /// A gap between two wake-ups of the loop longer than this is a stall (the thread was
    /// stopped, SIGSTOP, or starved of CPU): event `STALL` on the tick that ends it, counted
    /// with its duration in `status` and the recording's `.timing.json`, logged. ms.
    #[serde(default = "default_stall_event_ms")]
    pub stall_event_ms: f64,
    /// A stall longer than this faults every channel (outputs ramp to 0 V); 0: never. ms.
    #[serde(default = "default_stall_limit_ms")]
    pub stall_limit_ms: f64,
    /// Overrides the sample rate of every channel's model, Hz.
    #[serde(default)]
    pub sample_rate_hz: Option<f64>,
    /// Where `record start` without a path writes.
    #[serde(default = "default_recording_dir")]
    pub recording_dir: PathBuf,
    /// Keep the free-motion self-calibration's corrections across restarts in this file
    /// (written at each clean stop, read at start; absent: not kept). Relative to the
    /// config file.
    #[serde(default)]
    pub calibration_state: Option<PathBuf>,
    /// Clients served at once; more are refused with an error.
    #[serde(default = "default_max_clients")]
    pub max_clients: usize,
    /// A client that sends no complete request for this long is disconnected (not while it
    /// watches), seconds.
    #[serde(default = "default_idle")]
    pub client_idle_timeout_s: f64,
    /// What leaving control does to the voltage: `hold` or `ramp-to-zero`.
    #[serde(default = "default_leave")]
    pub leave_control: String,
    /// Automatic charge-amplifier reset when |U_o| passes this fraction of the rail.
    #[serde(default = "default_auto_reset")]
    pub auto_reset_fraction: Option<f64>,
    /// Also an automatic reset of each charge amplifier not reset for this long, s (absent:
    /// none).
    #[serde(default)]
    pub auto_reset_interval_s: Option<f64>,
    /// How long a charge-amplifier reset keeps the relay closed, ms.
    #[serde(default = "default_reset_ms")]
    pub reset_duration_ms: f64,
    /// Accept the debug commands on the socket (`debug-panic`, `debug-delay`,
    /// `debug-logger-stall`: tests of the fault paths only).
    #[serde(default)]
    pub debug_commands: bool,
    /// The log's level filter (`info`, `warn`, `debug,selfsense_record=trace`, ...);
    /// `$SELFSENSE_LOG` or `$RUST_LOG` wins over it. Default: info.
    #[serde(default)]
    pub log_level: Option<String>,
}

impl Default for RawDaemon {
    fn default() -> Self {
        RawDaemon {
            socket: default_socket(),
            socket_group: None,
            start_mode: default_start_mode(),
            rt_priority: default_priority(),
            cpus: Vec::new(),
            lock_memory: true,
            prefault_stack_kib: default_prefault(),
            ring_frames: default_ring(),
            overrun_limit: default_overrun_limit(),
            stall_event_ms: default_stall_event_ms(),
            stall_limit_ms: default_stall_limit_ms(),
            sample_rate_hz: None,
            recording_dir: default_recording_dir(),
            calibration_state: None,
            max_clients: default_max_clients(),
            client_idle_timeout_s: default_idle(),
            leave_control: default_leave(),
            auto_reset_fraction: default_auto_reset(),
            auto_reset_interval_s: None,
            reset_duration_ms: default_reset_ms(),
            debug_commands: false,
            log_level: None,
        }
    }
}

/// `[backend.sim]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSim {
    /// Noise seed (each channel mixes in its index).
    #[serde(default)]
    pub seed: Option<u64>,
    /// `selfsense_plant::PlantParams` overrides, applied to every channel.
    #[serde(default)]
    pub plant: Option<toml::Table>,
    /// An object between two fingers (`selfsense_plant::ObjectParams`, SI units), the
    /// microgripper's: `[backend.sim.object]`.
    #[serde(default)]
    pub object: Option<selfsense_plant::ObjectParams>,
    /// An injected compute delay in every tick from the start, us (0 to 10000; tests of the
    /// overrun fault: a delay beyond the period overruns every tick). Default 0.
    #[serde(default)]
    pub compute_delay_us: u32,
}

/// `[backend]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBackend {
    /// `sim` or `comedi`.
    pub kind: String,
    /// The simulated plant.
    #[serde(default)]
    pub sim: Option<RawSim>,
    /// The Comedi card.
    #[serde(default)]
    pub comedi: Option<ComediConfig>,
}

/// One `[[channel]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawChannel {
    /// The actuator model file, relative to the daemon config.
    pub model: PathBuf,
    /// `key=value` overrides of the model.
    #[serde(default)]
    pub overrides: Vec<String>,
}

/// The file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDaemonConfig {
    /// `[daemon]`.
    #[serde(default)]
    pub daemon: RawDaemon,
    /// `[backend]`.
    pub backend: RawBackend,
    /// `[[channel]]`, one per actuator.
    #[serde(default)]
    pub channel: Vec<RawChannel>,
}

/// The backend chosen, validated.
#[derive(Debug, Clone)]
pub enum BackendPlan {
    /// The simulated plant, one parameter set per channel.
    Sim(Vec<PlantParams>),
    /// A Comedi card.
    Comedi(ComediConfig),
}

impl BackendPlan {
    /// `sim` or `comedi`.
    pub fn kind(&self) -> &'static str {
        match self {
            BackendPlan::Sim(_) => "sim",
            BackendPlan::Comedi(_) => "comedi",
        }
    }
}

/// Everything the daemon needs, validated.
#[derive(Debug, Clone)]
pub struct DaemonPlan {
    /// The config file.
    pub path: PathBuf,
    /// The config text followed by each model's effective text (recorded in metadata).
    pub text: String,
    /// Socket path.
    pub socket: PathBuf,
    /// Socket group name and id.
    pub socket_group: Option<(String, u32)>,
    /// Mode at start.
    pub start_mode: Mode,
    /// What the RT thread asks of the OS.
    pub rt: RtConfig,
    /// Telemetry ring capacity, frames.
    pub ring_frames: usize,
    /// Consecutive overruns before fault (0: never).
    pub overrun_limit: u64,
    /// A gap between two wake-ups beyond this is a stall (event `STALL`), ns.
    pub stall_event_ns: u64,
    /// A stall beyond this faults every channel, ns (0: never).
    pub stall_limit_ns: u64,
    /// Where pathless recordings go.
    pub recording_dir: PathBuf,
    /// Where the self-calibration's corrections are kept across restarts (None: not kept).
    pub calibration_state: Option<PathBuf>,
    /// Clients at once.
    pub max_clients: usize,
    /// Idle client timeout.
    pub client_idle_timeout: Duration,
    /// Engine options.
    pub engine: EngineOptions,
    /// `debug-panic`, `debug-delay`, `debug-logger-stall` accepted.
    pub debug_commands: bool,
    /// `daemon.log_level`, checked to parse (None: the default, info).
    pub log_level: Option<String>,
    /// `[backend.sim] compute_delay_us`: spin this long in every tick, us (0: no delay).
    pub compute_delay_us: u32,
    /// `[backend.sim.object]`: the object between two fingers of the simulated plant.
    pub sim_object: Option<selfsense_plant::ObjectParams>,
    /// The backend.
    pub backend: BackendPlan,
    /// One validated actuator plan per channel.
    pub channels: Vec<ActuatorPlan>,
}

impl DaemonPlan {
    /// The tick period, ns.
    pub fn period_ns(&self) -> u64 {
        (self.channels[0].ts_s * 1e9).round() as u64
    }

    /// The sample rate, Hz.
    pub fn sample_rate_hz(&self) -> f64 {
        1.0 / self.channels[0].ts_s
    }
}

/// Reads and validates a daemon config and every model it names.
pub fn load(path: &Path) -> Result<DaemonPlan, DaemonConfigError> {
    let text = FileError::read(path)?;
    parse(path, &text)
}

/// Parses and validates a daemon config (`path` locates the models and names errors).
pub fn parse(path: &Path, text: &str) -> Result<DaemonPlan, DaemonConfigError> {
    let raw: RawDaemonConfig = toml::from_str(text).map_err(|e| FileError::parse(path, e))?;
    let invalid = |key: &str, message: String| -> DaemonConfigError {
        FileError::invalid(path, key, message).into()
    };
    let d = &raw.daemon;
    let start_mode = match d.start_mode.as_str() {
        "observe" => Mode::Observe,
        "off" => Mode::Off,
        "control" => Mode::Control,
        other => {
            return Err(invalid(
                "daemon.start_mode",
                format!("\"{other}\": use \"observe\", \"off\" or \"control\""),
            ))
        }
    };
    if !(1..=99).contains(&d.rt_priority) {
        return Err(invalid(
            "daemon.rt_priority",
            format!(
                "{} is not a SCHED_FIFO priority: use 1 to 99",
                d.rt_priority
            ),
        ));
    }
    if !(16..=(1 << 24)).contains(&d.ring_frames) {
        return Err(invalid(
            "daemon.ring_frames",
            format!("{}: use 16 to 16777216 frames", d.ring_frames),
        ));
    }
    if !(1..=1024).contains(&d.max_clients) {
        return Err(invalid(
            "daemon.max_clients",
            format!("{}: use 1 to 1024", d.max_clients),
        ));
    }
    if let Some(level) = &d.log_level {
        if let Err(e) = selfsense_manual::parse_filter(level) {
            return Err(invalid("daemon.log_level", e));
        }
    }
    if !(d.client_idle_timeout_s.is_finite()
        && d.client_idle_timeout_s >= 0.1
        && d.client_idle_timeout_s <= 86_400.0)
    {
        return Err(invalid(
            "daemon.client_idle_timeout_s",
            format!("{}: use 0.1 to 86400 s", d.client_idle_timeout_s),
        ));
    }
    if !(d.stall_event_ms.is_finite() && (1.0..=10_000.0).contains(&d.stall_event_ms)) {
        return Err(invalid(
            "daemon.stall_event_ms",
            format!("{}: use 1 to 10000 ms", d.stall_event_ms),
        ));
    }
    if !(d.stall_limit_ms == 0.0
        || (d.stall_limit_ms.is_finite()
            && d.stall_limit_ms >= d.stall_event_ms
            && d.stall_limit_ms <= 60_000.0))
    {
        return Err(invalid(
            "daemon.stall_limit_ms",
            format!(
                "{}: use 0 (never fault) or stall_event_ms ({}) to 60000 ms",
                d.stall_limit_ms, d.stall_event_ms
            ),
        ));
    }
    let leave_control = match d.leave_control.as_str() {
        "hold" => LeaveControl::Hold,
        "ramp-to-zero" => LeaveControl::RampToZero,
        other => {
            return Err(invalid(
                "daemon.leave_control",
                format!("\"{other}\": use \"hold\" or \"ramp-to-zero\""),
            ))
        }
    };
    if let Some(f) = d.auto_reset_fraction {
        if !(f.is_finite() && f > 0.0 && f <= 1.0) {
            return Err(invalid(
                "daemon.auto_reset_fraction",
                format!("{f}: use a fraction of the rail in (0, 1], or leave it out"),
            ));
        }
    }
    if let Some(t) = d.auto_reset_interval_s {
        if !(t.is_finite() && t >= 0.1) {
            return Err(invalid(
                "daemon.auto_reset_interval_s",
                format!("{t}: use at least 0.1 s, or leave it out"),
            ));
        }
    }
    if !(d.reset_duration_ms.is_finite()
        && d.reset_duration_ms > 0.0
        && d.reset_duration_ms <= 1000.0)
    {
        return Err(invalid(
            "daemon.reset_duration_ms",
            format!(
                "{}: use more than 0 and at most 1000 ms",
                d.reset_duration_ms
            ),
        ));
    }
    let mut overrides_rate = Vec::new();
    if let Some(r) = d.sample_rate_hz {
        if !(r.is_finite() && (100.0..=100_000.0).contains(&r)) {
            return Err(invalid(
                "daemon.sample_rate_hz",
                format!("{r}: use 100 to 100000 Hz"),
            ));
        }
        overrides_rate.push(format!("sample_rate_hz={r:?}"));
    }
    let socket_group = match &d.socket_group {
        None => None,
        Some(name) => match nix::unistd::Group::from_name(name) {
            Ok(Some(g)) => Some((name.clone(), g.gid.as_raw())),
            Ok(None) => {
                return Err(invalid(
                    "daemon.socket_group",
                    format!(
                        "group '{name}' does not exist: create it (groupadd --system {name}) \
                         or leave socket_group out"
                    ),
                ))
            }
            Err(e) => {
                return Err(invalid(
                    "daemon.socket_group",
                    format!("cannot look up group '{name}': {e}"),
                ))
            }
        },
    };
    if d.socket.as_os_str().is_empty() || d.socket.as_os_str().len() > 107 {
        return Err(invalid(
            "daemon.socket",
            "a Unix socket path must be 1 to 107 bytes long".into(),
        ));
    }
    if raw.channel.is_empty() || raw.channel.len() > MAX_CHANNELS {
        return Err(invalid(
            "channel",
            format!(
                "{} [[channel]] entries: give 1 to {MAX_CHANNELS}, each with a model",
                raw.channel.len()
            ),
        ));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut channels = Vec::new();
    let mut full_text = String::from(text);
    for (i, c) in raw.channel.iter().enumerate() {
        let mut ov = c.overrides.clone();
        ov.extend(overrides_rate.iter().cloned());
        let plan =
            load_actuator(&dir.join(&c.model), &ov).map_err(|source| DaemonConfigError::Model {
                path: path.to_owned(),
                channel: i,
                source,
            })?;
        if i > 0 && (plan.ts_s - channels_ts(&channels)).abs() > 1e-12 * plan.ts_s {
            return Err(invalid(
                &format!("channel[{i}].model"),
                format!(
                    "sample rate {} Hz differs from channel 0's {} Hz: every channel runs in \
                     the same loop",
                    1.0 / plan.ts_s,
                    1.0 / channels_ts(&channels)
                ),
            ));
        }
        full_text.push_str(&format!(
            "\n# channel {i}: model {}\n{}",
            plan.source.display(),
            plan.text
        ));
        channels.push(plan);
    }
    let mut compute_delay_us = 0;
    let mut sim_object = None;
    let backend = match raw.backend.kind.as_str() {
        "sim" => {
            if raw.backend.comedi.is_some() {
                return Err(invalid(
                    "backend.comedi",
                    "given with kind = \"sim\": remove it or set kind = \"comedi\"".into(),
                ));
            }
            let sim = raw.backend.sim.clone().unwrap_or_default();
            if sim.compute_delay_us > crate::task::MAX_COMPUTE_DELAY_US {
                return Err(invalid(
                    "backend.sim.compute_delay_us",
                    format!(
                        "{}: use 0 to {} us",
                        sim.compute_delay_us,
                        crate::task::MAX_COMPUTE_DELAY_US
                    ),
                ));
            }
            compute_delay_us = sim.compute_delay_us;
            let mut base = match &sim.plant {
                Some(t) => PlantParams::deserialize(toml::Value::Table(t.clone()))
                    .map_err(|e| invalid("backend.sim.plant", e.to_string()))?,
                None => PlantParams::default(),
            };
            if let Some(seed) = sim.seed {
                base.seed = seed;
            }
            base.validate()
                .map_err(|e| invalid("backend.sim.plant", e.to_string()))?;
            if let Some(o) = &sim.object {
                o.validate("backend.sim.object", channels.len())
                    .map_err(|e| invalid("backend.sim.object", e.to_string()))?;
            }
            sim_object = sim.object;
            BackendPlan::Sim(vec![base; channels.len()])
        }
        "comedi" => {
            if raw.backend.sim.is_some() {
                return Err(invalid(
                    "backend.sim",
                    "given with kind = \"comedi\": remove it or set kind = \"sim\"".into(),
                ));
            }
            let c = raw.backend.comedi.clone().ok_or_else(|| {
                invalid(
                    "backend.comedi",
                    "missing: kind = \"comedi\" needs a [backend.comedi] section (see \
                     docs/comedi.md)"
                        .into(),
                )
            })?;
            c.validate()
                .map_err(|e| invalid("backend.comedi", e.to_string()))?;
            if c.channel.len() != channels.len() {
                return Err(invalid(
                    "backend.comedi.channel",
                    format!(
                        "{} card channels for {} [[channel]] entries: give one each",
                        c.channel.len(),
                        channels.len()
                    ),
                ));
            }
            BackendPlan::Comedi(c)
        }
        other => {
            return Err(invalid(
                "backend.kind",
                format!("\"{other}\": use \"sim\" or \"comedi\""),
            ))
        }
    };
    let engine = EngineOptions {
        reset_duration_s: d.reset_duration_ms * 1e-3,
        auto_reset_fraction: d.auto_reset_fraction,
        auto_reset_interval_s: d.auto_reset_interval_s,
        leave_control,
        ..EngineOptions::default()
    };
    Ok(DaemonPlan {
        path: path.to_owned(),
        text: full_text,
        socket: d.socket.clone(),
        socket_group,
        start_mode,
        rt: RtConfig {
            fifo_priority: Some(d.rt_priority),
            cpus: d.cpus.clone(),
            lock_memory: d.lock_memory,
            prefault_stack_kib: d.prefault_stack_kib,
        },
        ring_frames: d.ring_frames,
        overrun_limit: d.overrun_limit,
        stall_event_ns: (d.stall_event_ms * 1e6).round() as u64,
        stall_limit_ns: (d.stall_limit_ms * 1e6).round() as u64,
        recording_dir: d.recording_dir.clone(),
        calibration_state: d.calibration_state.as_ref().map(|p| {
            if p.is_absolute() {
                p.clone()
            } else {
                path.parent().unwrap_or(Path::new(".")).join(p)
            }
        }),
        max_clients: d.max_clients,
        client_idle_timeout: Duration::from_secs_f64(d.client_idle_timeout_s),
        engine,
        debug_commands: d.debug_commands,
        log_level: d.log_level.clone(),
        compute_delay_us,
        sim_object,
        backend,
        channels,
    })
}

fn channels_ts(channels: &[ActuatorPlan]) -> f64 {
    channels.first().map_or(f64::NAN, |c| c.ts_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/selfsensed.toml")
    }

    fn try_parse(text: &str) -> Result<DaemonPlan, DaemonConfigError> {
        parse(&model_dir(), text)
    }

    const MIN: &str = "[backend]\nkind = \"sim\"\n[[channel]]\nmodel = \"paper-actuator.toml\"\n";

    #[test]
    fn minimal_config_takes_the_defaults() {
        let p = try_parse(MIN).unwrap();
        assert_eq!(p.start_mode, Mode::Observe);
        assert_eq!(p.socket, PathBuf::from(DEFAULT_SOCKET));
        assert_eq!(p.period_ns(), 50_000);
        assert_eq!(p.rt.fifo_priority, Some(80));
        assert_eq!(p.channels.len(), 1);
        assert!(matches!(p.backend, BackendPlan::Sim(ref v) if v.len() == 1));
    }

    #[test]
    fn errors_name_the_key() {
        let e = try_parse(&format!("[daemon]\nrt_priority = 0\n{MIN}"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("daemon.rt_priority") && e.contains("1 to 99"),
            "{e}"
        );
        let e = try_parse(&format!("[daemon]\nstart_mode = \"fast\"\n{MIN}"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("daemon.start_mode"), "{e}");
        let e =
            try_parse("[backend]\nkind = \"usb\"\n[[channel]]\nmodel = \"paper-actuator.toml\"\n")
                .unwrap_err()
                .to_string();
        assert!(e.contains("backend.kind"), "{e}");
        let e = try_parse("[backend]\nkind = \"sim\"\n[[channel]]\nmodel = \"nope.toml\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("channel[0].model") && e.contains("nope.toml"),
            "{e}"
        );
        let e = try_parse(&format!("[daemon]\nsokcet = \"/x\"\n{MIN}"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("sokcet"), "{e}");
        let e = try_parse(
            "[backend]\nkind = \"comedi\"\n[[channel]]\nmodel = \"paper-actuator.toml\"\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("backend.comedi") && e.contains("missing"), "{e}");
        let e = try_parse("[backend]\nkind = \"sim\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("[[channel]]"), "{e}");
    }

    #[test]
    fn sample_rate_override_reaches_every_channel() {
        let p = try_parse(&format!(
            "[daemon]\nsample_rate_hz = 5000.0\n{MIN}[[channel]]\nmodel = \"paper-actuator.toml\"\n"
        ))
        .unwrap();
        assert_eq!(p.channels.len(), 2);
        assert_eq!(p.period_ns(), 200_000);
        assert!((p.channels[1].ts_s - 2e-4).abs() < 1e-15);
    }

    #[test]
    fn plant_overrides_and_seed_apply() {
        let p = try_parse(&format!(
            "{MIN}[backend.sim]\nseed = 42\n[backend.sim.plant]\nsubsteps_per_tick = 2\n"
        ));
        // `[backend.sim]` after `[[channel]]` is still the backend's table in TOML.
        let p = p.unwrap();
        let BackendPlan::Sim(v) = p.backend else {
            panic!("sim")
        };
        assert_eq!((v[0].seed, v[0].substeps_per_tick), (42, 2));
        assert_eq!(p.compute_delay_us, 0);
        let p = try_parse(&format!("{MIN}[backend.sim]\ncompute_delay_us = 80\n")).unwrap();
        assert_eq!(p.compute_delay_us, 80);
        let e = try_parse(&format!("{MIN}[backend.sim]\ncompute_delay_us = 20000\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("backend.sim.compute_delay_us") && e.contains("0 to 10000"),
            "{e}"
        );
        let e = try_parse(&format!(
            "{MIN}[backend.sim.plant]\nsubsteps_per_tick = 0\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("backend.sim.plant") && e.contains("substeps"),
            "{e}"
        );
    }

    /// Issue 13, defect 4: a model path `/dev/zero` made `selfsensed --check` hang.
    #[test]
    fn a_config_or_model_at_dev_zero_is_refused_at_once() {
        let e = load(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("a character device, not a regular file"), "{e}");
        let e = try_parse("[backend]\nkind = \"sim\"\n[[channel]]\nmodel = \"/dev/zero\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("channel[0].model") && e.contains("a character device"),
            "{e}"
        );
    }

    #[test]
    fn shipped_configs_validate() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        for name in ["selfsensed.toml", "selfsensed-gripper.toml"] {
            let p = load(&dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(p.backend.kind(), "sim");
            assert_eq!(p.start_mode, Mode::Observe);
        }
        assert_eq!(
            load(&dir.join("selfsensed-gripper.toml"))
                .unwrap()
                .channels
                .len(),
            2
        );
        // The bench config names the group scripts/install.sh creates; this machine may lack
        // it, and that error is tested by its own message.
        let path = dir.join("selfsensed-comedi.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let p = match parse(&path, &text) {
            Ok(p) => p,
            Err(e) => {
                assert!(
                    e.to_string().contains("group 'selfsense' does not exist"),
                    "{e}"
                );
                parse(&path, &text.replace("socket_group =", "# socket_group =")).unwrap()
            }
        };
        assert_eq!(p.backend.kind(), "comedi");
        assert_eq!(p.overrun_limit, 5);
    }
}
