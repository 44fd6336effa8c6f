//! The payloads the daemon reports: status, limits, loop timing, watch frames.
//!
//! All values are SI, with the unit in the field name (`y_hat_m`, `f_hat_n`, `u_v`).
//! A non-finite float (an estimator that diverged) is sent as JSON `null` and read back as NaN.

use serde::{Deserialize, Serialize};

use selfsense_telemetry::{Frame, Mode as TelemetryMode};

use crate::request::Mode;
pub use selfsense_telemetry::nan_as_null;
pub use selfsense_telemetry::timing::{LatencySummary, LoopTiming, RealtimeGrant};

/// The loop's lifecycle (ros2_control's states).
///
/// `configured`: the plan is validated and the hardware opened, outputs held at 0 V.
/// `inactive`: the RT thread runs and observes, outputs at 0 V. `active`: the loop drives the
/// outputs. `fault`: the loop stopped driving, the outputs ramped to 0 V; `reason` says why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "kebab-case")]
pub enum LoopState {
    /// Plan validated, hardware opened, loop not started.
    Configured,
    /// Loop running, outputs at 0 V.
    Inactive,
    /// Loop running and driving the outputs.
    Active,
    /// Loop stopped after a fault.
    Fault {
        /// What happened, e.g. "5 consecutive overruns (limit 3)".
        reason: String,
    },
}

/// The observer's contact state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContactState {
    /// Free motion: y_hat = Delta * y_s_free.
    Free,
    /// In contact: the force terms enter y_hat.
    Contact,
}

/// What a channel's latest frame says of its references, estimates and voltages: the part a
/// status report's channel and a watch frame's channel share (both carry these fields
/// flattened, at the top level of the channel's object).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChannelSignals {
    /// Displacement reference, m; `None` when not in control mode (or not finite).
    pub y_ref_m: Option<f64>,
    /// Force reference, N; `None` when not in force mode (or not finite).
    #[serde(default)]
    pub f_ref_n: Option<f64>,
    /// Estimated displacement, m.
    #[serde(with = "nan_as_null")]
    pub y_hat_m: f64,
    /// Estimated force, N.
    #[serde(with = "nan_as_null")]
    pub f_hat_n: f64,
    /// Voltage on the piezo U, V.
    #[serde(with = "nan_as_null")]
    pub u_v: f64,
    /// Charge-amplifier output U_o, V.
    #[serde(with = "nan_as_null")]
    pub uo_v: f64,
}

impl ChannelSignals {
    /// The signals of frame `f`: the displacement reference only in control, the force
    /// reference only in force mode, each only when finite (a non-finite one would be sent
    /// as `null` anyway).
    pub fn of(f: &Frame) -> Self {
        Self {
            y_ref_m: (f.mode == TelemetryMode::Control && f.y_ref_m.is_finite())
                .then_some(f.y_ref_m),
            f_ref_n: (f.mode == TelemetryMode::Force && f.f_ref_n.is_finite()).then_some(f.f_ref_n),
            y_hat_m: f.y_hat_m,
            f_hat_n: f.f_hat_n,
            u_v: f.u_v,
            uo_v: f.uo_v,
        }
    }
}

/// One channel in a status report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelStatus {
    /// Channel index.
    pub channel: u8,
    /// What the channel does.
    pub mode: Mode,
    /// The estimator's contact state.
    pub contact: ContactState,
    /// Contact weight c in [0, 1] (ramps during the blend).
    #[serde(with = "nan_as_null")]
    pub contact_weight: f64,
    /// References, estimates, U and U_o (on the wire: fields of this object).
    #[serde(flatten)]
    pub signals: ChannelSignals,
    /// Why this channel is in fault (output ramped to 0 V and held), if it is.
    pub fault: Option<String>,
    /// Where this finger is in a grasp (`approach`, `touched`, `squeeze`, `held`,
    /// `slipped`, `no-object`, `no-object (returning)`, `releasing`); `None`: no grasp.
    #[serde(default)]
    pub grasp: Option<String>,
}

/// The loop's latency histograms, the answer to `latency-histograms`: every non-empty bucket
/// as `[lowest ns, highest ns, count]`, in increasing order. The counts only grow, so two
/// answers taken apart give, bucket by bucket, the distribution of the ticks between them
/// (`scripts/soak.sh` compares the ticks during a client flood with the others this way).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LatencyHistograms {
    /// The tick period, ns.
    pub period_ns: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that ended after the next deadline.
    pub overruns: u64,
    /// Wake-up lateness buckets.
    pub wake_lateness: Vec<[u64; 3]>,
    /// Compute-time buckets.
    pub compute: Vec<[u64; 3]>,
}

/// Recorder state.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordingInfo {
    /// File being written.
    pub path: String,
    /// Its format.
    pub format: crate::request::RecordFormat,
}

/// The answer to `status`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    /// Lifecycle state.
    pub loop_state: LoopState,
    /// Loop rate, Hz.
    pub sample_rate_hz: f64,
    /// One entry per channel.
    pub channels: Vec<ChannelStatus>,
    /// Loop timing, when the loop has run.
    pub timing: Option<LoopTiming>,
    /// Real-time grants of the loop thread, when it was started.
    pub realtime: Option<RealtimeGrant>,
    /// The recorder, when recording.
    pub recording: Option<RecordingInfo>,
    /// Telemetry frames dropped because the ring was full.
    pub telemetry_dropped: u64,
    /// The daemon's backend (`sim`, `comedi`).
    #[serde(default)]
    pub backend: String,
    /// Ticks run so far (the loop's heartbeat).
    #[serde(default)]
    pub ticks: u64,
    /// Each channel's mode in the latest frame the logger read, `fault` included
    /// (`channels[i].mode` says `off` for a faulted channel).
    #[serde(default)]
    pub modes: Vec<String>,
    /// The tick of the latest frame the logger read, which the channel rows and `modes` come
    /// from (`ticks` minus this: how far the logger is behind the loop; a loaded machine can
    /// leave it a second of frames behind without losing one, the ring holds 3 s).
    #[serde(default)]
    pub frames_tick: Option<u64>,
    /// Why the recording stopped, when it did on an error (a full disk).
    #[serde(default)]
    pub recording_error: Option<String>,
    /// The last recording closed, if any.
    #[serde(default)]
    pub last_recording: Option<String>,
    /// The HDF5 file written next to the CSV, when recording with `format = hdf5`.
    #[serde(default)]
    pub recording_hdf5: Option<String>,
    /// Each channel's self-calibration in brief (`calibration show` has the parameters).
    #[serde(default)]
    pub calibration: Vec<CalibrationBrief>,
    /// Debug: the compute delay spun in every tick, us (0: none).
    #[serde(default)]
    pub compute_delay_us: u64,
    /// Debug: the logger's sleep after every batch, ms (0: none).
    #[serde(default)]
    pub logger_stall_ms: u64,
    /// The simulated plant's fault table per channel, as set (`sim-fault`) or configured;
    /// an object with `source` (`config` or `command`), `faults`, `origin`, `at_tick`, or
    /// null where none is set.
    #[serde(default)]
    pub sim_faults: Vec<serde_json::Value>,
}

/// One channel's self-calibration in the status.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CalibrationBrief {
    /// The model has an `[observer.calibration]`.
    pub configured: bool,
    /// Learning is on.
    pub enabled: bool,
    /// When it learns: `declared-free` or `auto-free` (empty when not configured).
    pub learns: String,
    /// Updates since start or the last reset.
    pub updates: u64,
    /// Whether the corrections apply ([`ChannelCalibration::applied_text`]).
    #[serde(default)]
    pub applies: String,
}

/// The answer to `limits` (read only: the hard limit is set by the config file alone).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Hard limit of |U| at the piezo, V.
    pub u_max_v: f64,
    /// Slew limit of U, V/s.
    pub slew_v_per_s: f64,
    /// Lowest displacement reference accepted, m.
    pub y_ref_min_m: f64,
    /// Highest displacement reference accepted, m.
    pub y_ref_max_m: f64,
    /// Ramp-down rate on stop or fault, V/s.
    pub ramp_down_v_per_s: f64,
    /// Largest |F_ref| of the force mode, N (`None`: the model has no force control).
    #[serde(default)]
    pub f_ref_max_n: Option<f64>,
}

/// The answer to `calibration show`: the free-motion self-calibration of each channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReport {
    /// One entry per channel asked for.
    pub channels: Vec<ChannelCalibration>,
}

/// The self-calibration of one channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelCalibration {
    /// Channel index.
    pub channel: u8,
    /// The model has an `[observer.calibration]` (false: nothing else is meaningful).
    pub configured: bool,
    /// Learning is on.
    pub enabled: bool,
    /// When it learns: `declared-free` or `auto-free`.
    pub learns: String,
    /// Updates (1 ms blocks learnt from) since start or the last reset.
    pub updates: u64,
    /// The parameters: each play's relative weight correction, each lag's coefficient (a
    /// fraction of alpha d_p), the leakage's relative correction.
    pub parameters: Vec<CalibrationParameter>,
    /// The excitation check: seconds of free motion with the voltage moving learnt from.
    #[serde(default)]
    pub excited_s: f64,
    /// How many of those seconds the corrections wait for.
    #[serde(default)]
    pub apply_after_s: f64,
    /// The weight the corrections apply with: 0 before the excitation check passes, 1 once
    /// faded in.
    #[serde(default)]
    pub applied: f64,
}

impl ChannelCalibration {
    /// Whether the corrections apply: `applied`, `fading in (40 %)`, or `applies after 20 s
    /// of free moves (12.3 s so far)`.
    pub fn applied_text(&self) -> String {
        if self.applied >= 1.0 {
            "applied".to_string()
        } else if self.applied > 0.0 {
            format!("fading in ({:.0} %)", 100.0 * self.applied)
        } else {
            format!(
                "applies after {:.0} s of free moves ({:.1} s so far)",
                self.apply_after_s, self.excited_s
            )
        }
    }
}

/// One adapted parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationParameter {
    /// `play[i]`, `lag 2 s`, `leakage`.
    pub name: String,
    /// Its value (relative; 0: the model file's).
    pub value: f64,
    /// Its standard deviation (the filter's confidence; the prior is the bound).
    pub sd: f64,
}

/// A channel's self-calibration in a watch frame, as the loop last published it (at most
/// 0.1 s old): what `calibration show` says, without the names, so that a script can follow
/// the parameters converge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WatchCalibration {
    /// Learning is on.
    pub enabled: bool,
    /// Updates (1 ms blocks learnt from) since start or the last reset.
    pub updates: u64,
    /// Seconds of free motion with the voltage moving learnt from (the excitation check).
    #[serde(with = "nan_as_null")]
    pub excited_s: f64,
    /// The weight the corrections apply with: 0 before the check passes, 1 once faded in.
    #[serde(with = "nan_as_null")]
    pub applied: f64,
    /// The parameters' values, in the order of `calibration show`'s parameters (each play's
    /// relative weight correction, each lag's coefficient, the leakage's relative
    /// correction).
    pub values: Vec<f64>,
    /// Their standard deviations, in the same order.
    pub sd: Vec<f64>,
}

impl WatchCalibration {
    /// A few words for a live view: `cal applied`, `cal fading in 40 %`, `cal learning
    /// 12.3 s` (before the excitation check passes) or `cal off`.
    pub fn brief(&self) -> String {
        if !self.enabled && self.applied <= 0.0 {
            "cal off".to_string()
        } else if self.applied >= 1.0 {
            "cal applied".to_string()
        } else if self.applied > 0.0 {
            format!("cal fading in {:.0} %", 100.0 * self.applied)
        } else {
            format!("cal learning {:.1} s", self.excited_s)
        }
    }
}

/// One channel of a watch frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WatchChannel {
    /// Channel index.
    pub channel: u8,
    /// References, estimates, U and U_o (on the wire: fields of this object).
    #[serde(flatten)]
    pub signals: ChannelSignals,
    /// Contact state.
    pub contact: ContactState,
    /// The channel's self-calibration (`None`: its model has none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<WatchCalibration>,
}

/// A frame streamed to a `watch` subscriber (decimated from the loop's telemetry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WatchFrame {
    /// Tick index of the sample.
    pub tick: u64,
    /// Loop time of the sample, s.
    #[serde(with = "nan_as_null")]
    pub t_s: f64,
    /// One entry per channel.
    pub channels: Vec<WatchChannel>,
    /// Telemetry frames dropped since the previous frame sent to this subscriber.
    pub dropped: u64,
}
