//! Reading a replay input, one row at a time: the project's recording format, or a generic
//! CSV whose columns [`crate::columns`] resolves.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use selfsense_record::reader::{MAX_PHYSICAL_M, MAX_PHYSICAL_N, MAX_PHYSICAL_V};
use selfsense_record::{ColumnReader, ColumnSpec, ReadError, RecordingReader};
use selfsense_telemetry::{events, Mode, COLUMNS};

use crate::columns::{resolve, ColumnMap, Role};
use crate::ReplayError;

/// The event bits of a recording that drove the observer's `resetting` input in the engine:
/// the reset relay, the sample that triggered the automatic reset, and an I/O error (the
/// engine bridges over a failed exchange).
pub const RESETTING_EVENTS: u32 =
    events::RESET_RELAY | events::AUTO_RESET | events::IO_READ_ERROR | events::IO_WRITE_ERROR;

/// Which kind of file the input is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputFormat {
    /// The project's recording (`tick,t_s,channel,mode,...,events`): `y_true_m`/`f_true_n`
    /// serve as the external sensors and the event bits drive `resetting`.
    Recording,
    /// Any CSV with a time (or tick) column, U and U_o, with units in the headers.
    Generic,
}

/// One input row, SI units, before the time-grid checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RawSample {
    /// The file's line (1-based, the header is line 1).
    pub line: u64,
    /// The row's tick, when the file has one.
    pub tick: Option<u64>,
    /// Time, s.
    pub t_s: f64,
    /// What the row gives the observer.
    pub sig: Signals,
}

/// What a row gives one tick of the observer, SI units: everything but its time and its
/// place in the file (the same in an input row and in a sample on the tick grid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Signals {
    pub u_v: f64,
    pub uo_v: f64,
    pub y_ref_m: f64,
    pub f_ref_n: f64,
    pub y_ext_m: f64,
    pub f_ext_n: f64,
    /// The observer's `resetting` input.
    pub resetting: bool,
    /// A recording's event bits (0 for a generic input).
    pub events: u32,
    pub mode: Mode,
    /// A recording's estimates: y_hat, F_hat, y_hat_qs.
    pub recorded: Option<[f64; 3]>,
}

/// Refuses a row with a value no actuator produces: |U| or |U_o| beyond
/// [`MAX_PHYSICAL_V`], an external displacement beyond [`MAX_PHYSICAL_M`], an external force
/// beyond [`MAX_PHYSICAL_N`], or an infinite one (NaN in the sensors means "not measured";
/// NaN in U or U_o never gets here, the readers refuse it). The observer would carry such a
/// value into its filters and leakage sum for the rest of the run, and the error metrics
/// would be meaningless; the limits are the recording reader's (`summary` counts the same
/// rows). Returns the column's role header and the message.
pub(crate) fn check_physical(
    s: &RawSample,
    header: impl Fn(Role) -> String,
) -> Result<(), (String, String)> {
    let checks = [
        (Role::U, s.sig.u_v, MAX_PHYSICAL_V, "V"),
        (Role::Uo, s.sig.uo_v, MAX_PHYSICAL_V, "V"),
        (Role::YExt, s.sig.y_ext_m, MAX_PHYSICAL_M, "m"),
        (Role::FExt, s.sig.f_ext_n, MAX_PHYSICAL_N, "N"),
    ];
    for (role, x, max, unit) in checks {
        if !x.is_nan() && (x.is_infinite() || x.abs() > max) {
            return Err((
                header(role),
                format!(
                    "{x:e} {unit} is not physical (beyond {max:e} {unit}): the observer would \
                     carry it into every later estimate, so the replay stops here; correct or \
                     remove the row (rows before it are not written either)"
                ),
            ));
        }
    }
    Ok(())
}

struct Counting<R> {
    inner: R,
    n: Arc<AtomicU64>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let k = self.inner.read(buf)?;
        self.n.fetch_add(k as u64, Ordering::Relaxed);
        Ok(k)
    }
}

type Reader = BufReader<Counting<File>>;

#[allow(clippy::large_enum_variant)] // one per replay
enum Kind {
    Recording(Box<RecordingReader<Reader>>),
    Generic {
        cols: Box<ColumnReader<Reader>>,
        /// Slot in `row` of each role (indexed like `Role::ALL`).
        slot: [Option<usize>; 9],
        scale: [f64; 9],
        /// Header of each role (indexed like `Role::ALL`; empty if absent).
        names: Vec<String>,
        row: Vec<f64>,
        tick_period_s: Option<f64>,
    },
}

/// A streaming input.
pub(crate) struct Source {
    kind: Kind,
    path: String,
    time_column: String,
    bytes: Arc<AtomicU64>,
    total_bytes: u64,
    channel: u8,
    channels_seen: [bool; 256],
    format: InputFormat,
}

fn role_index(r: Role) -> usize {
    Role::ALL.iter().position(|x| *x == r).unwrap_or(0)
}

fn open(path: &Path, bytes: &Arc<AtomicU64>) -> Result<Reader, ReplayError> {
    let f = File::open(path).map_err(|source| {
        ReplayError::Read(ReadError::Io {
            path: path.display().to_string(),
            line: 0,
            source,
        })
    })?;
    Ok(BufReader::with_capacity(
        256 * 1024,
        Counting {
            inner: f,
            n: bytes.clone(),
        },
    ))
}

impl Source {
    /// Opens `path`, detects its format from the header and resolves its columns.
    pub fn open(
        path: &Path,
        map: &ColumnMap,
        tick_period_s: Option<f64>,
        channel: u8,
    ) -> Result<Self, ReplayError> {
        let name = path.display().to_string();
        let total_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        let bytes = Arc::new(AtomicU64::new(0));
        let header = ColumnReader::from_reader(open(path, &bytes)?, &name, Vec::new())?
            .header()
            .to_vec();
        bytes.store(0, Ordering::Relaxed);
        let is_recording =
            header.len() == COLUMNS.len() && header.iter().zip(COLUMNS).all(|(h, c)| h == c);
        if is_recording && !map.is_empty() {
            return Err(ReplayError::Option {
                option: "--columns",
                message: format!(
                    "{name} is a selfsense recording: its columns are fixed (y_true_m and f_true_n are the external sensors, events drive the reset)"
                ),
            });
        }
        let (kind, time_column, format) = if is_recording {
            let r = RecordingReader::from_reader(open(path, &bytes)?, &name)?;
            (
                Kind::Recording(Box::new(r)),
                "t_s".to_owned(),
                InputFormat::Recording,
            )
        } else {
            let resolved = resolve(&name, &header, map)?;
            let has = |r: Role| resolved.iter().any(|x| x.role == r);
            if channel != 0 && !has(Role::Channel) {
                return Err(ReplayError::Option {
                    option: "--channel",
                    message: format!(
                        "{name} has no 'channel' column: it holds one channel, replayed as channel 0"
                    ),
                });
            }
            if !has(Role::Time) {
                if !has(Role::Tick) {
                    return Err(ReplayError::input(
                        &name,
                        1,
                        "t_s",
                        format!(
                            "missing time column: name it 't_s' (or 't [s]', 't_ms', ...), or give a 'tick' column and --tick-period-s (columns found: {})",
                            header.join(", ")
                        ),
                    ));
                }
                if !tick_period_s.is_some_and(|p| p.is_finite() && p > 0.0) {
                    return Err(ReplayError::input(
                        &name,
                        1,
                        "tick",
                        "a 'tick' column without a time column needs the sample period: --tick-period-s",
                    ));
                }
            }
            let mut slot = [None; 9];
            let mut scale = [1.0; 9];
            let mut names = vec![String::new(); 9];
            let mut specs = Vec::new();
            for r in &resolved {
                let optional = matches!(r.role, Role::YRef | Role::YExt | Role::FExt);
                let mut s = ColumnSpec::required(&r.header);
                if optional {
                    s = s.allow_non_finite();
                }
                slot[role_index(r.role)] = Some(specs.len());
                scale[role_index(r.role)] = r.scale;
                names[role_index(r.role)] = r.header.clone();
                specs.push(s);
            }
            let time_column = resolved
                .iter()
                .find(|r| r.role == Role::Time)
                .or_else(|| resolved.iter().find(|r| r.role == Role::Tick))
                .map(|r| r.header.clone())
                .unwrap_or_default();
            let n = specs.len();
            let cols = ColumnReader::from_reader(open(path, &bytes)?, &name, specs)?;
            (
                Kind::Generic {
                    cols: Box::new(cols),
                    slot,
                    scale,
                    names,
                    row: vec![0.0; n],
                    tick_period_s,
                },
                time_column,
                InputFormat::Generic,
            )
        };
        Ok(Source {
            kind,
            path: name,
            time_column,
            bytes,
            total_bytes,
            channel,
            channels_seen: [false; 256],
            format,
        })
    }

    /// The input's format.
    pub fn format(&self) -> InputFormat {
        self.format
    }

    /// The file, for messages.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The header of the column time comes from.
    pub fn time_column(&self) -> &str {
        &self.time_column
    }

    /// Bytes read so far and the file's size.
    pub fn progress(&self) -> (u64, u64) {
        (self.bytes.load(Ordering::Relaxed), self.total_bytes)
    }

    /// Channels seen in the file (a `channel` column), in order.
    pub fn channels_seen(&self) -> Vec<u8> {
        (0..=255u8)
            .filter(|c| self.channels_seen[usize::from(*c)])
            .collect()
    }

    /// Warnings of the reader (a truncated last line).
    pub fn warnings(&self) -> Vec<String> {
        match &self.kind {
            Kind::Recording(r) => r.warnings().to_vec(),
            Kind::Generic { cols, .. } => cols.warnings().to_vec(),
        }
    }

    fn err(&self, line: u64, column: &str, message: String) -> ReplayError {
        ReplayError::input(&self.path, line, column, message)
    }

    /// The next row of the selected channel; `Ok(None)` at the end. A row whose U, U_o or
    /// external sensor is not physical ([`check_physical`]) is an error naming its line and
    /// column.
    pub fn next(&mut self) -> Result<Option<RawSample>, ReplayError> {
        let Some(s) = self.next_row()? else {
            return Ok(None);
        };
        check_physical(&s, |r| self.header_of(r))
            .map_err(|(column, message)| self.err(s.line, &column, message))?;
        Ok(Some(s))
    }

    /// The header of a role in this input.
    fn header_of(&self, role: Role) -> String {
        match &self.kind {
            Kind::Recording(_) => match role {
                Role::U => "u_v",
                Role::Uo => "uo_v",
                Role::YExt => "y_true_m",
                Role::FExt => "f_true_n",
                _ => "",
            }
            .to_owned(),
            Kind::Generic { names, .. } => names[role_index(role)].clone(),
        }
    }

    fn next_row(&mut self) -> Result<Option<RawSample>, ReplayError> {
        loop {
            match &mut self.kind {
                Kind::Recording(r) => {
                    let Some(f) = r.read_frame()? else {
                        return Ok(None);
                    };
                    self.channels_seen[usize::from(f.channel)] = true;
                    if f.channel != self.channel {
                        continue;
                    }
                    return Ok(Some(RawSample {
                        line: r.line(),
                        tick: Some(f.tick),
                        t_s: f.t_s,
                        sig: Signals {
                            u_v: f.u_v,
                            uo_v: f.uo_v,
                            y_ref_m: f.y_ref_m,
                            f_ref_n: f.f_ref_n,
                            y_ext_m: f.y_true_m,
                            f_ext_n: f.f_true_n,
                            resetting: f.events & RESETTING_EVENTS != 0,
                            events: f.events,
                            mode: f.mode,
                            recorded: Some([f.y_hat_m, f.f_hat_n, f.y_hat_qs_m]),
                        },
                    }));
                }
                Kind::Generic {
                    cols,
                    slot,
                    scale,
                    names,
                    row,
                    tick_period_s,
                } => {
                    if !cols.read_row(row)? {
                        return Ok(None);
                    }
                    let line = cols.line();
                    let get = |r: Role| {
                        let i = role_index(r);
                        slot[i].map(|s| row[s] * scale[i])
                    };
                    if let Some(c) = get(Role::Channel) {
                        if c.fract() != 0.0 || !(0.0..=255.0).contains(&c) {
                            let h = names[role_index(Role::Channel)].clone();
                            let m = format!("channel {c} is not an integer in 0..=255");
                            return Err(self.err(line, &h, m));
                        }
                        self.channels_seen[c as usize] = true;
                        if c as u8 != self.channel {
                            continue;
                        }
                    }
                    let tick = match get(Role::Tick) {
                        Some(t) if t.fract() == 0.0 && (0.0..9.007e15).contains(&t) => {
                            Some(t as u64)
                        }
                        Some(t) => {
                            let h = names[role_index(Role::Tick)].clone();
                            let m = format!("tick {t} is not a non-negative integer");
                            return Err(self.err(line, &h, m));
                        }
                        None => None,
                    };
                    let t_s = match get(Role::Time) {
                        Some(t) => t,
                        None => tick.unwrap_or(0) as f64 * tick_period_s.unwrap_or(f64::NAN),
                    };
                    let nan = f64::NAN;
                    return Ok(Some(RawSample {
                        line,
                        tick,
                        t_s,
                        sig: Signals {
                            u_v: get(Role::U).unwrap_or(nan),
                            uo_v: get(Role::Uo).unwrap_or(nan),
                            y_ref_m: get(Role::YRef).unwrap_or(nan),
                            f_ref_n: nan,
                            y_ext_m: get(Role::YExt).unwrap_or(nan),
                            f_ext_n: get(Role::FExt).unwrap_or(nan),
                            resetting: get(Role::Reset).is_some_and(|r| r != 0.0),
                            events: 0,
                            mode: Mode::Observe,
                            recorded: None,
                        },
                    }));
                }
            }
        }
    }
}
