//! Discrete-time building blocks of selfsense, in f64.
//! No workspace dependencies. The filters' `step` methods run on the RT thread inside the
//! observer and the controllers; discretisation runs once, at load, off it.
//!
//! - [`ContinuousTf`]: a transfer function in the paper's factored form (gain times
//!   polynomial factors in s), as config files write it.
//! - [`discretise`] converts it once, at load, with zero-order hold, Tustin, or Tustin
//!   prewarped at a frequency, into a [`DiscreteZpk`] (roots map exactly under Tustin; ZOH
//!   goes through the matrix exponential).
//! - [`SosFilter`] runs it as second-order sections in transposed direct form II; its
//!   [`peek`](SosFilter::peek)/[`commit`](SosFilter::commit) pair solves algebraic loops.
//! - [`FirstOrderSection`] with a clamped step for anti-windup, [`CompensatedSum`] for the
//!   long-run leakage integral, [`FirstOrderLowpass`].
//! - [`PlayOperator`] and [`PrandtlIshlinskii`] (Eq. 28-29).
//!
//! Construction may allocate; every `step`-like method is RT-safe: no allocation, no lock,
//! no system call, bounded work.
//!
//! ```
//! use selfsense_dsp::{discretise, ContinuousTf, Discretisation, SosFilter};
//! // A 100 rad/s first-order lag at 1 kHz, zero-order hold.
//! let lag = ContinuousTf::new(100.0, vec![], vec![vec![1.0, 100.0]])?;
//! let mut f = SosFilter::from_zpk(&discretise(&lag, Discretisation::Zoh, 1e-3)?)?;
//! let y: Vec<f64> = (0..5000).map(|_| f.step(1.0)).collect();
//! assert!((y[4999] - 1.0).abs() < 1e-12);
//! # Ok::<(), selfsense_dsp::DspError>(())
//! ```
#![forbid(unsafe_code)]

mod blocks;
mod complex;
mod hysteresis;
mod mat;
mod poly;
mod sos;
mod tf;

pub use blocks::{CompensatedSum, FirstOrderLowpass, FirstOrderSection};
pub use complex::Complex;
pub use hysteresis::{PlayOperator, PrandtlIshlinskii};
pub use poly::{pair_conjugates, quadratic_roots, Poly};
pub use sos::{Biquad, SosFilter};
pub use tf::{discretise, ContinuousTf, DiscreteTf, DiscreteZpk, Discretisation};

/// What can go wrong building a filter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DspError {
    /// A coefficient, gain or root is NaN or infinite.
    #[error("{0} is not a finite number")]
    NotFinite(&'static str),
    /// A polynomial factor has no coefficients.
    #[error("{side} factor {index} is empty")]
    EmptyFactor {
        /// "num" or "den".
        side: &'static str,
        /// Which factor.
        index: usize,
    },
    /// A polynomial factor starts with 0.
    #[error("{side} factor {index} has a zero leading coefficient")]
    ZeroLeadingCoefficient {
        /// "num" or "den".
        side: &'static str,
        /// Which factor.
        index: usize,
    },
    /// More zeros than poles.
    #[error("improper transfer function: numerator degree {num_degree} > denominator degree {den_degree}")]
    Improper {
        /// Degree of the numerator.
        num_degree: usize,
        /// Degree of the denominator.
        den_degree: usize,
    },
    /// A discrete filter with more zeros than poles cannot run causally.
    #[error("non-causal discrete filter: {zeros} zeros, {poles} poles")]
    NonCausal {
        /// Number of zeros.
        zeros: usize,
        /// Number of poles.
        poles: usize,
    },
    /// The sample period is not a positive finite number.
    #[error("sample period {0} s is not positive and finite")]
    BadSamplePeriod(f64),
    /// The prewarp frequency is not in (0, Nyquist).
    #[error("prewarp frequency {0} rad/s must be positive and below the Nyquist frequency")]
    BadPrewarp(f64),
    /// "tustin-prewarp" without a frequency.
    #[error("discretisation \"tustin-prewarp\" needs prewarp_rad_s")]
    MissingPrewarp,
    /// A prewarp frequency given with another method.
    #[error("prewarp_rad_s is only meaningful with \"tustin-prewarp\", not \"{0}\"")]
    UnexpectedPrewarp(String),
    /// An unknown discretisation name.
    #[error("unknown discretisation \"{0}\": use \"zoh\", \"tustin\" or \"tustin-prewarp\"")]
    UnknownMethod(String),
    /// A continuous root sits exactly at the bilinear map's singularity.
    #[error("a root at s = {0} cannot be mapped by the bilinear transform")]
    RootAtBilinearPole(f64),
    /// The resolvent was singular during ZOH interpolation.
    #[error("singular matrix during zero-order-hold discretisation")]
    SingularResolvent,
    /// The root finder did not converge.
    #[error("roots of a degree-{degree} polynomial did not converge")]
    RootsDidNotConverge {
        /// The degree.
        degree: usize,
    },
    /// Thresholds and weights of a hysteresis operator differ in number.
    #[error("hysteresis has {thresholds} thresholds but {weights} weights")]
    HysteresisShape {
        /// Number of thresholds.
        thresholds: usize,
        /// Number of weights.
        weights: usize,
    },
    /// A hysteresis operator with no play.
    #[error("hysteresis needs at least one play")]
    HysteresisEmpty,
    /// A negative or non-finite threshold.
    #[error("hysteresis threshold {index} = {value} must be finite and >= 0")]
    BadThreshold {
        /// Which threshold.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// Thresholds must increase strictly.
    #[error("hysteresis thresholds must increase strictly (index {index})")]
    ThresholdsNotIncreasing {
        /// The first offending index.
        index: usize,
    },
}
