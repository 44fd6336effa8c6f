//! selfsense configuration: the actuator model file (observer, controller, limits of one
//! piezo cantilever, see `config/paper-actuator.toml`) parsed from TOML and validated into an
//! [`ActuatorPlan`] before anything touches hardware.
//! Workspace crates it depends on: `dsp`, `observer`, `control`. Never on the RT thread: plans
//! are built and checked before the loop starts.
//!
//! Two stages, as in ripgrep's argument handling: [`RawActuator`] is what the file says
//! (serde, unknown keys refused), [`ActuatorPlan`] is what the loop can run (SI units, every
//! filter discretised and checked stable by building it once). Every error names the file and
//! the key path (`piezo.dynamics.den[1]`), and says what was expected.
//!
//! Command-line overrides (`--set observer.contact.mode=free`) are applied to the parsed TOML
//! tree before validation, so they get exactly the same checks.
#![forbid(unsafe_code)]

pub mod edit;

use std::path::{Path, PathBuf};

use selfsense_control::{ControllerSpec, OutputLimits};
use selfsense_dsp::{ContinuousTf, Discretisation};
use selfsense_observer::{
    ChargeAmpInput, ContactMode, ContactParams, DynamicsForm, FastContactParams, FilterSpec,
    ForceCorrection, ObserverParams,
};
use serde::Deserialize;

/// How a TOML file of this project is refused: unreadable, malformed, or a value out of
/// its range, always with the file and (for a value) the key path. The actuator model, the
/// daemon config and the experiment files share it.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The TOML is malformed or a key is unknown, missing or of the wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line, column and key).
        message: String,
    },
    /// A value is out of its allowed range or inconsistent with another.
    #[error("{path}: {key}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key path, e.g. `piezo.d_p_um_per_v`.
        key: String,
        /// What is wrong and what is allowed.
        message: String,
    },
}

/// The largest config, model or experiment file read, bytes (the shipped ones are under
/// 16 KiB).
pub const MAX_CONFIG_FILE_BYTES: u64 = 4 << 20;

/// Reads the regular file `path` whole, at most `max_bytes`: a directory, a device
/// (`/dev/zero`), a FIFO or a socket is refused before it is opened (opening a FIFO would
/// block, reading `/dev/zero` would never end), and the read stops at `max_bytes + 1`
/// whatever the file grows to meanwhile. Errors say why, never what the file holds.
pub fn read_regular_file(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    use std::io::Read;
    let kind = |m: &std::fs::Metadata| {
        use std::os::unix::fs::FileTypeExt;
        let t = m.file_type();
        if t.is_dir() {
            "a directory"
        } else if t.is_char_device() {
            "a character device"
        } else if t.is_block_device() {
            "a block device"
        } else if t.is_fifo() {
            "a FIFO"
        } else if t.is_socket() {
            "a socket"
        } else {
            "not a regular file"
        }
    };
    let refuse = |what: &str| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{what}, not a regular file: refused"),
        )
    };
    let too_big = || {
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("larger than {max_bytes} bytes: refused"),
        )
    };
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(refuse(kind(&meta)));
    }
    if meta.len() > max_bytes {
        return Err(too_big());
    }
    let file = std::fs::File::open(path)?;
    // The path may have been replaced between the two looks: check what was opened.
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(refuse(kind(&meta)));
    }
    let mut bytes = Vec::new();
    file.take(max_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_big());
    }
    String::from_utf8(bytes).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "not UTF-8 text (invalid byte at {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

impl FileError {
    /// Reads `path` whole: a regular file of at most [`MAX_CONFIG_FILE_BYTES`]
    /// ([`read_regular_file`]).
    pub fn read(path: &Path) -> Result<String, FileError> {
        read_regular_file(path, MAX_CONFIG_FILE_BYTES).map_err(|source| FileError::Io {
            path: path.to_owned(),
            source,
        })
    }

    /// A parser's error in `path`.
    pub fn parse(path: &Path, e: impl std::fmt::Display) -> FileError {
        FileError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        }
    }

    /// The value at `key` in `path` is refused.
    pub fn invalid(path: &Path, key: &str, message: impl Into<String>) -> FileError {
        FileError::Invalid {
            path: path.to_owned(),
            key: key.to_owned(),
            message: message.into(),
        }
    }
}

/// The longest stop allowed, s: `limits.u_max_v / limits.ramp_down_v_per_s` (a stop or a
/// fault from the hard voltage limit ramps to 0 V within this time).
pub const MAX_STOP_S: f64 = 10.0;

/// An error in an actuator model file, with where it is.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable, malformed, or a value refused.
    #[error(transparent)]
    File(#[from] FileError),
    /// A `--set key=value` override is malformed.
    #[error("override `{text}`: {message}")]
    Override {
        /// The override as given.
        text: String,
        /// What is wrong.
        message: String,
    },
}

/// A transfer function as written in a config file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFilter {
    /// Leading gain.
    pub gain: f64,
    /// Numerator factors, highest power first.
    #[serde(default)]
    pub num: Vec<Vec<f64>>,
    /// Denominator factors, highest power first.
    #[serde(default)]
    pub den: Vec<Vec<f64>>,
    /// `zoh`, `tustin` or `tustin-prewarp`.
    pub discretisation: String,
    /// Prewarp frequency, rad/s (with `tustin-prewarp` only).
    pub prewarp_rad_s: Option<f64>,
}

/// `[piezo]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPiezo {
    /// d_p, um/V.
    pub d_p_um_per_v: f64,
    /// s_p, um/mN.
    pub s_p_um_per_mn: f64,
    /// alpha, C/m.
    pub alpha_c_per_m: f64,
    /// beta, nC/mN.
    pub beta_nc_per_mn: f64,
    /// D(s).
    pub dynamics: RawFilter,
}

/// `[charge_amp]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawChargeAmp {
    /// C, farads.
    pub c_feedback_f: f64,
    /// C_r, farads.
    pub c_reference_f: f64,
    /// R_fp, ohms.
    pub r_leak_ohm: f64,
    /// k_DA, C/V.
    pub k_da_c_per_v: f64,
    /// tau_DA, seconds.
    pub tau_da_s: f64,
    /// Op-amp rail, volts.
    pub rail_v: f64,
    /// H(s).
    pub transfer: RawFilter,
}

/// `[hysteresis]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawHysteresis {
    /// Play thresholds, volts, increasing, the first 0.
    pub thresholds_v: Vec<f64>,
    /// One weight per play, C/V.
    pub weights_c_per_v: Vec<f64>,
}

/// `[observer.contact]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawContact {
    /// `auto`, `free` or `contact`.
    pub mode: String,
    /// mN.
    pub on_threshold_mn: f64,
    /// mN.
    pub off_threshold_mn: f64,
    /// ms.
    pub debounce_ms: f64,
    /// Hz.
    pub detect_lowpass_hz: f64,
    /// ms.
    pub blend_ms: f64,
    /// Low-pass on the force term of y_hat in contact, Hz (absent: unfiltered).
    pub force_filter_hz: Option<f64>,
    /// `[observer.contact.fast]`: the fast contact detector (absent: off).
    #[serde(default)]
    pub fast: Option<RawFastContact>,
}

/// `[observer.contact.fast]`: a second contact detector on the fast part of F_s (F_s
/// low-passed minus a slow baseline that follows it in free motion and freezes when the
/// detector arms), beside the absolute one: slowly varying model error (creep, hysteresis
/// at high voltage) does not trigger it, a touch does. Every key is optional.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFastContact {
    /// Off without removing the table (default true).
    #[serde(default = "default_true")]
    pub enabled: bool,
    /// Low-pass on F_s of the fast detector, Hz (default 300).
    #[serde(default = "default_fast_lowpass_hz")]
    pub lowpass_hz: f64,
    /// Time constant of the baseline, ms (default 100).
    #[serde(default = "default_fast_baseline_tau_ms")]
    pub baseline_tau_ms: f64,
    /// On threshold on |F_fast - baseline|, mN (default 0.08).
    #[serde(default = "default_fast_on_threshold_mn")]
    pub on_threshold_mn: f64,
    /// How long the condition must hold, ms (default 0.5).
    #[serde(default = "default_fast_debounce_ms")]
    pub debounce_ms: f64,
    /// The detector waits while |dU/dt| (low-passed at lowpass_hz) exceeds this, V/s
    /// (default 200): during a fast move the model's error in F_s changes as fast as a
    /// touch would.
    #[serde(default = "default_fast_slew_gate_v_per_s")]
    pub slew_gate_v_per_s: f64,
    /// ... and for this long after, ms (default 30).
    #[serde(default = "default_fast_holdoff_ms")]
    pub holdoff_ms: f64,
}

fn default_true() -> bool {
    true
}
fn default_fast_lowpass_hz() -> f64 {
    300.0
}
fn default_fast_baseline_tau_ms() -> f64 {
    100.0
}
fn default_fast_on_threshold_mn() -> f64 {
    0.08
}
fn default_fast_debounce_ms() -> f64 {
    0.5
}
fn default_fast_slew_gate_v_per_s() -> f64 {
    200.0
}
fn default_fast_holdoff_ms() -> f64 {
    30.0
}

/// `[observer]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawObserver {
    /// `corrected` or `paper`.
    pub force_correction: String,
    /// `loop` or `rational`.
    pub dynamics: String,
    /// What the charge amplifier's slow dynamics act on in the force channel:
    /// `quasi-static` (default) or `voltage` (the literal form of docs/model.md section 3).
    #[serde(default = "default_charge_amp_input")]
    pub charge_amp_dynamics_on: String,
    /// Contact detection.
    pub contact: RawContact,
    /// Bridge after a charge-amplifier reset, ms (default 1).
    #[serde(default = "default_settle_ms")]
    pub reset_settle_ms: f64,
    /// After the bridge, the new charge baseline is averaged over this, ms (default 5; 0:
    /// one sample).
    #[serde(default = "default_average_ms")]
    pub reset_average_ms: f64,
    /// The force a bridge holds is F_s low-passed with this time constant, ms (default 5;
    /// 0: the last sample).
    #[serde(default = "default_hold_ms")]
    pub reset_hold_ms: f64,
    /// `[observer.calibration]`: free-motion self-calibration (absent: none).
    pub calibration: Option<RawCalibration>,
}

/// `[observer.calibration]`; every key has the default of
/// `selfsense_observer::CalibrationParams::defaults`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawCalibration {
    /// Learn (false: the table is there, the corrections stay 0 until enabled).
    pub enabled: bool,
    /// Creep lags' time constants, s.
    pub lags_s: Option<Vec<f64>>,
    /// Bound of each non-linear play's correction, % of its weight.
    pub play_bound_pct: Option<f64>,
    /// Bound of the linear play's correction, %.
    pub linear_bound_pct: Option<f64>,
    /// Bound of each lag's coefficient, % of alpha d_p.
    pub lag_bound_pct: Option<f64>,
    /// Spacing of the hysteresis correction's grid plays, V (0: no correction).
    pub correction_step_v: Option<f64>,
    /// The highest grid play's threshold, V.
    pub correction_max_v: Option<f64>,
    /// Hat functions of the correction (its parameters).
    pub correction_basis: Option<usize>,
    /// Bound of each hat's weight, % of alpha d_p per grid play.
    pub correction_bound_pct: Option<f64>,
    /// Bounds of the leakage correction, % of the model's leakage: `[low, high]`.
    pub leakage_bounds_pct: Option<[f64; 2]>,
    /// Memory of the forgetting, s.
    pub memory_s: Option<f64>,
    /// Residual standard deviation per block, nC.
    pub residual_sd_nc: Option<f64>,
    /// Block length, ms (whole ticks).
    pub block_ms: Option<f64>,
    /// When to learn: `declared-free` (default) or `auto-free`.
    pub learn: Option<String>,
    /// The parameters to start from (as `selfsense calibration save` writes them).
    pub initial: Option<Vec<f64>>,
    /// The leakage's prior standard deviation, % of its half-range.
    pub leakage_prior_pct: Option<f64>,
    /// Seconds of free motion with the voltage moving before the corrections apply.
    pub apply_after_s: Option<f64>,
    /// ... or once the residual's RMS passes this, nC.
    pub apply_residual_nc: Option<f64>,
    /// How far beyond the range learnt over the corrections still follow the voltage, % of
    /// that range's span (then held: no extrapolation).
    pub extrapolate_pct: Option<f64>,
    /// ... unless the filter is sure of the extrapolation: how many of its standard
    /// deviations weigh against it (`inf`: always held).
    pub extrapolate_sd: Option<f64>,
}

fn default_charge_amp_input() -> String {
    "quasi-static".into()
}

fn default_settle_ms() -> f64 {
    1.0
}

fn default_average_ms() -> f64 {
    5.0
}

fn default_hold_ms() -> f64 {
    5.0
}

/// `[controller]`, by `kind`.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", deny_unknown_fields)]
pub enum RawController {
    /// An H-infinity (or any) transfer function K(s), error in um to volts.
    #[serde(rename = "hinf")]
    Hinf {
        /// Leading gain, V/um.
        gain_v_per_um: f64,
        /// Numerator factors.
        #[serde(default)]
        num: Vec<Vec<f64>>,
        /// Denominator factors.
        #[serde(default)]
        den: Vec<Vec<f64>>,
        /// Discretisation method.
        discretisation: String,
        /// Prewarp frequency, rad/s.
        prewarp_rad_s: Option<f64>,
    },
    /// A parallel PID with a filtered derivative, error in um.
    #[serde(rename = "pid")]
    Pid {
        /// V/um.
        kp_v_per_um: f64,
        /// V/(um s).
        ki_v_per_um_s: f64,
        /// V s/um.
        #[serde(default)]
        kd_v_s_per_um: f64,
        /// Derivative filter corner, Hz.
        #[serde(default = "default_dfilter")]
        derivative_filter_hz: f64,
    },
    /// A continuous state space, error in um to volts.
    #[serde(rename = "state-space")]
    StateSpace {
        /// A, rows.
        a: Vec<Vec<f64>>,
        /// B.
        b: Vec<f64>,
        /// C.
        c: Vec<f64>,
        /// D.
        d: f64,
        /// Discretisation method.
        discretisation: String,
        /// Prewarp frequency, rad/s.
        prewarp_rad_s: Option<f64>,
    },
}

fn default_dfilter() -> f64 {
    1000.0
}

/// `[limits]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLimits {
    /// Hard |U| limit, volts.
    pub u_max_v: f64,
    /// V/s.
    pub slew_v_per_s: f64,
    /// um.
    pub y_ref_min_um: f64,
    /// um.
    pub y_ref_max_um: f64,
    /// V/s.
    pub ramp_down_v_per_s: f64,
    /// Optional force limit protecting the manipulated object, mN: in control, past it the
    /// voltage is held (or backed off, with `force_backoff_v_per_s`).
    pub force_limit_mn: Option<f64>,
    /// With `force_limit_mn`: move the voltage away from the force at this rate, V/s,
    /// instead of holding it.
    pub force_backoff_v_per_s: Option<f64>,
    /// The stuck-U_o check's window, ms (default 10; 0 turns the check off).
    #[serde(default = "default_uo_stuck_window_ms")]
    pub uo_stuck_window_ms: f64,
    /// U_o "did not move" while it stays within this of where it was, mV (default 1.5:
    /// five codes of a 16-bit ADC on +/-10 V).
    #[serde(default = "default_uo_stuck_tolerance_mv")]
    pub uo_stuck_tolerance_mv: f64,
    /// Fault when the observer bridges (ignores U_o) for longer than this in a row, ms
    /// (default 100; 0 turns the limit off).
    #[serde(default = "default_max_bridging_ms")]
    pub max_bridging_ms: f64,
    /// The runaway guard (control only, needs `force_limit_mn`): on by default when
    /// `force_limit_mn` is given.
    pub runaway_guard: Option<bool>,
    /// How far the voltage model's free displacement may be off, percent of it (default 25).
    #[serde(default = "default_guard_model_margin_pct")]
    pub guard_model_margin_pct: f64,
    /// Absolute margin of the guard's deflection check, um (default 1).
    #[serde(default = "default_guard_margin_um")]
    pub guard_margin_um: f64,
    /// The plausible force: this times `force_limit_mn` (default 1.5).
    #[serde(default = "default_guard_force_factor")]
    pub guard_force_factor: f64,
    /// A guard check must hold this long in a row, ms (default 200).
    #[serde(default = "default_guard_persist_ms")]
    pub guard_persist_ms: f64,
}

fn default_guard_model_margin_pct() -> f64 {
    25.0
}

fn default_guard_margin_um() -> f64 {
    1.0
}

fn default_guard_force_factor() -> f64 {
    1.5
}

fn default_guard_persist_ms() -> f64 {
    200.0
}

fn default_uo_stuck_window_ms() -> f64 {
    10.0
}

fn default_uo_stuck_tolerance_mv() -> f64 {
    1.5
}

fn default_max_bridging_ms() -> f64 {
    100.0
}

/// The actuator model file, as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawActuator {
    /// Loop rate, Hz.
    pub sample_rate_hz: f64,
    /// `[piezo]`.
    pub piezo: RawPiezo,
    /// `[charge_amp]`.
    pub charge_amp: RawChargeAmp,
    /// `[hysteresis]`.
    pub hysteresis: RawHysteresis,
    /// `[creep]`, optional.
    pub creep: Option<RawFilter>,
    /// `[observer]`.
    pub observer: RawObserver,
    /// `[controller]`.
    pub controller: RawController,
    /// `[limits]`.
    pub limits: RawLimits,
    /// `[force_control]`, optional: the `force` mode's controller on F_hat.
    pub force_control: Option<RawForceControl>,
}

/// `[force_control]`: the controller of the `force` mode, an integral action on
/// `F_ref - F_hat` behind a second-order Butterworth low-pass, designed from the model's
/// `d_p`, `s_p` and the range of object stiffness it must hold (docs/gripper.md):
///
/// `C(s) = K_i w_l^2 / (s (s^2 + sqrt(2) w_l s + w_l^2))`, V/N, with
/// `K_i = 2 pi crossover_hz (1 + k_min s_p) / (k_min d_p)`,
///
/// so that with the softest object (`k_min`, the smallest static gain `k d_p / (1 + k
/// s_p)` from U to F) the loop crosses over at `crossover_hz`, and faster with stiffer ones
/// (at most `(1 + 1 / (k_min s_p))` times: the actuator's own compliance bounds the gain).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawForceControl {
    /// The object stiffness the loop is designed and checked for, `[min, max]`, N/m.
    pub stiffness_range_n_per_m: [f64; 2],
    /// Crossover of the loop with the softest object, Hz.
    pub crossover_hz: f64,
    /// Corner of the low-pass against the resonance, Hz.
    pub lowpass_hz: f64,
    /// Largest |F_ref| a force reference may ask, mN (default and at most
    /// `limits.force_limit_mn`).
    pub f_ref_max_mn: Option<f64>,
    /// Grasp: the low-passed F_hat that counts as a touch, mN (default 0.1).
    #[serde(default = "default_grasp_touch_mn")]
    pub grasp_touch_mn: f64,
    /// Grasp: a finger stops (no object) after this travel, um (default 40).
    #[serde(default = "default_grasp_max_travel_um")]
    pub grasp_max_travel_um: f64,
    /// Grasp: held once F_hat stays within 5 % of the force this long, ms (default 50).
    #[serde(default = "default_grasp_settle_ms")]
    pub grasp_settle_ms: f64,
}

fn default_grasp_touch_mn() -> f64 {
    0.1
}

fn default_grasp_max_travel_um() -> f64 {
    40.0
}

fn default_grasp_settle_ms() -> f64 {
    50.0
}

/// The `force` mode's controller, validated: its transfer function (error in newtons,
/// output in volts) and the design it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceControlPlan {
    /// `C(s)`, V/N, realised like `[controller]` (split integrator with anti-windup).
    pub controller: ControllerSpec,
    /// The integral gain `K_i`, V/(N s).
    pub ki_v_per_n_s: f64,
    /// The stiffness range it was checked over, N/m.
    pub stiffness_range_n_per_m: [f64; 2],
    /// Largest |F_ref|, N.
    pub f_ref_max_n: f64,
    /// Grasp defaults: the touch threshold, N.
    pub grasp_touch_n: f64,
    /// Grasp defaults: the maximum travel, m.
    pub grasp_max_travel_m: f64,
    /// Grasp defaults: how long the force must be steady to count as held, s.
    pub grasp_settle_s: f64,
}

/// A validated actuator: what one channel of the loop runs. SI units throughout.
#[derive(Debug, Clone)]
pub struct ActuatorPlan {
    /// Where it was loaded from.
    pub source: PathBuf,
    /// The file's text after overrides (recorded in each recording's metadata).
    pub text: String,
    /// Sample period, seconds.
    pub ts_s: f64,
    /// The observer.
    pub observer: ObserverParams,
    /// The controller.
    pub controller: ControllerSpec,
    /// The output stage.
    pub output: OutputLimits,
    /// Allowed references, metres.
    pub y_ref_min_m: f64,
    /// Allowed references, metres.
    pub y_ref_max_m: f64,
    /// The optional force limit.
    pub force_limit: Option<ForceLimitPlan>,
    /// The stuck-U_o check (None: off).
    pub uo_stuck: Option<UoStuckPlan>,
    /// Fault after the observer bridged this long in a row, seconds (None: never).
    pub max_bridging_s: Option<f64>,
    /// The runaway guard (None: off).
    pub runaway_guard: Option<RunawayGuardPlan>,
    /// The `force` mode's controller (None: the model has no `[force_control]`, force
    /// mode is refused).
    pub force_control: Option<ForceControlPlan>,
}

/// The runaway guard of `[limits]` (see `selfsense_engine`'s guard): in control, fault when
/// the estimate contradicts the voltage model by more than the maximum force explains,
/// moves against U in contact, or shows an implausible force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunawayGuardPlan {
    /// The maximum force (`force_limit_mn`), N.
    pub max_force_n: f64,
    /// Accuracy of the voltage model's free displacement, fraction of it.
    pub model_margin: f64,
    /// Absolute margin, m.
    pub margin_m: f64,
    /// The plausible force is this times `max_force_n`.
    pub force_factor: f64,
    /// How long a check must hold, s.
    pub persist_s: f64,
}

/// The stuck-U_o check of `[limits]`: when U moves by more than the model says U_o must
/// show (`10 * tolerance_v / ObserverParams::min_uo_gain`) within `window_s` while U_o
/// stays within `tolerance_v`, and U_o still has not moved `window_s` later, the engine
/// faults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UoStuckPlan {
    /// The window, seconds.
    pub window_s: f64,
    /// How far U_o may wander and still count as not moving, volts.
    pub tolerance_v: f64,
}

/// The optional force limit of `[limits]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceLimitPlan {
    /// Largest |F_hat|, newtons.
    pub max_abs_n: f64,
    /// Back off at this rate, V/s; None: hold the voltage.
    pub back_off_v_per_s: Option<f64>,
}

/// Reads, overrides and validates an actuator model file.
pub fn load_actuator(path: &Path, overrides: &[String]) -> Result<ActuatorPlan, ConfigError> {
    let text = FileError::read(path)?;
    parse_actuator(path, &text, overrides)
}

/// Parses, overrides and validates an actuator model from text (`path` is for messages).
pub fn parse_actuator(
    path: &Path,
    text: &str,
    overrides: &[String],
) -> Result<ActuatorPlan, ConfigError> {
    let mut tree: toml::Table = toml::from_str(text).map_err(|e| FileError::parse(path, e))?;
    for o in overrides {
        apply_override(&mut tree, o)?;
    }
    let effective = if overrides.is_empty() {
        text.to_owned()
    } else {
        toml::to_string(&tree).map_err(|e| FileError::parse(path, e))?
    };
    let raw: RawActuator = RawActuator::deserialize(toml::Value::Table(tree))
        .map_err(|e| FileError::parse(path, e))?;
    validate(path, &raw, effective)
}

/// Applies `a.b.c=value` to a TOML tree; `value` is parsed as TOML (a number, a string in
/// quotes or bare, an array, a boolean). The key must already exist (no typo can slip in
/// as a new key), except inside tables that allow optional keys.
pub fn apply_override(tree: &mut toml::Table, text: &str) -> Result<(), ConfigError> {
    let err = |message: &str| ConfigError::Override {
        text: text.to_owned(),
        message: message.to_owned(),
    };
    let (key, value) = text
        .split_once('=')
        .ok_or_else(|| err("expected key=value, e.g. piezo.s_p_um_per_mn=1.30"))?;
    let key = key.trim();
    let value = value.trim();
    if key.is_empty() {
        return Err(err("empty key"));
    }
    let parsed: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
        Ok(mut t) => t.remove("v").ok_or_else(|| err("no value"))?,
        Err(_) => toml::Value::String(value.to_owned()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    let mut table = tree;
    for (i, part) in parts.iter().enumerate() {
        if i + 1 == parts.len() {
            if !table.contains_key(*part) {
                return Err(err(&format!("no key `{key}` in the file")));
            }
            table.insert((*part).to_owned(), parsed);
            return Ok(());
        }
        table = match table.get_mut(*part) {
            Some(toml::Value::Table(t)) => t,
            _ => return Err(err(&format!("`{}` is not a table", parts[..=i].join(".")))),
        };
    }
    Err(err("empty key"))
}

/// `[observer.calibration]` in SI, every value checked here (the observer checks them
/// again, naming its own parameter).
fn calibration(
    c: &Checker<'_>,
    rc: &RawCalibration,
    ts_s: f64,
) -> Result<selfsense_observer::CalibrationParams, ConfigError> {
    let d = selfsense_observer::CalibrationParams::defaults(rc.enabled);
    let pct = |key: &str, v: Option<f64>, default: f64| -> Result<f64, ConfigError> {
        match v {
            None => Ok(default),
            Some(v) if v.is_finite() && (0.0..=100.0).contains(&v) => Ok(v * 1e-2),
            Some(v) => Err(c.invalid(key, format!("must be 0 to 100 %, got {v}"))),
        }
    };
    let lags_s = match &rc.lags_s {
        None => d.lags_s.clone(),
        Some(l) => {
            if l.len() > selfsense_observer::MAX_LAGS {
                return Err(c.invalid(
                    "observer.calibration.lags_s",
                    format!("{} lags: at most {}", l.len(), selfsense_observer::MAX_LAGS),
                ));
            }
            for (i, t) in l.iter().enumerate() {
                if !(t.is_finite() && *t > 10.0 * ts_s) {
                    return Err(c.invalid(
                        &format!("observer.calibration.lags_s[{i}]"),
                        format!("must be above 10 ticks ({} s), got {t}", 10.0 * ts_s),
                    ));
                }
            }
            l.clone()
        }
    };
    let leakage_bounds = match rc.leakage_bounds_pct {
        None => d.leakage_bounds,
        Some([lo, hi])
            if lo.is_finite() && hi.is_finite() && (-100.0..=0.0).contains(&lo) && hi >= 0.0 =>
        {
            (lo * 1e-2, hi * 1e-2)
        }
        Some([lo, hi]) => {
            return Err(c.invalid(
                "observer.calibration.leakage_bounds_pct",
                format!("[{lo}, {hi}]: low must be -100 to 0, high 0 or more"),
            ))
        }
    };
    let (correction_step_v, correction_max_v) = match (rc.correction_step_v, rc.correction_max_v) {
        (None, None) => (d.correction_step_v, d.correction_max_v),
        (Some(0.0), max) => (0.0, max.unwrap_or(0.0)),
        (Some(step), Some(max)) => {
            let step = c.positive("observer.calibration.correction_step_v", step)?;
            let max = c.positive("observer.calibration.correction_max_v", max)?;
            let n = selfsense_observer::correction_grid_plays(step, max);
            if !(1..=selfsense_observer::MAX_CORRECTION_PLAYS).contains(&n) {
                return Err(c.invalid(
                    "observer.calibration.correction_max_v",
                    format!(
                        "{max} V at {step} V spacing is {n} grid plays: use 1 to {}",
                        selfsense_observer::MAX_CORRECTION_PLAYS
                    ),
                ));
            }
            (step, max)
        }
        (Some(_), None) => {
            return Err(c.invalid(
                "observer.calibration.correction_max_v",
                "missing: correction_step_v needs the highest threshold too".to_string(),
            ))
        }
        (None, Some(_)) => {
            return Err(c.invalid(
                "observer.calibration.correction_step_v",
                "missing: correction_max_v needs the spacing too".to_string(),
            ))
        }
    };
    let block_ticks = match rc.block_ms {
        None => d.block_ticks,
        Some(ms) => {
            let n = (c.positive("observer.calibration.block_ms", ms)? * 1e-3 / ts_s).round();
            if !(1.0..=100_000.0).contains(&n) {
                return Err(c.invalid(
                    "observer.calibration.block_ms",
                    format!("{ms} ms is {n} ticks: use 1 to 100000"),
                ));
            }
            n as u32
        }
    };
    Ok(selfsense_observer::CalibrationParams {
        enabled: rc.enabled,
        lags_s,
        play_bound: pct(
            "observer.calibration.play_bound_pct",
            rc.play_bound_pct,
            d.play_bound,
        )?,
        linear_bound: pct(
            "observer.calibration.linear_bound_pct",
            rc.linear_bound_pct,
            d.linear_bound,
        )?,
        lag_bound: pct(
            "observer.calibration.lag_bound_pct",
            rc.lag_bound_pct,
            d.lag_bound,
        )?,
        correction_step_v,
        correction_max_v,
        correction_basis: match rc.correction_basis {
            None if correction_step_v > 0.0 => {
                return Err(c.invalid(
                    "observer.calibration.correction_basis",
                    "missing: a correction grid needs its number of hat functions".to_string(),
                ))
            }
            None => d.correction_basis,
            Some(b) if (2..=selfsense_observer::MAX_CORRECTION_BASIS).contains(&b) => b,
            Some(b) => {
                return Err(c.invalid(
                    "observer.calibration.correction_basis",
                    format!(
                        "{b} hat functions: use 2 to {}",
                        selfsense_observer::MAX_CORRECTION_BASIS
                    ),
                ))
            }
        },
        correction_bound: pct(
            "observer.calibration.correction_bound_pct",
            rc.correction_bound_pct,
            d.correction_bound,
        )?,
        leakage_bounds,
        memory_s: match rc.memory_s {
            None => d.memory_s,
            Some(m) => c.positive("observer.calibration.memory_s", m)?,
        },
        residual_sd_c: match rc.residual_sd_nc {
            None => d.residual_sd_c,
            Some(v) => c.positive("observer.calibration.residual_sd_nc", v)? * 1e-9,
        },
        block_ticks,
        apply_after_s: match rc.apply_after_s {
            None => d.apply_after_s,
            Some(v) if v.is_finite() && (0.0..=3600.0).contains(&v) => v,
            Some(v) => {
                return Err(c.invalid(
                    "observer.calibration.apply_after_s",
                    format!("must be 0 to 3600 s, got {v}"),
                ))
            }
        },
        apply_residual_c: match rc.apply_residual_nc {
            None => d.apply_residual_c,
            Some(v) => c.positive("observer.calibration.apply_residual_nc", v)? * 1e-9,
        },
        extrapolate: match rc.extrapolate_pct {
            None => d.extrapolate,
            Some(v) if v.is_finite() && (0.0..=1000.0).contains(&v) => v * 1e-2,
            Some(v) => {
                return Err(c.invalid(
                    "observer.calibration.extrapolate_pct",
                    format!("must be 0 to 1000 % of the range learnt over, got {v}"),
                ))
            }
        },
        extrapolate_sd: match rc.extrapolate_sd {
            None => d.extrapolate_sd,
            Some(v) if v == f64::INFINITY || (v.is_finite() && v > 0.0 && v <= 100.0) => v,
            Some(v) => {
                return Err(c.invalid(
                    "observer.calibration.extrapolate_sd",
                    format!(
                        "must be above 0 and at most 100 standard deviations, or inf (always \
                         held), got {v}"
                    ),
                ))
            }
        },
        leakage_prior: match rc.leakage_prior_pct {
            None => d.leakage_prior,
            Some(v) if v.is_finite() && v > 0.0 && v <= 100.0 => v * 1e-2,
            Some(v) => {
                return Err(c.invalid(
                    "observer.calibration.leakage_prior_pct",
                    format!("must be above 0 and at most 100 %, got {v}"),
                ))
            }
        },
        initial: match &rc.initial {
            None => Vec::new(),
            Some(v) => {
                if v.len() > selfsense_observer::MAX_PARAMS || v.iter().any(|x| !x.is_finite()) {
                    return Err(c.invalid(
                        "observer.calibration.initial",
                        format!(
                            "{} values: at most {} finite numbers, as `selfsense calibration \
                             save` writes them",
                            v.len(),
                            selfsense_observer::MAX_PARAMS
                        ),
                    ));
                }
                v.clone()
            }
        },
        learn: match rc.learn.as_deref() {
            None | Some("declared-free") => selfsense_observer::LearnWhen::DeclaredFree,
            Some("auto-free") => selfsense_observer::LearnWhen::AutoFree,
            Some(other) => {
                return Err(c.invalid(
                    "observer.calibration.learn",
                    format!("\"{other}\": use \"declared-free\" or \"auto-free\""),
                ))
            }
        },
    })
}

struct Checker<'a> {
    path: &'a Path,
}

impl Checker<'_> {
    fn invalid(&self, key: &str, message: impl Into<String>) -> ConfigError {
        FileError::invalid(self.path, key, message).into()
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(key, format!("must be a positive finite number, got {v}")))
        }
    }

    fn non_negative(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(
                key,
                format!("must be a non-negative finite number, got {v}"),
            ))
        }
    }

    fn finite(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.invalid(key, format!("must be a finite number, got {v}")))
        }
    }

    fn method(&self, key: &str, name: &str, w: Option<f64>) -> Result<Discretisation, ConfigError> {
        Discretisation::parse(name, w).map_err(|e| self.invalid(key, e.to_string()))
    }

    fn filter(&self, key: &str, f: &RawFilter, scale: f64) -> Result<FilterSpec, ConfigError> {
        let tf = ContinuousTf::new(f.gain * scale, f.num.clone(), f.den.clone())
            .map_err(|e| self.invalid(key, e.to_string()))?;
        let method = self.method(
            &format!("{key}.discretisation"),
            &f.discretisation,
            f.prewarp_rad_s,
        )?;
        Ok(FilterSpec { tf, method })
    }
}

fn validate(path: &Path, raw: &RawActuator, text: String) -> Result<ActuatorPlan, ConfigError> {
    let c = Checker { path };
    let rate = c.positive("sample_rate_hz", raw.sample_rate_hz)?;
    if !(100.0..=200_000.0).contains(&rate) {
        return Err(c.invalid(
            "sample_rate_hz",
            format!("{rate} Hz is outside 100 Hz to 200 kHz"),
        ));
    }
    let ts_s = 1.0 / rate;
    let p = &raw.piezo;
    let ca = &raw.charge_amp;
    let dynamics = c.filter("piezo.dynamics", &p.dynamics, 1.0)?;
    let d0 = dynamics.tf.dc_gain();
    if !(0.9..=1.1).contains(&d0) {
        return Err(c.invalid(
            "piezo.dynamics",
            format!("D(s) must be normalised, D(0) = 1 (the gain is d_p); got D(0) = {d0:.5}"),
        ));
    }
    let charge_amp = c.filter("charge_amp.transfer", &ca.transfer, 1.0)?;
    let creep = match &raw.creep {
        Some(f) => Some(c.filter("creep", f, 1.0)?),
        None => None,
    };
    let h = &raw.hysteresis;
    if h.thresholds_v.len() != h.weights_c_per_v.len() {
        return Err(c.invalid(
            "hysteresis",
            format!(
                "{} thresholds but {} weights: give one weight per threshold",
                h.thresholds_v.len(),
                h.weights_c_per_v.len()
            ),
        ));
    }
    for (i, w) in h.weights_c_per_v.iter().enumerate() {
        c.finite(&format!("hysteresis.weights_c_per_v[{i}]"), *w)?;
    }
    let o = &raw.observer;
    let force_correction = match o.force_correction.as_str() {
        "corrected" => ForceCorrection::Corrected,
        "paper" => ForceCorrection::Paper,
        other => {
            return Err(c.invalid(
                "observer.force_correction",
                format!("\"{other}\": use \"corrected\" or \"paper\""),
            ))
        }
    };
    let dynamics_form = match o.dynamics.as_str() {
        "loop" => DynamicsForm::Loop,
        "rational" => DynamicsForm::Rational,
        other => {
            return Err(c.invalid(
                "observer.dynamics",
                format!("\"{other}\": use \"loop\" or \"rational\""),
            ))
        }
    };
    let charge_amp_input = match o.charge_amp_dynamics_on.as_str() {
        "quasi-static" => ChargeAmpInput::QuasiStatic,
        "voltage" => ChargeAmpInput::Voltage,
        other => {
            return Err(c.invalid(
                "observer.charge_amp_dynamics_on",
                format!("\"{other}\": use \"quasi-static\" or \"voltage\""),
            ))
        }
    };
    let ct = &o.contact;
    let mode = ContactMode::from_wire(&ct.mode).ok_or_else(|| {
        c.invalid(
            "observer.contact.mode",
            format!("\"{}\": use \"auto\", \"free\" or \"contact\"", ct.mode),
        )
    })?;
    let on = c.positive("observer.contact.on_threshold_mn", ct.on_threshold_mn)? * 1e-3;
    let off = c.positive("observer.contact.off_threshold_mn", ct.off_threshold_mn)? * 1e-3;
    if off >= on {
        return Err(c.invalid(
            "observer.contact.off_threshold_mn",
            format!(
                "must be below on_threshold_mn ({} mN) for hysteresis, got {} mN",
                ct.on_threshold_mn, ct.off_threshold_mn
            ),
        ));
    }
    let observer = ObserverParams {
        ts_s,
        d_p_m_per_v: c.positive("piezo.d_p_um_per_v", p.d_p_um_per_v)? * 1e-6,
        s_p_m_per_n: c.positive("piezo.s_p_um_per_mn", p.s_p_um_per_mn)? * 1e-6 / 1e-3,
        alpha_c_per_m: c.positive("piezo.alpha_c_per_m", p.alpha_c_per_m)?,
        beta_c_per_n: c.positive("piezo.beta_nc_per_mn", p.beta_nc_per_mn)? * 1e-9 / 1e-3,
        dynamics,
        c_feedback_f: c.positive("charge_amp.c_feedback_f", ca.c_feedback_f)?,
        c_reference_f: c.positive("charge_amp.c_reference_f", ca.c_reference_f)?,
        r_leak_ohm: c.positive("charge_amp.r_leak_ohm", ca.r_leak_ohm)?,
        k_da_c_per_v: c.finite("charge_amp.k_da_c_per_v", ca.k_da_c_per_v)?,
        tau_da_s: c.positive("charge_amp.tau_da_s", ca.tau_da_s)?,
        rail_v: c.positive("charge_amp.rail_v", ca.rail_v)?,
        charge_amp,
        hysteresis_thresholds_v: h.thresholds_v.clone(),
        hysteresis_weights_c_per_v: h.weights_c_per_v.clone(),
        creep,
        force_correction,
        charge_amp_input,
        dynamics_form,
        contact: ContactParams {
            mode,
            on_threshold_n: on,
            off_threshold_n: off,
            debounce_s: c.positive("observer.contact.debounce_ms", ct.debounce_ms)? * 1e-3,
            detect_lowpass_hz: c
                .positive("observer.contact.detect_lowpass_hz", ct.detect_lowpass_hz)?,
            blend_s: c.positive("observer.contact.blend_ms", ct.blend_ms)? * 1e-3,
            force_filter_hz: match ct.force_filter_hz {
                Some(hz) => {
                    let hz = c.positive("observer.contact.force_filter_hz", hz)?;
                    if hz >= 0.5 * rate {
                        return Err(c.invalid(
                            "observer.contact.force_filter_hz",
                            format!("{hz} Hz must be below the Nyquist frequency"),
                        ));
                    }
                    Some(hz)
                }
                None => None,
            },
            fast: match &ct.fast {
                Some(f) if f.enabled => {
                    let hz = c.positive("observer.contact.fast.lowpass_hz", f.lowpass_hz)?;
                    if hz >= 0.5 * rate {
                        return Err(c.invalid(
                            "observer.contact.fast.lowpass_hz",
                            format!("{hz} Hz must be below the Nyquist frequency"),
                        ));
                    }
                    Some(FastContactParams {
                        lowpass_hz: hz,
                        baseline_tau_s: c
                            .positive("observer.contact.fast.baseline_tau_ms", f.baseline_tau_ms)?
                            * 1e-3,
                        on_threshold_n: c
                            .positive("observer.contact.fast.on_threshold_mn", f.on_threshold_mn)?
                            * 1e-3,
                        debounce_s: c
                            .non_negative("observer.contact.fast.debounce_ms", f.debounce_ms)?
                            * 1e-3,
                        slew_gate_v_per_s: c.positive(
                            "observer.contact.fast.slew_gate_v_per_s",
                            f.slew_gate_v_per_s,
                        )?,
                        holdoff_s: c
                            .non_negative("observer.contact.fast.holdoff_ms", f.holdoff_ms)?
                            * 1e-3,
                    })
                }
                _ => None,
            },
        },
        reset_settle_s: c.positive("observer.reset_settle_ms", o.reset_settle_ms)? * 1e-3,
        reset_average_s: c.non_negative("observer.reset_average_ms", o.reset_average_ms)? * 1e-3,
        reset_hold_tau_s: c.non_negative("observer.reset_hold_ms", o.reset_hold_ms)? * 1e-3,
        calibration: match &o.calibration {
            Some(rc) => Some(calibration(&c, rc, ts_s)?),
            None => None,
        },
    };
    // Building the observer discretises and checks every filter once.
    selfsense_observer::CompleteObserver::new(&observer)
        .map_err(|e| c.invalid("observer model", e.to_string()))?;

    let controller = match &raw.controller {
        RawController::Hinf {
            gain_v_per_um,
            num,
            den,
            discretisation,
            prewarp_rad_s,
        } => {
            let tf = ContinuousTf::new(
                c.finite("controller.gain_v_per_um", *gain_v_per_um)? * 1e6,
                num.clone(),
                den.clone(),
            )
            .map_err(|e| c.invalid("controller", e.to_string()))?;
            ControllerSpec::Hinf {
                tf_v_per_m: tf,
                method: c.method("controller.discretisation", discretisation, *prewarp_rad_s)?,
            }
        }
        RawController::Pid {
            kp_v_per_um,
            ki_v_per_um_s,
            kd_v_s_per_um,
            derivative_filter_hz,
        } => ControllerSpec::Pid {
            kp_v_per_m: c.finite("controller.kp_v_per_um", *kp_v_per_um)? * 1e6,
            ki_v_per_m_s: c.finite("controller.ki_v_per_um_s", *ki_v_per_um_s)? * 1e6,
            kd_v_s_per_m: c.finite("controller.kd_v_s_per_um", *kd_v_s_per_um)? * 1e6,
            derivative_filter_hz: c
                .positive("controller.derivative_filter_hz", *derivative_filter_hz)?,
        },
        RawController::StateSpace {
            a,
            b,
            c: cc,
            d,
            discretisation,
            prewarp_rad_s,
        } => {
            let n = a.len();
            if a.iter().any(|r| r.len() != n) || b.len() != n || cc.len() != n {
                return Err(c.invalid(
                    "controller",
                    format!("state space dimensions: a must be {n}x{n}, b and c of length {n}"),
                ));
            }
            ControllerSpec::StateSpace {
                a: a.clone(),
                b: b.iter().map(|v| v * 1e6).collect(),
                c: cc.clone(),
                d: d * 1e6,
                method: c.method("controller.discretisation", discretisation, *prewarp_rad_s)?,
            }
        }
    };
    selfsense_control::build_controller(&controller, ts_s)
        .map_err(|e| c.invalid("controller", e.to_string()))?;
    // The nominal closed loop must be stable: the controller as built, on this model's plant
    // d_p D(s) by zero-order hold, with the loop's tick of delay (selfsense_control::stability).
    let mut plant = observer.dynamics.tf.clone();
    plant.gain *= observer.d_p_m_per_v;
    let unstable = selfsense_control::unstable_closed_loop_poles(&controller, &plant, ts_s)
        .map_err(|e| c.invalid("controller", format!("closed-loop check: {e}")))?;
    if !unstable.is_empty() {
        let poles: Vec<String> = unstable.iter().map(|p| p.to_string()).collect();
        return Err(c.invalid(
            "controller",
            format!(
                "the nominal closed loop with this model's plant (d_p D(s), zero-order hold at \
                 {} us, one tick of delay) is unstable: {} closed-loop pole(s) on or outside \
                 the unit circle: {}. Check the sign and the size of the gain (a negative gain \
                 is positive feedback)",
                ts_s * 1e6,
                poles.len(),
                poles.join("; ")
            ),
        ));
    }

    let l = &raw.limits;
    let output = OutputLimits {
        u_max_v: c.positive("limits.u_max_v", l.u_max_v)?,
        slew_v_per_s: c.positive("limits.slew_v_per_s", l.slew_v_per_s)?,
        ramp_down_v_per_s: c.positive("limits.ramp_down_v_per_s", l.ramp_down_v_per_s)?,
    };
    if output.u_max_v > 250.0 {
        return Err(c.invalid(
            "limits.u_max_v",
            format!(
                "{} V exceeds 250 V, beyond any HV amplifier this tool drives",
                output.u_max_v
            ),
        ));
    }
    let stop_s = output.u_max_v / output.ramp_down_v_per_s;
    if stop_s.is_nan() || stop_s > MAX_STOP_S {
        return Err(c.invalid(
            "limits.ramp_down_v_per_s",
            format!(
                "{} V/s takes {stop_s:.3e} s to bring {} V (limits.u_max_v) to 0 V: use at least \
                 {} V/s, so that a stop or a fault from the hard limit ends within {MAX_STOP_S} s",
                output.ramp_down_v_per_s,
                output.u_max_v,
                output.u_max_v / MAX_STOP_S
            ),
        ));
    }
    selfsense_control::OutputStage::new(&output, ts_s)
        .map_err(|e| c.invalid("limits", e.to_string()))?;
    let (lo, hi) = (
        c.finite("limits.y_ref_min_um", l.y_ref_min_um)? * 1e-6,
        c.finite("limits.y_ref_max_um", l.y_ref_max_um)? * 1e-6,
    );
    if lo >= hi {
        return Err(c.invalid("limits.y_ref_max_um", "must be above y_ref_min_um"));
    }
    let force_limit = match l.force_limit_mn {
        Some(f) => Some(ForceLimitPlan {
            max_abs_n: c.positive("limits.force_limit_mn", f)? * 1e-3,
            back_off_v_per_s: match l.force_backoff_v_per_s {
                Some(r) => Some(c.positive("limits.force_backoff_v_per_s", r)?),
                None => None,
            },
        }),
        None if l.force_backoff_v_per_s.is_some() => {
            return Err(c.invalid(
                "limits.force_backoff_v_per_s",
                "only meaningful with limits.force_limit_mn",
            ))
        }
        None => None,
    };
    let non_negative = |key: &str, v: f64| {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(c.invalid(
                key,
                format!("must be 0 (off) or a positive number, got {v}"),
            ))
        }
    };
    let window_s = non_negative("limits.uo_stuck_window_ms", l.uo_stuck_window_ms)? * 1e-3;
    let tolerance_v = c.positive("limits.uo_stuck_tolerance_mv", l.uo_stuck_tolerance_mv)? * 1e-3;
    if window_s > 0.0 && window_s < 2.0 * ts_s {
        return Err(c.invalid(
            "limits.uo_stuck_window_ms",
            format!(
                "{} ms is shorter than two ticks ({} ms): use 0 to turn the check off",
                l.uo_stuck_window_ms,
                2e3 * ts_s
            ),
        ));
    }
    let uo_stuck = (window_s > 0.0).then_some(UoStuckPlan {
        window_s,
        tolerance_v,
    });
    let max_bridging_s = non_negative("limits.max_bridging_ms", l.max_bridging_ms)? * 1e-3;
    let max_bridging_s = (max_bridging_s > 0.0).then_some(max_bridging_s);
    let runaway_guard = match (l.runaway_guard, force_limit) {
        (Some(true), None) => {
            return Err(c.invalid(
                "limits.runaway_guard",
                "needs limits.force_limit_mn (the maximum force the guard allows)",
            ))
        }
        (Some(false), _) | (None, None) => None,
        (_, Some(f)) => {
            let persist_s = c.positive("limits.guard_persist_ms", l.guard_persist_ms)? * 1e-3;
            if !(0.05..=10.0).contains(&persist_s) {
                return Err(c.invalid(
                    "limits.guard_persist_ms",
                    format!(
                        "{} ms: use 50 to 10000 (shorter trips on a step's transient, longer \
                         lets a runaway crush the object)",
                        l.guard_persist_ms
                    ),
                ));
            }
            let factor = l.guard_force_factor;
            if !(factor.is_finite() && factor >= 1.0) {
                return Err(c.invalid(
                    "limits.guard_force_factor",
                    format!("must be at least 1, got {factor}"),
                ));
            }
            Some(RunawayGuardPlan {
                max_force_n: f.max_abs_n,
                model_margin: non_negative(
                    "limits.guard_model_margin_pct",
                    l.guard_model_margin_pct,
                )? * 1e-2,
                margin_m: non_negative("limits.guard_margin_um", l.guard_margin_um)? * 1e-6,
                force_factor: factor,
                persist_s,
            })
        }
    };
    let force_control = match &raw.force_control {
        Some(f) => Some(force_control(&c, f, &observer, force_limit, ts_s)?),
        None => None,
    };
    Ok(ActuatorPlan {
        source: path.to_owned(),
        text,
        ts_s,
        observer,
        controller,
        output,
        y_ref_min_m: lo,
        y_ref_max_m: hi,
        force_limit,
        uo_stuck,
        max_bridging_s,
        runaway_guard,
        force_control,
    })
}

/// Stiffnesses at which the force loop is checked: log-spaced over the range.
const FORCE_CHECK_POINTS: usize = 16;

/// `[force_control]` to its plan: the design rule, then the closed loop checked stable at
/// [`FORCE_CHECK_POINTS`] stiffnesses over the range, for the plant `U -> F` of an object
/// of stiffness k against the tip, both as the simulated plant has it (quasi-static contact:
/// `k d_p D(s) / (1 + k s_p)`) and with the contact force acting back on the cantilever's
/// resonant mode `M(s)` (`k d_p M(s) / (1 + k s_p M(s))`, the resonance moving up with k).
fn force_control(
    c: &Checker<'_>,
    f: &RawForceControl,
    observer: &ObserverParams,
    force_limit: Option<ForceLimitPlan>,
    ts_s: f64,
) -> Result<ForceControlPlan, ConfigError> {
    let [k_min, k_max] = f.stiffness_range_n_per_m;
    let key = "force_control.stiffness_range_n_per_m";
    c.positive(key, k_min)?;
    c.positive(key, k_max)?;
    if k_max < k_min {
        return Err(c.invalid(
            key,
            format!("[{k_min}, {k_max}]: the maximum is below the minimum"),
        ));
    }
    let fc = c.positive("force_control.crossover_hz", f.crossover_hz)?;
    let fl = c.positive("force_control.lowpass_hz", f.lowpass_hz)?;
    let nyquist = 0.5 / ts_s;
    if fl >= nyquist {
        return Err(c.invalid(
            "force_control.lowpass_hz",
            format!("{fl} Hz: keep it below the Nyquist frequency ({nyquist} Hz)"),
        ));
    }
    if fc * 4.0 > fl {
        return Err(c.invalid(
            "force_control.crossover_hz",
            format!(
                "{fc} Hz: keep the crossover at most a quarter of force_control.lowpass_hz ({fl} \
                 Hz), or the low-pass eats the phase margin"
            ),
        ));
    }
    let Some(limit) = force_limit else {
        return Err(c.invalid(
            "force_control",
            "needs limits.force_limit_mn (force control never asks more than the force limit)",
        ));
    };
    let f_ref_max_n = match f.f_ref_max_mn {
        Some(v) => c.positive("force_control.f_ref_max_mn", v)? * 1e-3,
        None => limit.max_abs_n,
    };
    if f_ref_max_n > limit.max_abs_n {
        return Err(c.invalid(
            "force_control.f_ref_max_mn",
            format!(
                "{} mN is beyond limits.force_limit_mn ({} mN)",
                f_ref_max_n * 1e3,
                limit.max_abs_n * 1e3
            ),
        ));
    }
    let (d_p, s_p) = (observer.d_p_m_per_v, observer.s_p_m_per_n);
    let wl = 2.0 * std::f64::consts::PI * fl;
    let ki = 2.0 * std::f64::consts::PI * fc * (1.0 + k_min * s_p) / (k_min * d_p);
    let controller = ControllerSpec::Hinf {
        tf_v_per_m: selfsense_dsp::ContinuousTf {
            gain: ki * wl * wl,
            num: vec![],
            den: vec![
                vec![1.0, 0.0],
                vec![1.0, std::f64::consts::SQRT_2 * wl, wl * wl],
            ],
        },
        method: selfsense_dsp::Discretisation::Tustin,
    };
    selfsense_control::build_controller(&controller, ts_s)
        .map_err(|e| c.invalid("force_control", e.to_string()))?;
    let d = &observer.dynamics.tf;
    // The cantilever's resonant mode w_r^2 / (s^2 + a s + b): D's second-order denominator
    // factor with complex roots, the least damped if several. D's other factors are the
    // electronics: fed back through the contact force they would not be physics.
    let mode = d
        .den
        .iter()
        .filter(|f| f.len() == 3 && f[0] == 1.0 && f[1] * f[1] < 4.0 * f[2])
        .map(|f| [f[1], f[2]])
        .min_by(|x, y| (x[0] / x[1].sqrt()).total_cmp(&(y[0] / y[1].sqrt())));
    for i in 0..FORCE_CHECK_POINTS {
        let k = k_min * (k_max / k_min).powf(i as f64 / (FORCE_CHECK_POINTS - 1) as f64);
        let quasi_static = selfsense_dsp::ContinuousTf {
            gain: d.gain * k * d_p / (1.0 + k * s_p),
            ..d.clone()
        };
        let dynamic = mode.map(|[a, b]| selfsense_dsp::ContinuousTf {
            gain: k * d_p * b,
            num: vec![],
            den: vec![vec![1.0, a, b * (1.0 + k * s_p)]],
        });
        let forms = [
            Some((quasi_static, "quasi-static")),
            dynamic.map(|p| (p, "dynamic")),
        ];
        for (plant, form) in forms.into_iter().flatten() {
            let unstable = selfsense_control::unstable_closed_loop_poles(&controller, &plant, ts_s)
                .map_err(|e| c.invalid("force_control", format!("closed-loop check: {e}")))?;
            if let Some(p) = unstable.first() {
                return Err(c.invalid(
                    "force_control",
                    format!(
                        "the force loop with an object of {k:.0} N/m ({form} contact) is \
                         unstable (pole {p}): lower crossover_hz or lowpass_hz, or narrow \
                         stiffness_range_n_per_m"
                    ),
                ));
            }
        }
    }
    let grasp_touch_n = c.positive("force_control.grasp_touch_mn", f.grasp_touch_mn)? * 1e-3;
    if grasp_touch_n >= f_ref_max_n {
        return Err(c.invalid(
            "force_control.grasp_touch_mn",
            "must be below the largest force reference (f_ref_max_mn)",
        ));
    }
    Ok(ForceControlPlan {
        controller,
        ki_v_per_n_s: ki,
        stiffness_range_n_per_m: [k_min, k_max],
        f_ref_max_n,
        grasp_touch_n,
        grasp_max_travel_m: c
            .positive("force_control.grasp_max_travel_um", f.grasp_max_travel_um)?
            * 1e-6,
        grasp_settle_s: c.positive("force_control.grasp_settle_ms", f.grasp_settle_ms)? * 1e-3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = include_str!("../../../config/paper-actuator.toml");

    fn p() -> &'static Path {
        Path::new("paper-actuator.toml")
    }

    /// The model without its `[force_control]` table.
    fn without_force_control(text: &str) -> String {
        let start = text.find("[force_control]").unwrap();
        let end = start + text[start..].find("\n\n").unwrap();
        format!("{}{}", &text[..start], &text[end..])
    }

    #[test]
    fn force_control_is_designed_from_the_model_and_checked_over_the_stiffness_range() {
        let plan = parse_actuator(p(), PAPER, &[]).unwrap();
        let f = plan.force_control.unwrap();
        // K_i = 2 pi 20 Hz (1 + 200 N/m x 1.2858e-3 m/N) / (200 N/m x 0.690e-6 m/V).
        let ki = 2.0 * std::f64::consts::PI * 20.0 * (1.0 + 200.0 * 1.2858e-3) / (200.0 * 0.690e-6);
        assert!(
            (f.ki_v_per_n_s - ki).abs() < 1e-9 * ki,
            "{}",
            f.ki_v_per_n_s
        );
        assert_eq!(f.f_ref_max_n, 4e-3);
        // A loop fast enough to ring the resonance is refused, naming the stiffness.
        let e = parse_actuator(
            p(),
            PAPER,
            &[
                "force_control.crossover_hz=400".into(),
                "force_control.lowpass_hz=2000".into(),
            ],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("unstable") && e.contains("N/m"), "{e}");
        // The crossover must stay below the low-pass; references below the force limit.
        let e = parse_actuator(p(), PAPER, &["force_control.crossover_hz=150".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("force_control.crossover_hz"), "{e}");
        let e = parse_actuator(p(), PAPER, &["force_control.f_ref_max_mn=6".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("force_limit_mn"), "{e}");
        // No [force_control]: no force mode.
        let plan = parse_actuator(p(), &without_force_control(PAPER), &[]).unwrap();
        assert!(plan.force_control.is_none());
    }

    #[test]
    fn the_shipped_paper_config_loads_in_si() {
        let plan = parse_actuator(p(), PAPER, &[]).unwrap();
        assert!((plan.ts_s - 50e-6).abs() < 1e-18);
        assert!((plan.observer.d_p_m_per_v - 0.690e-6).abs() < 1e-18);
        assert!((plan.observer.s_p_m_per_n - 1.2858e-3).abs() < 1e-15);
        assert!((plan.observer.beta_c_per_n - 1.03e-6).abs() < 1e-18);
        // alpha = (C_r - C H(0)) / d_p (docs/model.md section 2).
        let o = &plan.observer;
        let alpha = (o.c_reference_f - o.c_feedback_f * o.charge_amp.tf.dc_gain()) / o.d_p_m_per_v;
        assert!((alpha - o.alpha_c_per_m).abs() < 1e-6 * alpha, "{alpha}");
        // The PI weights carry the linear part: non-negative, summing to alpha d_p (the
        // identified ones 0.9 % short: the identification sweep never yields the plant's
        // plays above 126 V, docs/identification.md).
        let sum: f64 = o.hysteresis_weights_c_per_v.iter().sum();
        let adp = o.alpha_c_per_m * o.d_p_m_per_v;
        assert!(o.hysteresis_weights_c_per_v.iter().all(|w| *w >= 0.0));
        assert!((sum - adp).abs() < 0.015 * adp, "{sum} vs {adp}");
        // The identified creep is there and is about 2 % of the free charge.
        let creep = o.creep.as_ref().expect("[creep]");
        let share = creep.tf.dc_gain() / adp;
        assert!((share - 0.02).abs() < 0.002, "{share}");
        assert_eq!(plan.output.u_max_v, 150.0);
    }

    #[test]
    fn the_shipped_controller_is_the_papers_k() {
        let plan = parse_actuator(p(), PAPER, &[]).unwrap();
        assert_eq!(plan.controller, ControllerSpec::paper_defaults());
    }

    /// Issue 13, defect 4: `ramp_down_v_per_s = 1e-6` was accepted, and SIGTERM then never
    /// completed. The ramp must bring the hard limit to 0 V within MAX_STOP_S.
    #[test]
    fn a_ramp_down_too_slow_to_stop_within_10_s_is_refused() {
        let e = parse_actuator(p(), PAPER, &["limits.ramp_down_v_per_s=1e-6".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("limits.ramp_down_v_per_s") && e.contains("use at least 15 V/s"),
            "{e}"
        );
        // 150 V at 15 V/s: exactly 10 s, accepted.
        parse_actuator(p(), PAPER, &["limits.ramp_down_v_per_s=15.0".into()]).unwrap();
        assert!(parse_actuator(p(), PAPER, &["limits.ramp_down_v_per_s=14.9".into()]).is_err());
    }

    /// Issue 13, defect 4: a model path `/dev/zero` made `selfsensed --check` hang (and a
    /// FIFO would block it). Only regular files of bounded size are read.
    #[test]
    fn a_model_path_to_dev_zero_a_fifo_or_a_directory_is_refused_at_once() {
        let e = load_actuator(Path::new("/dev/zero"), &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/dev/zero") && e.contains("a character device"),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let e = load_actuator(dir.path(), &[]).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        let fifo = dir.path().join("fifo.toml");
        let status = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(status.success());
        let e = load_actuator(&fifo, &[]).unwrap_err().to_string();
        assert!(e.contains("a FIFO"), "{e}");
        let big = dir.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; (MAX_CONFIG_FILE_BYTES + 1) as usize]).unwrap();
        let e = load_actuator(&big, &[]).unwrap_err().to_string();
        assert!(e.contains("larger than"), "{e}");
    }

    /// Issue 13, defect 4: `gain_v_per_um = -163` loaded ("config OK"), and `mode control;
    /// ref 5um` drove U to -150 V. The nominal closed loop is checked at load.
    #[test]
    fn a_negative_gain_controller_is_refused_with_its_closed_loop_poles() {
        let e = parse_actuator(p(), PAPER, &["controller.gain_v_per_um=-163.0".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("controller: the nominal closed loop") && e.contains("unstable"),
            "{e}"
        );
        assert!(
            e.contains("pole(s) on or outside the unit circle: z = "),
            "{e}"
        );
        // Ten times the gain is unstable too; a tenth of it is not.
        assert!(parse_actuator(p(), PAPER, &["controller.gain_v_per_um=1630.0".into()]).is_err());
        parse_actuator(p(), PAPER, &["controller.gain_v_per_um=16.3".into()]).unwrap();
        // A PID of the wrong sign, and a state space of the wrong sign.
        let pid = PAPER.replace(
            &PAPER[PAPER.find("[controller]").unwrap()..PAPER.find("[limits]").unwrap()],
            "[controller]\nkind = \"pid\"\nkp_v_per_um = 0.0\nki_v_per_um_s = -100.0\n\n",
        );
        let e = parse_actuator(p(), &pid, &[]).unwrap_err().to_string();
        assert!(e.contains("closed-loop pole(s)"), "{e}");
        parse_actuator(p(), &pid.replace("-100.0", "100.0"), &[]).unwrap();
        let ss = PAPER.replace(
            &PAPER[PAPER.find("[controller]").unwrap()..PAPER.find("[limits]").unwrap()],
            "[controller]\nkind = \"state-space\"\na = [[0.0]]\nb = [1.0]\nc = [-100.0]\nd = 0.0\n\
             discretisation = \"tustin\"\n\n",
        );
        let e = parse_actuator(p(), &ss, &[]).unwrap_err().to_string();
        assert!(e.contains("closed-loop pole(s)"), "{e}");
        parse_actuator(p(), &ss.replace("-100.0", "100.0"), &[]).unwrap();
    }

    #[test]
    fn errors_name_the_key() {
        let bad = PAPER.replace("d_p_um_per_v = 0.690", "d_p_um_per_v = -0.690");
        let e = parse_actuator(p(), &bad, &[]).unwrap_err().to_string();
        assert!(e.contains("piezo.d_p_um_per_v"), "{e}");
        let bad = PAPER.replace("rail_v = 10.0", "rail_v = 10.0\nrails = 3");
        let e = parse_actuator(p(), &bad, &[]).unwrap_err().to_string();
        assert!(e.contains("rails"), "{e}");
        let bad = PAPER.replace(
            "discretisation = \"tustin\"",
            "discretisation = \"bilinear\"",
        );
        let e = parse_actuator(p(), &bad, &[]).unwrap_err().to_string();
        assert!(
            e.contains("charge_amp.transfer.discretisation") && e.contains("bilinear"),
            "{e}"
        );
    }

    #[test]
    fn the_charge_amp_dynamics_input_defaults_to_quasi_static_and_is_checked() {
        let q = |text: &str| parse_actuator(p(), text, &[]).map(|a| a.observer.charge_amp_input);
        assert_eq!(q(PAPER).unwrap(), ChargeAmpInput::QuasiStatic);
        let without = PAPER.replace("charge_amp_dynamics_on = \"quasi-static\"\n", "");
        assert_ne!(without, PAPER);
        assert_eq!(q(&without).unwrap(), ChargeAmpInput::QuasiStatic);
        let literal = PAPER.replace(
            "charge_amp_dynamics_on = \"quasi-static\"",
            "charge_amp_dynamics_on = \"voltage\"",
        );
        assert_eq!(q(&literal).unwrap(), ChargeAmpInput::Voltage);
        let bad = PAPER.replace(
            "charge_amp_dynamics_on = \"quasi-static\"",
            "charge_amp_dynamics_on = \"u\"",
        );
        let e = q(&bad).unwrap_err().to_string();
        assert!(
            e.contains("observer.charge_amp_dynamics_on") && e.contains("\"quasi-static\""),
            "{e}"
        );
    }

    #[test]
    fn the_force_limit_and_the_runaway_guard_are_read_in_si() {
        // The shipped model has a 5 mN limit and the guard on with its defaults.
        let plan = parse_actuator(p(), PAPER, &[]).unwrap();
        let f = plan.force_limit.unwrap();
        assert!((f.max_abs_n - 5e-3).abs() < 1e-15);
        assert_eq!(f.back_off_v_per_s, None);
        let g = plan.runaway_guard.unwrap();
        assert_eq!(
            (
                g.max_force_n,
                g.model_margin,
                g.margin_m,
                g.force_factor,
                g.persist_s
            ),
            (f.max_abs_n, 0.25, 1e-6, 1.5, 0.2)
        );
        let no_limit =
            without_force_control(PAPER).replace("force_limit_mn = 5.0", "# no force limit");
        let none = no_limit.replace("runaway_guard = true", "# no guard");
        let plan = parse_actuator(p(), &none, &[]).unwrap();
        assert_eq!((plan.force_limit, plan.runaway_guard), (None, None));
        // The guard needs the limit; the back-off needs it too.
        let e = parse_actuator(p(), &no_limit, &[]).unwrap_err().to_string();
        assert!(
            e.contains("limits.runaway_guard") && e.contains("force_limit_mn"),
            "{e}"
        );
        let off = parse_actuator(p(), PAPER, &["limits.runaway_guard=false".into()]).unwrap();
        assert_eq!(off.runaway_guard, None);
        let e = parse_actuator(p(), PAPER, &["limits.guard_persist_ms=1".into()]);
        let e = e.unwrap_err().to_string();
        assert!(e.contains("limits.guard_persist_ms"), "{e}");
        let bad = none.replace(
            "# force_backoff_v_per_s = 50.0",
            "force_backoff_v_per_s = 50.0",
        );
        let e = parse_actuator(p(), &bad, &[]).unwrap_err().to_string();
        assert!(e.contains("limits.force_backoff_v_per_s"), "{e}");
    }

    #[test]
    fn the_stuck_and_bridging_limits_have_defaults_and_can_be_turned_off() {
        let plan = parse_actuator(p(), PAPER, &[]).unwrap();
        let s = plan.uo_stuck.unwrap();
        assert!((s.window_s - 10e-3).abs() < 1e-15 && (s.tolerance_v - 1.5e-3).abs() < 1e-15);
        assert_eq!(plan.max_bridging_s, Some(0.1));
        // Absent keys take the same defaults.
        let bare: String = PAPER
            .lines()
            .filter(|l| {
                ![
                    "uo_stuck_window_ms",
                    "uo_stuck_tolerance_mv",
                    "max_bridging_ms",
                ]
                .iter()
                .any(|k| l.starts_with(k))
            })
            .map(|l| format!("{l}\n"))
            .collect();
        let b = parse_actuator(p(), &bare, &[]).unwrap();
        assert_eq!(
            (b.uo_stuck, b.max_bridging_s),
            (plan.uo_stuck, plan.max_bridging_s)
        );
        let off = parse_actuator(
            p(),
            PAPER,
            &[
                "limits.uo_stuck_window_ms=0".into(),
                "limits.max_bridging_ms=0".into(),
            ],
        )
        .unwrap();
        assert_eq!((off.uo_stuck, off.max_bridging_s), (None, None));
        let e = parse_actuator(p(), PAPER, &["limits.max_bridging_ms=-1".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("limits.max_bridging_ms"), "{e}");
        let e = parse_actuator(p(), PAPER, &["limits.uo_stuck_window_ms=0.01".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("shorter than two ticks"), "{e}");
    }

    #[test]
    fn unstable_dynamics_are_refused() {
        // A pole in the right half plane: s^2 - 54.37 s + 1.36e7.
        let bad = PAPER.replace("[1.0, 54.37, 1.36e7]", "[1.0, -54.37, 1.36e7]");
        let e = parse_actuator(p(), &bad, &[]).unwrap_err().to_string();
        assert!(e.contains("observer model"), "{e}");
    }

    #[test]
    fn the_fast_contact_detector_is_read_checked_and_can_be_turned_off() {
        let plan = parse_actuator(p(), PAPER, &[]).unwrap();
        let f = plan.observer.contact.fast.expect("shipped on");
        assert_eq!(f.lowpass_hz, 300.0);
        assert!((f.baseline_tau_s - 0.1).abs() < 1e-15);
        assert!((f.on_threshold_n - 0.08e-3).abs() < 1e-15);
        assert!((f.debounce_s - 0.5e-3).abs() < 1e-15);
        assert_eq!(f.slew_gate_v_per_s, 200.0);
        assert!((f.holdoff_s - 30e-3).abs() < 1e-15);
        let off = ["observer.contact.fast.enabled=false".to_string()];
        let plan = parse_actuator(p(), PAPER, &off).unwrap();
        assert!(plan.observer.contact.fast.is_none());
        for (o, key) in [
            ("observer.contact.fast.lowpass_hz=12000", "fast.lowpass_hz"),
            (
                "observer.contact.fast.on_threshold_mn=0",
                "fast.on_threshold_mn",
            ),
            (
                "observer.contact.fast.baseline_tau_ms=-1",
                "fast.baseline_tau_ms",
            ),
            ("observer.contact.fast.holdoff_ms=-1", "fast.holdoff_ms"),
        ] {
            let e = parse_actuator(p(), PAPER, &[o.to_string()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{o}: {e}");
        }
        // Without the table: off; with it, every key but the table's presence is optional.
        let text = PAPER.replace("[observer.contact.fast]", "[observer.contact.fast_unused]");
        assert!(parse_actuator(p(), &text, &[]).is_err());
        let start = PAPER.find("[observer.contact.fast]").unwrap();
        let end = start + PAPER[start..].find("\n\n").unwrap();
        let without = format!("{}{}", &PAPER[..start], &PAPER[end..]);
        let plan = parse_actuator(p(), &without, &[]).unwrap();
        assert!(plan.observer.contact.fast.is_none());
        let minimal = format!(
            "{}[observer.contact.fast]{}",
            &PAPER[..start],
            &PAPER[end..]
        );
        let f = parse_actuator(p(), &minimal, &[])
            .unwrap()
            .observer
            .contact
            .fast;
        assert_eq!(f, Some(plan_fast_defaults()));
    }

    #[test]
    fn the_hysteresis_correction_is_read_in_si_and_its_errors_name_the_key() {
        // Shipped off, one override from on.
        let plan = parse_actuator(p(), PAPER, &[]).unwrap();
        let c = plan.observer.calibration.expect("shipped on");
        assert_eq!((c.n_correction_plays(), c.n_corrections()), (0, 0));
        let on = ["observer.calibration.correction_step_v=1.5".to_string()];
        let c = parse_actuator(p(), PAPER, &on)
            .unwrap()
            .observer
            .calibration;
        let c = c.unwrap();
        assert_eq!((c.correction_step_v, c.correction_max_v), (1.5, 24.0));
        assert_eq!((c.n_correction_plays(), c.n_corrections()), (16, 4));
        assert!((c.correction_spacing_v() - 8.0).abs() < 1e-12);
        assert!((c.correction_bound - 0.01).abs() < 1e-15);
        for (o, key, what) in [
            ("correction_step_v=-1", "correction_step_v", "positive"),
            ("correction_max_v=60", "correction_max_v", "40 grid plays"),
            ("correction_max_v=1", "correction_max_v", "0 grid plays"),
            ("correction_basis=9", "correction_basis", "9 hat functions"),
            ("correction_bound_pct=200", "correction_bound_pct", "200"),
        ] {
            let o = format!("observer.calibration.{o}");
            let e = parse_actuator(p(), PAPER, &[on[0].clone(), o.clone()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(key) && e.contains(what), "{o}: {e}");
        }
        let no_basis = PAPER.replace("correction_basis = 4\n", "");
        assert_ne!(no_basis, PAPER);
        let e = parse_actuator(p(), &no_basis, &on).unwrap_err().to_string();
        assert!(
            e.contains("correction_basis") && e.contains("missing"),
            "{e}"
        );
    }

    /// The documented defaults of `[observer.contact.fast]`.
    fn plan_fast_defaults() -> FastContactParams {
        FastContactParams {
            lowpass_hz: 300.0,
            baseline_tau_s: 100.0 * 1e-3,
            on_threshold_n: 0.08 * 1e-3,
            debounce_s: 0.5 * 1e-3,
            slew_gate_v_per_s: 200.0,
            holdoff_s: 30.0 * 1e-3,
        }
    }

    #[test]
    fn overrides_apply_and_are_checked() {
        let plan = parse_actuator(p(), PAPER, &["piezo.s_p_um_per_mn=1.30".into()]).unwrap();
        assert!((plan.observer.s_p_m_per_n - 1.30e-3).abs() < 1e-15);
        let plan = parse_actuator(p(), PAPER, &["observer.contact.mode=free".into()]).unwrap();
        assert_eq!(plan.observer.contact.mode, ContactMode::Free);
        let e = parse_actuator(p(), PAPER, &["piezo.s_p=1.3".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no key `piezo.s_p`"), "{e}");
        let e = parse_actuator(p(), PAPER, &["limits.u_max_v=400".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("limits.u_max_v"), "{e}");
    }
}
