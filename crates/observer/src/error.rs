//! What can go wrong building an observer.

use selfsense_dsp::DspError;

/// An observer that cannot be built from its parameters; the message names the parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObserverError {
    /// A scalar parameter is out of its range (not finite, wrong sign, zero...).
    #[error("observer parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// The field of `ObserverParams` (dotted for nested fields).
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What it must be.
        reason: &'static str,
    },
    /// A filter could not be discretised or realised.
    #[error("observer filter `{name}`: {source}")]
    Filter {
        /// Which filter (`dynamics`, `charge_amp`, `creep`, `dielectric_absorption`, `delta`).
        name: &'static str,
        /// What the dsp crate reported.
        #[source]
        source: DspError,
    },
    /// A discretised filter has a pole on or outside the unit circle.
    #[error("observer filter `{name}` is unstable after discretisation (largest pole modulus {spectral_radius})")]
    Unstable {
        /// Which filter.
        name: &'static str,
        /// The largest pole modulus.
        spectral_radius: f64,
    },
    /// The hysteresis operator is malformed.
    #[error("observer parameter `hysteresis`: {0}")]
    Hysteresis(#[source] DspError),
    /// The algebraic loop of Fig. 5 has no solution: `G3 + g2_0 = 0`.
    #[error("the dynamics observer's algebraic loop is singular: G3 + G2 feedthrough = {0}")]
    SingularLoop(f64),
}
