//! Per-experiment metrics computed in one streaming pass over the frames, in memory bounded
//! by the number of channels and windows.
//!
//! Step metrics (for each [`StepWindow`] and channel), of `y_true_m` if it is finite on every
//! row of the window (the simulated plant), else of `y_hat_m` (the bench), against the step's
//! target `to_m`:
//! - overshoot, percent of the step: `100 * max(0, max over the window of (y - to) * sign(to - from)) / |to - from|`;
//! - 2 % settling time: from `t_start_s` to the moment after which `|y - to| <= 0.02 |to - from|`
//!   holds up to `t_end_s`, linearly interpolated between the last sample outside the band and
//!   the next one; `None` if the last sample is outside;
//! - steady-state error: the mean of `y - to` over the window's last `steady_s` seconds.
//!
//! Estimation errors (for each [`Window`] and channel): max |e|, RMS and mean of
//! `e = y_hat - y_true` and of `e = F_hat - F_true`, over the rows whose truth is finite.
//!
//! Also: peak |U| per channel, ticks, frames, dropped frames, and the caller's wall time.

use serde::{Deserialize, Serialize};

use selfsense_telemetry::Frame;

/// A step to evaluate: the reference goes from `from_m` to `to_m` at `t_start_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepWindow {
    /// When the step is applied, seconds.
    pub t_start_s: f64,
    /// End of the evaluation window, seconds (the next step, or the end of the run).
    pub t_end_s: f64,
    /// Displacement before the step, metres.
    pub from_m: f64,
    /// Target displacement, metres.
    pub to_m: f64,
    /// Length of the steady-state window at the end, seconds (default: a tenth of the window).
    #[serde(default)]
    pub steady_s: Option<f64>,
}

/// A named time window for the estimation errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// Name shown in the summary.
    pub name: String,
    /// Start, seconds.
    pub t_start_s: f64,
    /// End, seconds.
    pub t_end_s: f64,
}

/// What to evaluate, given by the experiment runner.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MetricsSpec {
    /// Steps.
    #[serde(default)]
    pub steps: Vec<StepWindow>,
    /// Estimation error windows.
    #[serde(default)]
    pub error_windows: Vec<Window>,
}

/// An invalid [`MetricsSpec`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// A window is empty, reversed or not finite.
    #[error("{what} {index}: window [{t_start_s}, {t_end_s}] s is empty or not finite")]
    BadWindow {
        /// "step" or "error window".
        what: &'static str,
        /// 0-based index.
        index: usize,
        /// Start.
        t_start_s: f64,
        /// End.
        t_end_s: f64,
    },
    /// A step with `from_m == to_m` or non-finite levels.
    #[error("step {index}: from {from_m} m to {to_m} m is not a step")]
    BadStep {
        /// 0-based index.
        index: usize,
        /// From.
        from_m: f64,
        /// To.
        to_m: f64,
    },
    /// A steady-state window that is not positive or longer than its step window.
    #[error("step {index}: steady_s = {steady_s} s must be positive and at most the window")]
    BadSteady {
        /// 0-based index.
        index: usize,
        /// The value.
        steady_s: f64,
    },
}

impl MetricsSpec {
    /// Checks the windows and steps.
    pub fn validate(&self) -> Result<(), SpecError> {
        for (index, s) in self.steps.iter().enumerate() {
            if !(s.t_start_s.is_finite() && s.t_end_s.is_finite() && s.t_end_s > s.t_start_s) {
                return Err(SpecError::BadWindow {
                    what: "step",
                    index,
                    t_start_s: s.t_start_s,
                    t_end_s: s.t_end_s,
                });
            }
            if !(s.from_m.is_finite() && s.to_m.is_finite() && s.from_m != s.to_m) {
                return Err(SpecError::BadStep {
                    index,
                    from_m: s.from_m,
                    to_m: s.to_m,
                });
            }
            if let Some(w) = s.steady_s {
                if !(w > 0.0 && w <= s.t_end_s - s.t_start_s) {
                    return Err(SpecError::BadSteady { index, steady_s: w });
                }
            }
        }
        for (index, w) in self.error_windows.iter().enumerate() {
            if !(w.t_start_s.is_finite() && w.t_end_s.is_finite() && w.t_end_s > w.t_start_s) {
                return Err(SpecError::BadWindow {
                    what: "error window",
                    index,
                    t_start_s: w.t_start_s,
                    t_end_s: w.t_end_s,
                });
            }
        }
        Ok(())
    }
}

/// The metrics of one step on one channel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepMetrics {
    /// The step, as specified.
    pub step: StepWindow,
    /// The signal evaluated: `"y_true_m"` or `"y_hat_m"`.
    pub signal: &'static str,
    /// Rows in the window.
    pub samples: u64,
    /// Overshoot, percent of the step (0 if the signal never passes the target).
    pub overshoot_pct: Option<f64>,
    /// 2 % settling time from the step, seconds; `None` if not settled at the window's end.
    pub settling_time_s: Option<f64>,
    /// Mean of y - to over the steady-state window, metres.
    pub steady_state_error_m: Option<f64>,
    /// The same, percent of the step.
    pub steady_state_error_pct: Option<f64>,
}

/// Max |e|, RMS and mean of an error signal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Rows with a finite truth.
    pub samples: u64,
    /// Max |e| (`None` without samples).
    pub max_abs: Option<f64>,
    /// sqrt(mean(e^2)).
    pub rms: Option<f64>,
    /// mean(e).
    pub mean: Option<f64>,
}

/// The estimation errors of one window on one channel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorMetrics {
    /// The window, as specified.
    pub window: Window,
    /// y_hat - y_true, metres.
    pub y_error_m: ErrorStats,
    /// F_hat - F_true, newtons.
    pub f_error_n: ErrorStats,
}

/// One channel's metrics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelSummary {
    /// The channel.
    pub channel: u8,
    /// Rows of this channel.
    pub frames: u64,
    /// max |U| over the whole recording, volts.
    pub peak_abs_u_v: f64,
    /// One entry per spec step.
    pub steps: Vec<StepMetrics>,
    /// One entry per spec error window.
    pub error_windows: Vec<ErrorMetrics>,
}

/// The summary of an experiment (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Ticks covered: last tick - first tick + 1.
    pub ticks: u64,
    /// Rows.
    pub frames: u64,
    /// Frames dropped by the ring (sum of `Frame::dropped`).
    pub dropped_frames: u64,
    /// Simulated or recorded time: last t_s - first t_s, seconds.
    pub duration_s: f64,
    /// Wall-clock time of the run, seconds (from the caller).
    pub wall_time_s: f64,
    /// Per channel, in channel order.
    pub channels: Vec<ChannelSummary>,
    /// What the reader found wrong in the rows (cut lines, unexplained gaps, duplicated rows,
    /// unknown channels, non-physical values); all zero for a whole recording and for a run
    /// summarised as it goes.
    pub anomalies: selfsense_record::Anomalies,
    /// The reader's warnings, one per anomaly up to a limit.
    pub warnings: Vec<String>,
    /// What the first grasp did, per finger (empty: no grasp in the recording).
    pub grasp: Vec<crate::grasp::FingerGrasp>,
    /// The largest difference of the fingers' held forces, % of the grasp force (None:
    /// fewer than two fingers held).
    pub grasp_force_difference_pct: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
struct StepAcc {
    n: u64,
    peak: f64,
    last_out: Option<(f64, f64)>,
    settled_at: Option<f64>,
    ss_sum: f64,
    ss_n: u64,
}

impl StepAcc {
    const NEW: StepAcc = StepAcc {
        n: 0,
        peak: f64::NEG_INFINITY,
        last_out: None,
        settled_at: None,
        ss_sum: 0.0,
        ss_n: 0,
    };

    fn push(&mut self, s: &StepWindow, steady_from: f64, t: f64, y: f64) {
        let step = s.to_m - s.from_m;
        let band = 0.02 * step.abs();
        self.n += 1;
        self.peak = self.peak.max((y - s.to_m) * step.signum());
        let e = (y - s.to_m).abs() - band;
        // A non-finite sample counts as outside the band.
        if e > 0.0 || e.is_nan() {
            self.last_out = Some((t, e));
            self.settled_at = None;
        } else if self.settled_at.is_none() {
            self.settled_at = Some(match self.last_out {
                Some((t0, e0)) if e0.is_finite() => t0 + (t - t0) * e0 / (e0 - e),
                Some(_) => t,
                None => s.t_start_s,
            });
        }
        if t >= steady_from {
            self.ss_sum += y - s.to_m;
            self.ss_n += 1;
        }
    }

    fn finish(&self, s: &StepWindow, signal: &'static str) -> StepMetrics {
        let step = s.to_m - s.from_m;
        let ss = (self.ss_n > 0).then(|| self.ss_sum / self.ss_n as f64);
        StepMetrics {
            step: s.clone(),
            signal,
            samples: self.n,
            overshoot_pct: (self.n > 0).then(|| 100.0 * self.peak.max(0.0) / step.abs()),
            settling_time_s: self.settled_at.map(|t| t - s.t_start_s),
            steady_state_error_m: ss,
            steady_state_error_pct: ss.map(|e| 100.0 * e / step.abs()),
        }
    }
}

/// Accumulates [`ErrorStats`] of `estimate - truth` one sample at a time (samples whose
/// truth is not finite are skipped). Shared by the recording metrics and the replay.
#[derive(Debug, Clone, Copy, Default)]
pub struct ErrorAccumulator {
    n: u64,
    max_abs: f64,
    sum: f64,
    sum_sq: f64,
}

impl ErrorAccumulator {
    /// Adds one sample.
    pub fn push(&mut self, est: f64, truth: f64) {
        if truth.is_finite() {
            let e = est - truth;
            self.n += 1;
            // NaN in the estimate makes the max NaN: it must show.
            self.max_abs = if e.abs() > self.max_abs || e.is_nan() {
                e.abs()
            } else {
                self.max_abs
            };
            self.sum += e;
            self.sum_sq += e * e;
        }
    }

    /// The statistics so far.
    pub fn finish(&self) -> ErrorStats {
        let n = self.n as f64;
        ErrorStats {
            samples: self.n,
            max_abs: (self.n > 0).then_some(self.max_abs),
            rms: (self.n > 0).then(|| (self.sum_sq / n).sqrt()),
            mean: (self.n > 0).then(|| self.sum / n),
        }
    }
}

#[derive(Debug, Clone)]
struct ChannelAcc {
    channel: u8,
    frames: u64,
    peak_u: f64,
    /// Per step: (y_true accumulator, y_hat accumulator, y_true finite on every row).
    steps: Vec<(StepAcc, StepAcc, bool)>,
    errors: Vec<(ErrorAccumulator, ErrorAccumulator)>,
}

/// The streaming accumulator: [`Metrics::push`] every frame, then [`Metrics::finish`].
#[derive(Debug, Clone)]
pub struct Metrics {
    spec: MetricsSpec,
    steady_from: Vec<f64>,
    channels: Vec<ChannelAcc>,
    frames: u64,
    dropped: u64,
    first: Option<(u64, f64)>,
    last: (u64, f64),
    grasp: crate::grasp::GraspAcc,
}

impl Metrics {
    /// Validates the spec and starts.
    pub fn new(spec: MetricsSpec) -> Result<Self, SpecError> {
        spec.validate()?;
        let steady_from = spec
            .steps
            .iter()
            .map(|s| s.t_end_s - s.steady_s.unwrap_or(0.1 * (s.t_end_s - s.t_start_s)))
            .collect();
        Ok(Metrics {
            spec,
            steady_from,
            channels: Vec::new(),
            frames: 0,
            dropped: 0,
            first: None,
            last: (0, 0.0),
            grasp: crate::grasp::GraspAcc::default(),
        })
    }

    /// Accounts one frame (frames in time order).
    pub fn push(&mut self, f: &Frame) {
        self.grasp.push(f);
        self.frames += 1;
        self.dropped += u64::from(f.dropped);
        if self.first.is_none() {
            self.first = Some((f.tick, f.t_s));
        }
        self.last = (self.last.0.max(f.tick), f.t_s);
        let ci = match self.channels.iter().position(|c| c.channel == f.channel) {
            Some(i) => i,
            None => {
                self.channels.push(ChannelAcc {
                    channel: f.channel,
                    frames: 0,
                    peak_u: 0.0,
                    steps: vec![(StepAcc::NEW, StepAcc::NEW, true); self.spec.steps.len()],
                    errors: vec![Default::default(); self.spec.error_windows.len()],
                });
                self.channels.sort_by_key(|c| c.channel);
                self.channels
                    .iter()
                    .position(|c| c.channel == f.channel)
                    .unwrap_or(0)
            }
        };
        let c = &mut self.channels[ci];
        c.frames += 1;
        if f.u_v.abs() > c.peak_u || f.u_v.is_nan() {
            c.peak_u = f.u_v.abs();
        }
        let t = f.t_s;
        for (k, s) in self.spec.steps.iter().enumerate() {
            if t >= s.t_start_s && t <= s.t_end_s {
                let (a_true, a_hat, all_true) = &mut c.steps[k];
                if f.y_true_m.is_finite() {
                    a_true.push(s, self.steady_from[k], t, f.y_true_m);
                } else {
                    *all_true = false;
                }
                a_hat.push(s, self.steady_from[k], t, f.y_hat_m);
            }
        }
        for (k, w) in self.spec.error_windows.iter().enumerate() {
            if t >= w.t_start_s && t <= w.t_end_s {
                c.errors[k].0.push(f.y_hat_m, f.y_true_m);
                c.errors[k].1.push(f.f_hat_n, f.f_true_n);
            }
        }
    }

    /// The summary; `wall_time_s` is the run's wall-clock time, measured by the caller.
    pub fn finish(self, wall_time_s: f64) -> Summary {
        let grasp = self.grasp.finish();
        let (ticks, duration_s) = match self.first {
            Some((t0, s0)) => ((self.last.0 - t0).saturating_add(1), self.last.1 - s0),
            None => (0, 0.0),
        };
        let channels = self
            .channels
            .iter()
            .map(|c| ChannelSummary {
                channel: c.channel,
                frames: c.frames,
                peak_abs_u_v: c.peak_u,
                steps: self
                    .spec
                    .steps
                    .iter()
                    .zip(&c.steps)
                    .map(|(s, (a_true, a_hat, all_true))| {
                        if *all_true && a_true.n > 0 {
                            a_true.finish(s, "y_true_m")
                        } else {
                            a_hat.finish(s, "y_hat_m")
                        }
                    })
                    .collect(),
                error_windows: self
                    .spec
                    .error_windows
                    .iter()
                    .zip(&c.errors)
                    .map(|(w, (ey, ef))| ErrorMetrics {
                        window: w.clone(),
                        y_error_m: ey.finish(),
                        f_error_n: ef.finish(),
                    })
                    .collect(),
            })
            .collect();
        Summary {
            ticks,
            frames: self.frames,
            dropped_frames: self.dropped,
            duration_s,
            wall_time_s,
            channels,
            anomalies: selfsense_record::Anomalies::default(),
            warnings: Vec::new(),
            grasp_force_difference_pct: crate::grasp::force_difference_pct(&grasp),
            grasp,
        }
    }
}

/// Errors of [`summarize_recording`].
#[derive(Debug, thiserror::Error)]
pub enum SummarizeError {
    /// The spec is invalid.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The recording could not be read.
    #[error(transparent)]
    Read(#[from] selfsense_record::ReadError),
}

/// Computes the summary of a recording file in one streaming pass.
pub fn summarize_recording(
    csv: &std::path::Path,
    spec: MetricsSpec,
    wall_time_s: f64,
) -> Result<Summary, SummarizeError> {
    let mut m = Metrics::new(spec)?;
    let mut reader = selfsense_record::RecordingReader::open(csv)?;
    while let Some(f) = reader.read_frame()? {
        m.push(&f);
    }
    let mut s = m.finish(wall_time_s);
    s.anomalies = reader.anomalies();
    s.warnings = reader.warnings().to_vec();
    Ok(s)
}
