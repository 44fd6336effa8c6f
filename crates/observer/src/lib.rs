//! The complete self-sensing observer of selfsense (docs/model.md section 3; the per-tick
//! algorithm is docs/observer-spec.md, steps 1-11).
//! Workspace crates it depends on: `dsp` only. Runs on the RT thread:
//! [`CompleteObserver::step`] once per tick and channel; construction happens before the loop.
//!
//! In the paper's words:
//! - [`StaticObserver`]: charge, leakage, dielectric absorption, the free displacement
//!   `y_s_free` and the static force `F_s` (with the Prandtl-Ishlinskii hysteresis `Gamma`
//!   and the creep charge `Q_cr = k_DA / (1 + tau_DA s) - C (H(s) - H(0)) + F_tfcr(s)`).
//! - [`DynamicsObserver`]: `Delta = G1 / (G2 + G3)` in the inverse multiplicative structure
//!   of Fig. 5 (the algebraic loop solved in closed form each tick), or as the equivalent
//!   rational filter; [`continuous_delta`] gives the continuous one.
//! - [`ContactEstimator`]: free motion or contact, detected from `F_s` or declared, and the
//!   weight that blends the force terms into `y_hat` without a jump.
//! - [`CompleteObserver`]: all of it, plus the charge-amplifier reset bridge.
//! - [`QuasiStaticObserver`]: the quasi-static observer of Section II (Eq. 4).
//!
//! Construction allocates and validates; every `step` is RT-safe (no allocation, no lock,
//! no system call, bounded work).
//!
//! Choices the spec leaves open, as coded:
//! - Contact detection low-pass: `y = p y + (1 - p) F_s`, `p = exp(-2 pi f Ts)` (the ZOH
//!   lag of the held `F_s`, no extra tick of delay). A state changes on the
//!   `round(debounce_s / Ts)`-th consecutive tick that satisfies its condition; the weight
//!   moves by `1 / round(blend_s / Ts)` on that same tick. A declared contact mode at
//!   construction starts at `c = 1`.
//! - Bridge: ticks with the relay closed, the `round(reset_settle_s / Ts)` ticks after it
//!   opens, and ticks with `|U_o| >= rail_v` (or `U_o` NaN) use the model's charge with
//!   `F_s` held at its value low-passed over `reset_hold_tau_s` (first order, on the ticks
//!   not bridged). The `round(reset_average_s / Ts)` ticks after a bridge still use the
//!   model's charge while `q_off` is averaged: at their end `q_off` is the mean of the model's
//!   charge less the measured one over them, so that `q` continues from the bridged value
//!   without one sample's noise in the baseline (with `reset_average_s = 0`, `q_off` is set
//!   on the first tick after the bridge from that tick alone).
//! - The rational Delta's extra poles are the roots of `G3 Ah(z) - (C/alpha) kh Nh(z)`,
//!   found in `w = z - 1` so that the slow poles keep their distance from 1; sections pair
//!   the real poles closest to / farthest from 1 (see the golden-vector tests: both forms
//!   land within 3e-13 of the 60-digit reference).
//!
//! ```
//! use selfsense_observer::{CompleteObserver, ContactMode, ObserverParams};
//! let mut p = ObserverParams::paper_defaults(50e-6);
//! p.contact.mode = ContactMode::Free;
//! let mut obs = CompleteObserver::new(&p)?;
//! // At rest, the estimates are zero.
//! let e = obs.step(0.0, 0.0, false);
//! assert_eq!(e.y_hat_m, 0.0);
//! assert!(!e.bridging && !e.uo_at_rail);
//! # Ok::<(), selfsense_observer::ObserverError>(())
//! ```
#![forbid(unsafe_code)]

mod calibration;
mod complete;
mod contact;
mod dynamics;
mod error;
mod filters;
mod params;
mod static_observer;

pub use calibration::{
    correction_grid_plays, CalibrationParams, CalibrationState, LearnWhen, SelfCalibration,
    APPLY_RAMP_S, MAX_CORRECTION_BASIS, MAX_CORRECTION_PLAYS, MAX_LAGS, MAX_PARAMS, MOVING_MEAN_S,
    MOVING_V, PROJECTIONS_PER_UPDATE, RESIDUAL_RMS_S,
};
pub use complete::{CompleteObserver, Estimate, FrameIo};
pub use contact::ContactEstimator;
pub use dynamics::{continuous_delta, DynamicsObserver};
pub use error::ObserverError;
pub use params::{
    ChargeAmpInput, ContactMode, ContactParams, DynamicsForm, FastContactParams, FilterSpec,
    ForceCorrection, ObserverParams,
};
pub use static_observer::{QuasiStaticObserver, StaticEstimate, StaticObserver};
