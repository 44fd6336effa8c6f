//! Requests from a client (the CLI) to the daemon, one JSON object per line.
//!
//! Every request has `"v": 1` and a `"cmd"`; `"id"` (a non-negative integer) is optional and
//! echoed in the response. Values with units are strings (`"5um"`, `"100 ms"`); fields whose
//! name carries a unit (`rate_hz`) are plain numbers. `channel` is optional: absent means all
//! channels.
//!
//! Every command is declared once, in [`SPECS`]: its name, its fields, its help and its
//! decoder ([`CommandSpec`]); `docs/daemon.md` has the table. Some are the daemon's extensions
//! (the simulated backend's and the debug switches, which `selfsensed` accepts only with
//! `daemon.debug_commands = true`); an unknown command's error lists the protocol's own, and
//! the daemon adds its extensions. There is no request that changes a limit.
//!
//! ```
//! use selfsense_proto::request::{Command, Request, Waveform, Signal};
//! let r = Request::decode(br#"{"v":1,"id":4,"cmd":"ref","channel":0,"ref":"5 um"}"#).unwrap();
//! assert_eq!(r.id, Some(4));
//! let Command::Ref(reference) = r.command else { panic!() };
//! assert_eq!(reference.waveform, Waveform::Hold { signal: Signal::Displacement, value: 5e-6 });
//!
//! let e = Request::decode(br#"{"v":1,"cmd":"ref","ref":5}"#).unwrap_err();
//! assert_eq!(e.error.message, "reference '5' has no unit: write e.g. 5um");
//! ```

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::error::{DecodeError, ErrorCode};
use crate::scope::{MAX_BUCKET_TICKS, MIN_BUCKET_TICKS};
use crate::table::{WaveformTable, MAX_INLINE_TABLE_POINTS};
use crate::units::{self, clip, Dimension, Quantity, UnitError};
// Defined in `units`, beside the dimensions, where the table reader finds it too.
pub use crate::units::Signal;
use crate::PROTOCOL_VERSION;

/// One command of the protocol: its wire name, its fields, its help and its decoder. [`SPECS`]
/// lists every command once; the decoder, the unknown-command error and the daemon's help
/// come from it, and [`Request::to_value`] encodes the same fields.
pub struct CommandSpec {
    /// The wire name (`cmd`).
    pub name: &'static str,
    /// The fields it takes besides `v`, `id`, `cmd`.
    pub fields: &'static [&'static str],
    /// A daemon extension (the simulated backend's and the debug switches): listed apart.
    pub extension: bool,
    /// What it does and what its fields hold.
    pub help: &'static str,
    decode: fn(&Fields) -> Result<Command, DecodeError>,
}

impl CommandSpec {
    /// The spec of wire name `name`.
    pub fn find(name: &str) -> Option<&'static CommandSpec> {
        SPECS.iter().find(|s| s.name == name)
    }

    /// The wire names of the protocol's commands (`extension` false) or of the daemon's
    /// extensions (true).
    pub fn names(extension: bool) -> Vec<&'static str> {
        SPECS
            .iter()
            .filter(|s| s.extension == extension)
            .map(|s| s.name)
            .collect()
    }
}

/// Every command, once.
pub static SPECS: &[CommandSpec] = &[
    CommandSpec {
        name: "status",
        fields: &[],
        extension: false,
        help: "the daemon's state: lifecycle, channels, timing, real-time grants, recording",
        decode: |_| Ok(Command::Status),
    },
    CommandSpec {
        name: "version",
        fields: &[],
        extension: false,
        help: "the daemon's version, the protocol version and the backend",
        decode: |_| Ok(Command::Version),
    },
    CommandSpec {
        name: "mode",
        fields: &["mode", "channel"],
        extension: false,
        help: "`mode`: observe, control or off; `channel`? (absent: all)",
        decode: |f| {
            let s = f.req_str("mode")?;
            let mode = Mode::from_wire(s).ok_or_else(|| {
                f.bad_value(format!(
                    "mode '{}' is not a mode: use observe, control or off",
                    clip(s)
                ))
            })?;
            Ok(Command::Mode {
                mode,
                channel: f.channel()?,
            })
        },
    },
    CommandSpec {
        name: "ref",
        fields: &["ref", "channel"],
        extension: false,
        help: "`ref`: a value (\"5um\", \"20V\"), or {\"waveform\": \"step\", \"to\", \"at\"?}, \
               {\"waveform\": \"ramp\", \"to\", \"rate\" or \"duration\"}, {\"waveform\": \"sine\", \
               \"amplitude\", \"frequency\", \"offset\"?, \"cycles\"?}, {\"waveform\": \"table\", \
               \"signal\": displacement|voltage, \"t_s\": [..], \"values\": [..] (SI, at most \
               MAX_INLINE_TABLE_POINTS)}; `channel`?",
        decode: |f| {
            Ok(Command::Ref(Reference {
                channel: f.channel()?,
                waveform: f.waveform()?,
            }))
        },
    },
    CommandSpec {
        name: "record-start",
        fields: &["path", "format"],
        extension: false,
        help: "`format`: csv or hdf5; `path`? (absent: the daemon's recording_dir)",
        decode: |f| {
            let s = f.req_str("format")?;
            let format = RecordFormat::from_wire(s).ok_or_else(|| {
                f.bad_value(format!(
                    "format '{}' is not a record format: use csv or hdf5",
                    clip(s)
                ))
            })?;
            let path = match f.opt("path") {
                None => None,
                Some(_) => Some(f.path("path")?),
            };
            Ok(Command::RecordStart { path, format })
        },
    },
    CommandSpec {
        name: "record-stop",
        fields: &[],
        extension: false,
        help: "close the recording (flushed, fsynced, its sidecar completed)",
        decode: |_| Ok(Command::RecordStop),
    },
    CommandSpec {
        name: "reset-charge-amp",
        fields: &["channel"],
        extension: false,
        help: "discharge the charge amplifier's feedback capacitor; `channel`?",
        decode: |f| {
            Ok(Command::ResetChargeAmp {
                channel: f.channel()?,
            })
        },
    },
    CommandSpec {
        name: "limits",
        fields: &["channel"],
        extension: false,
        help: "the channel's limits (read only: no request can change a limit); `channel`?",
        decode: |f| {
            Ok(Command::Limits {
                channel: f.channel()?,
            })
        },
    },
    CommandSpec {
        name: "watch",
        fields: &["rate_hz"],
        extension: false,
        help: "stream frames: `rate_hz` 1 to 50, or 0 to stop",
        decode: |f| {
            let v = f.req("rate_hz")?;
            let rate = v.as_f64().ok_or_else(|| f.bad_type("rate_hz", "a number", v))?;
            if rate == 0.0 || (MIN_WATCH_HZ..=MAX_WATCH_HZ).contains(&rate) {
                Ok(Command::Watch { rate_hz: rate })
            } else {
                Err(f.bad_value(format!(
                    "rate_hz {rate} is out of range: use {MIN_WATCH_HZ} to {MAX_WATCH_HZ} Hz, or \
                     0 to stop watching"
                )))
            }
        },
    },
    CommandSpec {
        name: "scope",
        fields: &["bucket_ticks"],
        extension: false,
        help: "stream every tick's extrema in buckets (the live scope): `bucket_ticks` 10 to \
               20000, or 0 to stop",
        decode: |f| {
            let v = f.req("bucket_ticks")?;
            let n = v
                .as_u64()
                .ok_or_else(|| f.bad_type("bucket_ticks", "a non-negative integer", v))?;
            let range = u64::from(MIN_BUCKET_TICKS)..=u64::from(MAX_BUCKET_TICKS);
            if n == 0 || range.contains(&n) {
                Ok(Command::Scope {
                    bucket_ticks: n as u32,
                })
            } else {
                Err(f.bad_value(format!(
                    "bucket_ticks {n} is out of range: use {MIN_BUCKET_TICKS} to \
                     {MAX_BUCKET_TICKS} ticks, or 0 to stop the scope"
                )))
            }
        },
    },
    CommandSpec {
        name: "grasp",
        fields: &["force", "speed", "fingers", "max_travel", "touch"],
        extension: false,
        help: "`force`: \"2mN\"; `speed`: \"20um/s\"; `fingers`? [0, 1] (default: every \
               channel); `max_travel`? \"30um\", `touch`? \"0.1mN\" (defaults: the model's \
               [force_control]): the fingers close, touch and hold the force",
        decode: |f| {
            let force = f.quantity_value(f.req("force")?, "force", &[Dimension::Force])?;
            let speed = f.quantity_value(f.req("speed")?, "speed", &[Dimension::LengthRate])?;
            let opt = |name: &str, d: Dimension| match f.opt(name) {
                None => Ok(None),
                Some(v) => f.quantity_value(v, name, &[d]).map(|q| Some(q.value)),
            };
            let grasp = Grasp {
                force_n: force.value,
                speed_m_per_s: speed.value,
                fingers: f.fingers()?,
                max_travel_m: opt("max_travel", Dimension::Length)?,
                touch_n: opt("touch", Dimension::Force)?,
            };
            grasp.check().map_err(|m| f.bad_value(m))?;
            Ok(Command::Grasp(grasp))
        },
    },
    CommandSpec {
        name: "release",
        fields: &["fingers"],
        extension: false,
        help: "`fingers`? [0, 1] (default: every channel): open a grasp back to where it started",
        decode: |f| {
            Ok(Command::Release {
                fingers: f.fingers()?,
            })
        },
    },
    CommandSpec {
        name: "shutdown",
        fields: &[],
        extension: false,
        help: "ramp the outputs to 0 V and stop the daemon",
        decode: |_| Ok(Command::Shutdown),
    },
    CommandSpec {
        name: "sim-contact",
        fields: &["channel", "position", "k_env_n_per_m"],
        extension: true,
        help: "`position`: \"8um\", or null/absent to remove the object; `k_env_n_per_m`? \
               (N/m, >= 0); `channel`?",
        decode: |f| {
            let position_m = match f.opt("position") {
                None => None,
                Some(v @ Value::String(_)) => {
                    Some(f.quantity_value(v, "position", &[Dimension::Length])?.value)
                }
                Some(v) => {
                    return Err(f.bad_type(
                        "position",
                        "a string with a unit (\"8um\"), or null to remove the object",
                        v,
                    ))
                }
            };
            let k_env_n_per_m = match f.opt("k_env_n_per_m") {
                None => None,
                Some(v) => match v.as_f64() {
                    Some(k) if k.is_finite() && k >= 0.0 => Some(k),
                    _ => {
                        return Err(
                            f.bad_value("k_env_n_per_m must be a number >= 0 (N/m)".into())
                        )
                    }
                },
            };
            Ok(Command::SimContact {
                position_m,
                k_env_n_per_m,
                channel: f.channel()?,
            })
        },
    },
    CommandSpec {
        name: "sim-fault",
        fields: &["channel", "faults", "clear", "origin"],
        extension: true,
        help: "`faults`: the fault table of [backend.sim.plant] faults (an object, checked by \
               the daemon against the simulated plant's type), or `clear`: true; `origin`?: now \
               (default) or start; `channel`?",
        decode: |f| {
            let clear = match f.opt("clear") {
                None => false,
                Some(Value::Bool(b)) => *b,
                Some(v) => return Err(f.bad_type("clear", "true or false", v)),
            };
            let table = match f.opt("faults") {
                None => None,
                Some(Value::Object(m)) => Some(m.clone()),
                Some(v) => {
                    return Err(f.bad_type(
                        "faults",
                        "an object, the fault table of [backend.sim.plant] faults, e.g. \
                         {\"adc_read_error\":{\"start_tick\":0,\"ticks\":20}}",
                        v,
                    ))
                }
            };
            let faults = match (clear, table) {
                (true, Some(_)) => {
                    return Err(f.bad_value(
                        "sim-fault takes either 'faults' (a table to set) or \"clear\": true, not \
                         both"
                            .into(),
                    ))
                }
                (true, None) => None,
                (false, None) => {
                    return Err(f.err(
                        ErrorCode::MissingField,
                        "command 'sim-fault' needs field 'faults' (e.g. \
                         {\"adc_read_error\":{\"start_tick\":0,\"ticks\":20}}), or \"clear\": true"
                            .into(),
                    ))
                }
                (false, Some(t)) => Some(t),
            };
            let origin = match f.opt("origin") {
                None => FaultOrigin::Now,
                Some(Value::String(s)) if s == "now" => FaultOrigin::Now,
                Some(Value::String(s)) if s == "start" => FaultOrigin::Start,
                Some(v) => {
                    return Err(f.bad_value(format!(
                        "origin {} is not one: use \"now\" (windows count from the tick that \
                         applies the command, the default) or \"start\" (from tick 0, the \
                         recording's tick column)",
                        clip(&v.to_string())
                    )))
                }
            };
            Ok(Command::SimFault {
                faults,
                origin,
                channel: f.channel()?,
            })
        },
    },
    CommandSpec {
        name: "contact-mode",
        fields: &["channel", "mode"],
        extension: true,
        help: "`mode`: auto, free or contact; `channel`?",
        decode: |f| {
            let s = f.req_str("mode")?;
            let mode = ContactMode::from_wire(s).ok_or_else(|| {
                f.bad_value(format!(
                    "contact mode '{}' is not one: use auto, free or contact",
                    clip(s)
                ))
            })?;
            Ok(Command::ContactMode {
                mode,
                channel: f.channel()?,
            })
        },
    },
    CommandSpec {
        name: "calibration",
        fields: &["channel", "action"],
        extension: true,
        help: "`action`: show, enable, disable or reset; `channel`?",
        decode: |f| {
            let s = f.req_str("action")?;
            let action = CalibrationAction::from_wire(s).ok_or_else(|| {
                f.bad_value(format!(
                    "calibration action '{}' is not one: use show, enable, disable or reset",
                    clip(s)
                ))
            })?;
            Ok(Command::Calibration {
                action,
                channel: f.channel()?,
            })
        },
    },
    CommandSpec {
        name: "clear-fault",
        fields: &[],
        extension: true,
        help: "leave the fault state (channels go to off)",
        decode: |_| Ok(Command::ClearFault),
    },
    CommandSpec {
        name: "debug-panic",
        fields: &[],
        extension: true,
        help: "panic inside the tick (needs daemon.debug_commands = true)",
        decode: |_| Ok(Command::DebugPanic),
    },
    CommandSpec {
        name: "debug-delay",
        fields: &["compute_delay_us"],
        extension: true,
        help: "`compute_delay_us`: 0 to MAX_DEBUG_DELAY_US, spun in every tick",
        decode: |f| {
            let us = f.bounded("compute_delay_us", u64::from(MAX_DEBUG_DELAY_US))?;
            Ok(Command::DebugDelay {
                compute_delay_us: us as u32,
            })
        },
    },
    CommandSpec {
        name: "debug-logger-stall",
        fields: &["stall_ms"],
        extension: true,
        help: "`stall_ms`: 0 to MAX_DEBUG_STALL_MS, the logger's sleep after every batch",
        decode: |f| {
            Ok(Command::DebugLoggerStall {
                stall_ms: f.bounded("stall_ms", MAX_DEBUG_STALL_MS)?,
            })
        },
    },
    CommandSpec {
        name: "latency-histograms",
        fields: &[],
        extension: true,
        help: "the loop's latency histograms (bucket counts), to difference two answers",
        decode: |_| Ok(Command::LatencyHistograms),
    },
];

/// The longest `debug-delay` per tick, us (200 periods of 50 us).
pub const MAX_DEBUG_DELAY_US: u32 = 10_000;
/// The longest `debug-logger-stall` per batch, ms.
pub const MAX_DEBUG_STALL_MS: u64 = 10_000;

/// The highest `watch` rate, Hz.
pub const MAX_WATCH_HZ: f64 = 50.0;
/// The lowest non-zero `watch` rate, Hz.
pub const MIN_WATCH_HZ: f64 = 1.0;
/// The longest path accepted in a request, bytes.
pub const MAX_PATH_BYTES: usize = 4096;

/// A `grasp` request, SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct Grasp {
    /// The force each finger holds, N.
    pub force_n: f64,
    /// Approach and release speed, m/s.
    pub speed_m_per_s: f64,
    /// The fingers (None: every channel).
    pub fingers: Option<Vec<u8>>,
    /// Maximum travel, m (None: the model's).
    pub max_travel_m: Option<f64>,
    /// Touch threshold, N (None: the model's).
    pub touch_n: Option<f64>,
}

impl Grasp {
    /// The values' own checks (the daemon adds the model's ranges): positive and finite.
    pub fn check(&self) -> Result<(), String> {
        let pos = |name: &str, v: f64, unit: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be positive, got {v} {unit}"))
            }
        };
        pos("force", self.force_n, "N")?;
        pos("speed", self.speed_m_per_s, "m/s")?;
        if self.speed_m_per_s > 1e-3 {
            return Err(format!(
                "speed {} um/s: at most 1000 um/s (a finger closing faster cannot stop at \
                 its touch)",
                self.speed_m_per_s * 1e6
            ));
        }
        if let Some(t) = self.max_travel_m {
            pos("max_travel", t, "m")?;
        }
        if let Some(t) = self.touch_n {
            pos("touch", t, "N")?;
        }
        Ok(())
    }
}

/// What a channel does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Estimate y and F; the voltage follows an open-loop (voltage) reference.
    Observe,
    /// Closed loop on the estimated displacement.
    Control,
    /// Outputs at 0 V.
    Off,
    /// Closed loop on the estimated force (references in newtons: `2mN`).
    Force,
}

impl Mode {
    /// The mode of wire name `s`.
    pub fn from_wire(s: &str) -> Option<Mode> {
        match s {
            "observe" => Some(Mode::Observe),
            "control" => Some(Mode::Control),
            "off" => Some(Mode::Off),
            "force" => Some(Mode::Force),
            _ => None,
        }
    }

    /// What a channel in this mode reports: the protocol's mode of the loop's (a faulted
    /// channel is off; `StatusReport::modes` says `fault`).
    pub fn reported(m: selfsense_telemetry::Mode) -> Mode {
        match m {
            selfsense_telemetry::Mode::Observe => Mode::Observe,
            selfsense_telemetry::Mode::Control => Mode::Control,
            selfsense_telemetry::Mode::Force => Mode::Force,
            selfsense_telemetry::Mode::Off | selfsense_telemetry::Mode::Fault => Mode::Off,
        }
    }

    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Observe => "observe",
            Mode::Control => "control",
            Mode::Off => "off",
            Mode::Force => "force",
        }
    }
}

impl From<Mode> for selfsense_telemetry::Mode {
    /// The loop's mode a request asks for.
    fn from(m: Mode) -> Self {
        match m {
            Mode::Observe => selfsense_telemetry::Mode::Observe,
            Mode::Control => selfsense_telemetry::Mode::Control,
            Mode::Off => selfsense_telemetry::Mode::Off,
            Mode::Force => selfsense_telemetry::Mode::Force,
        }
    }
}

/// Recording file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RecordFormat {
    /// Comma-separated text.
    Csv,
    /// HDF5.
    Hdf5,
}

impl RecordFormat {
    /// The format of wire name `s`.
    pub fn from_wire(s: &str) -> Option<Self> {
        match s {
            "csv" => Some(RecordFormat::Csv),
            "hdf5" => Some(RecordFormat::Hdf5),
            _ => None,
        }
    }

    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            RecordFormat::Csv => "csv",
            RecordFormat::Hdf5 => "hdf5",
        }
    }
}

/// The contact state declared to the observer (`contact-mode`).
pub use selfsense_telemetry::ContactMode;

/// What `calibration` does to the free-motion self-calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CalibrationAction {
    /// Report its parameters and their standard deviations.
    Show,
    /// Learn again (in declared free motion).
    Enable,
    /// Stop learning; the corrections learnt so far stay.
    Disable,
    /// Forget everything learnt: corrections 0, uncertainty at the prior.
    Reset,
}

impl CalibrationAction {
    /// The action of wire name `s`.
    pub fn from_wire(s: &str) -> Option<Self> {
        match s {
            "show" => Some(Self::Show),
            "enable" => Some(Self::Enable),
            "disable" => Some(Self::Disable),
            "reset" => Some(Self::Reset),
            _ => None,
        }
    }

    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Show => "show",
            Self::Enable => "enable",
            Self::Disable => "disable",
            Self::Reset => "reset",
        }
    }
}

/// Where the windows of a `sim-fault` table count from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum FaultOrigin {
    /// From the tick that applies the command.
    #[default]
    Now,
    /// From tick 0 (the recording's `tick` column).
    Start,
}

impl FaultOrigin {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultOrigin::Now => "now",
            FaultOrigin::Start => "start",
        }
    }
}

const LEVELS: [Dimension; 3] = [Dimension::Length, Dimension::Voltage, Dimension::Force];

/// How fast a ramp goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RampPace {
    /// Rate, SI unit of the signal per second (> 0).
    RatePerS(f64),
    /// Duration, s (>= 0).
    DurationS(f64),
}

/// A reference waveform. Levels are SI in the unit of `signal`; times start when the daemon
/// applies the command.
#[derive(Debug, Clone, PartialEq)]
pub enum Waveform {
    /// Hold a constant value from now on.
    Hold {
        /// What the value sets.
        signal: Signal,
        /// The value.
        value: f64,
    },
    /// Jump to `to` after `at_s`.
    Step {
        /// What the level sets.
        signal: Signal,
        /// The level after the step.
        to: f64,
        /// Delay before the step, s (>= 0).
        at_s: f64,
    },
    /// Ramp from the current reference to `to`.
    Ramp {
        /// What the level sets.
        signal: Signal,
        /// The final level.
        to: f64,
        /// Rate or duration.
        pace: RampPace,
    },
    /// `offset + amplitude * sin(2 pi frequency t)`, then `offset` after `cycles` periods.
    Sine {
        /// What the levels set.
        signal: Signal,
        /// Amplitude (>= 0).
        amplitude: f64,
        /// Frequency, Hz (> 0).
        frequency_hz: f64,
        /// Offset (0 when not given).
        offset: f64,
        /// Number of periods, forever when `None` (> 0).
        cycles: Option<f64>,
    },
    /// A table of (time, value) points sent inline (see [`crate::table::WaveformTable`]):
    /// linear between the points, held at both ends. The daemon never opens a file for a
    /// client: `selfsense ref file PATH` reads the file with the user's own permissions and
    /// sends its points. At most [`crate::table::MAX_INLINE_TABLE_POINTS`] points.
    Table(WaveformTable),
}

impl Waveform {
    /// `ref VALUE` as a user types it (`"5um"`, `"20V"`): hold it from now on. Checked exactly
    /// as the daemon checks the request, with the same messages.
    pub fn hold_text(value: &str) -> Result<Waveform, DecodeError> {
        Self::from_ref(Value::from(value))
    }

    /// A step to `to` after `at` (default now), as typed (`"10um"`, `"100ms"`).
    pub fn step_text(to: &str, at: Option<&str>) -> Result<Waveform, DecodeError> {
        Self::from_ref(text_object("step", &[("to", Some(to)), ("at", at)], &[]))
    }

    /// A ramp to `to` at `rate` or over `duration` (one of them), as typed.
    pub fn ramp_text(
        to: &str,
        rate: Option<&str>,
        duration: Option<&str>,
    ) -> Result<Waveform, DecodeError> {
        Self::from_ref(text_object(
            "ramp",
            &[("to", Some(to)), ("rate", rate), ("duration", duration)],
            &[],
        ))
    }

    /// A sine, as typed (`"2um"`, `"5Hz"`), for `cycles` periods (forever when `None`).
    pub fn sine_text(
        amplitude: &str,
        frequency: &str,
        offset: Option<&str>,
        cycles: Option<f64>,
    ) -> Result<Waveform, DecodeError> {
        Self::from_ref(text_object(
            "sine",
            &[
                ("amplitude", Some(amplitude)),
                ("frequency", Some(frequency)),
                ("offset", offset),
            ],
            &[("cycles", cycles)],
        ))
    }

    /// The decoder of a request's `ref` field, on `value`.
    fn from_ref(value: Value) -> Result<Waveform, DecodeError> {
        let mut map = Map::new();
        map.insert("ref".into(), value);
        Fields {
            cmd: "ref",
            map: &map,
            id: None,
        }
        .waveform()
    }

    /// What the waveform sets.
    pub fn signal(&self) -> Signal {
        match self {
            Waveform::Hold { signal, .. }
            | Waveform::Step { signal, .. }
            | Waveform::Ramp { signal, .. }
            | Waveform::Sine { signal, .. } => *signal,
            Waveform::Table(t) => t.signal,
        }
    }
}

/// A `ref` request.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// The channel, all when `None`.
    pub channel: Option<u8>,
    /// The waveform.
    pub waveform: Waveform,
}

/// A command. A new command is a variant here, its [`CommandSpec`] in [`SPECS`], an arm of
/// [`Command::name`] and of [`Request::to_value`] (all in this file); then the daemon's
/// handler and the CLI's subcommand (see `docs/architecture.md`).
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Report the status.
    Status,
    /// Report the daemon's and the protocol's versions.
    Version,
    /// Set the mode of a channel (all when `channel` is `None`).
    Mode {
        /// The new mode.
        mode: Mode,
        /// The channel, all when `None`.
        channel: Option<u8>,
    },
    /// Set a reference.
    Ref(Reference),
    /// Start recording.
    RecordStart {
        /// Output file; the daemon chooses one when `None`.
        path: Option<String>,
        /// File format.
        format: RecordFormat,
    },
    /// Stop recording.
    RecordStop,
    /// Discharge the charge amplifier's feedback capacitor.
    ResetChargeAmp {
        /// The channel, all when `None`.
        channel: Option<u8>,
    },
    /// Read the limits of a channel (channel 0 when `None`).
    Limits {
        /// The channel.
        channel: Option<u8>,
    },
    /// Stream frames at `rate_hz` (0 stops).
    Watch {
        /// Frame rate, Hz: 0, or [`MIN_WATCH_HZ`] to [`MAX_WATCH_HZ`].
        rate_hz: f64,
    },
    /// Stream every tick's extrema in buckets of `bucket_ticks` ticks (0 stops): the live
    /// scope (`crate::scope`).
    Scope {
        /// Ticks per bucket: 0, or [`MIN_BUCKET_TICKS`] to [`MAX_BUCKET_TICKS`].
        bucket_ticks: u32,
    },
    /// Ramp the outputs down and stop the daemon.
    Shutdown,
    /// Grasp an object with the fingers and hold a force.
    Grasp(Grasp),
    /// Open a grasp back to where it started.
    Release {
        /// The fingers (None: every channel).
        fingers: Option<Vec<u8>>,
    },
    /// Extension: put an object at the simulated tip, or remove it.
    SimContact {
        /// The object's surface, m; `None` removes the object.
        position_m: Option<f64>,
        /// Its stiffness, N/m (the daemon's default when `None`).
        k_env_n_per_m: Option<f64>,
        /// The channel, all when `None`.
        channel: Option<u8>,
    },
    /// Extension: replace the simulated plant's fault table.
    SimFault {
        /// The table (`[backend.sim.plant] faults` as JSON); `None` clears every fault.
        faults: Option<Map<String, Value>>,
        /// Where its windows count from.
        origin: FaultOrigin,
        /// The channel, all when `None`.
        channel: Option<u8>,
    },
    /// Extension: declare the contact state to the observer.
    ContactMode {
        /// The state.
        mode: ContactMode,
        /// The channel, all when `None`.
        channel: Option<u8>,
    },
    /// Extension: show, enable, disable or reset the free-motion self-calibration.
    Calibration {
        /// What to do.
        action: CalibrationAction,
        /// The channel, all when `None`.
        channel: Option<u8>,
    },
    /// Extension: leave the fault state (channels go to off).
    ClearFault,
    /// Extension: the loop's latency histograms (bucket counts), to difference two answers.
    LatencyHistograms,
    /// Extension (debug): panic inside the tick.
    DebugPanic,
    /// Extension (debug): spin this long inside every tick (0 ends it).
    DebugDelay {
        /// Us, at most [`MAX_DEBUG_DELAY_US`].
        compute_delay_us: u32,
    },
    /// Extension (debug): the logger sleeps this long after every batch (0 ends it).
    DebugLoggerStall {
        /// Ms, at most [`MAX_DEBUG_STALL_MS`].
        stall_ms: u64,
    },
}

impl Command {
    /// The wire name of the command (`cmd`).
    pub fn name(&self) -> &'static str {
        match self {
            Command::Status => "status",
            Command::Version => "version",
            Command::Mode { .. } => "mode",
            Command::Ref(_) => "ref",
            Command::RecordStart { .. } => "record-start",
            Command::RecordStop => "record-stop",
            Command::ResetChargeAmp { .. } => "reset-charge-amp",
            Command::Limits { .. } => "limits",
            Command::Watch { .. } => "watch",
            Command::Scope { .. } => "scope",
            Command::Shutdown => "shutdown",
            Command::Grasp(_) => "grasp",
            Command::Release { .. } => "release",
            Command::SimContact { .. } => "sim-contact",
            Command::SimFault { .. } => "sim-fault",
            Command::ContactMode { .. } => "contact-mode",
            Command::Calibration { .. } => "calibration",
            Command::ClearFault => "clear-fault",
            Command::LatencyHistograms => "latency-histograms",
            Command::DebugPanic => "debug-panic",
            Command::DebugDelay { .. } => "debug-delay",
            Command::DebugLoggerStall { .. } => "debug-logger-stall",
        }
    }
}

/// One request line.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// Echoed in the response.
    pub id: Option<u64>,
    /// What to do.
    pub command: Command,
}

impl Request {
    /// A request without id.
    pub fn new(command: Command) -> Self {
        Self { id: None, command }
    }

    /// Set the id.
    pub fn with_id(mut self, id: u64) -> Self {
        self.id = Some(id);
        self
    }

    /// Decode one line (without its `\n`). Never panics; every error says which field, which
    /// value and what is allowed.
    pub fn decode(line: &[u8]) -> Result<Request, DecodeError> {
        let text = DecodeError::utf8(line, "request")?;
        // Strict: `{"cmd":"status","cmd":"shutdown"}` is an error, not the last key's command.
        let value: Value = crate::strict::from_str(text).map_err(|e| {
            DecodeError::new(None, ErrorCode::BadJson, format!("malformed JSON: {e}"))
        })?;
        Self::from_value(&value)
    }

    /// Decode a parsed JSON value.
    pub fn from_value(value: &Value) -> Result<Request, DecodeError> {
        let Value::Object(map) = value else {
            return Err(DecodeError::new(
                None,
                ErrorCode::BadJson,
                format!(
                    "a request must be a JSON object like {{\"v\":1,\"cmd\":\"status\"}}, got {}",
                    describe(value)
                ),
            ));
        };
        let id = match map.get("id") {
            None | Some(Value::Null) => None,
            Some(v) => Some(v.as_u64().ok_or_else(|| {
                DecodeError::new(
                    None,
                    ErrorCode::BadField,
                    format!(
                        "field 'id' must be a non-negative integer, got {}",
                        describe(v)
                    ),
                )
            })?),
        };
        let err = |code, msg: String| DecodeError::new(id, code, msg);
        match map.get("v") {
            None => {
                return Err(err(
                    ErrorCode::BadVersion,
                    format!(
                        "field 'v' (protocol version) is missing: write \"v\":{PROTOCOL_VERSION}"
                    ),
                ))
            }
            Some(v) if v.as_u64() == Some(u64::from(PROTOCOL_VERSION)) => {}
            Some(v) => {
                return Err(err(
                    ErrorCode::BadVersion,
                    format!(
                    "protocol version {} is not supported: this daemon speaks v {PROTOCOL_VERSION}",
                    clip(&v.to_string())
                ),
                ))
            }
        }
        let cmd = match map.get("cmd") {
            None => {
                return Err(err(
                    ErrorCode::MissingField,
                    format!(
                        "field 'cmd' is missing: commands are {}",
                        CommandSpec::names(false).join(", ")
                    ),
                ))
            }
            Some(Value::String(s)) => s.as_str(),
            Some(v) => {
                return Err(err(
                    ErrorCode::BadField,
                    format!("field 'cmd' must be a string, got {}", describe(v)),
                ))
            }
        };
        let f = Fields { cmd, map, id };
        let spec = CommandSpec::find(cmd).ok_or_else(|| {
            err(
                ErrorCode::UnknownCommand,
                format!(
                    "unknown command '{}': commands are {}",
                    clip(cmd),
                    CommandSpec::names(false).join(", ")
                ),
            )
        })?;
        f.only(spec.fields)?;
        let command = (spec.decode)(&f)?;
        Ok(Request { id, command })
    }

    /// The JSON object of this request (the inverse of [`Request::from_value`]).
    pub fn to_value(&self) -> Value {
        let mut m = Map::new();
        m.insert("v".into(), Value::from(PROTOCOL_VERSION));
        if let Some(id) = self.id {
            m.insert("id".into(), Value::from(id));
        }
        m.insert("cmd".into(), Value::from(self.command.name()));
        let channel = |m: &mut Map<String, Value>, c: &Option<u8>| {
            if let Some(c) = c {
                m.insert("channel".into(), Value::from(*c));
            }
        };
        match &self.command {
            Command::Status
            | Command::Version
            | Command::RecordStop
            | Command::Shutdown
            | Command::ClearFault
            | Command::LatencyHistograms
            | Command::DebugPanic => {}
            Command::Limits { channel: c } => channel(&mut m, c),
            Command::Grasp(g) => {
                m.insert("force".into(), q(g.force_n, Dimension::Force));
                m.insert("speed".into(), q(g.speed_m_per_s, Dimension::LengthRate));
                if let Some(f) = &g.fingers {
                    m.insert("fingers".into(), Value::from(f.clone()));
                }
                if let Some(t) = g.max_travel_m {
                    m.insert("max_travel".into(), q(t, Dimension::Length));
                }
                if let Some(t) = g.touch_n {
                    m.insert("touch".into(), q(t, Dimension::Force));
                }
            }
            Command::Release { fingers } => {
                if let Some(f) = fingers {
                    m.insert("fingers".into(), Value::from(f.clone()));
                }
            }
            Command::SimContact {
                position_m,
                k_env_n_per_m,
                channel: c,
            } => {
                m.insert(
                    "position".into(),
                    position_m.map_or(Value::Null, |p| q(p, Dimension::Length)),
                );
                if let Some(k) = k_env_n_per_m {
                    m.insert("k_env_n_per_m".into(), Value::from(*k));
                }
                channel(&mut m, c);
            }
            Command::SimFault {
                faults,
                origin,
                channel: c,
            } => {
                match faults {
                    Some(t) => m.insert("faults".into(), Value::Object(t.clone())),
                    None => m.insert("clear".into(), Value::Bool(true)),
                };
                if *origin != FaultOrigin::Now {
                    m.insert("origin".into(), Value::from(origin.as_str()));
                }
                channel(&mut m, c);
            }
            Command::ContactMode { mode, channel: c } => {
                m.insert("mode".into(), Value::from(mode.as_str()));
                channel(&mut m, c);
            }
            Command::Calibration { action, channel: c } => {
                m.insert("action".into(), Value::from(action.as_str()));
                channel(&mut m, c);
            }
            Command::DebugDelay { compute_delay_us } => {
                m.insert("compute_delay_us".into(), Value::from(*compute_delay_us));
            }
            Command::DebugLoggerStall { stall_ms } => {
                m.insert("stall_ms".into(), Value::from(*stall_ms));
            }
            Command::Mode { mode, channel: c } => {
                m.insert("mode".into(), Value::from(mode.as_str()));
                channel(&mut m, c);
            }
            Command::Ref(r) => {
                m.insert("ref".into(), waveform_value(&r.waveform));
                channel(&mut m, &r.channel);
            }
            Command::RecordStart { path, format } => {
                m.insert("format".into(), Value::from(format.as_str()));
                if let Some(p) = path {
                    m.insert("path".into(), Value::from(p.as_str()));
                }
            }
            Command::ResetChargeAmp { channel: c } => channel(&mut m, c),
            Command::Watch { rate_hz } => {
                m.insert("rate_hz".into(), Value::from(*rate_hz));
            }
            Command::Scope { bucket_ticks } => {
                m.insert("bucket_ticks".into(), Value::from(*bucket_ticks));
            }
        }
        Value::Object(m)
    }

    /// The request as one line of JSON, ending in `\n`.
    pub fn encode_line(&self) -> String {
        // `v`, `id`, `cmd` first, for people reading a capture; then the rest.
        let value = self.to_value();
        let mut s = String::from("{");
        if let Value::Object(map) = &value {
            let head = ["v", "id", "cmd"];
            let fields = head
                .iter()
                .filter_map(|k| map.get_key_value(*k))
                .chain(map.iter().filter(|(k, _)| !head.contains(&k.as_str())));
            for (i, (k, v)) in fields.enumerate() {
                if i > 0 {
                    s.push(',');
                }
                s.push_str(&Value::from(k.as_str()).to_string());
                s.push(':');
                s.push_str(&v.to_string());
            }
        }
        s.push_str("}\n");
        s
    }
}

/// `{"waveform": kind, text fields..., number fields...}`, absent values left out.
fn text_object(
    kind: &str,
    texts: &[(&str, Option<&str>)],
    numbers: &[(&str, Option<f64>)],
) -> Value {
    let mut m = Map::new();
    m.insert("waveform".into(), Value::from(kind));
    for (k, v) in texts {
        if let Some(v) = v {
            m.insert((*k).into(), Value::from(*v));
        }
    }
    for (k, v) in numbers {
        match v {
            Some(v) if v.is_finite() => m.insert((*k).into(), Value::from(*v)),
            // JSON has no NaN: as text, so that the decoder refuses it by name.
            Some(v) => m.insert((*k).into(), Value::from(v.to_string())),
            None => None,
        };
    }
    Value::Object(m)
}

fn q(value: f64, d: Dimension) -> Value {
    Value::from(Quantity::new(value, d).to_string())
}

fn waveform_value(w: &Waveform) -> Value {
    let mut m = Map::new();
    match w {
        Waveform::Hold { signal, value } => return q(*value, signal.dimension()),
        Waveform::Step { signal, to, at_s } => {
            m.insert("waveform".into(), "step".into());
            m.insert("to".into(), q(*to, signal.dimension()));
            m.insert("at".into(), q(*at_s, Dimension::Time));
        }
        Waveform::Ramp { signal, to, pace } => {
            m.insert("waveform".into(), "ramp".into());
            m.insert("to".into(), q(*to, signal.dimension()));
            match pace {
                RampPace::RatePerS(r) => {
                    let d = signal.dimension().rate().unwrap_or(Dimension::LengthRate);
                    m.insert("rate".into(), q(*r, d));
                }
                RampPace::DurationS(t) => {
                    m.insert("duration".into(), q(*t, Dimension::Time));
                }
            }
        }
        Waveform::Sine {
            signal,
            amplitude,
            frequency_hz,
            offset,
            cycles,
        } => {
            m.insert("waveform".into(), "sine".into());
            m.insert("amplitude".into(), q(*amplitude, signal.dimension()));
            m.insert("frequency".into(), q(*frequency_hz, Dimension::Frequency));
            m.insert("offset".into(), q(*offset, signal.dimension()));
            if let Some(c) = cycles {
                m.insert("cycles".into(), Value::from(*c));
            }
        }
        Waveform::Table(t) => {
            m.insert("waveform".into(), "table".into());
            m.insert(
                "signal".into(),
                Value::from(match t.signal {
                    Signal::Displacement => "displacement",
                    Signal::Voltage => "voltage",
                    Signal::Force => "force",
                }),
            );
            m.insert("t_s".into(), Value::from(t.times_s.clone()));
            m.insert("values".into(), Value::from(t.values.clone()));
        }
    }
    Value::Object(m)
}

/// "a number (5)", "a string (\"x\")", "an object", ...
fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("a boolean ({b})"),
        Value::Number(n) => format!("a number ({})", clip(&n.to_string())),
        Value::String(s) => format!("a string ('{}')", clip(s)),
        Value::Array(_) => "an array".into(),
        Value::Object(_) => "an object".into(),
    }
}

struct Fields<'a> {
    cmd: &'a str,
    map: &'a Map<String, Value>,
    id: Option<u64>,
}

impl<'a> Fields<'a> {
    fn err(&self, code: ErrorCode, msg: String) -> DecodeError {
        DecodeError::new(self.id, code, msg)
    }

    fn bad_value(&self, msg: String) -> DecodeError {
        self.err(ErrorCode::BadValue, msg)
    }

    fn bad_type(&self, field: &str, wanted: &str, got: &Value) -> DecodeError {
        self.err(
            ErrorCode::BadField,
            format!(
                "field '{field}' of '{}' must be {wanted}, got {}",
                self.cmd,
                describe(got)
            ),
        )
    }

    fn unit(&self, e: UnitError) -> DecodeError {
        self.bad_value(e.to_string())
    }

    /// Reject fields other than `v`, `id`, `cmd` and `allowed`.
    fn only(&self, allowed: &[&str]) -> Result<(), DecodeError> {
        for key in self.map.keys() {
            let k = key.as_str();
            if k == "v" || k == "id" || k == "cmd" || allowed.contains(&k) {
                continue;
            }
            let takes = if allowed.is_empty() {
                String::from("it takes no fields besides v, id, cmd")
            } else {
                format!("allowed fields are v, id, cmd, {}", allowed.join(", "))
            };
            let extra = if self.cmd == "limits" {
                " (limits are read only: the hard limit is set in the config file alone)"
            } else {
                ""
            };
            return Err(self.err(
                ErrorCode::UnknownField,
                format!(
                    "unknown field '{}' for command '{}': {takes}{extra}",
                    clip(k),
                    self.cmd
                ),
            ));
        }
        Ok(())
    }

    fn opt(&self, name: &str) -> Option<&'a Value> {
        match self.map.get(name) {
            None | Some(Value::Null) => None,
            Some(v) => Some(v),
        }
    }

    fn req(&self, name: &str) -> Result<&'a Value, DecodeError> {
        self.opt(name).ok_or_else(|| {
            self.err(
                ErrorCode::MissingField,
                format!("command '{}' needs field '{name}'", self.cmd),
            )
        })
    }

    fn req_str(&self, name: &str) -> Result<&'a str, DecodeError> {
        let v = self.req(name)?;
        v.as_str().ok_or_else(|| self.bad_type(name, "a string", v))
    }

    fn path(&self, name: &str) -> Result<String, DecodeError> {
        let v = self.req(name)?;
        let p = v
            .as_str()
            .ok_or_else(|| self.bad_type(name, "a string", v))?;
        if p.is_empty() {
            return Err(self.bad_value(format!("{name} is empty: give a file path")));
        }
        if p.len() > MAX_PATH_BYTES {
            return Err(self.bad_value(format!(
                "{name} is {} bytes long: at most {MAX_PATH_BYTES} are allowed",
                p.len()
            )));
        }
        if p.contains('\0') {
            return Err(self.bad_value(format!("{name} contains a NUL character")));
        }
        Ok(p.to_string())
    }

    /// A required integer field, 0 to `max`.
    fn bounded(&self, name: &str, max: u64) -> Result<u64, DecodeError> {
        let v = self.opt(name).ok_or_else(|| {
            self.err(
                ErrorCode::MissingField,
                format!(
                    "command '{}' needs field '{name}' (0 to {max}; 0 ends it)",
                    self.cmd
                ),
            )
        })?;
        match v.as_u64() {
            Some(n) if n <= max => Ok(n),
            _ => Err(self.bad_value(format!(
                "{name} of '{}' must be an integer from 0 to {max} (0 ends it), got {}",
                self.cmd,
                clip(&v.to_string())
            ))),
        }
    }

    /// The optional `fingers` list: distinct channels, at least one.
    fn fingers(&self) -> Result<Option<Vec<u8>>, DecodeError> {
        let Some(v) = self.opt("fingers") else {
            return Ok(None);
        };
        let bad = || self.bad_type("fingers", "a list of channels such as [0, 1]", v);
        let list = v.as_array().ok_or_else(bad)?;
        if list.is_empty() || list.len() > 32 {
            return Err(self.bad_value("fingers: give 1 to 32 channels".into()));
        }
        let mut out: Vec<u8> = Vec::with_capacity(list.len());
        for x in list {
            let c = x.as_u64().filter(|c| *c < 32).ok_or_else(bad)? as u8;
            if out.contains(&c) {
                return Err(self.bad_value(format!("fingers: channel {c} twice")));
            }
            out.push(c);
        }
        Ok(Some(out))
    }

    fn channel(&self) -> Result<Option<u8>, DecodeError> {
        let Some(v) = self.opt("channel") else {
            return Ok(None);
        };
        match v.as_u64() {
            Some(c) if c <= u64::from(u8::MAX) => Ok(Some(c as u8)),
            Some(c) => Err(self.bad_value(format!("channel {c} is out of range: 0 to 255"))),
            None => Err(self.bad_type("channel", "a non-negative integer", v)),
        }
    }

    /// A quantity field of the `ref` object.
    fn quantity(
        &self,
        obj: &Map<String, Value>,
        name: &str,
        label: &str,
        allowed: &[Dimension],
    ) -> Result<Option<Quantity>, DecodeError> {
        match obj.get(name) {
            None | Some(Value::Null) => Ok(None),
            Some(v) => self.quantity_value(v, label, allowed).map(Some),
        }
    }

    fn quantity_value(
        &self,
        v: &Value,
        label: &str,
        allowed: &[Dimension],
    ) -> Result<Quantity, DecodeError> {
        match v {
            Value::String(s) => units::parse_one_of(label, s, allowed).map_err(|e| self.unit(e)),
            // A bare number: the unit is missing; say so in the user's words.
            Value::Number(n) => {
                let text = clip(&n.to_string());
                let unit = allowed.first().map(|d| d.example_unit()).unwrap_or("um");
                Err(self.unit(UnitError::MissingUnit {
                    field: label.to_string(),
                    text,
                    unit,
                }))
            }
            other => Err(self.err(
                ErrorCode::BadField,
                format!(
                    "{label} must be a value with a unit such as \"{}\", got {}",
                    allowed.first().map(|d| d.example()).unwrap_or("5um"),
                    describe(other)
                ),
            )),
        }
    }

    fn req_quantity(
        &self,
        obj: &Map<String, Value>,
        name: &str,
        label: &str,
        allowed: &[Dimension],
    ) -> Result<Quantity, DecodeError> {
        self.quantity(obj, name, label, allowed)?.ok_or_else(|| {
            self.err(
                ErrorCode::MissingField,
                format!(
                    "{label} is missing: write e.g. \"{name}\": \"{}\"",
                    allowed.first().map(|d| d.example()).unwrap_or("5um")
                ),
            )
        })
    }

    fn waveform(&self) -> Result<Waveform, DecodeError> {
        let v = self.req("ref")?;
        let obj = match v {
            Value::Object(o) => o,
            Value::String(_) | Value::Number(_) => {
                let qv = self.quantity_value(v, "reference", &LEVELS)?;
                return Ok(Waveform::Hold {
                    signal: level_signal(qv.dimension),
                    value: qv.value,
                });
            }
            other => {
                return Err(self.err(
                    ErrorCode::BadField,
                    format!(
                        "field 'ref' must be a value such as \"5um\" or an object such as \
                         {{\"waveform\":\"step\",\"to\":\"5um\"}}, got {}",
                        describe(other)
                    ),
                ))
            }
        };
        let kind = match obj.get("waveform") {
            Some(Value::String(s)) => s.as_str(),
            None | Some(Value::Null) => {
                return Err(self.err(
                    ErrorCode::MissingField,
                    "ref.waveform is missing: use step, ramp, sine or table".into(),
                ))
            }
            Some(other) => {
                return Err(self.err(
                    ErrorCode::BadField,
                    format!("ref.waveform must be a string, got {}", describe(other)),
                ))
            }
        };
        let allowed: &[&str] = match kind {
            "step" => &["to", "at"],
            "ramp" => &["to", "rate", "duration"],
            "sine" => &["amplitude", "frequency", "offset", "cycles"],
            "table" => &["signal", "t_s", "values"],
            "file" => {
                return Err(self.bad_value(
                    "ref.waveform 'file': the daemon opens no file for a client; send the points \
                     inline as {\"waveform\":\"table\",\"signal\":...,\"t_s\":[...],\"values\":[...]} \
                     (`selfsense ref file PATH` reads the file and does)"
                        .into(),
                ))
            }
            other => {
                return Err(self.bad_value(format!(
                    "ref.waveform '{}' is not a waveform: use step, ramp, sine or table",
                    clip(other)
                )))
            }
        };
        for k in obj.keys() {
            if k != "waveform" && !allowed.contains(&k.as_str()) {
                return Err(self.err(
                    ErrorCode::UnknownField,
                    format!(
                        "unknown field '{}' in a {kind} reference: allowed fields are waveform, {}",
                        clip(k),
                        allowed.join(", ")
                    ),
                ));
            }
        }
        match kind {
            "step" => {
                let to = self.req_quantity(obj, "to", "ref.to", &LEVELS)?;
                let at_s = self
                    .quantity(obj, "at", "ref.at", &[Dimension::Time])?
                    .map_or(0.0, |q| q.value);
                if at_s < 0.0 {
                    return Err(self.bad_value(format!(
                        "ref.at is {at_s} s: a step cannot be in the past (use 0 or more)"
                    )));
                }
                Ok(Waveform::Step {
                    signal: level_signal(to.dimension),
                    to: to.value,
                    at_s,
                })
            }
            "ramp" => {
                let to = self.req_quantity(obj, "to", "ref.to", &LEVELS)?;
                let signal = level_signal(to.dimension);
                let rate_dim = to.dimension.rate().unwrap_or(Dimension::LengthRate);
                let rate = self.quantity(obj, "rate", "ref.rate", &[rate_dim])?;
                let duration =
                    self.quantity(obj, "duration", "ref.duration", &[Dimension::Time])?;
                let pace = match (rate, duration) {
                    (Some(r), None) if r.value > 0.0 => RampPace::RatePerS(r.value),
                    (Some(r), None) => {
                        return Err(self.bad_value(format!(
                            "ref.rate is {} {}: a ramp rate must be above 0 (the direction comes from ref.to)",
                            r.value,
                            rate_dim.si_unit()
                        )))
                    }
                    (None, Some(d)) if d.value >= 0.0 => RampPace::DurationS(d.value),
                    (None, Some(d)) => {
                        return Err(self.bad_value(format!(
                            "ref.duration is {} s: a duration must be 0 or more",
                            d.value
                        )))
                    }
                    (Some(_), Some(_)) => {
                        return Err(self.bad_value(
                            "a ramp takes either ref.rate or ref.duration, not both".into(),
                        ))
                    }
                    (None, None) => {
                        return Err(self.err(
                            ErrorCode::MissingField,
                            format!(
                                "a ramp needs ref.rate (e.g. \"{}\") or ref.duration (e.g. \"2s\")",
                                rate_dim.example()
                            ),
                        ))
                    }
                };
                Ok(Waveform::Ramp {
                    signal,
                    to: to.value,
                    pace,
                })
            }
            "sine" => {
                let amplitude = self.req_quantity(obj, "amplitude", "ref.amplitude", &LEVELS)?;
                let signal = level_signal(amplitude.dimension);
                if amplitude.value < 0.0 {
                    return Err(self.bad_value(format!(
                        "ref.amplitude is {} {}: an amplitude must be 0 or more",
                        amplitude.value,
                        amplitude.dimension.si_unit()
                    )));
                }
                let frequency_hz = self
                    .req_quantity(obj, "frequency", "ref.frequency", &[Dimension::Frequency])?
                    .value;
                if frequency_hz <= 0.0 {
                    return Err(self.bad_value(format!(
                        "ref.frequency is {frequency_hz} Hz: a frequency must be above 0"
                    )));
                }
                let offset = self
                    .quantity(obj, "offset", "ref.offset", &[amplitude.dimension])?
                    .map_or(0.0, |q| q.value);
                let cycles = match obj.get("cycles") {
                    None | Some(Value::Null) => None,
                    Some(v) => match v.as_f64() {
                        Some(c) if c > 0.0 && c.is_finite() => Some(c),
                        Some(c) => {
                            return Err(self.bad_value(format!(
                                "ref.cycles is {c}: the number of periods must be above 0 (leave it out to run forever)"
                            )))
                        }
                        None => {
                            return Err(self.err(
                                ErrorCode::BadField,
                                format!("ref.cycles must be a number, got {}", describe(v)),
                            ))
                        }
                    },
                };
                Ok(Waveform::Sine {
                    signal,
                    amplitude: amplitude.value,
                    frequency_hz,
                    offset,
                    cycles,
                })
            }
            _ => self.table(obj).map(Waveform::Table),
        }
    }
}

impl Fields<'_> {
    /// An inline table: `signal`, `t_s` and `values`, checked as a table file is.
    fn table(&self, obj: &Map<String, Value>) -> Result<WaveformTable, DecodeError> {
        let signal = match obj.get("signal") {
            Some(Value::String(s)) if s == "displacement" => Signal::Displacement,
            Some(Value::String(s)) if s == "voltage" => Signal::Voltage,
            Some(Value::String(s)) if s == "force" => Signal::Force,
            None | Some(Value::Null) => {
                return Err(self.err(
                    ErrorCode::MissingField,
                    "a table reference needs ref.signal: displacement or voltage".into(),
                ))
            }
            Some(other) => {
                return Err(self.bad_value(format!(
                    "ref.signal {} is not one: use \"displacement\" (m) or \"voltage\" (V)",
                    clip(&other.to_string())
                )))
            }
        };
        let column = |name: &str| -> Result<Vec<f64>, DecodeError> {
            let arr = match obj.get(name) {
                Some(Value::Array(a)) => a,
                None | Some(Value::Null) => {
                    return Err(self.err(
                        ErrorCode::MissingField,
                        format!("a table reference needs ref.{name}, an array of numbers"),
                    ))
                }
                Some(other) => {
                    return Err(self.err(
                        ErrorCode::BadField,
                        format!(
                            "ref.{name} must be an array of numbers, got {}",
                            describe(other)
                        ),
                    ))
                }
            };
            if arr.is_empty() || arr.len() > MAX_INLINE_TABLE_POINTS {
                return Err(self.bad_value(format!(
                    "ref.{name} has {} points: give 1 to {MAX_INLINE_TABLE_POINTS}",
                    arr.len()
                )));
            }
            arr.iter()
                .enumerate()
                .map(|(i, v)| match v.as_f64() {
                    Some(x) if x.is_finite() => Ok(x),
                    _ => Err(self.bad_value(format!(
                        "ref.{name}[{i}] is {}: every point must be a finite number",
                        describe(v)
                    ))),
                })
                .collect()
        };
        let times_s = column("t_s")?;
        let values = column("values")?;
        if times_s.len() != values.len() {
            return Err(self.bad_value(format!(
                "ref.t_s has {} points and ref.values {}: give one value per time",
                times_s.len(),
                values.len()
            )));
        }
        if times_s[0] < 0.0 {
            return Err(self.bad_value(format!(
                "ref.t_s[0] is {} s: times start at 0 or later",
                times_s[0]
            )));
        }
        if let Some(i) = times_s.windows(2).position(|w| w[1] <= w[0]) {
            return Err(self.bad_value(format!(
                "ref.t_s[{}] = {} s is not after ref.t_s[{i}] = {} s: times must increase",
                i + 1,
                times_s[i + 1],
                times_s[i]
            )));
        }
        Ok(WaveformTable {
            signal,
            times_s,
            values,
        })
    }
}

fn level_signal(d: Dimension) -> Signal {
    // Only called with dimensions from LEVELS.
    Signal::from_dimension(d).unwrap_or(Signal::Displacement)
}
