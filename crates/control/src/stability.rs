//! The nominal closed loop of a controller with a linear plant, in discrete time, and its
//! poles: the load-time check that a controller cannot drive the actuator away.
//!
//! The loop is the one the engine runs (`docs/observer-spec.md`, the timing of this crate's
//! docs): at tick k the DAQ samples y_k, the controller computes from `e_k = r_k - y_k` the
//! voltage written at tick k+1, and the DAC holds it (zero-order hold) over the next period.
//! With `P(z)` the zero-order-hold equivalent of the plant and `K(z)` the controller as built
//! (its own discretisation, the split integrator included), the loop gain is
//! `L(z) = z^-1 K(z) P(z)`, and the closed loop's poles are the roots of
//! `den_K den_P + z^-1 num_K num_P` (negative feedback). The estimate is taken as exact
//! (`y_hat = y`): this is the nominal loop, not a robustness margin.

use selfsense_dsp::{discretise, Complex, ContinuousTf, Discretisation, Poly};

use crate::error::ControlError;
use crate::ControllerSpec;

/// A polynomial in z^-1, coefficients of increasing powers: `c[0] + c[1] z^-1 + ...`.
pub(crate) type Delay = Vec<f64>;

pub(crate) fn mul(a: &[f64], b: &[f64]) -> Delay {
    Poly(a.to_vec()).mul(&Poly(b.to_vec())).0
}

/// `a + b` for polynomials in z^-1 (aligned at z^0, unlike [`Poly::add`]).
pub(crate) fn add(a: &[f64], b: &[f64]) -> Delay {
    let mut out = vec![0.0; a.len().max(b.len())];
    for (i, v) in a.iter().enumerate() {
        out[i] += v;
    }
    for (i, v) in b.iter().enumerate() {
        out[i] += v;
    }
    out
}

/// `(b0 + b1 z^-1) / (1 - (1 - leak) z^-1)` of a first-order section.
pub(crate) fn first_order(s: &selfsense_dsp::FirstOrderSection) -> (Delay, Delay) {
    (vec![s.b[0], s.b[1]], vec![1.0, s.leak - 1.0])
}

/// The characteristic polynomial `det(zI - A)` of an n x n row-major matrix, coefficients
/// highest power first (= increasing powers of z^-1 of `det(I - A z^-1)`), by
/// Faddeev-LeVerrier (n is a controller's order: a handful).
pub(crate) fn charpoly(a: &[f64], n: usize) -> Delay {
    let matmul = |x: &[f64], y: &[f64]| {
        let mut out = vec![0.0; n * n];
        for i in 0..n {
            for k in 0..n {
                let xik = x[i * n + k];
                for j in 0..n {
                    out[i * n + j] += xik * y[k * n + j];
                }
            }
        }
        out
    };
    let mut c = vec![1.0];
    // M_0 = 0, c_0 = 1; M_k = A M_{k-1} + c_{k-1} I; c_k = -tr(A M_k) / k.
    let mut m = vec![0.0; n * n];
    for k in 1..=n {
        let mut next = matmul(a, &m);
        for i in 0..n {
            next[i * n + i] += c[k - 1];
        }
        m = next;
        let am = matmul(a, &m);
        let tr: f64 = (0..n).map(|i| am[i * n + i]).sum();
        c.push(-tr / k as f64);
    }
    c
}

/// The controller `spec` realises at `ts_s`, as `(num, den)` in powers of z^-1: the linear
/// part of what [`crate::build_controller`] builds (no clamp active), each kind's
/// [`Controller::transfer_function`](crate::Controller::transfer_function). RT-safe: no.
pub fn controller_tf(spec: &ControllerSpec, ts_s: f64) -> Result<(Delay, Delay), ControlError> {
    Ok(crate::build_controller(spec, ts_s)?.transfer_function())
}

/// A closed-loop pole: where it is and what it means in continuous time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosedLoopPole {
    /// The pole, z.
    pub z: Complex,
    /// The sample period, s (to express it in continuous time).
    pub ts_s: f64,
}

impl ClosedLoopPole {
    /// `|z|`: below 1 for a stable pole.
    pub fn modulus(&self) -> f64 {
        self.z.abs()
    }

    /// The equivalent continuous frequency `|ln z| / Ts / 2 pi`, Hz.
    pub fn frequency_hz(&self) -> f64 {
        let ln = Complex::new(self.modulus().ln(), self.z.im.atan2(self.z.re));
        ln.abs() / self.ts_s / (2.0 * core::f64::consts::PI)
    }
}

impl std::fmt::Display for ClosedLoopPole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "z = {:.6}{:+.6}j (|z| = {:.6}, {:.1} Hz)",
            self.z.re,
            self.z.im,
            self.modulus(),
            self.frequency_hz()
        )
    }
}

/// The poles of the nominal closed loop of `spec` with `plant_m_per_v` (U to y, m/V) at
/// `ts_s`: the plant by zero-order hold, the controller as built, one tick of delay between
/// them (see the module docs). RT-safe: no.
pub fn closed_loop_poles(
    spec: &ControllerSpec,
    plant_m_per_v: &ContinuousTf,
    ts_s: f64,
) -> Result<Vec<ClosedLoopPole>, ControlError> {
    let (nk, dk) = controller_tf(spec, ts_s)?;
    let p = discretise(plant_m_per_v, Discretisation::Zoh, ts_s)
        .map_err(ControlError::filter("plant P(s), zero-order hold"))?
        .to_tf();
    let delayed = mul(&[0.0, 1.0], &mul(&nk, &p.b));
    let ch = add(&mul(&dk, &p.a), &delayed);
    let roots = Poly(ch).roots().map_err(ControlError::filter(
        "closed-loop characteristic polynomial",
    ))?;
    Ok(roots
        .into_iter()
        .map(|z| ClosedLoopPole { z, ts_s })
        .collect())
}

/// The closed-loop poles on or outside the unit circle (none: the nominal loop is stable).
pub fn unstable_closed_loop_poles(
    spec: &ControllerSpec,
    plant_m_per_v: &ContinuousTf,
    ts_s: f64,
) -> Result<Vec<ClosedLoopPole>, ControlError> {
    Ok(closed_loop_poles(spec, plant_m_per_v, ts_s)?
        .into_iter()
        .filter(|p| p.modulus() >= 1.0 || p.modulus().is_nan())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 50e-6;

    /// G = d_p D(s), m/V (config/paper-actuator.toml).
    fn plant() -> ContinuousTf {
        ContinuousTf::new(
            0.690e-6 * 5.752e-3,
            vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
            vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
        )
        .unwrap()
    }

    fn with_gain(g: f64) -> ControllerSpec {
        let ControllerSpec::Hinf {
            mut tf_v_per_m,
            method,
        } = ControllerSpec::paper_defaults()
        else {
            unreachable!()
        };
        tf_v_per_m.gain = g;
        ControllerSpec::Hinf { tf_v_per_m, method }
    }

    #[test]
    fn the_papers_k_closes_a_stable_loop_and_its_negative_does_not() {
        let poles = closed_loop_poles(&ControllerSpec::paper_defaults(), &plant(), TS).unwrap();
        let worst = poles.iter().map(|p| p.modulus()).fold(0.0, f64::max);
        assert!(worst < 0.9999, "{worst}");
        let bad = unstable_closed_loop_poles(&with_gain(-163e6), &plant(), TS).unwrap();
        assert!(!bad.is_empty());
        assert!(bad.iter().all(|p| p.modulus() >= 1.0));
    }

    #[test]
    fn pid_and_state_space_gains_are_checked_by_sign() {
        let pid = |kp: f64, ki: f64| ControllerSpec::Pid {
            kp_v_per_m: kp,
            ki_v_per_m_s: ki,
            kd_v_s_per_m: 0.0,
            derivative_filter_hz: 1000.0,
        };
        // A slow integral controller is stable; the same with the wrong sign is not.
        assert!(unstable_closed_loop_poles(&pid(0.0, 1e8), &plant(), TS)
            .unwrap()
            .is_empty());
        assert!(!unstable_closed_loop_poles(&pid(0.0, -1e8), &plant(), TS)
            .unwrap()
            .is_empty());
        // A state-space integrator x' = e, u = ki x.
        let ss = |ki: f64| ControllerSpec::StateSpace {
            a: vec![vec![0.0]],
            b: vec![1.0],
            c: vec![ki],
            d: 0.0,
            method: Discretisation::Tustin,
        };
        assert!(unstable_closed_loop_poles(&ss(1e8), &plant(), TS)
            .unwrap()
            .is_empty());
        assert!(!unstable_closed_loop_poles(&ss(-1e8), &plant(), TS)
            .unwrap()
            .is_empty());
    }
}
