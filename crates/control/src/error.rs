//! The errors of building a controller or an output stage.

use selfsense_dsp::DspError;

/// What can go wrong building a controller or an output stage. Every variant names the
/// parameter at fault; the tick itself never fails (see [`Controller`](crate::Controller)).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// The sample period is not a positive finite number.
    #[error("sample period {0} s is not positive and finite")]
    BadSamplePeriod(f64),
    /// A parameter is NaN, infinite, or outside its allowed range.
    #[error("{name} = {value} is invalid: {why}")]
    BadParameter {
        /// The parameter, as the config spells it.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
    /// Building or discretising a filter of the controller failed.
    #[error("{what}: {source}")]
    Filter {
        /// Which filter (for example "H-infinity K(s), biproper part").
        what: &'static str,
        /// The underlying error.
        source: DspError,
    },
    /// The controller has a pole in the right half plane (or, discretised, outside the unit
    /// circle); only one pole may sit at or near the origin, and it must not be unstable.
    #[error("{what} is unstable: {detail}")]
    Unstable {
        /// Which controller or part.
        what: &'static str,
        /// Where the offending pole is.
        detail: String,
    },
    /// The matrices of a state-space controller do not fit together.
    #[error("state-space controller: {0}")]
    Shape(String),
}

impl ControlError {
    pub(crate) fn filter(what: &'static str) -> impl FnOnce(DspError) -> Self {
        move |source| Self::Filter { what, source }
    }
}

/// Checks that `value` is finite and positive.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, ControlError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ControlError::BadParameter {
            name,
            value,
            why: "must be positive and finite",
        })
    }
}

/// Checks that `value` is finite.
pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64, ControlError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ControlError::BadParameter {
            name,
            value,
            why: "must be finite",
        })
    }
}

/// Checks a sample period.
pub(crate) fn sample_period(ts_s: f64) -> Result<f64, ControlError> {
    if ts_s.is_finite() && ts_s > 0.0 {
        Ok(ts_s)
    } else {
        Err(ControlError::BadSamplePeriod(ts_s))
    }
}
