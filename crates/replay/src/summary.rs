//! `summary.json` of a replay: estimation errors against the external sensors over stated
//! windows, and (for a recording) how far the replayed estimates are from the recorded ones.
//!
//! The layout is that of `selfsense simulate`'s summary (`ticks`, `channels[].error_windows[]`
//! with `y_error_m` and `f_error_n`), so `selfsense summary DIR` prints it; a replay adds the
//! quasi-static observer's error `y_qs_error_m` per window and a `replay` section.

use selfsense_analysis::{ErrorAccumulator as ErrAcc, Window};
use serde::Serialize;

use crate::grid::{GapPolicy, UTiming};
use crate::input::InputFormat;

pub use selfsense_analysis::ErrorStats;

/// The errors of one window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WindowErrors {
    /// The window (the default one spans the rows written).
    pub window: Window,
    /// `y_hat - y_ext`, m.
    pub y_error_m: ErrorStats,
    /// `F_hat - F_ext`, N.
    pub f_error_n: ErrorStats,
    /// `y_hat_qs - y_ext` (the quasi-static observer, Eq. 4), m.
    pub y_qs_error_m: ErrorStats,
}

/// How far one replayed signal is from the recorded one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Difference {
    /// max |replayed - recorded|.
    pub max_abs_diff: f64,
    /// max |recorded|.
    pub max_abs_recorded: f64,
    /// `max_abs_diff / max_abs_recorded` (normwise relative difference).
    pub relative: Option<f64>,
}

#[derive(Debug, Clone, Copy, Default)]
struct DiffAcc {
    d: f64,
    r: f64,
}

impl DiffAcc {
    fn push(&mut self, new: f64, rec: f64) {
        let d = (new - rec).abs();
        if d > self.d || d.is_nan() {
            self.d = d;
        }
        if rec.abs() > self.r {
            self.r = rec.abs();
        }
    }

    fn finish(&self) -> Difference {
        Difference {
            max_abs_diff: self.d,
            max_abs_recorded: self.r,
            relative: (self.r > 0.0).then(|| self.d / self.r),
        }
    }
}

/// The replayed estimates against those in the input recording, over the rows written. With
/// the recording's own config and no override this is the reproduction error (0 when the
/// replay is the same computation); with other parameters it is what the change does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ChangeFromRecorded {
    /// Rows compared.
    pub rows: u64,
    /// `y_hat_m`.
    pub y_hat_m: Difference,
    /// `f_hat_n`.
    pub f_hat_n: Difference,
    /// `y_hat_qs_m`.
    pub y_hat_qs_m: Difference,
}

/// One channel's results (the layout of the simulator's summary).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelSummary {
    /// The channel replayed.
    pub channel: u8,
    /// Rows written.
    pub frames: u64,
    /// max |U| over the rows written, V.
    pub peak_abs_u_v: f64,
    /// Always empty (a replay has no step specification); kept for the layout.
    pub steps: Vec<serde_json::Value>,
    /// One entry per window.
    pub error_windows: Vec<WindowErrors>,
}

/// What was replayed, how, and how fast.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayInfo {
    /// The input file.
    pub input: String,
    /// Its format.
    pub input_format: InputFormat,
    /// The config file.
    pub config: String,
    /// The `key=value` overrides applied to it (variant and contact mode included).
    pub overrides: Vec<String>,
    /// `corrected` or `paper`.
    pub force_correction: String,
    /// `auto`, `free` or `contact` (the initial contact mode).
    pub contact_mode: String,
    /// The channel replayed.
    pub channel: u8,
    /// The config's sample period, s.
    pub sample_period_s: f64,
    /// Tolerance of the period check, fraction of a period (unused when resampling).
    pub period_tolerance: f64,
    /// Whether the input was resampled onto the config's grid.
    pub resampled: bool,
    /// The U column's timing.
    pub u_timing: UTiming,
    /// The gap policy.
    pub gaps: GapPolicy,
    /// Input rows of the channel read.
    pub rows_read: u64,
    /// Observer ticks stepped (rows before `from_s` included).
    pub ticks_stepped: u64,
    /// Of those, ticks bridged over missing samples.
    pub bridged_ticks: u64,
    /// Rows written to recording.csv.
    pub rows_written: u64,
    /// The time window written, s (`None`: from the start / to the end).
    pub from_s: Option<f64>,
    /// End of the window, s.
    pub to_s: Option<f64>,
    /// Ticks stepped per second of wall time (reading, observer, writing).
    pub samples_per_s: f64,
    /// Reader and replay warnings.
    pub warnings: Vec<String>,
    /// Recording inputs: replayed minus recorded estimates.
    pub change_from_recorded: Option<ChangeFromRecorded>,
}

/// The replay's `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplaySummary {
    /// `replay`.
    pub experiment: String,
    /// One line: input, config, variant.
    pub description: String,
    /// Ticks covered by the rows written: last tick - first tick + 1.
    pub ticks: u64,
    /// Rows written.
    pub frames: u64,
    /// Always 0 (a replay drops nothing).
    pub dropped_frames: u64,
    /// Last t_s - first t_s of the rows written, s.
    pub duration_s: f64,
    /// Wall time of the replay, s.
    pub wall_time_s: f64,
    /// Input time replayed per second of wall time.
    pub realtime_factor: f64,
    /// The channel replayed.
    pub channels: Vec<ChannelSummary>,
    /// How the replay ran.
    pub replay: ReplayInfo,
}

/// The streaming accumulator of the summary.
#[derive(Debug, Clone)]
pub(crate) struct Accumulator {
    windows: Vec<(Window, bool, ErrAcc, ErrAcc, ErrAcc)>,
    change: Option<(u64, DiffAcc, DiffAcc, DiffAcc)>,
    frames: u64,
    first: Option<(u64, f64)>,
    last: (u64, f64),
    peak_u: f64,
}

impl Accumulator {
    /// `windows` empty: one window over every row written.
    pub fn new(windows: &[Window]) -> Self {
        let windows = if windows.is_empty() {
            vec![(
                Window {
                    name: "replay".into(),
                    t_start_s: f64::NEG_INFINITY,
                    t_end_s: f64::INFINITY,
                },
                true,
                ErrAcc::default(),
                ErrAcc::default(),
                ErrAcc::default(),
            )]
        } else {
            windows
                .iter()
                .map(|w| {
                    (
                        w.clone(),
                        false,
                        ErrAcc::default(),
                        ErrAcc::default(),
                        ErrAcc::default(),
                    )
                })
                .collect()
        };
        Accumulator {
            windows,
            change: None,
            frames: 0,
            first: None,
            last: (0, 0.0),
            peak_u: 0.0,
        }
    }

    /// One row written; `recorded` = the input recording's (y_hat, F_hat, y_hat_qs).
    pub fn push(&mut self, f: &selfsense_telemetry::Frame, recorded: Option<[f64; 3]>) {
        self.frames += 1;
        self.first.get_or_insert((f.tick, f.t_s));
        self.last = (f.tick, f.t_s);
        if f.u_v.abs() > self.peak_u || f.u_v.is_nan() {
            self.peak_u = f.u_v.abs();
        }
        for (w, _, ey, ef, eq) in &mut self.windows {
            if f.t_s >= w.t_start_s && f.t_s <= w.t_end_s {
                ey.push(f.y_hat_m, f.y_true_m);
                ef.push(f.f_hat_n, f.f_true_n);
                eq.push(f.y_hat_qs_m, f.y_true_m);
            }
        }
        if let Some([y, fh, q]) = recorded {
            let c = self.change.get_or_insert((
                0,
                DiffAcc::default(),
                DiffAcc::default(),
                DiffAcc::default(),
            ));
            c.0 += 1;
            c.1.push(f.y_hat_m, y);
            c.2.push(f.f_hat_n, fh);
            c.3.push(f.y_hat_qs_m, q);
        }
    }

    /// Rows pushed.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The summary's numbers: (ticks, duration, channel summary, change).
    pub fn finish(&self, channel: u8) -> (u64, f64, ChannelSummary, Option<ChangeFromRecorded>) {
        let (ticks, duration) = match self.first {
            Some((k0, t0)) => (self.last.0.saturating_sub(k0) + 1, self.last.1 - t0),
            None => (0, 0.0),
        };
        let error_windows = self
            .windows
            .iter()
            .map(|(w, default, ey, ef, eq)| {
                let mut w = w.clone();
                if *default {
                    w.t_start_s = self.first.map_or(0.0, |f| f.1);
                    w.t_end_s = self.last.1;
                }
                WindowErrors {
                    window: w,
                    y_error_m: ey.finish(),
                    f_error_n: ef.finish(),
                    y_qs_error_m: eq.finish(),
                }
            })
            .collect();
        let change = self.change.map(|(rows, y, f, q)| ChangeFromRecorded {
            rows,
            y_hat_m: y.finish(),
            f_hat_n: f.finish(),
            y_hat_qs_m: q.finish(),
        });
        (
            ticks,
            duration,
            ChannelSummary {
                channel,
                frames: self.frames,
                peak_abs_u_v: self.peak_u,
                steps: Vec::new(),
                error_windows,
            },
            change,
        )
    }
}
