//! The controllers of selfsense and the output stage every voltage passes before the DAC.
//! Workspace crates it depends on: `dsp` only. Runs on the RT thread: [`Controller::step`] and
//! [`OutputStage::apply`] once per tick; construction happens before the loop.
//!
//! - [`Controller`]: the trait the loop drives, one call per tick. Implementations:
//!   [`HinfController`] (the paper's K(s), Eq. 40, docs/model.md section 4), [`PidController`]
//!   and [`StateSpaceController`]. [`build_controller`] makes one from a [`ControllerSpec`]
//!   (which `crates/config` fills from the TOML).
//! - [`OutputStage`]: THE one place every output voltage goes through: clamp to +/-u_max,
//!   slew limit, non-finite input latched and ramped to 0, ramp-down on stop.
//!
//! All in SI: the error is in metres, the output in volts.
//!
//! # Timing
//!
//! The controller called at tick k computes the voltage written at tick k+1
//! (`docs/observer-spec.md`). Its `applied_v` argument is what the output stage let
//! through for the controller's previous output, which the controllers use against windup.
//!
//! ```
//! use selfsense_control::{build_controller, ControllerSpec, OutputLimits, OutputStage};
//! let ts = 50e-6;
//! let spec = ControllerSpec::Pid {
//!     kp_v_per_m: 0.0, ki_v_per_m_s: 1e8, kd_v_s_per_m: 0.0, derivative_filter_hz: 1000.0,
//! };
//! let mut k = build_controller(&spec, ts)?;
//! let mut stage = OutputStage::new(
//!     &OutputLimits { u_max_v: 150.0, slew_v_per_s: 2e5, ramp_down_v_per_s: 2e3 }, ts)?;
//! let limits = stage.limits();
//! let mut applied = 0.0;
//! for _ in 0..100 {
//!     let wanted = k.step(1e-6, applied, &limits); // 1 um of error
//!     applied = stage.apply(wanted);
//! }
//! // ki * e * t = 1e8 * 1e-6 * 100 * 50e-6 = 0.5 V (Tustin: half a tick less).
//! assert!((applied - 0.4975).abs() < 1e-12);
//! # Ok::<(), selfsense_control::ControlError>(())
//! ```
//!
//! # Use in the loop
//!
//! ```text
//! before the loop:  k = build_controller(&spec, ts)?;  stage = OutputStage::new(&limits, ts)?
//! observation:      w = stage.apply(u_reference)                  (every voltage passes the stage)
//! switch to control (one tick):  k.bumpless_start(stage.last_v())
//! each tick:        wanted = k.step(y_ref - y_hat, stage.last_v(), &stage.limits());
//!                   w_next = stage.apply(wanted)                   (written at the next tick)
//! stop / fault:     stage.ramp_to_zero(); keep calling apply() until is_at_zero()
//! ```
//!
//! `stage.last_v()` at the time of the call is exactly the `applied_v` the controllers
//! expect: what the stage let through for their previous output.
//!
//! # Real-time safety
//!
//! Construction allocates and may fail; [`Controller::step`], [`OutputStage::apply`] and
//! the other per-tick methods marked "RT-safe: yes" never allocate, lock, log or make a
//! system call, and never panic, whatever their inputs (NaN and infinities included).
#![forbid(unsafe_code)]

mod error;
mod hinf;
mod integrator;
mod output;
mod pid;
pub mod stability;
mod state_space;

pub use error::ControlError;
pub use hinf::{paper_k, HinfController, INTEGRATOR_SPLIT_RAD_S, PAPER_K_METHOD};
pub use output::{OutputEvents, OutputLimits, OutputStage};
pub use pid::{PidController, PidParams};
pub use selfsense_dsp::{ContinuousTf, Discretisation};
pub use stability::{closed_loop_poles, unstable_closed_loop_poles, ClosedLoopPole};
pub use state_space::StateSpaceController;

/// A feedback controller: displacement error in metres in, wanted voltage out, one call per
/// tick.
///
/// Implementations promise, for every method marked RT-safe: no allocation, no lock, no
/// system call, bounded work, no panic on any input. `step` returns what the controller
/// wants, unclamped: the [`OutputStage`] is the one place that clamps and slew-limits; the
/// `limits` bound the controllers' own anti-windup states only. A non-finite error makes `step` return
/// NaN without touching the state (the [`OutputStage`] then latches its non-finite event
/// and ramps to 0); if the state itself overflows, the controller re-bases on `applied_v`
/// and returns NaN.
pub trait Controller: Send {
    /// One tick (RT-safe: yes): `error_m = y_ref - y_hat`, in metres -> wanted voltage
    /// (before the output stage). `applied_v` is what the output stage actually let
    /// through for this controller's previous output (for anti-windup / tracking): pass
    /// the value [`OutputStage::apply`] returned, not a DAC-quantised read-back (a
    /// controller re-bases whenever `applied_v` differs from its last output, and a
    /// quantised value would then hold its integrator on the DAC grid). `limits` is the
    /// voltage range the output stage enforces.
    fn step(&mut self, error_m: f64, applied_v: f64, limits: &VoltageLimits) -> f64;
    /// Bumpless start (RT-safe: yes): from now on, with zero error, the output stays at
    /// `u_now_v` (the voltage being applied when control takes over).
    fn bumpless_start(&mut self, u_now_v: f64);
    /// Back to rest: every state 0, output 0 for a zero error (RT-safe: yes). By default a
    /// bumpless start at 0 V.
    fn reset(&mut self) {
        self.bumpless_start(0.0);
    }
    /// The linear part of what [`step`](Controller::step) computes (no clamp, re-base or
    /// overflow active), as `(num, den)` in increasing powers of z^-1: what the load-time
    /// closed-loop check ([`stability`]) puts in the loop. RT-safe: no (allocates).
    fn transfer_function(&self) -> (Vec<f64>, Vec<f64>);
    /// A short name for logs and telemetry ("hinf", "pid", "state-space").
    fn name(&self) -> &'static str;
}

/// What `step` does when its state overflows (RT-safe: yes): re-base on `applied_v` (on 0 V
/// when that is not finite either) and return NaN, the value `step` then returns.
pub(crate) fn rebase_after_overflow<C: Controller + ?Sized>(c: &mut C, applied_v: f64) -> f64 {
    c.bumpless_start(if applied_v.is_finite() {
        applied_v
    } else {
        0.0
    });
    f64::NAN
}

/// The voltage range a controller may ask for (the output stage's clamp).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoltageLimits {
    /// The lowest voltage, V.
    pub u_min_v: f64,
    /// The highest voltage, V.
    pub u_max_v: f64,
}

impl VoltageLimits {
    /// `[-u_max_v, u_max_v]`.
    pub const fn symmetric(u_max_v: f64) -> Self {
        Self {
            u_min_v: -u_max_v,
            u_max_v,
        }
    }

    /// The range as `(lo, hi)` with `lo <= hi`, whatever the fields hold: NaN bounds count
    /// as 0, swapped bounds are put in order. RT-safe: yes.
    #[inline]
    pub fn ordered(&self) -> (f64, f64) {
        let lo = if self.u_min_v.is_nan() {
            0.0
        } else {
            self.u_min_v
        };
        let hi = if self.u_max_v.is_nan() {
            0.0
        } else {
            self.u_max_v
        };
        if lo <= hi {
            (lo, hi)
        } else {
            (hi, lo)
        }
    }

    /// `v` clamped into the range (NaN stays NaN). RT-safe: yes.
    #[inline]
    pub fn clamp(&self, v: f64) -> f64 {
        let (lo, hi) = self.ordered();
        v.clamp(lo, hi)
    }
}

/// Which controller to build, with its parameters in SI (error in metres, output in volts).
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerSpec {
    /// A transfer function K(s) in V/m (the config's V/um gain times 1e6), realised by
    /// [`HinfController`].
    Hinf {
        /// K(s), V/m.
        tf_v_per_m: ContinuousTf,
        /// How to discretise it (`TustinPrewarp { 3688 }` for the paper's K).
        method: Discretisation,
    },
    /// Parallel PID with a filtered derivative, [`PidController`].
    Pid {
        /// Proportional gain, V/m.
        kp_v_per_m: f64,
        /// Integral gain, V/(m s).
        ki_v_per_m_s: f64,
        /// Derivative gain, V s/m.
        kd_v_s_per_m: f64,
        /// Corner of the derivative's first-order filter, Hz.
        derivative_filter_hz: f64,
    },
    /// A continuous SISO state space, error (m) -> V: `x' = a x + b e`, `u = c x + d e`,
    /// realised by [`StateSpaceController`].
    StateSpace {
        /// The n x n state matrix, row by row.
        a: Vec<Vec<f64>>,
        /// The input column, length n.
        b: Vec<f64>,
        /// The output row, length n.
        c: Vec<f64>,
        /// The direct feedthrough.
        d: f64,
        /// How to discretise it.
        method: Discretisation,
    },
}

impl ControllerSpec {
    /// The paper's controller (Eq. 40) as `config/paper-actuator.toml` gives it, in V/m
    /// (163 V/um = 163e6 V/m), Tustin prewarped at the plant resonance, 3688 rad/s:
    ///
    /// `K(s) = 163e6 (s+8e4)(s+3876)(s^2+54 s+1.36e7) / ((s+5e4)(s+4137)(s+0.001)(s^2+519 s+1.4e7))`
    ///
    /// (the zero at -3876 is probably the plant pole -3976 misprinted; it is shipped as
    /// printed, docs/model.md section 4).
    pub fn paper_defaults() -> Self {
        Self::Hinf {
            tf_v_per_m: paper_k(),
            method: PAPER_K_METHOD,
        }
    }
}

/// Builds the controller `spec` describes, for sample period `ts_s`. RT-safe: no
/// (allocates; call it before the loop starts, or off the loop for a swap).
pub fn build_controller(
    spec: &ControllerSpec,
    ts_s: f64,
) -> Result<Box<dyn Controller>, ControlError> {
    Ok(match spec {
        ControllerSpec::Hinf { tf_v_per_m, method } => {
            Box::new(HinfController::new(tf_v_per_m, *method, ts_s)?)
        }
        ControllerSpec::Pid {
            kp_v_per_m,
            ki_v_per_m_s,
            kd_v_s_per_m,
            derivative_filter_hz,
        } => Box::new(PidController::new(
            &PidParams {
                kp_v_per_m: *kp_v_per_m,
                ki_v_per_m_s: *ki_v_per_m_s,
                kd_v_s_per_m: *kd_v_s_per_m,
                derivative_filter_hz: *derivative_filter_hz,
            },
            ts_s,
        )?),
        ControllerSpec::StateSpace { a, b, c, d, method } => {
            Box::new(StateSpaceController::new(a, b, c, *d, *method, ts_s)?)
        }
    })
}

/// What the controllers' unit tests share.
#[cfg(test)]
pub(crate) mod testing {
    use crate::{Controller, OutputLimits, OutputStage};

    /// The paper's output stage brought to 40 V and `c` started bumplessly there; `c` is
    /// checked to hold exactly 40 V at zero error for `ticks` ticks.
    pub(crate) fn at_40_v(c: &mut dyn Controller, ts_s: f64, ticks: usize) -> OutputStage {
        let mut stage = OutputStage::new(&OutputLimits::paper_defaults(), ts_s).unwrap();
        let l = stage.limits();
        while stage.last_v() != 40.0 {
            stage.apply(40.0);
        }
        c.bumpless_start(40.0);
        for _ in 0..ticks {
            assert_eq!(c.step(0.0, 40.0, &l), 40.0);
        }
        stage
    }

    /// `ticks` ticks of a constant `error_m` from 40 V applied, each output through `stage`;
    /// returns the last voltage applied.
    pub(crate) fn drive(
        c: &mut dyn Controller,
        stage: &mut OutputStage,
        error_m: f64,
        ticks: usize,
    ) -> f64 {
        let l = stage.limits();
        let mut applied = 40.0;
        for _ in 0..ticks {
            applied = stage.apply(c.step(error_m, applied, &l));
        }
        applied
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_defaults_build_the_split_hinf() {
        let mut k = build_controller(&ControllerSpec::paper_defaults(), 50e-6).unwrap();
        assert_eq!(k.name(), "hinf");
        let l = VoltageLimits::symmetric(150.0);
        k.bumpless_start(10.0);
        // Zero error: the integrator leaks 5e-8 of 10 V per tick, nothing else moves.
        let u = k.step(0.0, 10.0, &l);
        assert!((u - 10.0).abs() < 1e-6, "{u}");
        // 1 um of error: the first tick adds the cascade's feedthrough, which under Tustin
        // is K(s) at s = c = 3688 / tan(3688 Ts/2) = 39886.59 rad/s: K(c) * 1 um =
        // 5.355036e-3 V (numpy), less the leak of 10 V (5e-7 V).
        let u1 = k.step(1e-6, u, &l) - u;
        assert!((u1 - (5.355036e-3 - 5e-7)).abs() < 1e-8, "{u1}");
    }

    #[test]
    fn ordered_limits_never_panic_in_clamp() {
        for l in [
            VoltageLimits::symmetric(150.0),
            VoltageLimits {
                u_min_v: 5.0,
                u_max_v: -5.0,
            },
            VoltageLimits {
                u_min_v: f64::NAN,
                u_max_v: 3.0,
            },
        ] {
            let (lo, hi) = l.ordered();
            assert!(lo <= hi);
            assert!(l.clamp(1e9) <= hi);
        }
        assert_eq!(
            VoltageLimits {
                u_min_v: 5.0,
                u_max_v: -5.0
            }
            .ordered(),
            (-5.0, 5.0)
        );
    }
}
