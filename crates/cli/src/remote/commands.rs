//! The subcommands that talk to `selfsensed`: their arguments (clap derive) and what each
//! sends (one typed request) and prints. A new socket command is a variant of [`DaemonCmd`]
//! and its arm in [`run`] here (with its `CommandSpec` in the protocol crate and its handler
//! in the daemon's server: `docs/architecture.md`).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use clap::{Args, Subcommand};
use selfsense_proto::request::{ContactMode, Mode, RecordFormat, Reference, Waveform};
use selfsense_proto::status::LoopState;
use selfsense_proto::table::{WaveformTable, MAX_INLINE_TABLE_POINTS, MAX_TABLE_FILE_BYTES};
use selfsense_proto::units::{parse_expect, Dimension};
use selfsense_proto::{Command, DecodeError, Payload};

use super::conn::{channel_arg, Conn};
use super::sim::{duration_in, fault_command, FaultArgs};
use super::views::{limits_text, status_text};

/// Options shared by the `ref` forms.
#[derive(Debug, Clone, Args)]
pub struct RefCommon {
    /// Channel (default: all).
    #[arg(long, allow_negative_numbers = true, value_parser = channel_arg())]
    pub channel: Option<u8>,
    #[command(flatten)]
    pub conn: Conn,
}

/// `ref` waveforms.
#[derive(Debug, Clone, Subcommand)]
pub enum RefWave {
    /// Step to TO after --at (default now).
    Step {
        /// The level after the step, with its unit (10um, 20V; -5um needs no `--`).
        #[arg(allow_hyphen_values = true)]
        to: String,
        /// Delay before the step (100ms).
        #[arg(long)]
        at: Option<String>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// Ramp from the present value to TO, at --rate or over --duration.
    Ramp {
        /// The final level (10um, 50V, -5um).
        #[arg(allow_hyphen_values = true)]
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
        /// Offset (5um, -5um).
        #[arg(long, allow_hyphen_values = true)]
        offset: Option<String>,
        /// Number of periods.
        #[arg(long)]
        cycles: Option<f64>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// A table file: header `t [s], y [um]` (or `U [V]`), then `time, value` lines.
    File {
        /// The file, read here with your permissions (a regular file of at most 4 MiB and
        /// 20 000 points); its points are sent to the daemon, which opens no file.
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
    /// observe mode (20V); a negative one needs no `--` (-5um).
    #[arg(required = true, allow_hyphen_values = true)]
    pub value: Option<String>,
    #[command(flatten)]
    pub common: RefCommon,
    #[command(subcommand)]
    pub wave: Option<RefWave>,
}

/// `record start|stop`.
#[derive(Debug, Clone, Subcommand)]
pub enum RecordCmd {
    /// Start recording under the daemon's recording directory (daemon.recording_dir):
    /// NAME.csv, a time-stamped file in its subdirectory NAME, or a time-stamped file there.
    Start {
        /// The recording's name, relative to the daemon's recording directory (`x` and
        /// `x.csv` both write x.csv and x.meta.json; no `..`, no absolute path). An existing
        /// file of the set (.csv, .meta.json, .timing.json, .h5) is never overwritten.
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
        /// The surface position with its unit (8um, -3um), or `off`.
        #[arg(allow_hyphen_values = true)]
        position: String,
        /// The object's stiffness with its unit (2000N/m, 2N/mm, 2mN/um; a bare number is
        /// N/m).
        #[arg(long, default_value = "2000N/m")]
        stiffness: String,
        /// Channel (default: all).
        #[arg(long, allow_negative_numbers = true, value_parser = channel_arg())]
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
    /// The versions of this CLI and of the daemon it talks to (and the protocol, the backend).
    Version {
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
    /// Switch mode (bumpless): observe, control (on y_hat), force (on F_hat) or off.
    Mode {
        /// observe | control | force | off
        #[arg(value_parser = ["observe", "control", "force", "off"])]
        mode: String,
        /// Channel (default: all).
        #[arg(long, allow_negative_numbers = true, value_parser = channel_arg())]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Set the reference of the present mode: a displacement in control (`ref 5um`), a
    /// force in force mode (`ref 2mN`), a voltage in observe (`ref 20V`); `ref step 10um
    /// --at 100ms`, `ref ramp 3mN --rate 1mN/s`, `ref sine --amplitude 2um --frequency 5Hz`,
    /// `ref file traj.csv`. A reference for another mode is refused, never kept for later.
    Ref(RefArgs),
    /// Grasp an object with the fingers and hold a force: `grasp --force 2mN --speed
    /// 20um/s`. Each finger closes in displacement control, switches to force control at its
    /// touch, and the command returns once all hold the force (exit 1: no object, slipped).
    Grasp(super::grasp::GraspArgs),
    /// Open a grasp: the fingers go back to where it started.
    Release(super::grasp::ReleaseArgs),
    /// Record to CSV (plus HDF5 with `--format hdf5`): `record start [PATH]`, `record stop`.
    #[command(subcommand)]
    Record(RecordCmd),
    /// Discharge the charge amplifier's feedback capacitor.
    ResetChargeAmp {
        /// Channel (default: all).
        #[arg(long, allow_negative_numbers = true, value_parser = channel_arg())]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// The configured limits of a channel (read only; they come from its model file).
    Limits {
        /// The channel (default 0).
        #[arg(long, allow_negative_numbers = true, value_parser = channel_arg())]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// The live scope in a browser: serves a page on 127.0.0.1:8765 (--listen) showing every
    /// tick's extrema of y_ref, y_hat, F_hat, U (and the simulated truth) per channel, with
    /// modes, contact, faults and loop latency; trigger on a y_ref or U step, pause, CSV and
    /// PNG export. Read-only unless --allow-control.
    Scope(crate::scope::ScopeArgs),
    /// A live view of y_hat, F_hat and U.
    Watch {
        /// Frames per second, 1 to 50.
        #[arg(long, default_value_t = 20.0, allow_negative_numbers = true)]
        rate: f64,
        /// Stop after this many frames.
        #[arg(long)]
        count: Option<u64>,
        /// One line per frame instead of the terminal view (also when stdout is not a
        /// terminal).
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
        #[arg(long, allow_negative_numbers = true, value_parser = channel_arg())]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Leave the fault state (channels go to off); with no fault, nothing changes and it
    /// says so.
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
}

fn print_ack(what: &str) {
    println!("ok: {what}");
}

/// A request the CLI could not build: the same code and message the daemon would give.
fn refused(e: DecodeError) -> anyhow::Error {
    anyhow!("{}: {}", e.error.code.as_str(), e.error.message)
}

/// `ref file PATH`: the table is read here, with the user's own permissions (the daemon
/// opens no file for a client), from a regular file of at most [`MAX_TABLE_FILE_BYTES`]
/// (a FIFO or a device such as `/dev/zero` is refused before it is opened), with at most
/// [`MAX_INLINE_TABLE_POINTS`] points; the points travel inline in the request.
fn read_reference_table(path: &Path) -> Result<WaveformTable> {
    let text = selfsense_config::read_regular_file(path, MAX_TABLE_FILE_BYTES)
        .with_context(|| format!("cannot read reference file {}", path.display()))?;
    WaveformTable::parse(&text, MAX_INLINE_TABLE_POINTS)
        .with_context(|| format!("reference file {}", path.display()))
}

fn unexpected(what: &str, p: Payload) -> anyhow::Error {
    anyhow!("the daemon answered {what} with {p:?}")
}

/// A wire name the CLI's argument parser has already checked.
fn wire<T>(parsed: Option<T>, what: &str, s: &str) -> Result<T> {
    parsed.ok_or_else(|| anyhow!("{what} '{s}' is not one"))
}

/// Runs one daemon subcommand.
pub fn run(cmd: DaemonCmd) -> Result<()> {
    match cmd {
        DaemonCmd::Status { json, conn } => match conn.request(Command::Status)? {
            p @ Payload::Status(_) if json => println!("{}", serde_json::to_string_pretty(&p)?),
            Payload::Status(s) => print!("{}", status_text(&s)),
            other => return Err(unexpected("status", other)),
        },
        DaemonCmd::Version { conn } => match conn.request(Command::Version)? {
            Payload::Version {
                daemon,
                protocol,
                backend,
            } => println!(
                "selfsense {} (protocol {}), selfsensed {daemon} (protocol {protocol}, backend \
                 {backend})",
                env!("CARGO_PKG_VERSION"),
                selfsense_proto::PROTOCOL_VERSION
            ),
            other => return Err(unexpected("version", other)),
        },
        DaemonCmd::Stats {
            histograms: true,
            conn,
        } => match conn.request(Command::LatencyHistograms)? {
            p @ Payload::LatencyHistograms(_) => println!("{}", serde_json::to_string(&p)?),
            other => return Err(unexpected("latency-histograms", other)),
        },
        DaemonCmd::Stats {
            histograms: false,
            conn,
        } => match conn.request(Command::Status)? {
            Payload::Status(s) => match s.timing {
                Some(t) => println!("{t}"),
                None => println!("the loop has not run"),
            },
            other => return Err(unexpected("status", other)),
        },
        DaemonCmd::Mode {
            mode,
            channel,
            conn,
        } => {
            let m = wire(Mode::from_wire(&mode), "mode", &mode)?;
            conn.request(Command::Mode { mode: m, channel })?;
            print_ack(&format!("mode {mode}"));
        }
        DaemonCmd::Ref(r) => {
            let (waveform, common) = match r.wave {
                None => {
                    let v = r
                        .value
                        .ok_or_else(|| anyhow!("ref: give a value, e.g. 5um"))?;
                    (Waveform::hold_text(&v), r.common)
                }
                Some(RefWave::Step { to, at, common }) => {
                    (Waveform::step_text(&to, at.as_deref()), common)
                }
                Some(RefWave::Ramp {
                    to,
                    rate,
                    duration,
                    common,
                }) => (
                    Waveform::ramp_text(&to, rate.as_deref(), duration.as_deref()),
                    common,
                ),
                Some(RefWave::Sine {
                    amplitude,
                    frequency,
                    offset,
                    cycles,
                    common,
                }) => (
                    Waveform::sine_text(&amplitude, &frequency, offset.as_deref(), cycles),
                    common,
                ),
                Some(RefWave::File { path, common }) => {
                    (Ok(Waveform::Table(read_reference_table(&path)?)), common)
                }
            };
            common.conn.request(Command::Ref(Reference {
                channel: common.channel,
                waveform: waveform.map_err(refused)?,
            }))?;
            print_ack("reference set");
        }
        DaemonCmd::Record(RecordCmd::Start { path, format, conn }) => {
            let format = wire(RecordFormat::from_wire(&format), "format", &format)?;
            // A name relative to the daemon's recording directory, sent as typed: the daemon
            // writes nowhere else.
            let path = path.map(|p| p.display().to_string());
            match conn.request(Command::RecordStart { path, format })? {
                Payload::Recording(info) if info.format == RecordFormat::Hdf5 => {
                    let h5 = Path::new(&info.path).with_extension("h5");
                    println!("recording to {} and {}", info.path, h5.display());
                }
                Payload::Recording(info) => println!("recording to {}", info.path),
                other => return Err(unexpected("record-start", other)),
            }
        }
        DaemonCmd::Record(RecordCmd::Stop { conn }) => match conn.request(Command::RecordStop)? {
            Payload::Recording(info) => println!("recording closed: {}", info.path),
            other => return Err(unexpected("record-stop", other)),
        },
        DaemonCmd::ResetChargeAmp { channel, conn } => {
            conn.request(Command::ResetChargeAmp { channel })?;
            print_ack("charge amplifier reset");
        }
        DaemonCmd::Limits { channel, conn } => match conn.request(Command::Limits { channel })? {
            Payload::Limits(l) => print!("{}", limits_text(&l)),
            other => return Err(unexpected("limits", other)),
        },
        DaemonCmd::Scope(a) => crate::scope::run(a)?,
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
            let m = wire(ContactMode::from_wire(&mode), "contact mode", &mode)?;
            conn.request(Command::ContactMode { mode: m, channel })?;
            print_ack(&format!("contact mode {mode}"));
        }
        DaemonCmd::Calibration(a) => crate::calibration::run(a)?,
        DaemonCmd::ClearFault { conn } => {
            let mut c = super::conn::Client::connect(&conn.path())?;
            match c.request(Command::Status)? {
                Payload::Status(s) if !matches!(s.loop_state, LoopState::Fault { .. }) => {
                    println!("ok: there was no fault to clear; nothing changed");
                }
                Payload::Status(_) => {
                    c.request(Command::ClearFault)?;
                    print_ack("fault cleared (channels off)");
                }
                other => return Err(unexpected("status", other)),
            }
        }
        DaemonCmd::Sim(SimCmd::Contact {
            position,
            stiffness,
            channel,
            conn,
        }) => {
            let position_m = if position == "off" {
                None
            } else {
                Some(
                    parse_expect("position", &position, Dimension::Length)
                        .map_err(|e| anyhow!("bad-value: {e}"))?,
                )
            };
            let k = super::sim::stiffness_n_per_m(&stiffness)?;
            conn.request(Command::SimContact {
                position_m,
                k_env_n_per_m: Some(k),
                channel,
            })?;
            if position_m.is_none() {
                print_ack("object removed");
            } else {
                print_ack(&format!("object at {position}, {k} N/m"));
            }
        }
        DaemonCmd::Sim(SimCmd::Fault(a)) => {
            let command = fault_command(&a)?;
            let what = match &command {
                Command::SimFault {
                    faults: Some(t), ..
                } => format!("fault table set: {}", serde_json::Value::Object(t.clone())),
                _ => "faults cleared".to_string(),
            };
            a.conn.request(command)?;
            print_ack(&what);
        }
        DaemonCmd::Debug(DebugCmd::Delay { delay, conn }) => {
            let us = duration_in(&delay, "delay", 1e-6, "us", 10_000)?;
            conn.request(Command::DebugDelay {
                compute_delay_us: us as u32,
            })?;
            print_ack(&format!("compute delay {us} us per tick"));
        }
        DaemonCmd::Debug(DebugCmd::LoggerStall { stall, conn }) => {
            let ms = duration_in(&stall, "stall", 1e-3, "ms", 10_000)?;
            conn.request(Command::DebugLoggerStall { stall_ms: ms })?;
            print_ack(&format!("logger stall {ms} ms per batch"));
        }
        DaemonCmd::Grasp(a) => super::grasp::grasp(a)?,
        DaemonCmd::Release(a) => super::grasp::release(a)?,
        DaemonCmd::Shutdown { conn } => {
            conn.request(Command::Shutdown)?;
            print_ack("shutting down (outputs ramp to 0 V)");
        }
    }
    Ok(())
}
