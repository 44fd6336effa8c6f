//! Building the discrete filters of the observer, with the checks `new` promises.

use selfsense_dsp::{discretise, ContinuousTf, DiscreteZpk, Discretisation, DspError, SosFilter};

use crate::{FilterSpec, ObserverError};

/// A finite number, or an error naming the parameter.
pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64, ObserverError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ObserverError::InvalidParameter {
            name,
            value,
            reason: "must be a finite number",
        })
    }
}

/// A finite, strictly positive number.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, ObserverError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ObserverError::InvalidParameter {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

/// A finite, non-negative number.
pub(crate) fn non_negative(name: &'static str, value: f64) -> Result<f64, ObserverError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(ObserverError::InvalidParameter {
            name,
            value,
            reason: "must be finite and >= 0",
        })
    }
}

/// A finite, non-zero number.
pub(crate) fn non_zero(name: &'static str, value: f64) -> Result<f64, ObserverError> {
    if value.is_finite() && value != 0.0 {
        Ok(value)
    } else {
        Err(ObserverError::InvalidParameter {
            name,
            value,
            reason: "must be finite and non-zero",
        })
    }
}

/// Checks that every pole of `zpk` is strictly inside the unit circle.
pub(crate) fn check_stable(name: &'static str, zpk: &DiscreteZpk) -> Result<(), ObserverError> {
    let rho = zpk.spectral_radius();
    if zpk.is_stable() && rho.is_finite() {
        Ok(())
    } else {
        Err(ObserverError::Unstable {
            name,
            spectral_radius: rho,
        })
    }
}

/// Discretises `spec` at `ts_s`, checks stability, and realises it as sections.
pub(crate) fn build(
    name: &'static str,
    spec: &FilterSpec,
    ts_s: f64,
) -> Result<(DiscreteZpk, SosFilter), ObserverError> {
    build_tf(name, &spec.tf, spec.method, ts_s)
}

/// As [`build`], from a transfer function and a method.
pub(crate) fn build_tf(
    name: &'static str,
    tf: &ContinuousTf,
    method: Discretisation,
    ts_s: f64,
) -> Result<(DiscreteZpk, SosFilter), ObserverError> {
    let err = |source| ObserverError::Filter { name, source };
    let zpk = discretise(tf, method, ts_s).map_err(err)?;
    check_stable(name, &zpk)?;
    let sos = sections(&zpk).map_err(err)?;
    Ok((zpk, sos))
}

/// Second-order sections of `zpk`, paired for precision near z = 1 (the slow poles of a
/// 20 kHz filter sit at 1 - 6.7e-4): `SosFilter::from_zpk`, whose pairing keeps two poles
/// near 1 out of one section and near-cancelling roots together.
pub(crate) fn sections(zpk: &DiscreteZpk) -> Result<SosFilter, DspError> {
    SosFilter::from_zpk(zpk)
}

#[cfg(test)]
mod tests {
    use super::*;
    use selfsense_dsp::Complex;

    #[test]
    fn sections_of_the_paper_dynamics_reproduce_the_zpk() {
        // D(s) of Eq. 31: a real zero, a right-half-plane complex pair, a real pole and
        // the resonance (a greedy pairing once stranded the zero pair here).
        let d = ContinuousTf::new(
            5.752e-3,
            vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
            vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
        )
        .unwrap();
        let m = Discretisation::TustinPrewarp {
            prewarp_rad_s: 3688.0,
        };
        let zpk = discretise(&d, m, 50e-6).unwrap();
        let f = sections(&zpk).unwrap();
        assert_eq!(f.sections().len(), 2);
        for w in [1.0, 100.0, 3688.0, 2e4, 6e4] {
            let z = Complex::unit(w * 50e-6);
            let (a, b) = (f.eval(z), zpk.eval(z));
            assert!((a - b).abs() < 1e-12 * b.abs(), "w={w}: {a:?} vs {b:?}");
        }
    }

    #[test]
    fn sections_reject_more_zeros_than_poles() {
        let zpk = DiscreteZpk {
            gain: 1.0,
            zeros: vec![Complex::real(0.5), Complex::real(0.2)],
            poles: vec![Complex::real(0.1)],
        };
        assert!(sections(&zpk).is_err());
    }
}
