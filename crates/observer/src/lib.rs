//! The complete self-sensing observer of selfsense (MODEL.md section 3; the per-tick
//! algorithm is docs/observer-spec.md, steps 1-11).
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

mod complete;
mod contact;
mod dynamics;
mod error;
mod filters;
mod params;
mod static_observer;

pub use complete::{CompleteObserver, Estimate};
pub use contact::ContactEstimator;
pub use dynamics::{continuous_delta, DynamicsObserver};
pub use error::ObserverError;
pub use params::{
    ContactMode, ContactParams, DynamicsForm, FilterSpec, ForceCorrection, ObserverParams,
};
pub use static_observer::{QuasiStaticObserver, StaticEstimate, StaticObserver};
