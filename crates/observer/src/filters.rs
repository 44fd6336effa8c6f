//! Building the discrete filters of the observer, with the checks `new` promises.

use selfsense_dsp::{
    discretise, Biquad, Complex, ContinuousTf, DiscreteZpk, Discretisation, DspError, SosFilter,
};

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
/// 20 kHz filter sit at 1 - 6.7e-4):
/// - complex poles in their conjugate pairs; real poles sorted by their distance from 1 and
///   paired closest with farthest, so that no section holds two poles near 1 (its
///   `1 + a1 + a2 = (1 - p1)(1 - p2)` would lose digits);
/// - each complex zero pair goes to the free two-pole group with the nearest pole, then
///   each real zero (those nearest 1 first) to the group with room and the nearest pole, so
///   that near-cancelling poles and zeros share a section.
///
/// `SosFilter::from_zpk` pairs greedily and can strand a complex zero pair (it fails on the
/// paper's D(s): `NonCausal { zeros: 3, poles: 3 }`), hence this pairing, which always
/// succeeds when there are no more zeros than poles.
pub(crate) fn sections(zpk: &DiscreteZpk) -> Result<SosFilter, DspError> {
    let non_causal = || DspError::NonCausal {
        zeros: zpk.zeros.len(),
        poles: zpk.poles.len(),
    };
    if zpk.zeros.len() > zpk.poles.len() {
        return Err(non_causal());
    }
    if !zpk.gain.is_finite() || zpk.poles.iter().chain(&zpk.zeros).any(|r| !r.is_finite()) {
        return Err(DspError::NotFinite("discrete pole, zero or gain"));
    }
    let from_one = |r: &Complex| (*r - Complex::real(1.0)).abs();
    let (pole_pairs, mut pole_reals) = split(&zpk.poles);
    pole_reals.sort_by(|a, b| from_one(a).total_cmp(&from_one(b)));
    let mut groups: Vec<Vec<Complex>> = pole_pairs.iter().map(|p| vec![p[0], p[1]]).collect();
    let n = pole_reals.len();
    for i in 0..n / 2 {
        groups.push(vec![pole_reals[i], pole_reals[n - 1 - i]]);
    }
    if n % 2 == 1 {
        groups.push(vec![pole_reals[n / 2]]);
    }
    let max_abs = |g: &[Complex]| g.iter().map(|c| c.abs()).fold(0.0, f64::max);
    groups.sort_by(|a, b| max_abs(b).total_cmp(&max_abs(a)));
    let nearest = |g: &[Complex], z: Complex| {
        g.iter()
            .map(|p| (*p - z).abs())
            .fold(f64::INFINITY, f64::min)
    };
    let mut zeros: Vec<Vec<Complex>> = vec![Vec::new(); groups.len()];
    let (zero_pairs, mut zero_reals) = split(&zpk.zeros);
    for zp in &zero_pairs {
        let best = (0..groups.len())
            .filter(|&i| groups[i].len() == 2 && zeros[i].is_empty())
            .min_by(|&i, &j| nearest(&groups[i], zp[0]).total_cmp(&nearest(&groups[j], zp[0])));
        zeros[best.ok_or_else(non_causal)?].extend_from_slice(zp);
    }
    zero_reals.sort_by(|a, b| from_one(a).total_cmp(&from_one(b)));
    for zr in &zero_reals {
        let best = (0..groups.len())
            .filter(|&i| zeros[i].len() < groups[i].len())
            .min_by(|&i, &j| nearest(&groups[i], *zr).total_cmp(&nearest(&groups[j], *zr)));
        zeros[best.ok_or_else(non_causal)?].push(*zr);
    }
    let biquads = groups
        .iter()
        .zip(&zeros)
        .map(|(p, z)| section(p, z))
        .collect();
    Ok(SosFilter::from_sections(zpk.gain, biquads))
}

/// Conjugate pairs (adjacent, as `pair_conjugates` leaves them) and real roots.
fn split(roots: &[Complex]) -> (Vec<[Complex; 2]>, Vec<Complex>) {
    let mut pairs = Vec::new();
    let mut reals = Vec::new();
    let mut i = 0;
    while i < roots.len() {
        if roots[i].im != 0.0 && i + 1 < roots.len() {
            pairs.push([roots[i], roots[i + 1]]);
            i += 2;
        } else {
            reals.push(Complex::real(roots[i].re));
            i += 1;
        }
    }
    (pairs, reals)
}

/// One section from up to two poles and no more zeros; with fewer zeros than poles the
/// numerator is delayed.
fn section(poles: &[Complex], zeros: &[Complex]) -> Biquad {
    let quad = |r: &[Complex]| -> [f64; 3] {
        match r.len() {
            0 => [1.0, 0.0, 0.0],
            1 => [1.0, -r[0].re, 0.0],
            _ => [1.0, -(r[0] + r[1]).re, (r[0] * r[1]).re],
        }
    };
    let a = quad(poles);
    let q = quad(zeros);
    let shift = poles.len() - zeros.len();
    let mut b = [0.0; 3];
    b[shift..].copy_from_slice(&q[..3 - shift]);
    Biquad::new(b, [a[1], a[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_of_the_paper_dynamics_reproduce_the_zpk() {
        // D(s) of Eq. 31: a real zero, a right-half-plane complex pair, a real pole and
        // the resonance; the greedy pairing of the dsp crate strands the zero pair here.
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
