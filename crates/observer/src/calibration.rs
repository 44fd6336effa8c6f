//! Free-motion self-calibration of the free-charge model (`docs/self-calibration.md`).
//!
//! In free motion F = 0, so the force channel's residual `r = q - Gamma(U) - Q_cr(U) - L`
//! (= `beta F_s`) is the free-charge model's error, measured every tick with no sensor. It
//! is regressed, by a Kalman filter on the parameters (recursive least squares with a
//! random-walk forgetting), on corrections the model's own structure offers:
//!
//! - each Prandtl-Ishlinskii play, relative: `theta_i w_i p_i(U)` (the hysteresis weights);
//! - first-order lags of U at fixed time constants, `theta_j alpha d_p lag_j(U)` (creep and
//!   dielectric absorption: both are charge lags of U, only creep moves the tip, and the
//!   charge cannot tell them apart; corrected in the force channel only);
//! - the leakage charge, relative: `theta_L L` (the one correction that also enters the
//!   free displacement `y_s_free`, since a leakage error is charge the tip did not make).
//!
//! `d_p` is invisible: a d_p error changes the tip, not the charge.
//!
//! Guarantees:
//! - Learning only while the caller says the tip is free (no contact detected or
//!   declared, the contact weight 0, no bridging): the regressors are averaged over blocks
//!   of `block_ticks`, and a block with one gated tick is dropped. One RLS update per block.
//! - The covariance is carried as U-D factors (`P = U D U'`, Bierman's measurement update,
//!   Agee-Turner rank-one updates for the random walk): symmetric positive definite by
//!   construction, whatever the conditioning of the regressors.
//! - Every parameter is projected into its bounds after each update (along the filter's
//!   correlations, at most [`PROJECTIONS_PER_UPDATE`] times, then clamped), so the
//!   corrected model stays within a stated distance of the file's and the observer stays
//!   stable (the corrections are static maps and stable lags of U: they add to the charge
//!   model, they do not enter a feedback path).
//! - Covariance windup is bounded: the forgetting is a random walk of the parameters
//!   (a Kalman filter), and each variance is kept at or below its prior, so a direction
//!   left unexcited for long cannot make the gain burst when it is excited again; the
//!   innovation is clipped to 3 standard deviations.
//! - No extrapolation: the corrections apply with each regressor held within the range it
//!   had in the blocks learnt from, widened by [`CalibrationParams::extrapolate`] of its span
//!   on each side (the leakage's too: a leakage correction learnt over a short phase of
//!   moves, extrapolated over the leakage charge of a long hold, moved a 1 mN grasp's true
//!   force by 0.05 mN in 300 s; while free motion goes on, the range grows with the
//!   leakage charge and the correction follows). Outside the voltages the free moves covered (a
//!   gripper's fingers cannot reach the grasp's voltages in free motion: the object is in
//!   the way), the correction stays what it was at the edge of that range instead of
//!   growing with a fit made elsewhere; a saved `initial` applies unheld until the first
//!   block is learnt. Except as far as the filter is sure of the extrapolation
//!   ([`CalibrationParams::extrapolate_sd`]): each group (plays, lags, leakage) adds what it
//!   would extrapolate weighted by its signal-to-noise ratio under the filter's covariance,
//!   so a drifted actuator's creep, a sure and large lag error, extrapolates to the grasp.
//! - Fixed-size state, no allocation after construction: `step` is RT-safe; its cost is
//!   O(n) per tick and O(n^2) once per block (n <= [`MAX_PARAMS`]).

// The covariance update is matrix algebra on fixed-size arrays over the first `n` entries:
// index loops say it as the equations do.
#![allow(clippy::needless_range_loop)]

use selfsense_dsp::{FirstOrderLowpass, PlayOperator, PrandtlIshlinskii};

use crate::ObserverError;

/// The most parameters a calibration carries (plays + hysteresis corrections + lags +
/// leakage).
pub const MAX_PARAMS: usize = 32;
/// The most plays of the correction grid.
pub const MAX_CORRECTION_PLAYS: usize = 16;
/// The most hat functions of the hysteresis correction (its parameters).
pub const MAX_CORRECTION_BASIS: usize = 8;
/// The most creep lags.
pub const MAX_LAGS: usize = 6;
/// The most parameters projected along the filter's correlations per update (each O(n^2));
/// any other parameter past its bound is clamped. Bounds the update's work.
pub const PROJECTIONS_PER_UPDATE: usize = 3;

/// What the calibration adapts, and how fast; SI and fractions.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationParams {
    /// Learn at all (false: the corrections stay as they are, zero at start).
    pub enabled: bool,
    /// Time constants of the creep lags, s (at most [`MAX_LAGS`]).
    pub lags_s: Vec<f64>,
    /// Bound of each non-linear play's relative correction (0.3: +/-30 % of its weight).
    pub play_bound: f64,
    /// Bound of the linear (r = 0) play's relative correction.
    pub linear_bound: f64,
    /// Bound of each lag's coefficient, fraction of alpha d_p.
    pub lag_bound: f64,
    /// The hysteresis correction's grid, V: plays of the calibration's own at
    /// `correction_step_v`, 2 x, ... up to `correction_max_v` (at most
    /// [`MAX_CORRECTION_PLAYS`]), whose weights (a correction of the hysteresis density,
    /// fractions of alpha d_p per play) are `correction_basis` hat functions of the
    /// threshold, centred at 0, `correction_max_v / (basis - 1)`, ... `correction_max_v`:
    /// the fit gets break points between the model's plays (2-7 V apart at low voltage)
    /// with few, smooth parameters. One free weight per grid play was measured and
    /// rejected: its fit extrapolated to the contact's branch erratically with the grid
    /// (`docs/self-calibration.md`). 0: none.
    pub correction_step_v: f64,
    /// The highest grid play's threshold, V (the last hat's centre).
    pub correction_max_v: f64,
    /// Hat functions (parameters) of the correction, 2 to [`MAX_CORRECTION_BASIS`].
    pub correction_basis: usize,
    /// Bound of each hat's weight, fraction of alpha d_p per grid play.
    pub correction_bound: f64,
    /// Bounds of the leakage's relative correction (low, high): -0.5..1 is R_fp between
    /// 2/3 and 2 times the file's.
    pub leakage_bounds: (f64, f64),
    /// Memory of the forgetting, s (the time constant of the exponential weighting).
    pub memory_s: f64,
    /// Standard deviation of a block's mean residual the filter assumes (noise plus what
    /// the structure cannot fit), C.
    pub residual_sd_c: f64,
    /// Ticks averaged per update.
    pub block_ticks: u32,
    /// The leakage's prior standard deviation, fraction of its half-range (0 to 1).
    pub leakage_prior: f64,
    /// When to learn.
    pub learn: LearnWhen,
    /// The parameters to start from (plays, lags, leakage; missing ones 0), projected into
    /// the bounds: what `selfsense calibration save` wrote. Non-empty: they apply at once.
    pub initial: Vec<f64>,
    /// The excitation check: seconds of learnt free motion with the voltage moving (more
    /// than [`MOVING_V`] from its [`MOVING_MEAN_S`] mean) before the corrections apply; they
    /// then fade in over [`APPLY_RAMP_S`]. A few seconds of moves fit the structure's own
    /// error (the plant's hysteresis is not the model's 15 plays) with the directions they
    /// hardly excite, and that fit extrapolates badly: measured, a play at its bound and
    /// F_hat 0.25 mN off after 5 s (`docs/self-calibration.md`). 0: apply at once.
    pub apply_after_s: f64,
    /// ... or as soon as the model is plainly wrong: the residual's RMS over the last
    /// [`RESIDUAL_RMS_S`] of learnt blocks above this, C (a drifted actuator's charge error
    /// of several nC must be corrected at once: uncorrected, F_hat is mN off in free motion
    /// and the runaway guard faults).
    pub apply_residual_c: f64,
    /// How far beyond the range learnt over the corrections (plays, lags, leakage) still
    /// follow their regressors, as a fraction of that range's span (0.25: a quarter of it
    /// on each side); beyond, they are held at that edge (no extrapolation of a fit made
    /// elsewhere; `docs/self-calibration.md`, "No extrapolation"). `f64::INFINITY`: never
    /// held.
    pub extrapolate: f64,
    /// ... unless the filter is sure of what extrapolating would add: beyond the edge, each
    /// group of regressors (the plays, the lags, the leakage) adds what its correction
    /// extrapolates, `Delta`, times `Delta^2 / (Delta^2 + (k sd)^2)`, with `sd` the filter's
    /// own standard deviation of `Delta` and `k` this factor. A drifted actuator's creep
    /// learnt over the free moves is a real lag error, sure and large, and extrapolates;
    /// the nominal model's fit of its own structural error, or a slow lag that 30 s of
    /// moves hardly observe, is small against its uncertainty and stays held.
    /// `f64::INFINITY`: always held.
    pub extrapolate_sd: f64,
}

/// The time constant of the residual's RMS that [`CalibrationParams::apply_residual_c`]
/// reads, s.
pub const RESIDUAL_RMS_S: f64 = 0.2;

/// A learnt block counts as excitation when its mean voltage is this far from the voltage's
/// recent mean, V.
pub const MOVING_V: f64 = 0.05;
/// The time constant of that recent mean, s.
pub const MOVING_MEAN_S: f64 = 0.1;
/// Once the excitation check passes, the corrections fade in over this time, s (no jump of
/// F_hat when they start to apply).
pub const APPLY_RAMP_S: f64 = 1.0;

/// When the calibration learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LearnWhen {
    /// Only while free motion is declared (contact mode `free`) and the sample is trusted:
    /// the gripper's open moves, an observation with no object. The default: the charge
    /// alone cannot tell a contact that builds up slowly from a model error, and learning
    /// one as the other would hide the force.
    DeclaredFree,
    /// Also in automatic contact detection while no contact is detected and the force the
    /// model sees stays below half the contact threshold. A contact that builds up more
    /// slowly than the calibration adapts is learnt as model error: use it only where no
    /// object can come (documented in docs/self-calibration.md).
    AutoFree,
}

/// The range a signal had over the blocks learnt from (empty until one is), and the hold
/// within it widened by a fraction of its span: what "no extrapolation" applies to each
/// regressor, grid play and the voltage.
#[derive(Debug, Clone, Copy)]
struct Learnt {
    lo: f64,
    hi: f64,
}

impl Learnt {
    /// Nothing learnt yet.
    const NONE: Self = Self {
        lo: f64::INFINITY,
        hi: f64::NEG_INFINITY,
    };

    /// Widens the range to `x`.
    #[inline]
    fn include(&mut self, x: f64) {
        self.lo = self.lo.min(x);
        self.hi = self.hi.max(x);
    }

    /// `extrapolate` of the span (infinite, or NaN before anything is learnt: callers hold
    /// only once a range is known and `extrapolate` is finite).
    #[inline]
    fn margin(&self, extrapolate: f64) -> f64 {
        extrapolate * (self.hi - self.lo)
    }

    /// `x` held within the range widened by `extrapolate` of its span on each side.
    #[inline]
    fn hold(&self, x: f64, extrapolate: f64) -> f64 {
        let m = self.margin(extrapolate);
        x.max(self.lo - m).min(self.hi + m)
    }
}

/// The plays of a correction grid every `step_v` up to `max_v` (thresholds `step_v`, 2 x,
/// ...: a `max_v` within rounding of a multiple counts it); 0 when the spacing is 0 or not a
/// positive finite number, or `max_v` not finite. The one definition the observer and the
/// config's validation share.
pub fn correction_grid_plays(step_v: f64, max_v: f64) -> usize {
    if step_v.is_finite() && step_v > 0.0 && max_v.is_finite() {
        (max_v / step_v + 1e-9).floor().max(0.0) as usize
    } else {
        0
    }
}

impl CalibrationParams {
    /// The plays of the correction grid ([`correction_grid_plays`]; [`SelfCalibration::new`]
    /// rejects a spacing that is not 0 or a positive finite number).
    pub fn n_correction_plays(&self) -> usize {
        correction_grid_plays(self.correction_step_v, self.correction_max_v)
    }

    /// The hysteresis correction's parameters (its hat functions; 0 without a grid).
    pub fn n_corrections(&self) -> usize {
        if self.n_correction_plays() == 0 {
            0
        } else {
            self.correction_basis
        }
    }

    /// The spacing of the hat functions' centres, V (the first is at 0).
    pub fn correction_spacing_v(&self) -> f64 {
        if self.correction_basis < 2 {
            0.0
        } else {
            self.correction_max_v / (self.correction_basis - 1) as f64
        }
    }

    /// The shipped defaults: lags at 0.3, 1, 3, 8, 20 and 60 s, plays +/-30 % (linear
    /// +/-10 %), lags +/-12 % of alpha d_p each, leakage -50..+100 %, 10^6 s memory,
    /// 0.2 nC, 1 ms blocks at 20 kHz, learning in declared free motion, held 25 % beyond
    /// the range learnt over except 3 standard deviations' worth of sure extrapolation.
    pub fn defaults(enabled: bool) -> Self {
        Self {
            enabled,
            lags_s: vec![0.3, 1.0, 3.0, 8.0, 20.0, 60.0],
            play_bound: 0.3,
            linear_bound: 0.1,
            lag_bound: 0.12,
            correction_step_v: 0.0,
            correction_max_v: 0.0,
            correction_basis: 0,
            correction_bound: 0.0,
            leakage_bounds: (-0.5, 1.0),
            memory_s: 1e6,
            residual_sd_c: 0.2e-9,
            block_ticks: 20,
            leakage_prior: 1.0,
            learn: LearnWhen::DeclaredFree,
            initial: Vec::new(),
            apply_after_s: 20.0,
            apply_residual_c: 0.5e-9,
            extrapolate: 0.25,
            extrapolate_sd: 3.0,
        }
    }
}

/// The online calibration of one observer. See the module documentation.
#[derive(Debug, Clone)]
pub struct SelfCalibration {
    enabled: bool,
    learn: LearnWhen,
    n: usize,
    n_plays: usize,
    /// The hysteresis correction: its hat functions (parameters), grid plays, each hat's
    /// value at each grid play's threshold, the plays, the hats' spacing.
    n_corr: usize,
    n_grid: usize,
    basis: [[f64; MAX_CORRECTION_PLAYS]; MAX_CORRECTION_BASIS],
    corr: [PlayOperator; MAX_CORRECTION_PLAYS],
    corr_spacing_v: f64,
    n_lags: usize,
    theta: [f64; MAX_PARAMS],
    lo: [f64; MAX_PARAMS],
    hi: [f64; MAX_PARAMS],
    /// The covariance as `P = U D U'`: `u` unit upper triangular (the entries above the
    /// diagonal; the diagonal and below are never read), `d` its diagonal factor, every
    /// entry > 0 (Bierman's U-D form: `P` is symmetric positive definite by construction).
    u: [[f64; MAX_PARAMS]; MAX_PARAMS],
    d: [f64; MAX_PARAMS],
    p0: [f64; MAX_PARAMS],
    /// The random walk's variance per block.
    q: [f64; MAX_PARAMS],
    /// The parameter whose random walk the next update applies.
    walk_next: usize,
    phi: [f64; MAX_PARAMS],
    acc_phi: [f64; MAX_PARAMS],
    /// The range of each regressor over the blocks learnt from (`range_known` once one
    /// was): the corrections hold the regressors within it (no extrapolation).
    phi_range: [Learnt; MAX_PARAMS],
    range_known: bool,
    extrapolate: f64,
    extrapolate_sd: f64,
    /// This tick's excess of each regressor over its held value, and the weight each group
    /// (plays, lags, leakage) extrapolates with, recomputed once per block.
    excess: [f64; MAX_PARAMS],
    extrapolate_w: [f64; 3],
    extrapolate_tick: u32,
    /// The hysteresis correction's grid plays: this tick's outputs, their block sums and
    /// their ranges over the blocks learnt from. The correction holds each grid play
    /// within its own range (a play the free moves never moved stays out of it), finer
    /// than holding each hat's sum.
    corr_out: [f64; MAX_CORRECTION_PLAYS],
    acc_corr: [f64; MAX_CORRECTION_PLAYS],
    corr_range: [Learnt; MAX_CORRECTION_PLAYS],
    /// The voltage range of the blocks learnt from, V: the hysteresis correction fades out
    /// beyond it.
    u_range: Learnt,
    acc_r: f64,
    acc_n: u32,
    block: u32,
    inv_sigma: f64,
    sigma: f64,
    alpha_dp: f64,
    lags: [FirstOrderLowpass; MAX_LAGS],
    lags_s: [f64; MAX_LAGS],
    updates: u64,
    /// Sum of the corrections this tick, C, and the leakage part of it.
    delta: f64,
    delta_leak: f64,
    /// The excitation check: learnt blocks with the voltage moving, how many open the gate,
    /// the recent mean of the voltage (per block), this block's sum of U, the last U.
    moving_blocks: u64,
    apply_after_blocks: u64,
    u_mean: f64,
    u_mean_gain: f64,
    acc_u: f64,
    last_u: f64,
    /// The weight the corrections apply with (0 until the gate opens, then up to 1 by
    /// `gain_step` per tick).
    gain: f64,
    gain_step: f64,
    block_s: f64,
    /// The residual's mean square over the recent learnt blocks (in units of sigma^2), its
    /// gain per block, and the threshold (sigma^2 units) that opens the gate.
    r2_mean: f64,
    r2_gain: f64,
    r2_open: f64,
    gate_open: bool,
}

/// What the calibration holds, for status and telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationState {
    /// Learning on.
    pub enabled: bool,
    /// Updates so far (blocks learnt from).
    pub updates: u64,
    /// Number of parameters: plays, then lags, then the leakage.
    pub n: usize,
    /// Number of plays.
    pub n_plays: usize,
    /// Number of hysteresis corrections, hat functions of the threshold (after the plays).
    pub n_corr: usize,
    /// The spacing of their centres, V (the first at 0 V).
    pub correction_spacing_v: f64,
    /// Number of lags.
    pub n_lags: usize,
    /// The committed parameters, those the estimates use (first `n`).
    pub theta: [f64; MAX_PARAMS],
    /// Their standard deviations, sqrt(P_ii) (first `n`).
    pub sd: [f64; MAX_PARAMS],
    /// The lags' time constants (first `n_lags`), s.
    pub lags_s: [f64; MAX_LAGS],
    /// The correction of this tick, C.
    pub correction_c: f64,
    /// Seconds of learnt free motion with the voltage moving (the excitation check).
    pub excited_s: f64,
    /// How many of them the corrections wait for.
    pub apply_after_s: f64,
    /// The weight the corrections apply with: 0 before the excitation check passes, 1 once
    /// faded in.
    pub applied: f64,
    /// The residual's RMS over the recent learnt blocks, C.
    pub residual_rms_c: f64,
}

impl SelfCalibration {
    /// For `n_plays` plays, alpha d_p (`alpha_dp_c_per_v`) and tick period `ts_s`.
    pub fn new(
        p: &CalibrationParams,
        n_plays: usize,
        alpha_dp_c_per_v: f64,
        ts_s: f64,
    ) -> Result<Self, ObserverError> {
        let bad = |name: &'static str, value: f64, reason: &'static str| {
            Err(ObserverError::InvalidParameter {
                name,
                value,
                reason,
            })
        };
        let n_lags = p.lags_s.len();
        if n_lags > MAX_LAGS {
            return bad("calibration.lags_s", n_lags as f64, "at most 6 lags");
        }
        let step = p.correction_step_v;
        let n_grid = if step == 0.0 {
            0
        } else if step.is_finite() && step > 0.0 && p.correction_max_v.is_finite() {
            p.n_correction_plays()
        } else {
            return bad(
                "calibration.correction_step_v",
                step,
                "must be 0 or finite and > 0, with a finite correction_max_v",
            );
        };
        if n_grid > MAX_CORRECTION_PLAYS {
            return bad(
                "calibration (correction_max_v / correction_step_v)",
                n_grid as f64,
                "at most 16 grid plays",
            );
        }
        if n_grid > 0 && !(2..=MAX_CORRECTION_BASIS).contains(&p.correction_basis) {
            return bad(
                "calibration.correction_basis",
                p.correction_basis as f64,
                "2 to 8 hat functions",
            );
        }
        let n_corr = p.n_corrections();
        let mut basis = [[0.0; MAX_CORRECTION_PLAYS]; MAX_CORRECTION_BASIS];
        let spacing = p.correction_spacing_v();
        for (b, row) in basis.iter_mut().enumerate().take(n_corr) {
            for (c, h) in row.iter_mut().enumerate().take(n_grid) {
                let r = step * (c + 1) as f64;
                *h = (1.0 - ((r - b as f64 * spacing) / spacing).abs()).max(0.0);
            }
        }
        let n = n_plays + n_corr + n_lags + 1;
        if n > MAX_PARAMS {
            return bad(
                "calibration (plays + correction plays + lags + 1)",
                n as f64,
                "at most 32 parameters",
            );
        }
        for &t in &p.lags_s {
            if !(t.is_finite() && t > 10.0 * ts_s) {
                return bad("calibration.lags_s", t, "must be finite and above 10 ticks");
            }
        }
        for (name, v) in [
            ("calibration.play_bound", p.play_bound),
            ("calibration.linear_bound", p.linear_bound),
            ("calibration.lag_bound", p.lag_bound),
            ("calibration.correction_bound", p.correction_bound),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return bad(name, v, "must be between 0 and 1");
            }
        }
        let (l_lo, l_hi) = p.leakage_bounds;
        if !(l_lo.is_finite() && l_hi.is_finite() && (-1.0..=0.0).contains(&l_lo) && l_hi >= 0.0) {
            return bad(
                "calibration.leakage_bounds",
                l_lo,
                "low must be in -1..0, high >= 0",
            );
        }
        if !(p.memory_s.is_finite() && p.memory_s > 0.0) {
            return bad("calibration.memory_s", p.memory_s, "must be > 0");
        }
        if !(p.residual_sd_c.is_finite() && p.residual_sd_c > 0.0) {
            return bad("calibration.residual_sd_c", p.residual_sd_c, "must be > 0");
        }
        if p.block_ticks == 0 {
            return bad("calibration.block_ticks", 0.0, "must be at least 1");
        }
        if !(p.apply_after_s.is_finite() && p.apply_after_s >= 0.0) {
            return bad("calibration.apply_after_s", p.apply_after_s, "must be >= 0");
        }
        if !(p.apply_residual_c.is_finite() && p.apply_residual_c > 0.0) {
            return bad(
                "calibration.apply_residual_c",
                p.apply_residual_c,
                "must be > 0",
            );
        }
        let (mut lo, mut hi) = ([0.0; MAX_PARAMS], [0.0; MAX_PARAMS]);
        for i in 0..n {
            let b = if i == 0 {
                p.linear_bound
            } else if i < n_plays {
                p.play_bound
            } else if i < n_plays + n_corr {
                p.correction_bound
            } else if i < n_plays + n_corr + n_lags {
                p.lag_bound
            } else {
                lo[i] = l_lo;
                hi[i] = l_hi;
                continue;
            };
            lo[i] = -b;
            hi[i] = b;
        }
        let mut p0 = [0.0; MAX_PARAMS];
        for i in 0..n {
            // The prior: each parameter within its bounds (one standard deviation); the
            // leakage's at `leakage_prior` of its half-range: 60 s of moves hardly observe
            // it, and a wide prior made it the knob that absorbed every unmodelled residual.
            let half = 0.5 * (hi[i] - lo[i]);
            let f = if i == n - 1 { p.leakage_prior } else { 1.0 };
            p0[i] = (f * half * f * half).max(1e-12);
        }
        let mut lags = [FirstOrderLowpass::new(1.0, ts_s); MAX_LAGS];
        let mut lags_s = [0.0; MAX_LAGS];
        for (k, &t) in p.lags_s.iter().enumerate() {
            lags[k] = FirstOrderLowpass::with_time_constant(t, ts_s);
            lags_s[k] = t;
        }
        let block_s = f64::from(p.block_ticks) * ts_s;
        let mut q = [0.0; MAX_PARAMS];
        for i in 0..n {
            // From the prior back to itself in one memory: the forgetting's time constant.
            q[i] = p0[i] * block_s / p.memory_s;
        }
        let mut me = Self {
            enabled: p.enabled,
            learn: p.learn,
            n,
            n_plays,
            n_corr,
            n_grid,
            basis,
            corr: core::array::from_fn(|c| PlayOperator::new(step * (c + 1) as f64, 0.0)),
            corr_spacing_v: spacing,
            n_lags,
            theta: [0.0; MAX_PARAMS],
            lo,
            hi,
            u: [[0.0; MAX_PARAMS]; MAX_PARAMS],
            d: [0.0; MAX_PARAMS],
            p0,
            q,
            walk_next: 0,
            phi: [0.0; MAX_PARAMS],
            acc_phi: [0.0; MAX_PARAMS],
            phi_range: [Learnt::NONE; MAX_PARAMS],
            range_known: false,
            extrapolate: p.extrapolate,
            extrapolate_sd: p.extrapolate_sd,
            excess: [0.0; MAX_PARAMS],
            extrapolate_w: [0.0; 3],
            extrapolate_tick: 0,
            corr_out: [0.0; MAX_CORRECTION_PLAYS],
            acc_corr: [0.0; MAX_CORRECTION_PLAYS],
            corr_range: [Learnt::NONE; MAX_CORRECTION_PLAYS],
            u_range: Learnt::NONE,
            acc_r: 0.0,
            acc_n: 0,
            block: p.block_ticks,
            inv_sigma: 1.0 / p.residual_sd_c,
            sigma: p.residual_sd_c,
            alpha_dp: alpha_dp_c_per_v,
            lags,
            lags_s,
            updates: 0,
            delta: 0.0,
            delta_leak: 0.0,
            moving_blocks: 0,
            apply_after_blocks: (p.apply_after_s / block_s).ceil() as u64,
            u_mean: 0.0,
            u_mean_gain: (block_s / MOVING_MEAN_S).min(1.0),
            acc_u: 0.0,
            last_u: 0.0,
            gain: 0.0,
            gain_step: ts_s / APPLY_RAMP_S,
            block_s,
            r2_mean: 0.0,
            r2_gain: (block_s / RESIDUAL_RMS_S).min(1.0),
            r2_open: (p.apply_residual_c / p.residual_sd_c).powi(2),
            gate_open: false,
        };
        me.reset_covariance();
        if !p.initial.is_empty() && p.initial.len() != n {
            // A fragment saved from another structure would put its values on the wrong
            // parameters (a lag's on a hysteresis hat): refused, never guessed.
            return bad(
                "calibration.initial",
                p.initial.len() as f64,
                "one value per parameter (plays + hysteresis hats + lags + 1), in the order \
                 `selfsense calibration save` writes them",
            );
        }
        me.set_theta(&p.initial);
        if !p.initial.is_empty() || me.apply_after_blocks == 0 {
            // Corrections learnt before (a saved calibration) apply at once.
            me.open_gate();
        }
        Ok(me)
    }

    fn reset_covariance(&mut self) {
        self.u = [[0.0; MAX_PARAMS]; MAX_PARAMS];
        self.d = [0.0; MAX_PARAMS];
        self.d[..self.n].copy_from_slice(&self.p0[..self.n]);
    }

    /// `P_ii = d_i + sum_{k > i} u_ik^2 d_k`.
    #[inline]
    fn variance(&self, i: usize) -> f64 {
        let mut v = self.d[i];
        for k in i + 1..self.n {
            v += self.u[i][k] * self.u[i][k] * self.d[k];
        }
        v
    }

    /// `P += c e_i e_i'` on the factors (Agee-Turner's rank-one update with `c > 0`, the
    /// vector a unit vector: the columns above `i` are untouched). O(i^2), every `d_j`
    /// only grows.
    fn add_variance(&mut self, i: usize, c: f64) {
        if c.is_nan() || c <= 0.0 {
            return;
        }
        let mut a = [0.0; MAX_PARAMS];
        a[i] = 1.0;
        let mut c = c;
        for j in (1..=i).rev() {
            let s = a[j];
            let dj = self.d[j] + c * s * s;
            let b = c / dj;
            let beta = s * b;
            c = b * self.d[j];
            self.d[j] = dj;
            for k in 0..j {
                a[k] -= s * self.u[k][j];
                self.u[k][j] += beta * a[k];
            }
        }
        self.d[0] += c * a[0] * a[0];
    }

    /// The covariance, reassembled (`U D U'`, first `n` rows and columns), O(n^3).
    #[cfg(test)]
    fn covariance(&self) -> [[f64; MAX_PARAMS]; MAX_PARAMS] {
        let n = self.n;
        let mut p = [[0.0; MAX_PARAMS]; MAX_PARAMS];
        for i in 0..n {
            for j in i..n {
                // k >= j: u_ik u_jk d_k with u_kk = 1.
                let mut v = 0.0;
                for k in j..n {
                    let uik = if k == i { 1.0 } else { self.u[i][k] };
                    let ujk = if k == j { 1.0 } else { self.u[j][k] };
                    v += uik * ujk * self.d[k];
                }
                p[i][j] = v;
                p[j][i] = v;
            }
        }
        p
    }

    /// The weight regressors `a..b` extrapolate with: `Delta^2 / (Delta^2 + (k sd)^2)`,
    /// `Delta = sum theta_i excess_i` and `sd^2 = excess' P excess` (on the factors:
    /// `sum_k d_k (sum_i u_ik excess_i)^2`, `u_kk = 1`). O(n (b - a)).
    fn extrapolation_weight(&self, a: usize, b: usize) -> f64 {
        let mut delta = 0.0;
        for i in a..b {
            delta += self.theta[i] * self.excess[i];
        }
        let mut var = 0.0;
        for kk in a..self.n {
            let mut s = if kk < b { self.excess[kk] } else { 0.0 };
            for i in a..b.min(kk) {
                s += self.u[i][kk] * self.excess[i];
            }
            var += self.d[kk] * s * s;
        }
        let noise = self.extrapolate_sd * self.extrapolate_sd * var;
        let signal = delta * delta;
        if signal + noise > 0.0 {
            signal / (signal + noise)
        } else {
            0.0
        }
    }

    /// This tick's regressors and correction, from the plays of `gamma` (already stepped
    /// with `u`), `u` and the leakage charge `l`. Returns `(delta, delta_leak)`, C: the
    /// charge the corrections add to the model, and the leakage part of it. RT-safe: yes.
    #[inline]
    pub fn regress(&mut self, gamma: &PrandtlIshlinskii, u: f64, l: f64) -> (f64, f64) {
        let s = self.inv_sigma;
        let mut k = 0;
        for (out, w) in gamma.play_outputs().zip(gamma.weights()) {
            if k >= self.n_plays {
                break;
            }
            self.phi[k] = w * out * s;
            k += 1;
        }
        // The grid plays, and each held within its range learnt over for the correction.
        let hold = self.range_known && self.extrapolate.is_finite();
        let mut held = [0.0; MAX_CORRECTION_PLAYS];
        for c in 0..self.n_grid {
            let o = self.corr[c].step(u);
            self.corr_out[c] = o;
            held[c] = if hold {
                self.corr_range[c].hold(o, self.extrapolate)
            } else {
                o
            };
        }
        let first_hat = k;
        // Beyond the voltages learnt over, widened by `extrapolate` of their span, the
        // hysteresis correction fades out linearly over that much again: a hysteresis
        // density fitted on 0-7 V, held at its edge, moved a 1 mN grasp at 12 V by 5 %.
        let fade = if hold && self.n_corr > 0 {
            let m = self.u_range.margin(self.extrapolate);
            let held_u = self.u_range.hold(u, self.extrapolate);
            let out = (u - held_u).abs();
            if m > 0.0 {
                (1.0 - out / m).max(0.0)
            } else if out > 0.0 {
                0.0
            } else {
                1.0
            }
        } else {
            1.0
        };
        let mut hats_held = [0.0; MAX_CORRECTION_BASIS];
        for b in 0..self.n_corr {
            let (mut v, mut vh) = (0.0, 0.0);
            for c in 0..self.n_grid {
                v += self.basis[b][c] * self.corr_out[c];
                vh += self.basis[b][c] * held[c];
            }
            self.phi[k] = self.alpha_dp * v * s;
            hats_held[b] = self.alpha_dp * vh * s * fade;
            k += 1;
        }
        for j in 0..self.n_lags {
            self.phi[k] = self.alpha_dp * self.lags[j].step(u) * s;
            k += 1;
        }
        self.phi[k] = l * s;
        let (mut d, mut leak) = (0.0, 0.0);
        for i in 0..self.n {
            // Every regressor held within the range learnt over (the leakage's too; the
            // hats by their grid plays').
            let x = if (first_hat..first_hat + self.n_corr).contains(&i) {
                hats_held[i - first_hat]
            } else if hold {
                self.phi_range[i].hold(self.phi[i], self.extrapolate)
            } else {
                self.phi[i]
            };
            self.excess[i] = if (first_hat..first_hat + self.n_corr).contains(&i) {
                0.0
            } else {
                self.phi[i] - x
            };
            d += self.theta[i] * x;
            leak = x;
        }
        // Beyond the edge, each group adds its extrapolation as far as the filter is sure
        // of it (the weights, once per block: O(n^2)).
        if hold && self.extrapolate_sd.is_finite() {
            let groups = [(0, self.n_plays), (first_hat + self.n_corr, k), (k, k + 1)];
            self.extrapolate_tick += 1;
            if self.extrapolate_tick >= self.block {
                self.extrapolate_tick = 0;
                for (g, &(a, b)) in groups.iter().enumerate() {
                    self.extrapolate_w[g] = self.extrapolation_weight(a, b);
                }
            }
            for (g, &(a, b)) in groups.iter().enumerate() {
                let mut e = 0.0;
                for i in a..b {
                    e += self.theta[i] * self.excess[i];
                }
                d += self.extrapolate_w[g] * e;
                if g == 2 {
                    leak += self.extrapolate_w[g] * self.excess[k];
                }
            }
        }
        self.last_u = u;
        if self.gain < 1.0 && self.gate_open {
            self.gain = (self.gain + self.gain_step).min(1.0);
        }
        self.delta_leak = self.gain * self.theta[k] * leak * self.sigma;
        self.delta = self.gain * d * self.sigma;
        (self.delta, self.delta_leak)
    }

    /// Learns from this tick's residual `r` (C, before the correction) when `free` (the tip
    /// is free and the sample trusted); a block with one tick not free is dropped.
    /// RT-safe: yes.
    #[inline]
    pub fn learn(&mut self, r: f64, free: bool) {
        if !(self.enabled && free && r.is_finite()) {
            self.acc_n = 0;
            self.acc_r = 0.0;
            return;
        }
        if self.acc_n == 0 {
            self.acc_phi[..self.n].fill(0.0);
            self.acc_corr[..self.n_grid].fill(0.0);
            self.acc_u = 0.0;
        }
        for i in 0..self.n {
            self.acc_phi[i] += self.phi[i];
        }
        for c in 0..self.n_grid {
            self.acc_corr[c] += self.corr_out[c];
        }
        self.acc_r += r * self.inv_sigma;
        self.acc_u += self.last_u;
        self.acc_n += 1;
        if self.acc_n >= self.block {
            let inv = 1.0 / f64::from(self.acc_n);
            let mut x = [0.0; MAX_PARAMS];
            for i in 0..self.n {
                x[i] = self.acc_phi[i] * inv;
            }
            let y = self.acc_r * inv;
            self.update(&x, y);
            if x[..self.n].iter().all(|v| v.is_finite()) {
                for i in 0..self.n {
                    self.phi_range[i].include(x[i]);
                }
                for c in 0..self.n_grid {
                    let m = self.acc_corr[c] * inv;
                    self.corr_range[c].include(m);
                }
                let u = self.acc_u * inv;
                if u.is_finite() {
                    self.u_range.include(u);
                }
                self.range_known = true;
            }
            // The excitation: this block's voltage away from its recent mean; or a residual
            // too large to leave uncorrected.
            let u = self.acc_u * inv;
            if u.is_finite() {
                if (u - self.u_mean).abs() > MOVING_V {
                    self.moving_blocks = self.moving_blocks.saturating_add(1);
                }
                self.u_mean += self.u_mean_gain * (u - self.u_mean);
            }
            self.r2_mean += self.r2_gain * (y * y - self.r2_mean);
            if self.moving_blocks >= self.apply_after_blocks || self.r2_mean > self.r2_open {
                self.gate_open = true;
            }
            self.acc_n = 0;
            self.acc_r = 0.0;
        }
    }

    /// One step of a Kalman filter on the parameters (random walk of variance `q` per
    /// block, the recursive least squares with forgetting in its bounded form), with the
    /// innovation clipped to 3 standard deviations (an unmodelled event, a contact not yet
    /// detected, moves the parameters by a bounded step), then the projection.
    ///
    /// The covariance is carried as `P = U D U'` (Bierman): the measurement update
    /// `P - P x x' P / s` is computed on the factors, every `d_j` multiplied by a ratio in
    /// (0, 1], so `P` stays symmetric positive definite whatever the conditioning; the
    /// conventional form loses that on ill-conditioned regressors (`docs/self-calibration.md`).
    /// O(n^2) per block: the measurement, one parameter's random walk (a rank-one update),
    /// the projection when a bound is passed (O(n^2) per parameter past it); fixed-size
    /// arrays.
    fn update(&mut self, x: &[f64; MAX_PARAMS], y: f64) {
        let n = self.n;
        // The random walk, one parameter per block in turn with n blocks' worth of its
        // variance (the same noise per n blocks as every parameter every block, at O(i^2)
        // per block instead of O(n^3)), and the covariance kept within the prior: a
        // direction that is not excited grows back to the prior, never past it (no burst
        // when it is excited again). Only P_ii grew, so only parameter i can pass its cap;
        // scaling row and column i of P by f is U_ik -> f U_ik (k > i), U_ki -> U_ki / f
        // (k < i), d_i -> f^2 d_i: still a U-D factorisation of a positive definite matrix.
        let i = self.walk_next;
        self.walk_next = if i + 1 >= n { 0 } else { i + 1 };
        self.add_variance(i, self.q[i] * n as f64);
        let pii = self.variance(i);
        if pii > self.p0[i] {
            let f = (self.p0[i] / pii).sqrt();
            let inv_f = 1.0 / f;
            for kk in i + 1..n {
                self.u[i][kk] *= f;
            }
            for kk in 0..i {
                self.u[kk][i] *= inv_f;
            }
            self.d[i] *= f * f;
        }
        // Bierman's measurement update, unit measurement noise (x and y are in units of
        // the residual's deviation): g = U' x, v = D g; alpha runs to s = 1 + x' P x,
        // `k` ends as P x (the prior's), the gain is k / s.
        let mut g = [0.0; MAX_PARAMS];
        for j in 0..n {
            let mut a = x[j];
            for i in 0..j {
                a += self.u[i][j] * x[i];
            }
            g[j] = a;
        }
        let mut pred = 0.0;
        for i in 0..n {
            pred += self.theta[i] * x[i];
        }
        let mut k = [0.0; MAX_PARAMS];
        let mut alpha = 1.0;
        for j in 0..n {
            let v = self.d[j] * g[j];
            let prev = alpha;
            alpha += v * g[j];
            if !(alpha.is_finite() && alpha > 0.0) {
                // Unreachable with finite inputs (alpha only grows); the factors of the
                // columns before j are already updated, so restart from the prior.
                self.reset_covariance();
                return;
            }
            let lambda = -g[j] / prev;
            self.d[j] *= prev / alpha;
            for i in 0..j {
                let uij = self.u[i][j];
                self.u[i][j] = uij + lambda * k[i];
                k[i] += v * uij;
            }
            k[j] = v;
        }
        let limit = 3.0 * alpha.sqrt();
        let e = (y - pred).clamp(-limit, limit);
        let inv = 1.0 / alpha;
        for i in 0..n {
            self.theta[i] += k[i] * inv * e;
        }
        self.project();
        self.updates += 1;
    }

    /// Into the bounds, the way the filter's own uncertainty says: a parameter past its
    /// bound is set to it and every other parameter moves by its regression on that one,
    /// `theta -= P e_i (theta_i - b_i) / P_ii` (the conditional mean given `theta_i = b_i`,
    /// the estimate projection of a constrained Kalman filter). Clamping alone left the
    /// correlated parameters where the unbounded update had put them, so that the
    /// prediction jumped away from the measurement and the next updates pushed further
    /// along the poorly determined direction (measured: F_hat from 0 to -8 mN in 1 s of
    /// declared free motion, see docs/self-calibration.md). The covariance is kept. At
    /// most [`PROJECTIONS_PER_UPDATE`] projections of O(n^2), the worst first, then a clamp
    /// (the bounds hold whatever the arithmetic did).
    fn project(&mut self) {
        let n = self.n;
        for _ in 0..PROJECTIONS_PER_UPDATE {
            // The parameter farthest past its bound, in its prior's deviations.
            let mut worst = None;
            let mut worst_z = 0.0;
            for i in 0..n {
                let over = if self.theta[i] > self.hi[i] {
                    self.theta[i] - self.hi[i]
                } else if self.theta[i] < self.lo[i] {
                    self.theta[i] - self.lo[i]
                } else {
                    continue;
                };
                let z = over.abs() / self.p0[i].sqrt();
                if z > worst_z {
                    worst_z = z;
                    worst = Some((i, over));
                }
            }
            let Some((i, over)) = worst else {
                break;
            };
            // P e_i = U D U' e_i: w = U' e_i (row i of U from the diagonal on), v = D w.
            let mut v = [0.0; MAX_PARAMS];
            v[i] = self.d[i];
            for kk in i + 1..n {
                v[kk] = self.u[i][kk] * self.d[kk];
            }
            let mut col = [0.0; MAX_PARAMS];
            for j in 0..n {
                let mut a = v[j];
                for kk in j.max(i) + 1..n {
                    a += self.u[j][kk] * v[kk];
                }
                if j < i {
                    a += self.u[j][i] * v[i];
                }
                col[j] = a;
            }
            let pii = col[i];
            if pii.is_nan() || pii <= 0.0 {
                break;
            }
            for j in 0..n {
                self.theta[j] -= col[j] * over / pii;
            }
            self.theta[i] = if over > 0.0 { self.hi[i] } else { self.lo[i] };
        }
        for i in 0..n {
            self.theta[i] = self.theta[i].clamp(self.lo[i], self.hi[i]);
        }
    }

    /// When it learns.
    pub fn learn_when(&self) -> LearnWhen {
        self.learn
    }

    /// Turns learning on or off (the corrections learnt so far stay). RT-safe: yes.
    pub fn set_enabled(&mut self, on: bool) {
        self.enabled = on;
        self.acc_n = 0;
    }

    /// Forgets everything learnt: corrections 0, covariance at the prior. RT-safe: yes.
    pub fn reset(&mut self) {
        self.theta = [0.0; MAX_PARAMS];
        self.reset_covariance();
        self.walk_next = 0;
        self.acc_n = 0;
        self.acc_r = 0.0;
        self.updates = 0;
        self.delta = 0.0;
        self.delta_leak = 0.0;
        self.moving_blocks = 0;
        self.phi_range = [Learnt::NONE; MAX_PARAMS];
        self.corr_range = [Learnt::NONE; MAX_CORRECTION_PLAYS];
        self.u_range = Learnt::NONE;
        self.range_known = false;
        self.r2_mean = 0.0;
        self.gate_open = self.apply_after_blocks == 0;
        self.gain = if self.gate_open { 1.0 } else { 0.0 };
    }

    /// The excitation check passed: the corrections apply in full from now on.
    fn open_gate(&mut self) {
        self.gate_open = true;
        self.gain = 1.0;
    }

    /// Back to rest after an observer reset: lag states to 0; what was learnt stays.
    pub fn reset_signals(&mut self) {
        for l in &mut self.lags {
            l.set(0.0);
        }
        for c in &mut self.corr {
            c.set_output(0.0);
        }
        self.acc_n = 0;
        self.acc_r = 0.0;
    }

    /// Sets the parameters (as saved), projected into the bounds. Extra values are
    /// ignored, missing ones are 0.
    pub fn set_theta(&mut self, theta: &[f64]) {
        for i in 0..self.n {
            self.theta[i] = theta
                .get(i)
                .copied()
                .unwrap_or(0.0)
                .clamp(self.lo[i], self.hi[i]);
        }
    }

    /// Everything it holds.
    pub fn state(&self) -> CalibrationState {
        let mut sd = [0.0; MAX_PARAMS];
        for (i, s) in sd.iter_mut().enumerate().take(self.n) {
            *s = self.variance(i).max(0.0).sqrt();
        }
        CalibrationState {
            enabled: self.enabled,
            updates: self.updates,
            n: self.n,
            n_plays: self.n_plays,
            n_corr: self.n_corr,
            correction_spacing_v: self.corr_spacing_v,
            n_lags: self.n_lags,
            theta: self.theta,
            sd,
            lags_s: self.lags_s,
            correction_c: self.delta,
            excited_s: self.moving_blocks as f64 * self.block_s,
            apply_after_s: self.apply_after_blocks as f64 * self.block_s,
            applied: self.gain,
            residual_rms_c: self.r2_mean.max(0.0).sqrt() * self.sigma,
        }
    }

    /// True when every state is finite.
    pub fn is_finite(&self) -> bool {
        self.delta.is_finite() && self.theta[..self.n].iter().all(|t| t.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A free-charge model error the structure can represent exactly is learnt to its
    /// values: the plays 10 % high, a 4 %-of-alpha-d_p lag at 2 s, leakage 20 % high.
    #[test]
    fn an_error_in_the_structure_is_learnt_to_its_values() {
        let ts = 50e-6;
        let thresholds = [0.0, 10.0, 20.0];
        let weights = [1.5e-8, 2e-10, 2e-10];
        let mut gamma = PrandtlIshlinskii::new(&thresholds, &weights).unwrap();
        let mut truth_gamma = PrandtlIshlinskii::new(&thresholds, &weights).unwrap();
        let p = CalibrationParams {
            lags_s: vec![2.0],
            memory_s: 1e6,
            ..CalibrationParams::defaults(true)
        };
        let alpha_dp = 1.7e-8;
        let mut cal = SelfCalibration::new(&p, 3, alpha_dp, ts).unwrap();
        let mut lag = FirstOrderLowpass::with_time_constant(2.0, ts);
        let (mut l, leak_gain) = (0.0, ts / 4.35e11);
        let want = [0.05, -0.1, 0.1, 0.04, 0.2];
        for k in 0..(40.0 / ts) as usize {
            let t = k as f64 * ts;
            // Triangles between 0 and 30 V, 3 s period, with holds.
            let ph = (t / 3.0).fract();
            let u = if ph < 0.4 {
                75.0 * ph
            } else if ph < 0.5 {
                30.0
            } else if ph < 0.9 {
                30.0 - 75.0 * (ph - 0.5)
            } else {
                0.0
            };
            gamma.step(u);
            truth_gamma.step(u);
            l += leak_gain * u;
            let truth_err: f64 = truth_gamma
                .play_outputs()
                .zip(&weights)
                .zip(&want)
                .map(|((o, w), th)| th * w * o)
                .sum::<f64>()
                + want[3] * alpha_dp * lag.step(u)
                + want[4] * l;
            cal.regress(&gamma, u, l);
            cal.learn(truth_err, true);
        }
        let s = cal.state();
        assert!(s.updates > 30_000);
        // The linear play and the lag are well excited; the leakage (the smallest charge)
        // less so.
        for (i, (got, w)) in s.theta.iter().zip(&want).enumerate() {
            let tol = if i == 4 { 0.05 } else { 0.01 };
            assert!((got - w).abs() < tol, "theta[{i}] = {got}, want {w}");
        }
    }

    /// A hysteresis between the model's thresholds (plays 1.5 V apart up to 12 V, whose
    /// density is three hats of the threshold) is learnt by the correction to its values,
    /// and the model's own plays are left as they are.
    #[test]
    fn a_hysteresis_between_the_models_thresholds_is_learnt_by_the_correction() {
        let ts = 50e-6;
        let thresholds = [0.0, 10.0, 20.0];
        let weights = [1.5e-8, 2e-10, 2e-10];
        let mut gamma = PrandtlIshlinskii::new(&thresholds, &weights).unwrap();
        let p = CalibrationParams {
            lags_s: vec![],
            correction_step_v: 1.5,
            correction_max_v: 12.0,
            correction_basis: 3,
            correction_bound: 0.02,
            ..CalibrationParams::defaults(true)
        };
        let alpha_dp = 1.7e-8;
        let mut cal = SelfCalibration::new(&p, 3, alpha_dp, ts).unwrap();
        // The truth, built apart: the hats centred at 0, 6 and 12 V.
        let want = [0.004, -0.003, 0.002];
        let mut truth: Vec<(PlayOperator, f64)> = (1..=8)
            .map(|c| {
                let r = 1.5 * c as f64;
                let density: f64 = want
                    .iter()
                    .enumerate()
                    .map(|(b, a)| a * (1.0 - (r - 6.0 * b as f64).abs() / 6.0).max(0.0))
                    .sum();
                (PlayOperator::new(r, 0.0), alpha_dp * density)
            })
            .collect();
        for k in 0..(40.0 / ts) as usize {
            let t = k as f64 * ts;
            // Triangles to 30 V and to 14 V, with holds.
            let ph = (t / 3.0).fract();
            let top = if ((t / 3.0) as usize).is_multiple_of(2) {
                30.0
            } else {
                14.0
            };
            let u = if ph < 0.4 {
                top * ph / 0.4
            } else if ph < 0.5 {
                top
            } else if ph < 0.9 {
                top * (0.9 - ph) / 0.4
            } else {
                0.0
            };
            gamma.step(u);
            let truth_err: f64 = truth.iter_mut().map(|(play, w)| *w * play.step(u)).sum();
            cal.regress(&gamma, u, 0.0);
            cal.learn(truth_err, true);
        }
        let s = cal.state();
        assert_eq!((s.n, s.n_plays, s.n_corr), (7, 3, 3));
        assert!((s.correction_spacing_v - 6.0).abs() < 1e-12);
        for (b, want) in want.iter().enumerate() {
            let got = s.theta[3 + b];
            assert!(
                (got - want).abs() < 0.1 * want.abs(),
                "hat {b} = {got}, want {want}"
            );
        }
        for i in 0..3 {
            assert!(s.theta[i].abs() < 1e-3, "play {i} moved to {}", s.theta[i]);
        }
    }

    /// Learnt on moves at 0-7 V, the hysteresis correction is whole within the voltages
    /// learnt over widened by 25 % of their span (8.75 V), half at 9.6 V and gone from
    /// 10.5 V: compared with the same calibration whose hats are zeroed, which differs from
    /// it by exactly the hats' part.
    #[test]
    fn the_hysteresis_correction_fades_out_beyond_the_voltages_learnt_over() {
        let ts = 50e-6;
        let alpha_dp = 1.7e-8;
        let p = CalibrationParams {
            lags_s: vec![],
            apply_after_s: 0.0,
            correction_step_v: 1.5,
            correction_max_v: 12.0,
            correction_basis: 3,
            correction_bound: 0.02,
            ..CalibrationParams::defaults(true)
        };
        let mut gamma = PrandtlIshlinskii::new(&[0.0], &[1.5e-8]).unwrap();
        let mut cal = SelfCalibration::new(&p, 1, alpha_dp, ts).unwrap();
        // The truth: the grid plays at 1.5 and 3 V (the only ones 0-7 V moves), 0.5 % each.
        let mut truth = [PlayOperator::new(1.5, 0.0), PlayOperator::new(3.0, 0.0)];
        for k in 0..(60.0 / ts) as usize {
            let t = (k as f64 * ts) % 4.0;
            let u = 7.0 * (t / 2.0).min((4.0 - t) / 2.0);
            gamma.step(u);
            let e: f64 = truth.iter_mut().map(|q| 0.005 * alpha_dp * q.step(u)).sum();
            cal.regress(&gamma, u, 0.0);
            cal.learn(e, true);
        }
        let s = cal.state();
        assert!(
            s.theta[1..4].iter().any(|t| t.abs() > 1e-3),
            "{:?}",
            s.theta
        );
        let mut zeroed = cal.clone();
        let mut theta = s.theta;
        theta[1..4].fill(0.0);
        zeroed.set_theta(&theta[..s.n]);
        // A slow ramp from 0 to 12 V, not learning: the hats' part at each voltage.
        let mut g2 = gamma.clone();
        let mut hats = Vec::new();
        for k in 0..=12_000 {
            let u = 12.0 * k as f64 / 12_000.0;
            gamma.step(u);
            g2.step(u);
            let (d, _) = cal.regress(&gamma, u, 0.0);
            let (d0, _) = zeroed.regress(&g2, u, 0.0);
            cal.learn(0.0, false);
            zeroed.learn(0.0, false);
            hats.push((u, d - d0));
        }
        let at = |v: f64| {
            hats.iter()
                .min_by(|a, b| (a.0 - v).abs().total_cmp(&(b.0 - v).abs()))
                .unwrap()
                .1
        };
        // The blocks' mean voltages reach about 7 V: the range's widened edge is near 8.75 V.
        let whole = at(8.5);
        assert!(whole.abs() > 1e-11, "the hats' part at 8.5 V: {whole}");
        let half = at(9.6) / whole;
        assert!((half - 0.5).abs() < 0.1, "at 9.6 V: {half} of it");
        assert!(
            at(10.6) == 0.0 && at(12.0) == 0.0,
            "{} {}",
            at(10.6),
            at(12.0)
        );
    }

    #[test]
    fn the_bounds_hold_whatever_the_residual_and_learning_stops_when_not_free() {
        let ts = 50e-6;
        let mut gamma = PrandtlIshlinskii::new(&[0.0], &[1.5e-8]).unwrap();
        let p = CalibrationParams::defaults(true);
        let mut cal = SelfCalibration::new(&p, 1, 1.7e-8, ts).unwrap();
        for k in 0..400_000 {
            let u = 10.0 + (k as f64 * 1e-3).sin();
            gamma.step(u);
            cal.regress(&gamma, u, 1e-9);
            cal.learn(1e-6, true);
        }
        let s = cal.state();
        // A residual 5000 standard deviations off: every step clipped, every parameter
        // within its bounds, the linear play and the lags pushed to theirs.
        assert_eq!((s.n, s.n_lags), (8, 6));
        let bounds = [0.1, 0.12, 0.12, 0.12, 0.12, 0.12, 0.12];
        for (i, b) in bounds.iter().enumerate() {
            assert!(s.theta[i].abs() <= *b, "theta[{i}] = {}", s.theta[i]);
        }
        assert!((-0.5..=1.0).contains(&s.theta[7]), "{}", s.theta[7]);
        assert!(s.theta[..7].iter().zip(&bounds).any(|(t, b)| t.abs() == *b));
        let before = s.updates;
        for _ in 0..1000 {
            cal.regress(&gamma, 10.0, 1e-9);
            cal.learn(-1e-6, false);
        }
        assert_eq!(cal.state().updates, before);
        assert_eq!(cal.state().theta, s.theta);
        cal.reset();
        assert!(cal.state().theta.iter().all(|t| *t == 0.0));
    }

    /// 88 s of trapezoids between 0 and 7 V (2 s up, 20 s there: a 2 s lag settles to
    /// e^-10; 2 s down, 20 s at 0 V) learnt at 20 kHz with one linear play (`w` 1.5e-8 m/V,
    /// alpha d_p 1.7e-8 C/V), the plant's 2 s lag 5 % of alpha d_p more than the model's and
    /// the leakage charge growing to `leak_c`, the model's 20 % short of it. Returns the
    /// calibration and the model's hysteresis, stepped to the last voltage.
    fn learn_trapezoids(
        p: &CalibrationParams,
        leak_c: f64,
    ) -> (SelfCalibration, PrandtlIshlinskii) {
        let (ts, alpha_dp) = (50e-6, 1.7e-8);
        let mut cal = SelfCalibration::new(p, 1, alpha_dp, ts).unwrap();
        let mut gamma = PrandtlIshlinskii::new(&[0.0], &[1.5e-8]).unwrap();
        let mut lag = FirstOrderLowpass::with_time_constant(2.0, ts);
        for k in 0..(88.0 / ts) as usize {
            let t = (k as f64 * ts) % 44.0;
            let u = 7.0 * (t / 2.0).min(1.0).min((24.0 - t) / 2.0).max(0.0);
            let l = leak_c * k as f64 * ts / 88.0;
            gamma.step(u);
            cal.regress(&gamma, u, l);
            cal.learn(0.05 * alpha_dp * lag.step(u) + 0.2 * l, true);
        }
        (cal, gamma)
    }

    /// No extrapolation (the gripper's case: free moves at 0-7 V, the grasp at 12 V). A lag
    /// error learnt on moves between 0 and 7 V is corrected at 7 V; held at 12 V, where no
    /// free move went, the correction stays what it is at 7 V instead of growing with U
    /// (without the hold it would be 12/7 of it). The leakage's regressor is held the same
    /// way: learnt up to 0.2 nC, its correction at 1 nC stays the 0.2 nC one.
    #[test]
    fn corrections_are_not_extrapolated_beyond_the_voltages_learnt_over() {
        let ts = 50e-6;
        let alpha_dp = 1.7e-8;
        // Learns 88 s of moves between 0 and 7 V with the lag 5 % of alpha d_p off, then
        // holds (not learning) 30 s at 7 V and 30 s at 12 V, each lag settled; returns the
        // corrections at 7 V and at 12 V (the leakage's part apart), the parameters, and
        // the calibration.
        let run = |extrapolate: f64| {
            let p = CalibrationParams {
                lags_s: vec![2.0],
                apply_after_s: 0.0,
                extrapolate,
                extrapolate_sd: f64::INFINITY,
                ..CalibrationParams::defaults(true)
            };
            let (mut cal, mut gamma) = learn_trapezoids(&p, 0.2e-9);
            let mut hold = |u: f64, l: f64| {
                let mut d = (0.0, 0.0);
                for _ in 0..(30.0 / ts) as usize {
                    gamma.step(u);
                    d = cal.regress(&gamma, u, l);
                    cal.learn(0.0, false);
                }
                d
            };
            let (at7, leak7) = hold(7.0, 0.2e-9);
            let (at12, leak12) = hold(12.0, 1e-9);
            (at7 - leak7, at12 - leak12, leak12, cal.state().theta, cal)
        };
        let (at7, at12, leak12, theta, mut cal) = run(0.0);
        assert!((theta[1] - 0.05).abs() < 0.01, "{theta:?}");
        let lag7 = theta[1] * alpha_dp * 7.0;
        assert!(
            at7.abs() > 0.5 * lag7.abs(),
            "at 7 V {at7}, lag part {lag7}"
        );
        // Held: the linear play's output and the lag's state at 7 V, so the whole correction
        // is the 7 V one (to the lag's settling, e^-15).
        assert!(
            (at12 - at7).abs() < 1e-6 * at7.abs(),
            "at 12 V {at12}, at 7 V {at7}"
        );
        // The leakage's 20 % learnt; held at the range learnt over (0.2 nC), its correction
        // at 1 nC is the 0.2 nC one, where unheld it follows the leakage charge.
        assert!((theta[2] - 0.2).abs() < 0.02, "{theta:?}");
        let held = theta[2] * 0.2e-9;
        // (The range is over blocks' means: the last block's mean is 0.2 nC to 1e-5.)
        assert!(
            (leak12 - held).abs() <= 1e-4 * held.abs(),
            "{leak12} != {held}"
        );
        let (.., leak12_unheld, theta_unheld, _) = run(f64::INFINITY);
        let want = theta_unheld[2] * 1e-9;
        assert!(
            (leak12_unheld - want).abs() <= 1e-12 * want.abs(),
            "{leak12_unheld} != {want}"
        );
        // The shipped 25 %: followed to 7 + 0.25 x 7 = 8.75 V, then held (both regressors
        // are proportional to U at rest); never held: 12 V.
        for (extrapolate, volts) in [(0.25, 8.75), (f64::INFINITY, 12.0)] {
            let (at7, at12, ..) = run(extrapolate);
            let ratio = at12 / at7;
            assert!(
                (ratio - volts / 7.0).abs() < 1e-3,
                "{extrapolate}: ratio {ratio}"
            );
        }
        // Reset forgets the range with the corrections.
        cal.reset();
        assert!(!cal.range_known);
    }

    /// ... unless the filter is sure of it (`extrapolate_sd`): a 5 % lag error learnt over
    /// the same moves is a sure one and extrapolates to 12 V in full; a correction set to a
    /// tenth of its standard deviation stays held, by the weight `Delta^2 / (Delta^2 + (3
    /// sd)^2)` with `sd^2 = excess' P excess` taken here on the reassembled covariance (two
    /// lags: the cross terms count).
    #[test]
    fn a_correction_the_filter_is_sure_of_extrapolates_beyond_the_voltages_learnt_over() {
        let ts = 50e-6;
        let p = CalibrationParams {
            lags_s: vec![2.0, 8.0],
            apply_after_s: 0.0,
            extrapolate_sd: 3.0,
            ..CalibrationParams::defaults(true)
        };
        let (mut cal, mut gamma) = learn_trapezoids(&p, 0.0);
        let mut hold = |cal: &mut SelfCalibration, u: f64| {
            let mut d = (0.0, 0.0);
            for _ in 0..(60.0 / ts) as usize {
                gamma.step(u);
                d = cal.regress(&gamma, u, 0.0);
                cal.learn(0.0, false);
            }
            d.0
        };
        let at7 = hold(&mut cal, 7.0);
        let at12 = hold(&mut cal, 12.0);
        let ratio = at12 / at7;
        assert!((ratio - 12.0 / 7.0).abs() < 2e-3, "sure: ratio {ratio}");
        // The same filter, the lags set to a tenth of their standard deviations.
        let mut theta = cal.state().theta;
        let pm = cal.covariance();
        for i in 1..3 {
            theta[i] = 0.1 * pm[i][i].sqrt();
        }
        cal.set_theta(&theta);
        let at12 = hold(&mut cal, 12.0);
        // Independently: the held correction plus each group's excess (the linear play; the
        // two lags; the leakage, none here) times its weight.
        let held: f64 = (0..cal.n)
            .map(|i| cal.theta[i] * (cal.phi[i] - cal.excess[i]))
            .sum();
        let weighted = |a: usize, b: usize| {
            let (mut delta, mut var) = (0.0, 0.0);
            for i in a..b {
                delta += cal.theta[i] * cal.excess[i];
                for j in a..b {
                    var += pm[i][j] * cal.excess[i] * cal.excess[j];
                }
            }
            (delta, delta * delta / (delta * delta + 9.0 * var))
        };
        let (delta, wgt) = weighted(1, 3);
        assert!(
            wgt < 0.01 && delta.abs() > 0.0,
            "weight {wgt}, delta {delta}"
        );
        let (d_play, w_play) = weighted(0, 1);
        let extra = wgt * delta + w_play * d_play;
        let want = (held + extra) * cal.sigma;
        assert!(
            (at12 - want).abs() <= 1e-9 * want.abs(),
            "{at12} != {want} (held {}, unheld {})",
            held * cal.sigma,
            (held + delta) * cal.sigma
        );
    }

    /// The excitation check. A residual the model's structure leaves (0.15 % of the linear
    /// play, at most 0.34 nC: under `apply_residual_c`) is learnt at once but applied only
    /// after `apply_after_s` of moving voltage, then faded in over [`APPLY_RAMP_S`]; a held
    /// voltage does not count. A plainly wrong model (5 %, 7.5 nC at 10 V) is corrected at
    /// once. A saved calibration applies at once; `reset` closes the check again.
    #[test]
    fn corrections_apply_after_enough_moves_or_at_once_when_the_model_is_plainly_wrong() {
        let ts = 50e-6;
        let w = 1.5e-8;
        let p = CalibrationParams {
            lags_s: vec![2.0],
            ..CalibrationParams::defaults(true)
        };
        // Runs `secs` from `t0` with the linear play `err` off; returns (t, applied,
        // correction) every 0.1 s.
        let run = |cal: &mut SelfCalibration, t0: f64, secs: f64, err: f64, moving: bool| {
            let mut gamma = PrandtlIshlinskii::new(&[0.0], &[w]).unwrap();
            let mut out = Vec::new();
            for k in 0..(secs / ts) as usize {
                let t = t0 + k as f64 * ts;
                let u = if moving {
                    10.0 + 5.0 * (std::f64::consts::PI * t).sin()
                } else {
                    10.0
                };
                gamma.step(u);
                let (delta, _) = cal.regress(&gamma, u, 0.0);
                cal.learn(err * w * u, true);
                if k % 2000 == 0 {
                    out.push((t, cal.state().applied, delta));
                }
            }
            out
        };
        let mut cal = SelfCalibration::new(&p, 1, 1.7e-8, ts).unwrap();
        assert_eq!(cal.state().apply_after_s, 20.0);
        let first = run(&mut cal, 0.0, 19.0, 0.0015, true);
        assert!(first.iter().all(|&(_, a, d)| a == 0.0 && d == 0.0));
        let s = cal.state();
        assert!((s.theta[0] - 0.0015).abs() < 2e-4, "learnt {}", s.theta[0]);
        assert!((18.0..19.0).contains(&s.excited_s), "{}", s.excited_s);
        let then = run(&mut cal, 19.0, 4.0, 0.0015, true);
        let opened = then.iter().find(|x| x.1 > 0.0).expect("the check passed").0;
        assert!((19.0..21.0).contains(&opened), "opened at {opened} s");
        let &(_, a, d) = then.last().unwrap();
        assert_eq!(a, 1.0);
        assert!(d.abs() > 0.5 * 0.0015 * w * 5.0, "correction {d}");
        // The fade: no step larger than a tenth of the final correction per 0.1 s.
        assert!(then.iter().all(|x| x.1 == 0.0 || x.1 == 1.0 || x.1 < 0.999));

        let mut held = SelfCalibration::new(&p, 1, 1.7e-8, ts).unwrap();
        run(&mut held, 0.0, 30.0, 0.0015, false);
        // The step from 0 to 10 V is a move (0.53 s until the recent mean is within 50 mV).
        assert!(held.state().excited_s < 1.0, "{}", held.state().excited_s);
        assert_eq!(held.state().applied, 0.0);

        let mut wrong = SelfCalibration::new(&p, 1, 1.7e-8, ts).unwrap();
        let r = run(&mut wrong, 0.0, 1.5, 0.05, true);
        assert_eq!(r.last().unwrap().1, 1.0);
        assert!(wrong.state().residual_rms_c > p.apply_residual_c);
        wrong.reset();
        assert_eq!(wrong.state().applied, 0.0);

        let n = held.state().n;
        let mut initial = vec![0.0; n];
        initial[0] = 0.01;
        let short = CalibrationParams {
            initial: vec![0.01],
            ..p.clone()
        };
        assert!(SelfCalibration::new(&short, 1, 1.7e-8, ts).is_err());
        let saved = CalibrationParams {
            initial,
            ..p.clone()
        };
        let s = SelfCalibration::new(&saved, 1, 1.7e-8, ts).unwrap().state();
        assert_eq!((s.applied, s.theta[0]), (1.0, 0.01));
    }

    /// Cholesky of the first `n` rows and columns: true when `p` is positive definite.
    fn cholesky_succeeds(p: &[[f64; MAX_PARAMS]; MAX_PARAMS], n: usize) -> bool {
        let mut l = [[0.0; MAX_PARAMS]; MAX_PARAMS];
        for i in 0..n {
            for j in 0..=i {
                let mut s = p[i][j];
                for k in 0..j {
                    s -= l[i][k] * l[j][k];
                }
                if i == j {
                    if s.is_nan() || s <= 0.0 {
                        return false;
                    }
                    l[i][i] = s.sqrt();
                } else {
                    l[i][j] = s / l[j][j];
                }
            }
        }
        true
    }

    /// The projection into the bounds moves the correlated parameter by its regression on
    /// the one past its bound (closed form for two parameters: theta_1 -= P_01 / P_00
    /// (theta_0 - b_0)), and a parameter not correlated stays.
    #[test]
    fn the_projection_moves_the_correlated_parameters_by_their_regression() {
        let p = CalibrationParams {
            lags_s: vec![],
            ..CalibrationParams::defaults(true)
        };
        let mut cal = SelfCalibration::new(&p, 1, 1.7e-8, 50e-6).unwrap();
        assert_eq!(cal.n, 2);
        // P = U D U' with u_01 = -0.4, d = [0.002, 0.05]: P_00 = 0.002 + 0.16 * 0.05 = 0.01,
        // P_01 = -0.02.
        cal.u[0][1] = -0.4;
        cal.d[0] = 0.002;
        cal.d[1] = 0.05;
        cal.theta[0] = 0.15;
        cal.theta[1] = 0.2;
        cal.project();
        assert_eq!(cal.theta[0], 0.1);
        let want = 0.2 - (-0.02 / 0.01) * (0.15 - 0.1);
        assert!(
            (cal.theta[1] - want).abs() < 1e-15,
            "{} want {want}",
            cal.theta[1]
        );
        // Uncorrelated: the other parameter stays.
        cal.u[0][1] = 0.0;
        cal.theta[0] = -0.3;
        cal.theta[1] = 0.2;
        cal.project();
        assert_eq!((cal.theta[0], cal.theta[1]), (-0.1, 0.2));
    }

    /// The U-D form gives the conventional Kalman filter's parameters and covariance, as
    /// computed with the full matrix by `tests/reference/calibration_kf.py` (plain float64
    /// Python, the equations of docs/self-calibration.md): 200 updates of a well-conditioned
    /// case with the random walk (q = 2 % of the prior per update, applied to one parameter
    /// per update in turn) and the cap at the prior acting (the leakage's regressor is 0 for
    /// the first 100 updates).
    #[test]
    fn the_ud_update_equals_the_conventional_kalman_filter() {
        // Output of `python3 crates/observer/tests/reference/calibration_kf.py`
        // (200 updates, 0 innovations clipped, 0 past a bound).
        const THETA: [f64; 5] = [
            0.01729163966555647,
            -0.10256582985941573,
            0.03840252866268715,
            -0.014273856029787117,
            0.23802528576821183,
        ];
        const P: [[f64; 5]; 5] = [
            [
                0.009726096903400781,
                -0.00034485185692760095,
                9.773979856750651e-05,
                -2.577930567486793e-05,
                0.0010083879249960764,
            ],
            [
                -0.00034485185692760095,
                0.028467606107213425,
                -0.0010705410332172115,
                0.0006566379317940027,
                -0.004244252543365022,
            ],
            [
                9.773979856750651e-05,
                -0.0010705410332172115,
                0.008746369475284094,
                -0.0008926490680073363,
                -0.00027195746098913984,
            ],
            [
                -2.577930567486793e-05,
                0.0006566379317940027,
                -0.0008926490680073363,
                0.0074114388963268975,
                0.004658565153916579,
            ],
            [
                0.0010083879249960764,
                -0.004244252543365022,
                -0.00027195746098913984,
                0.004658565153916579,
                0.04928233978018782,
            ],
        ];
        // 2 plays, 2 lags, the leakage: prior half-ranges 0.1, 0.3, 0.12, 0.12, 0.75;
        // 1 ms blocks and 0.05 s of memory.
        let p = CalibrationParams {
            lags_s: vec![2.0, 8.0],
            memory_s: 0.05,
            ..CalibrationParams::defaults(true)
        };
        let mut cal = SelfCalibration::new(&p, 2, 1.7e-8, 50e-6).unwrap();
        assert_eq!(cal.n, 5);
        let truth = [0.03, -0.1, 0.05, -0.02, 0.3];
        for k in 0..200 {
            let mut x = [0.0; MAX_PARAMS];
            for (i, xi) in x.iter_mut().enumerate().take(5) {
                let fi = i as f64;
                *xi = (0.7 * (k + 1) as f64 * (fi + 1.0) + 0.3 * fi).sin() * (1.0 + fi);
            }
            if k < 100 {
                x[4] = 0.0;
            }
            let y =
                (0..5).map(|i| truth[i] * x[i]).sum::<f64>() + 0.5 * (1.3 * k as f64 + 0.1).sin();
            cal.update(&x, y);
        }
        let got = cal.covariance();
        for i in 0..5 {
            assert!(
                (cal.theta[i] - THETA[i]).abs() < 1e-9,
                "theta[{i}] = {} want {}",
                cal.theta[i],
                THETA[i]
            );
            for j in 0..5 {
                assert!(
                    (got[i][j] - P[i][j]).abs() < 1e-9 * P[i][i].max(P[j][j]),
                    "P[{i}][{j}] = {} want {}",
                    got[i][j],
                    P[i][j]
                );
            }
        }
    }

    /// A million updates of nearly collinear regressors (x = A [1, 1 + e sin, 1 + e cos],
    /// A = 1e8, e = 1e-8: an information matrix of condition ~1e16) with hardly any process
    /// noise (10^15 s of memory): the factors keep every d_j > 0, the covariance they make is
    /// positive definite, and the parameters converge to the truth. Measured with the
    /// conventional update `P - P x x' P / s` (the code this replaced) on the same inputs:
    /// P is not positive definite (Cholesky fails) from the first check at update 100 to the
    /// last, a diagonal entry negative after 999,883 of the 10^6 updates, and the parameters
    /// end at their bounds (-0.1, 0.12, -0.5 for a truth of 0.05, -0.03, 0.2).
    #[test]
    fn the_covariance_stays_positive_definite_over_a_million_ill_conditioned_updates() {
        let p = CalibrationParams {
            lags_s: vec![1.0],
            memory_s: 1e15,
            ..CalibrationParams::defaults(true)
        };
        let mut cal = SelfCalibration::new(&p, 1, 1.7e-8, 50e-6).unwrap();
        let n = cal.n;
        assert_eq!(n, 3);
        let truth = [0.05, -0.03, 0.2];
        let (a, e) = (1e8, 1e-8);
        for k in 0..1_000_000 {
            let kf = k as f64;
            let mut x = [0.0; MAX_PARAMS];
            x[0] = a;
            x[1] = a * (1.0 + e * (0.1 * kf).sin());
            x[2] = a * (1.0 + e * (0.37 * kf).cos());
            let y = (0..n).map(|i| truth[i] * x[i]).sum::<f64>() + 0.5 * (1.7 * kf).sin();
            cal.update(&x, y);
            if k % 1000 == 999 {
                assert!(
                    cal.d[..n].iter().all(|d| *d > 0.0),
                    "update {k}: d = {:?}",
                    &cal.d[..n]
                );
                assert!(cholesky_succeeds(&cal.covariance(), n), "update {k}");
            }
        }
        for i in 0..n {
            assert!(
                (cal.theta[i] - truth[i]).abs() < 1e-3,
                "theta[{i}] = {}",
                cal.theta[i]
            );
        }
    }
}
