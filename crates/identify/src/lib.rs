//! Identification of the self-sensing actuator model from recordings (docs/model.md section 5):
//! what `selfsense identify` runs. See `docs/identification.md` for the methods.
//! Workspace crates it depends on: `config`, `dsp`, `observer`, `record`, `telemetry`
//! (`experiment` in tests). Never on the RT thread: offline fits.
//!
//! Five recordings, each optional, each fitting what it allows:
//!
//! - **hold** (long free holds at a few voltages, external displacement sensor): the
//!   leakage resistance R_fp and the dielectric absorption k_DA, tau_DA, from the charge the
//!   displacement does not explain: `q_s - alpha y = (1 / R_fp) integral U dt + k_DA / (1 +
//!   tau_DA s) U + I_0 t + q_0` (actuator creep and hysteresis move the tip, so `alpha y`
//!   takes them out). Fitted first: the other fits remove the leakage and absorption with
//!   the identified values.
//! - **creep** (a long voltage step, free): the creep `F_tfcr(s) = sum_j g_j / (tau_j s + 1)`
//!   in C/V, from the slow part of the charge `q - L - Q_DA + C (H(s) - H(0)) U` (the
//!   observer's own subtraction) with one free level per constant-voltage interval (that is
//!   where Gamma sits); time constants by variable projection (Nelder-Mead on ln tau, gains
//!   by least squares).
//! - **sweep** (a slow triangular sweep with minor loops, free): the Prandtl-Ishlinskii
//!   weights on a threshold grid by non-negative least squares on the same charge minus the
//!   identified creep; one free offset per charge-amplifier reset segment.
//! - **step** (voltage steps or a PRBS, free, external displacement sensor): D(s) from the
//!   displacement and H(s) from the charge by output-error fits (Levenberg-Marquardt on the
//!   poles and zeros, variable projection for the amplitudes). Each change of U gets its own
//!   amplitude, so the hysteresis (rate-independent: constant output between changes)
//!   drops out exactly. alpha = charge / displacement at steady state; d_p = S / alpha and
//!   H(0) = (C_r - S) / C with S the saturation slope of the identified Gamma.
//! - **force** (a force series at constant voltage with a force sensor): s_p from the
//!   steady displacement against the force, beta from the steady charge against the force.
#![forbid(unsafe_code)]

mod data;
mod fits;
mod hold;
pub mod linalg;
pub mod lti;

use std::fmt::Write as _;

use selfsense_dsp::{Complex, ContinuousTf};
use selfsense_observer::{FilterSpec, ObserverParams};

pub use data::{Signals, INVALID_EVENTS};
pub use fits::default_thresholds;
pub use lti::{Order, PoleZero};

/// Why an identification failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// Reading a CSV (the message names the file, line and column).
    #[error(transparent)]
    Read(#[from] selfsense_record::ReadError),
    /// The recording cannot serve the fit asked of it.
    #[error("{file}: {message}")]
    Data {
        /// The recording.
        file: String,
        /// What is wrong, and where.
        message: String,
    },
    /// The base model (its charge-amplifier part is needed to compute the charge).
    #[error("base model: {0}")]
    Model(String),
    /// A fit did not converge to an admissible model.
    #[error("fit: {0}")]
    Fit(String),
}

/// How well a fit reproduces its data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quality {
    /// Samples (or block means) fitted.
    pub samples: usize,
    /// Root-mean-square residual, in the data's unit.
    pub rms: f64,
    /// Largest residual.
    pub max_abs: f64,
    /// Variance accounted for, percent: `100 (1 - var(residual) / var(data))`.
    pub vaf_percent: f64,
}

/// A fitted value and its standard error (from the linearised least-squares covariance, the
/// residual's variance scaled for its lag-1 autocorrelation: a residual with more structure
/// than that, a drift over minutes, makes it optimistic).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The value.
    pub value: f64,
    /// Its standard error.
    pub se: f64,
}

/// The hold fit: leakage and dielectric absorption.
#[derive(Debug, Clone)]
pub struct HoldFit {
    /// Charge per displacement over the holds, C/m (a by-product: the step fit's alpha is
    /// the one the model takes).
    pub alpha_c_per_m: Estimate,
    /// Leakage conductance 1 / R_fp, S.
    pub leak_conductance_s: Estimate,
    /// R_fp, ohm; None when the conductance is not three standard errors above zero.
    pub r_leak_ohm: Option<f64>,
    /// k_DA, C/V.
    pub k_da_c_per_v: Estimate,
    /// tau_DA, s (meaningless unless `da_detected`).
    pub tau_da_s: Estimate,
    /// Whether k_DA is three standard errors away from zero.
    pub da_detected: bool,
    /// A constant current into the charge amplifier's input (op-amp bias, an offset of the
    /// HV amplifier's output through R_fp), A. Not part of the observer's model.
    pub drift_current_a: Estimate,
    /// Correlation coefficients of the estimates, pairwise, among alpha, 1/R_fp, k_DA,
    /// tau_DA, I_0.
    pub correlation: Vec<(&'static str, &'static str, f64)>,
    /// Residual of the quasi-static charge (block means), C.
    pub quality: Quality,
    /// The leakage charge at the record's largest |integral U dt|, C.
    pub leak_charge_c: f64,
    /// The absorption's settled charge at the record's largest |U|, C.
    pub da_charge_c: f64,
    /// Constant-voltage holds in the record.
    pub holds: usize,
    /// Lag-1 autocorrelation of the block residuals (0 to 0.999; the standard errors
    /// include its factor `sqrt((1 + rho) / (1 - rho))`).
    pub residual_rho: f64,
    /// Charge-amplifier resets stitched.
    pub resets: usize,
    /// Length of the record, s.
    pub span_s: f64,
}

impl HoldFit {
    /// The correlation coefficient of two estimates by name (`"1/R_fp"`, `"k_DA"`, ...).
    pub fn corr(&self, a: &str, b: &str) -> Option<f64> {
        self.correlation
            .iter()
            .find(|(x, y, _)| (*x == a && *y == b) || (*x == b && *y == a))
            .map(|(_, _, r)| *r)
    }

    /// The largest |correlation| between two of 1/R_fp, k_DA, tau_DA and I_0, with the pair.
    pub fn worst_correlation(&self) -> (&'static str, &'static str, f64) {
        self.correlation
            .iter()
            .filter(|(a, b, _)| *a != "alpha" && *b != "alpha")
            .copied()
            .max_by(|x, y| x.2.abs().total_cmp(&y.2.abs()))
            .unwrap_or(("", "", f64::NAN))
    }
}

/// The creep fit.
#[derive(Debug, Clone)]
pub struct CreepFit {
    /// Time constants, s, increasing.
    pub time_constants_s: Vec<f64>,
    /// Steady-state gains of each term, C/V.
    pub gains_c_per_v: Vec<f64>,
    /// The sum as one factored transfer function (C/V), the config's `[creep]`.
    pub tf: ContinuousTf,
    /// Residual of the slow charge, C.
    pub quality: Quality,
}

/// The Prandtl-Ishlinskii fit.
#[derive(Debug, Clone)]
pub struct HysteresisFit {
    /// Thresholds, V (the first 0: the linear part).
    pub thresholds_v: Vec<f64>,
    /// Weights, C/V, non-negative.
    pub weights_c_per_v: Vec<f64>,
    /// Residual of the charge, C.
    pub quality: Quality,
}

impl HysteresisFit {
    /// The saturation slope `S = sum w_i` (C/V): the charge per volt once every play has
    /// yielded.
    pub fn saturation_slope(&self) -> f64 {
        self.weights_c_per_v.iter().sum()
    }
}

/// An output-error fit of one transfer function.
#[derive(Debug, Clone)]
pub struct DynamicsFit {
    /// The model.
    pub model: PoleZero,
    /// In the config form.
    pub tf: ContinuousTf,
    /// The amplitude found for each change of U (m for D, C for the charge).
    pub amplitudes: Vec<f64>,
    /// Residual, in the data's unit.
    pub quality: Quality,
    /// Levenberg-Marquardt iterations.
    pub iterations: usize,
}

/// What the step record gave.
#[derive(Debug, Clone)]
pub struct StepFit {
    /// D(s), normalised to the base model's D(0), from the displacement (if the record has
    /// one).
    pub d: Option<DynamicsFit>,
    /// N(s) = (C_r - C H(s)) / (C_r - C H(0)), from the charge.
    pub n: DynamicsFit,
    /// H(s).
    pub h: ContinuousTf,
    /// alpha, C/m (needs the displacement).
    pub alpha_c_per_m: Option<f64>,
    /// d_p = S / alpha, m/V (needs the displacement).
    pub d_p_m_per_v: Option<f64>,
    /// The step's secant (displacement step over voltage step, what a linear fit of a step
    /// calls d_p), m/V; below d_p when the piezo is hysteretic.
    pub secant_m_per_v: Option<f64>,
    /// The saturation slope S used (C/V) and where it came from.
    pub slope_c_per_v: f64,
    /// `"sweep"` (the identified Gamma) or `"base model"` (alpha d_p of the base model).
    pub slope_source: &'static str,
}

/// What the force series gave.
#[derive(Debug, Clone)]
pub struct ForceFit {
    /// s_p, m/N (needs the displacement).
    pub s_p_m_per_n: Option<f64>,
    /// beta, C/N.
    pub beta_c_per_n: f64,
    /// Residual of the displacement, m.
    pub compliance_quality: Option<Quality>,
    /// Residual of the charge, C.
    pub charge_quality: Quality,
    /// Force range covered, N.
    pub force_span_n: f64,
}

/// Options of an identification.
#[derive(Debug, Clone)]
pub struct Options {
    /// Number of plays, the linear (r = 0) one included. Default 15.
    pub n_plays: usize,
    /// The largest input the threshold grid covers, V (thresholds i * u / n); None: the
    /// sweep's peak |U|.
    pub threshold_span_v: Option<f64>,
    /// Exponent of the threshold grid (`r_i = span (i / n)^power`). Default 1.5: denser at
    /// low voltage, where the virgin curve starts and the paper's experiments work.
    pub threshold_power: f64,
    /// Number of first-order creep terms. Default 2.
    pub creep_terms: usize,
    /// Time left out after each voltage change in the creep record, s. Default 0.5.
    pub creep_settle_s: f64,
    /// Orders of D's numerator and denominator; None: the base model's (1+1 / 1+1).
    pub d_orders: Option<(Order, Order)>,
    /// Orders of H's numerator and denominator (real roots only are usual); None: the base
    /// model's (3+0 / 3+0).
    pub h_orders: Option<(Order, Order)>,
    /// Time left out after each voltage change in the hold record, s. Default 0.5.
    pub hold_settle_s: f64,
    /// Block length of the hold fit, s. Default 0.1.
    pub hold_block_s: f64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            n_plays: 15,
            threshold_span_v: None,
            threshold_power: 1.5,
            creep_terms: 2,
            creep_settle_s: 0.5,
            d_orders: None,
            h_orders: None,
            hold_settle_s: 0.5,
            hold_block_s: 0.1,
        }
    }
}

/// The recordings of one identification (any subset).
#[derive(Debug, Clone, Default)]
pub struct Recordings {
    /// Long holds at a few voltages, free, with a displacement column.
    pub hold: Option<Signals>,
    /// Steps or PRBS, free, with a displacement column.
    pub step: Option<Signals>,
    /// Slow triangular sweep with minor loops, free.
    pub sweep: Option<Signals>,
    /// Long step, free.
    pub creep: Option<Signals>,
    /// Force series at constant voltage, with a force column (and a displacement one for
    /// s_p).
    pub force: Option<Signals>,
}

/// Everything identified.
#[derive(Debug, Clone)]
pub struct Identified {
    /// The base model (the report compares with it). The other fits computed the charge
    /// with its values, the leakage and absorption replaced by the hold fit's.
    pub base: ObserverParams,
    /// From the hold record.
    pub hold: Option<HoldFit>,
    /// From the step record.
    pub step: Option<StepFit>,
    /// From the sweep.
    pub hysteresis: Option<HysteresisFit>,
    /// From the long step.
    pub creep: Option<CreepFit>,
    /// From the force series.
    pub force: Option<ForceFit>,
    /// Things the user should know (a part fitted without the record another part needs).
    pub notes: Vec<String>,
}

/// The observer parameters of an actuator model file (the base of an identification).
pub fn load_base_model(path: &std::path::Path) -> Result<ObserverParams, IdentifyError> {
    selfsense_config::load_actuator(path, &[])
        .map(|plan| plan.observer)
        .map_err(|e| IdentifyError::Model(e.to_string()))
}

/// Runs every fit the recordings allow. `base` gives what is not identified here (C, C_r,
/// the initial D and H, the discretisations; R_fp, k_DA, tau_DA without a hold record): the
/// leakage, dielectric absorption and H dynamics are removed from the charge with its values
/// (the leakage and absorption with the hold fit's when there is one).
pub fn identify(
    base_model: &ObserverParams,
    rec: &Recordings,
    opts: &Options,
) -> Result<Identified, IdentifyError> {
    if opts.n_plays == 0 || opts.n_plays > 200 {
        return Err(IdentifyError::Fit(format!(
            "n_plays = {}: use 1 to 200",
            opts.n_plays
        )));
    }
    if opts.creep_terms == 0 || opts.creep_terms > 4 {
        return Err(IdentifyError::Fit(format!(
            "creep_terms = {}: use 1 to 4",
            opts.creep_terms
        )));
    }
    if !(opts.hold_settle_s >= 0.0 && opts.hold_block_s > 0.0) {
        return Err(IdentifyError::Fit(format!(
            "hold_settle_s = {}, hold_block_s = {}: use >= 0 and > 0",
            opts.hold_settle_s, opts.hold_block_s
        )));
    }
    let mut notes = Vec::new();
    let hold = match &rec.hold {
        Some(s) => {
            let c = fits::charges_of(base_model, s, false)?;
            Some(hold::fit_hold(
                s,
                &c,
                opts.hold_settle_s,
                opts.hold_block_s,
            )?)
        }
        None => None,
    };
    let mut base_eff = base_model.clone();
    match &hold {
        Some(h) => {
            apply_hold(&mut base_eff, h);
            if h.r_leak_ohm.is_none() {
                notes.push(format!(
                    "hold: no leakage three standard errors above zero (1/R_fp = {:.3e} +/- {:.1e} S): R_fp kept from the base model",
                    h.leak_conductance_s.value, h.leak_conductance_s.se
                ));
            }
            if !h.da_detected {
                notes.push(format!(
                    "hold: no dielectric absorption three standard errors away from zero (k_DA = {:.3e} +/- {:.1e} C/V): tau_DA kept from the base model",
                    h.k_da_c_per_v.value, h.k_da_c_per_v.se
                ));
            }
        }
        None => notes.push(
            "no hold record: R_fp, k_DA and tau_DA taken from the base model unchecked (an error there goes into the creep fit)"
                .into(),
        ),
    }
    let base = &base_eff;
    let creep = match &rec.creep {
        Some(s) => {
            let c = fits::charges(base, s)?;
            Some(fits::fit_creep(
                s,
                &c,
                opts.creep_terms,
                opts.creep_settle_s,
            )?)
        }
        None => None,
    };
    let hysteresis = match &rec.sweep {
        Some(s) => {
            let c = fits::charges(base, s)?;
            let span = match opts.threshold_span_v {
                Some(v) => v,
                None => s.u_v.iter().fold(0.0_f64, |m, v| m.max(v.abs())),
            };
            if !(span.is_finite() && span > 0.0) {
                return Err(IdentifyError::Data {
                    file: s.source.clone(),
                    message: "column u_v: the sweep never leaves 0 V".into(),
                });
            }
            let runner = creep.as_ref().map(|cf| fits::ContinuousTfRunner {
                taus: cf.time_constants_s.clone(),
                gains: cf.gains_c_per_v.clone(),
                ts: s.ts_s,
            });
            if runner.is_none() {
                notes.push(
                    "hysteresis fitted without a creep record: the sweep's creep goes into Gamma"
                        .into(),
                );
            }
            let th = default_thresholds(opts.n_plays, span, opts.threshold_power);
            Some(fits::fit_hysteresis(s, &c, &th, runner.as_ref())?)
        }
        None => None,
    };
    let step = match &rec.step {
        Some(s) => Some(fit_step(
            base,
            s,
            hysteresis.as_ref(),
            creep.as_ref(),
            opts,
            &mut notes,
        )?),
        None => None,
    };
    let force = match &rec.force {
        Some(s) => {
            let c = fits::charges(base, s)?;
            Some(fits::fit_force(s, &c)?)
        }
        None => None,
    };
    Ok(Identified {
        base: base_model.clone(),
        hold,
        step,
        hysteresis,
        creep,
        force,
        notes,
    })
}

/// The hold fit's leakage and absorption in `p` (each only where it was identified; k_DA
/// always, as fitted).
fn apply_hold(p: &mut ObserverParams, h: &HoldFit) {
    if let Some(r) = h.r_leak_ohm {
        p.r_leak_ohm = r;
    }
    p.k_da_c_per_v = h.k_da_c_per_v.value;
    if h.da_detected {
        p.tau_da_s = h.tau_da_s.value;
    }
}

/// Truncates or extends the root lists of `m` to the requested orders.
fn reshape(m: &PoleZero, orders: Option<(Order, Order)>) -> PoleZero {
    let Some((zo, po)) = orders else {
        return m.clone();
    };
    let mut m = m.clone();
    let extend_real = |v: &mut Vec<f64>, n: usize| {
        v.truncate(n);
        while v.len() < n {
            let top = v.iter().fold(100.0_f64, |a, w| a.max(w.abs()));
            v.push(2.0 * top);
        }
    };
    let extend_pairs = |v: &mut Vec<(f64, f64)>, n: usize, zeta: f64| {
        v.truncate(n);
        while v.len() < n {
            let top = v.iter().fold(1000.0_f64, |a, p| a.max(p.0));
            v.push((2.0 * top, zeta));
        }
    };
    extend_real(&mut m.zeros_real, zo.real);
    extend_pairs(&mut m.zeros_pairs, zo.pairs, 0.5);
    extend_real(&mut m.poles_real, po.real);
    extend_pairs(&mut m.poles_pairs, po.pairs, 0.1);
    m
}

fn fit_step(
    base: &ObserverParams,
    s: &Signals,
    hyst: Option<&HysteresisFit>,
    creep: Option<&CreepFit>,
    opts: &Options,
    notes: &mut Vec<String>,
) -> Result<StepFit, IdentifyError> {
    let c = fits::charges(base, s)?;
    let mut bases = fits::step_bases(s)?;
    let n_steps = bases.len();
    let ts = s.ts_s;
    // The creep moves the quasi-static displacement between the steps: one more basis.
    if let Some(cf) = creep {
        let runner = fits::ContinuousTfRunner {
            taus: cf.time_constants_s.clone(),
            gains: cf.gains_c_per_v.clone(),
            ts,
        };
        bases.push(runner.run(&s.u_v));
    } else {
        notes.push("step fitted without a creep record: the creep during the steps biases D and H slightly".into());
    }
    let c_r = base.c_reference_f;
    let c_fb = base.c_feedback_f;
    // N from the base H: (C_r - C H(s)) / (C_r - C H(0)).
    let hb = &base.charge_amp.tf;
    let h0b = hb.dc_gain();
    let n_base = ContinuousTf {
        gain: 1.0 / (c_r - c_fb * h0b),
        num: vec![
            hb.denominator()
                .scale(c_r)
                .add(&hb.numerator().scale(-c_fb))
                .0,
        ],
        den: hb.den.clone(),
    };
    let n_init = PoleZero::from_tf(&n_base)
        .ok_or_else(|| IdentifyError::Model("charge_amp.transfer: cannot form N(s)".into()))?;
    let n_init = reshape(&n_init, opts.h_orders);
    let rows_q: Vec<usize> = (0..s.len())
        .filter(|k| c.segment[*k] != usize::MAX)
        .collect();
    let n = fits::fit_dynamics(
        &c.qp, &rows_q, &c.segment, &bases, n_steps, &n_init, ts, false,
    )?;
    let d = if s.has_displacement() {
        let d_init = PoleZero::from_tf(&base.dynamics.tf)
            .ok_or_else(|| IdentifyError::Model("piezo.dynamics: D(0) must be finite".into()))?;
        let d_init = reshape(&d_init, opts.d_orders);
        let rows_y: Vec<usize> = (0..s.len()).filter(|k| s.y_m[*k].is_finite()).collect();
        let seg0 = vec![0; s.len()];
        Some(fits::fit_dynamics(
            &s.y_m, &rows_y, &seg0, &bases, n_steps, &d_init, ts, true,
        )?)
    } else {
        notes.push(format!(
            "{}: no displacement column: D(s), alpha and d_p not identified",
            s.source
        ));
        None
    };
    let alpha = d.as_ref().map(|d| {
        let num: f64 = d
            .amplitudes
            .iter()
            .zip(&n.amplitudes)
            .map(|(y, q)| y * q)
            .sum();
        let den: f64 = d.amplitudes.iter().map(|y| y * y).sum();
        num / den
    });
    let (slope, source) = match (hyst, alpha) {
        (Some(h), _) => (h.saturation_slope(), "sweep"),
        (None, Some(a)) => (a * base.d_p_m_per_v, "base model"),
        (None, None) => (base.alpha_c_per_m * base.d_p_m_per_v, "base model"),
    };
    if hyst.is_none() {
        notes.push("no sweep: H(0) and d_p use the base model's d_p".into());
    }
    let h = fits::h_from_n(&n.model, c_r, c_fb, slope)
        .ok_or_else(|| IdentifyError::Fit("H(s): cannot factor the numerator".into()))?;
    // The secant of each step.
    let mut du = Vec::new();
    let u = &s.u_v;
    let mut k = 1;
    while k < u.len() {
        if u[k] != u[k - 1] {
            let before = u[k - 1];
            while k < u.len() && u[k] != u[k - 1] {
                k += 1;
            }
            if u[k - 1] != before {
                du.push(u[k - 1] - before);
            }
        } else {
            k += 1;
        }
    }
    let secant = d.as_ref().map(|d| {
        let num: f64 = d.amplitudes.iter().zip(&du).map(|(y, v)| y * v).sum();
        let den: f64 = du.iter().map(|v| v * v).sum();
        num / den
    });
    Ok(StepFit {
        d_p_m_per_v: alpha.map(|a| slope / a),
        alpha_c_per_m: alpha,
        secant_m_per_v: secant,
        d,
        n,
        h,
        slope_c_per_v: slope,
        slope_source: source,
    })
}

/// A float as TOML (always with a decimal point or an exponent).
fn num(v: f64) -> String {
    if v == 0.0 {
        "0.0".into()
    } else if (1e-3..1e7).contains(&v.abs()) {
        let s = format!("{v}");
        if s.contains('.') {
            s
        } else {
            format!("{s}.0")
        }
    } else {
        format!("{v:e}")
    }
}

fn num7(v: f64) -> String {
    if v == 0.0 {
        "0.0".into()
    } else {
        format!("{v:.6e}")
    }
}

fn factors(f: &[Vec<f64>]) -> String {
    let parts: Vec<String> = f
        .iter()
        .map(|c| {
            format!(
                "[{}]",
                c.iter().map(|v| num(*v)).collect::<Vec<_>>().join(", ")
            )
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

fn roots_text(r: &[Complex]) -> String {
    let mut v: Vec<String> = r
        .iter()
        .filter(|c| c.im >= 0.0)
        .map(|c| {
            if c.im == 0.0 {
                format!("{:.6}", c.re)
            } else {
                format!("{:.6} +/- {:.6}j", c.re, c.im)
            }
        })
        .collect();
    v.sort();
    v.join(", ")
}

fn resonance(tf: &ContinuousTf) -> Option<(f64, f64)> {
    let p = tf.poles().ok()?;
    let c = p
        .iter()
        .filter(|c| c.im > 0.0)
        .min_by(|a, b| (-a.re / a.abs()).total_cmp(&(-b.re / b.abs())))?;
    Some((c.abs() / std::f64::consts::TAU, -c.re / c.abs()))
}

fn quality_line(q: &Quality, unit: &str, scale: f64) -> String {
    format!(
        "rms {:.4} {unit}, max {:.4} {unit}, VAF {:.5} %, {} samples",
        q.rms * scale,
        q.max_abs * scale,
        q.vaf_percent,
        q.samples
    )
}

impl Identified {
    /// The observer parameters of `base` with every identified value in place. D, H, d_p,
    /// s_p, alpha and beta only if `all` (the hysteresis, the creep, the leakage and the
    /// absorption always).
    pub fn apply(&self, base: &ObserverParams, all: bool) -> ObserverParams {
        let mut p = base.clone();
        if let Some(h) = &self.hold {
            apply_hold(&mut p, h);
        }
        if let Some(h) = &self.hysteresis {
            p.hysteresis_thresholds_v = h.thresholds_v.clone();
            p.hysteresis_weights_c_per_v = h.weights_c_per_v.clone();
        }
        if let Some(c) = &self.creep {
            p.creep = Some(FilterSpec {
                tf: c.tf.clone(),
                method: selfsense_dsp::Discretisation::Zoh,
            });
        }
        if all {
            if let Some(st) = &self.step {
                if let Some(d) = &st.d {
                    p.dynamics.tf = d.tf.clone();
                }
                p.charge_amp.tf = st.h.clone();
                if let (Some(a), Some(dp)) = (st.alpha_c_per_m, st.d_p_m_per_v) {
                    p.alpha_c_per_m = a;
                    p.d_p_m_per_v = dp;
                }
            }
            if let Some(f) = &self.force {
                if let Some(sp) = f.s_p_m_per_n {
                    p.s_p_m_per_n = sp;
                }
                p.beta_c_per_n = f.beta_c_per_n;
            }
        }
        p
    }

    /// The identified sections in the exact format of the actuator config file, with the
    /// fit quality as comments.
    pub fn to_toml(&self) -> String {
        let mut o = String::new();
        let _ = writeln!(
            o,
            "# Identified by selfsense identify; fit quality in the comments."
        );
        let step = self.step.as_ref();
        let force = self.force.as_ref();
        if step.is_some_and(|s| s.d.is_some()) || force.is_some() {
            let _ = writeln!(o, "\n[piezo]");
            if let Some(st) = step {
                if let (Some(dp), Some(a)) = (st.d_p_m_per_v, st.alpha_c_per_m) {
                    let _ = writeln!(
                        o,
                        "# d_p = S / alpha, S = {:.6e} C/V ({}); the step's secant is {:.4} um/V.",
                        st.slope_c_per_v,
                        st.slope_source,
                        st.secant_m_per_v.unwrap_or(f64::NAN) * 1e6
                    );
                    let _ = writeln!(o, "d_p_um_per_v = {}", num(round_sig(dp * 1e6, 6)));
                    let _ = writeln!(o, "alpha_c_per_m = {}", num(round_sig(a, 6)));
                }
            }
            if let Some(f) = force {
                let _ = writeln!(
                    o,
                    "# force series over {:.3} mN; charge residual {}",
                    f.force_span_n * 1e3,
                    quality_line(&f.charge_quality, "pC", 1e12)
                );
                if let (Some(sp), Some(q)) = (f.s_p_m_per_n, f.compliance_quality) {
                    let _ = writeln!(o, "# compliance residual {}", quality_line(&q, "nm", 1e9));
                    let _ = writeln!(o, "s_p_um_per_mn = {}", num(round_sig(sp * 1e3, 6)));
                }
                let _ = writeln!(
                    o,
                    "beta_nc_per_mn = {}",
                    num(round_sig(f.beta_c_per_n * 1e6, 6))
                );
            }
        }
        if let Some(st) = step {
            if let Some(d) = &st.d {
                let tf = &d.tf;
                let (f, z) = resonance(tf).unwrap_or((f64::NAN, f64::NAN));
                let _ = writeln!(o, "\n[piezo.dynamics]");
                let _ = writeln!(
                    o,
                    "# output-error fit of the displacement: {}",
                    quality_line(&d.quality, "nm", 1e9)
                );
                let _ = writeln!(o, "# poles: {}", roots_text(&d.model.poles()));
                let _ = writeln!(o, "# zeros: {}", roots_text(&d.model.zeros()));
                let _ = writeln!(
                    o,
                    "# resonance {f:.2} Hz, damping {z:.5}, D(0) = {:.6}",
                    tf.dc_gain()
                );
                let _ = writeln!(o, "gain = {}", num(tf.gain));
                let _ = writeln!(o, "num = {}", factors(&tf.num));
                let _ = writeln!(o, "den = {}", factors(&tf.den));
                let _ = writeln!(o, "discretisation = \"tustin-prewarp\"");
                let w = (f * std::f64::consts::TAU).round();
                let _ = writeln!(
                    o,
                    "prewarp_rad_s = {}",
                    num(if w.is_finite() { w } else { 3688.0 })
                );
            }
            self.hold_toml(&mut o);
            let h = &st.h;
            let _ = writeln!(o, "\n[charge_amp.transfer]");
            let _ = writeln!(
                o,
                "# output-error fit of the charge: {}",
                quality_line(&st.n.quality, "pC", 1e12)
            );
            let poles = h.poles().unwrap_or_default();
            let zeros = h.zeros().unwrap_or_default();
            let _ = writeln!(o, "# poles: {}", roots_text(&poles));
            let _ = writeln!(o, "# zeros: {}", roots_text(&zeros));
            let _ = writeln!(
                o,
                "# H(0) = {:.6} (from S = {:.6e} C/V, {})",
                h.dc_gain(),
                st.slope_c_per_v,
                st.slope_source
            );
            let _ = writeln!(o, "gain = {}", num(h.gain));
            let _ = writeln!(o, "num = {}", factors(&h.num));
            let _ = writeln!(o, "den = {}", factors(&h.den));
            let _ = writeln!(o, "discretisation = \"tustin\"");
        }
        if step.is_none() {
            self.hold_toml(&mut o);
        }
        if let Some(h) = &self.hysteresis {
            let alpha = self.base.alpha_c_per_m;
            let _ = writeln!(o, "\n[hysteresis]");
            let _ = writeln!(
                o,
                "# NNLS over {} plays: {} (in displacement: rms {:.3} nm, max {:.3} nm)",
                h.thresholds_v.len(),
                quality_line(&h.quality, "pC", 1e12),
                h.quality.rms / alpha * 1e9,
                h.quality.max_abs / alpha * 1e9
            );
            let _ = writeln!(
                o,
                "# saturation slope S = sum of weights = {:.6e} C/V",
                h.saturation_slope()
            );
            let th: Vec<String> = h
                .thresholds_v
                .iter()
                .map(|v| num(round_sig(*v, 9)))
                .collect();
            let _ = writeln!(o, "thresholds_v = [{}]", th.join(", "));
            let _ = writeln!(o, "weights_c_per_v = [");
            for chunk in h.weights_c_per_v.chunks(5) {
                let w: Vec<String> = chunk.iter().map(|v| num7(*v)).collect();
                let _ = writeln!(o, "  {},", w.join(", "));
            }
            let _ = writeln!(o, "]");
        }
        if let Some(c) = &self.creep {
            let _ = writeln!(o, "\n[creep]");
            let terms: Vec<String> = c
                .time_constants_s
                .iter()
                .zip(&c.gains_c_per_v)
                .map(|(t, g)| format!("{g:.4e} C/V at {t:.3} s"))
                .collect();
            let _ = writeln!(
                o,
                "# {} / (tau s + 1) terms: {}",
                terms.len(),
                terms.join(" + ")
            );
            let _ = writeln!(
                o,
                "# slow charge residual: {}",
                quality_line(&c.quality, "pC", 1e12)
            );
            let _ = writeln!(o, "gain = {}", num7(c.tf.gain));
            let _ = writeln!(o, "num = {}", factors(&c.tf.num));
            let _ = writeln!(o, "den = {}", factors(&c.tf.den));
            let _ = writeln!(o, "discretisation = \"zoh\"");
        }
        o
    }

    /// The `[charge_amp]` section of the hold fit (C, C_r and the rails the base model's, so
    /// that the section replaces the file's).
    fn hold_toml(&self, o: &mut String) {
        let Some(h) = &self.hold else { return };
        let b = &self.base;
        let _ = writeln!(o, "\n[charge_amp]");
        let _ = writeln!(
            o,
            "# hold fit, {} holds over {:.0} s: charge residual {}",
            h.holds,
            h.span_s,
            quality_line(&h.quality, "pC", 1e12)
        );
        let _ = writeln!(
            o,
            "# 1/R_fp = {:.5e} +/- {:.2e} S (1 s.e.); leakage charge up to {:.3} nC",
            h.leak_conductance_s.value,
            h.leak_conductance_s.se,
            h.leak_charge_c * 1e9
        );
        let _ = writeln!(
            o,
            "# k_DA = {:.5e} +/- {:.2e} C/V, tau_DA = {:.4} +/- {:.3} s; absorption up to {:.3} nC",
            h.k_da_c_per_v.value,
            h.k_da_c_per_v.se,
            h.tau_da_s.value,
            h.tau_da_s.se,
            h.da_charge_c * 1e9
        );
        let (wa, wb, wr) = h.worst_correlation();
        let _ = writeln!(
            o,
            "# largest correlation {wa} / {wb}: {wr:.3}; constant input current {:.3} +/- {:.3} pA (not in the model)",
            h.drift_current_a.value * 1e12,
            h.drift_current_a.se * 1e12
        );
        let _ = writeln!(o, "# C, C_r and rail_v: the base model's (not identified)");
        let _ = writeln!(o, "c_feedback_f = {}", num(b.c_feedback_f));
        let _ = writeln!(o, "c_reference_f = {}", num(b.c_reference_f));
        match h.r_leak_ohm {
            Some(r) => {
                let _ = writeln!(o, "r_leak_ohm = {}", num(round_sig(r, 6)));
            }
            None => {
                let _ = writeln!(
                    o,
                    "r_leak_ohm = {}  # base model: no leakage identified",
                    num(b.r_leak_ohm)
                );
            }
        }
        let _ = writeln!(
            o,
            "k_da_c_per_v = {}",
            num(round_sig(h.k_da_c_per_v.value, 6))
        );
        if h.da_detected {
            let _ = writeln!(o, "tau_da_s = {}", num(round_sig(h.tau_da_s.value, 6)));
        } else {
            let _ = writeln!(
                o,
                "tau_da_s = {}  # base model: no absorption identified",
                num(b.tau_da_s)
            );
        }
        let _ = writeln!(o, "rail_v = {}", num(b.rail_v));
    }

    /// A human-readable report: every identified value, its fit quality, and the base
    /// model's value beside it.
    pub fn report(&self) -> String {
        let b = &self.base;
        let mut o = String::new();
        if let Some(h) = &self.hold {
            let pct = |e: &Estimate| 100.0 * e.se / e.value.abs();
            let _ = writeln!(
                o,
                "hold: {} holds over {:.0} s, {} resets stitched",
                h.holds, h.span_s, h.resets
            );
            let _ = writeln!(
                o,
                "  charge {} (as displacement: rms {:.3} nm), lag-1 autocorrelation {:.3}",
                quality_line(&h.quality, "pC", 1e12),
                h.quality.rms / b.alpha_c_per_m * 1e9,
                h.residual_rho
            );
            match h.r_leak_ohm {
                Some(r) => {
                    let _ = writeln!(
                        o,
                        "  R_fp = {:.5e} ohm +/- {:.3} % (base {:.5e}); leakage charge up to {:.3} nC",
                        r,
                        pct(&h.leak_conductance_s),
                        b.r_leak_ohm,
                        h.leak_charge_c * 1e9
                    );
                }
                None => {
                    let _ = writeln!(
                        o,
                        "  R_fp not identified: 1/R_fp = {:.3e} +/- {:.1e} S (base {:.5e} ohm kept)",
                        h.leak_conductance_s.value, h.leak_conductance_s.se, b.r_leak_ohm
                    );
                }
            }
            let _ = writeln!(
                o,
                "  k_DA = {:.5e} C/V +/- {:.3} % (base {:.5e}); absorption up to {:.3} nC",
                h.k_da_c_per_v.value,
                pct(&h.k_da_c_per_v),
                b.k_da_c_per_v,
                h.da_charge_c * 1e9
            );
            if h.da_detected {
                let _ = writeln!(
                    o,
                    "  tau_DA = {:.4} s +/- {:.3} % (base {:.4})",
                    h.tau_da_s.value,
                    pct(&h.tau_da_s),
                    b.tau_da_s
                );
            } else {
                let _ = writeln!(
                    o,
                    "  tau_DA not identified (no absorption): base {:.4} s kept",
                    b.tau_da_s
                );
            }
            let _ = writeln!(
                o,
                "  alpha on the holds = {:.6e} C/m +/- {:.2e} (base {:.6e})",
                h.alpha_c_per_m.value, h.alpha_c_per_m.se, b.alpha_c_per_m
            );
            let _ = writeln!(
                o,
                "  constant input current {:.3} +/- {:.3} pA (not in the model)",
                h.drift_current_a.value * 1e12,
                h.drift_current_a.se * 1e12
            );
            let pairs: Vec<String> = h
                .correlation
                .iter()
                .map(|(a, b, r)| format!("({a}, {b}) {r:.3}"))
                .collect();
            let _ = writeln!(o, "  correlations: {}", pairs.join(", "));
        }
        if let Some(st) = &self.step {
            let _ = writeln!(o, "step:");
            if let Some(d) = &st.d {
                let (f, z) = resonance(&d.tf).unwrap_or((f64::NAN, f64::NAN));
                let (fb, zb) = resonance(&b.dynamics.tf).unwrap_or((f64::NAN, f64::NAN));
                let _ = writeln!(
                    o,
                    "  D(s): {} ({} LM iterations)",
                    quality_line(&d.quality, "nm", 1e9),
                    d.iterations
                );
                let _ = writeln!(o, "    poles {}", roots_text(&d.model.poles()));
                let _ = writeln!(o, "    zeros {}", roots_text(&d.model.zeros()));
                let _ = writeln!(
                    o,
                    "    resonance {f:.3} Hz (base {fb:.3}), damping {z:.5} (base {zb:.5})"
                );
            }
            let _ = writeln!(
                o,
                "  H(s): charge {} ({} LM iterations)",
                quality_line(&st.n.quality, "pC", 1e12),
                st.n.iterations
            );
            let _ = writeln!(
                o,
                "    poles {}",
                roots_text(&st.h.poles().unwrap_or_default())
            );
            let _ = writeln!(
                o,
                "    zeros {}",
                roots_text(&st.h.zeros().unwrap_or_default())
            );
            let _ = writeln!(
                o,
                "    H(0) = {:.6} (base {:.6}), H(inf) = {:.6} (base {:.6})",
                st.h.dc_gain(),
                b.charge_amp.tf.dc_gain(),
                st.h.hf_gain(),
                b.charge_amp.tf.hf_gain()
            );
            if let (Some(a), Some(dp)) = (st.alpha_c_per_m, st.d_p_m_per_v) {
                let _ = writeln!(o, "  alpha = {a:.6e} C/m (base {:.6e})", b.alpha_c_per_m);
                let _ = writeln!(
                    o,
                    "  d_p = {:.5} um/V (base {:.5}); S = {:.6e} C/V from the {}",
                    dp * 1e6,
                    b.d_p_m_per_v * 1e6,
                    st.slope_c_per_v,
                    st.slope_source
                );
                if let Some(sec) = st.secant_m_per_v {
                    let _ = writeln!(
                        o,
                        "  the steps' secant dy/dU = {:.5} um/V (hysteresis: not d_p)",
                        sec * 1e6
                    );
                }
            }
        }
        if let Some(h) = &self.hysteresis {
            let _ = writeln!(
                o,
                "sweep: Prandtl-Ishlinskii, {} plays up to {:.2} V",
                h.thresholds_v.len(),
                h.thresholds_v.last().copied().unwrap_or(0.0)
            );
            let _ = writeln!(o, "  charge {}", quality_line(&h.quality, "pC", 1e12));
            let _ = writeln!(
                o,
                "  as displacement: rms {:.3} nm, max {:.3} nm",
                h.quality.rms / b.alpha_c_per_m * 1e9,
                h.quality.max_abs / b.alpha_c_per_m * 1e9
            );
            let _ = writeln!(
                o,
                "  S = {:.6e} C/V (base alpha d_p = {:.6e})",
                h.saturation_slope(),
                b.alpha_c_per_m * b.d_p_m_per_v
            );
        }
        if let Some(c) = &self.creep {
            let _ = writeln!(o, "creep:");
            for (t, g) in c.time_constants_s.iter().zip(&c.gains_c_per_v) {
                let _ = writeln!(
                    o,
                    "  {:.5e} C/V ({:.4} % of alpha d_p) at tau = {:.4} s",
                    g,
                    100.0 * g / (b.alpha_c_per_m * b.d_p_m_per_v),
                    t
                );
            }
            let _ = writeln!(o, "  slow charge {}", quality_line(&c.quality, "pC", 1e12));
        }
        if let Some(f) = &self.force {
            let _ = writeln!(o, "force series over {:.3} mN:", f.force_span_n * 1e3);
            if let (Some(sp), Some(q)) = (f.s_p_m_per_n, f.compliance_quality) {
                let _ = writeln!(
                    o,
                    "  s_p = {:.5} um/mN (base {:.5}); {}",
                    sp * 1e3,
                    b.s_p_m_per_n * 1e3,
                    quality_line(&q, "nm", 1e9)
                );
            }
            let _ = writeln!(
                o,
                "  beta = {:.5} nC/mN (base {:.5}); {}",
                f.beta_c_per_n * 1e6,
                b.beta_c_per_n * 1e6,
                quality_line(&f.charge_quality, "pC", 1e12)
            );
        }
        for n in &self.notes {
            let _ = writeln!(o, "note: {n}");
        }
        o
    }
}

fn round_sig(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let e = v.abs().log10().floor() as i32;
    let f = 10f64.powi(digits - 1 - e);
    (v * f).round() / f
}
