//! A parallel PID controller with a filtered derivative and a clamped, tracking integrator.

use selfsense_dsp::FirstOrderSection;

use crate::error::{finite, positive, sample_period, ControlError};
use crate::integrator::TrackingIntegrator;
use crate::stability::{add, first_order, mul};
use crate::{Controller, VoltageLimits};

/// The gains of a [`PidController`], SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidParams {
    /// Proportional gain, V/m.
    pub kp_v_per_m: f64,
    /// Integral gain, V/(m s).
    pub ki_v_per_m_s: f64,
    /// Derivative gain, V s/m.
    pub kd_v_s_per_m: f64,
    /// Corner of the derivative's first-order filter, Hz (only checked when `kd != 0`).
    pub derivative_filter_hz: f64,
}

/// `u = kp e + ki/s e + kd wf s/(s + wf) e`, `wf = 2 pi derivative_filter_hz`.
///
/// - The integral is Tustin (`ki Ts/2 (1 + z^-1)/(1 - z^-1)`), clamped to the voltage
///   range, and re-based when the output stage limited the last output so that the total
///   equals what was applied (no windup against the clamp or the slew limit).
/// - The filtered derivative is the zero-order-hold equivalent,
///   `kd wf (1 - z^-1)/(1 - e^(-wf Ts) z^-1)`: stable for every corner, and its step
///   response is the continuous one, `kd wf e^(-wf t)`, at the samples.
/// - The total is returned unclamped: the output stage clamps (the integral's state is
///   re-based when it does).
///
/// Bumpless start: the derivative at rest, the integral preset to the current voltage.
#[derive(Debug, Clone)]
pub struct PidController {
    kp: f64,
    integral: TrackingIntegrator,
    derivative: FirstOrderSection,
    /// P + D of the last tick.
    pd_prev: f64,
    /// The last output.
    last_out: f64,
}

impl PidController {
    /// A PID at sample period `ts_s`. Fails on a non-finite gain, or a derivative gain with
    /// a corner that is not positive and finite. RT-safe: no.
    pub fn new(p: &PidParams, ts_s: f64) -> Result<Self, ControlError> {
        let ts_s = sample_period(ts_s)?;
        let kp = finite("kp_v_per_m", p.kp_v_per_m)?;
        let ki = finite("ki_v_per_m_s", p.ki_v_per_m_s)?;
        let kd = finite("kd_v_s_per_m", p.kd_v_s_per_m)?;
        let derivative = if kd == 0.0 {
            FirstOrderSection::with_leak([0.0, 0.0], 1.0)
        } else {
            let hz = positive("derivative_filter_hz", p.derivative_filter_hz)?;
            let wf = 2.0 * core::f64::consts::PI * hz;
            let g = kd * wf;
            if !g.is_finite() {
                return Err(ControlError::BadParameter {
                    name: "kd_v_s_per_m",
                    value: kd,
                    why: "kd times the filter corner overflows",
                });
            }
            FirstOrderSection::with_leak([g, -g], -(-wf * ts_s).exp_m1())
        };
        Ok(Self {
            kp,
            integral: TrackingIntegrator::new(FirstOrderSection::tustin_lag(ki, 0.0, 2.0 / ts_s)),
            derivative,
            pd_prev: 0.0,
            last_out: 0.0,
        })
    }
}

impl PidController {
    /// The integral's and the derivative's sections, their linear parts (the load-time
    /// closed-loop check reads them).
    pub(crate) fn sections(&self) -> (FirstOrderSection, FirstOrderSection) {
        (*self.integral.section(), self.derivative)
    }
}

impl Controller for PidController {
    #[inline]
    fn step(&mut self, error_m: f64, applied_v: f64, limits: &VoltageLimits) -> f64 {
        if !error_m.is_finite() {
            return f64::NAN;
        }
        let (lo, hi) = limits.ordered();
        // What the integral's last output must have been for the total to equal what the
        // stage applied; NaN (no re-base) when the stage let the last output through.
        let i_applied = if applied_v.is_finite() && applied_v != self.last_out {
            applied_v - self.pd_prev
        } else {
            f64::NAN
        };
        let pd = self.kp * error_m + self.derivative.step(error_m);
        let i = self.integral.step(error_m, i_applied, lo, hi);
        let u = pd + i;
        if !u.is_finite() || !self.integral.is_finite() || !self.derivative.peek().is_finite() {
            return crate::rebase_after_overflow(self, applied_v);
        }
        self.pd_prev = pd;
        self.last_out = u;
        u
    }

    fn bumpless_start(&mut self, u_now_v: f64) {
        self.derivative.reset();
        self.integral.preset(u_now_v);
        self.pd_prev = 0.0;
        self.last_out = u_now_v;
    }

    fn transfer_function(&self) -> (Vec<f64>, Vec<f64>) {
        let (i, d) = self.sections();
        let (ni, di) = first_order(&i);
        let (nd, dd) = first_order(&d);
        // kp + ni/di + nd/dd over di dd.
        let num = add(
            &add(&mul(&[self.kp], &mul(&di, &dd)), &mul(&ni, &dd)),
            &mul(&nd, &di),
        );
        (num, mul(&di, &dd))
    }

    fn name(&self) -> &'static str {
        "pid"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 50e-6;

    #[test]
    fn step_response_is_p_plus_tustin_i_plus_sampled_continuous_d() {
        let p = PidParams {
            kp_v_per_m: 2e6,
            ki_v_per_m_s: 3e8,
            kd_v_s_per_m: 50.0,
            derivative_filter_hz: 800.0,
        };
        let mut c = PidController::new(&p, TS).unwrap();
        let l = VoltageLimits::symmetric(1e6);
        let e = 1e-6;
        let wf = 2.0 * core::f64::consts::PI * 800.0;
        let mut applied = 0.0;
        for k in 0..400 {
            let u = c.step(e, applied, &l);
            applied = u;
            let t = k as f64 * TS;
            // P; the Tustin integral of a step, ki e Ts (k + 1/2); the continuous step
            // response of kd wf s/(s + wf) sampled, kd wf e^(-wf t).
            let exact = 2e6 * e + 3e8 * e * TS * (k as f64 + 0.5) + 50.0 * wf * e * (-wf * t).exp();
            assert!(
                (u - exact).abs() < 1e-10 * exact.abs(),
                "k={k}: {u} vs {exact}"
            );
        }
    }

    #[test]
    fn bumpless_and_clamped() {
        let p = PidParams {
            kp_v_per_m: 1e5,
            ki_v_per_m_s: 1e7,
            kd_v_s_per_m: 0.0,
            derivative_filter_hz: 0.0,
        };
        let mut c = PidController::new(&p, TS).unwrap();
        let mut stage = crate::testing::at_40_v(&mut c, TS, 100);
        let l = stage.limits();
        // 1 mm of error for 50 ms: P = 100 V, the integral would reach 40 + 5000 V; the
        // stage slews at 10 V per tick and clamps at 150 V.
        let applied = crate::testing::drive(&mut c, &mut stage, 1e-3, 1000);
        assert_eq!(applied, 150.0);
        assert!(stage.events().clamped && stage.events().slew_limited);
        // The integral was re-based to 150 - 100 = 50 V. Error reversed to -10 um: P = -1 V,
        // the integral 50 + 0.25 (last half tick of +1 mm) - 0.0025: the output leaves the
        // clamp at once, at 49.2475 V (a wound-up integral would hold it at 150 V).
        let u = c.step(-1e-5, applied, &l);
        assert!((u - 49.2475).abs() < 1e-9, "{u}");
        assert!(matches!(
            PidController::new(
                &PidParams {
                    kd_v_s_per_m: 1.0,
                    ..p
                },
                TS
            ),
            Err(ControlError::BadParameter {
                name: "derivative_filter_hz",
                ..
            })
        ));
    }
}
