//! The dispatcher: each subcommand as one typed request, its answer printed.

use std::path::Path;

use anyhow::{anyhow, Context, Result};
use selfsense_proto::request::{ContactMode, Mode, RecordFormat, Reference, Waveform};
use selfsense_proto::table::{WaveformTable, MAX_INLINE_TABLE_POINTS, MAX_TABLE_FILE_BYTES};
use selfsense_proto::units::{parse_expect, Dimension};
use selfsense_proto::{Command, DecodeError, Payload};

use super::args::{DaemonCmd, DebugCmd, RecordCmd, RefWave, SimCmd};
use super::sim::{duration_in, fault_command};
use super::views::{limits_text, status_text};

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
            conn.request(Command::ClearFault)?;
            print_ack("fault cleared (channels off)");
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
            conn.request(Command::SimContact {
                position_m,
                k_env_n_per_m: Some(stiffness),
                channel,
            })?;
            if position_m.is_none() {
                print_ack("object removed");
            } else {
                print_ack(&format!("object at {position}, {stiffness} N/m"));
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
        DaemonCmd::Shutdown { conn } => {
            conn.request(Command::Shutdown)?;
            print_ack("shutting down (outputs ramp to 0 V)");
        }
    }
    Ok(())
}
