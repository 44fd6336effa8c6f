//! A SISO state-space controller from a continuous (a, b, c, d).

use selfsense_dsp::Discretisation;

use crate::error::{finite, sample_period, ControlError};
use nalgebra::{DMatrix, DVector};

type Mat = DMatrix<f64>;
use crate::stability::{add, charpoly};
use crate::{Controller, VoltageLimits};

/// `x' = A x + B e`, `u = C x + D e` (error in m, output in V), discretised once at
/// construction:
///
/// - ZOH: `[[Ad, Bd], [0, 1]] = exp([[A, B], [0, 0]] Ts)`, `Cd = C`, `Dd = D`;
/// - Tustin (prewarped or not, `s = c (z - 1)/(z + 1)`): `Ad = (I - A/c)^-1 (I + A/c)`,
///   `Bd = (I - A/c)^-1 B (2/c)`, `Cd = C (I - A/c)^-1`, `Dd = D + C Bd / 2` (the
///   generalised bilinear transform with alpha = 1/2, as scipy's `cont2discrete`).
///
/// The tick runs `u = Cd x + Dd e + offset`, `x <- Ad x + Bd e` on fixed storage.
///
/// Anti-windup and bumpless start both go through the output offset (the velocity form):
/// when the output stage limited the last output, the offset absorbs the difference, so the
/// next output moves from what was really applied. A controller with integral action then
/// leaves a saturation at once; one without keeps the offset as a static shift (it has a
/// static error anyway). Bumpless start: state 0, offset = the current voltage. The
/// continuous system may have poles on the imaginary axis (an integrator); construction
/// refuses a discretised `Ad` whose powers grow beyond 1e9 over 2^20 ticks.
#[derive(Debug, Clone)]
pub struct StateSpaceController {
    n: usize,
    ad: Vec<f64>,
    bd: Vec<f64>,
    cd: Vec<f64>,
    dd: f64,
    x: Vec<f64>,
    scratch: Vec<f64>,
    offset_v: f64,
    /// The last output.
    last_out: f64,
}

impl StateSpaceController {
    /// Discretises `(a, b, c, d)` with `method` at `ts_s`. Fails when the shapes do not fit,
    /// a number is not finite, the bilinear map is singular (an eigenvalue of A at `c`), or
    /// the discrete system grows. RT-safe: no.
    pub fn new(
        a: &[Vec<f64>],
        b: &[f64],
        c: &[f64],
        d: f64,
        method: Discretisation,
        ts_s: f64,
    ) -> Result<Self, ControlError> {
        let ts_s = sample_period(ts_s)?;
        let n = a.len();
        if n == 0 {
            return Err(ControlError::Shape(
                "a has no rows (use a PID for a pure gain)".into(),
            ));
        }
        if let Some((i, row)) = a.iter().enumerate().find(|(_, r)| r.len() != n) {
            return Err(ControlError::Shape(format!(
                "a is {n} x {n} but row {i} has {} entries",
                row.len()
            )));
        }
        if b.len() != n || c.len() != n {
            return Err(ControlError::Shape(format!(
                "a is {n} x {n} but b has {} entries and c {}",
                b.len(),
                c.len()
            )));
        }
        for v in a.iter().flatten() {
            finite("a", *v)?;
        }
        for v in b {
            finite("b", *v)?;
        }
        for v in c {
            finite("c", *v)?;
        }
        let d = finite("d", d)?;
        let am = Mat::from_fn(n, n, |i, j| a[i][j]);
        let (ad, bd, cd, dd) = match method {
            Discretisation::Zoh => {
                let mut m = Mat::zeros(n + 1, n + 1);
                for (i, bi) in b.iter().enumerate() {
                    for j in 0..n {
                        m[(i, j)] = am[(i, j)] * ts_s;
                    }
                    m[(i, n)] = bi * ts_s;
                }
                let e = m.exp();
                let ad = e.view((0, 0), (n, n)).into_owned();
                let bd: Vec<f64> = (0..n).map(|i| e[(i, n)]).collect();
                (ad, bd, c.to_vec(), d)
            }
            Discretisation::Tustin | Discretisation::TustinPrewarp { .. } => {
                let k = match method {
                    Discretisation::TustinPrewarp { prewarp_rad_s: w } => {
                        let half = w * ts_s / 2.0;
                        if !(w.is_finite() && w > 0.0 && half < core::f64::consts::FRAC_PI_2) {
                            return Err(ControlError::BadParameter {
                                name: "prewarp_rad_s",
                                value: w,
                                why: "must be positive and below the Nyquist frequency",
                            });
                        }
                        w / half.tan()
                    }
                    _ => 2.0 / ts_s,
                };
                let i = Mat::identity(n, n);
                let ima = &i - &am / k;
                let ipa = &i + &am / k;
                let singular = || ControlError::Unstable {
                    what: "state-space controller",
                    detail: format!("an eigenvalue of a sits at the bilinear pole s = {k}"),
                };
                let lu = ima.clone().lu();
                let ad = lu.solve(&ipa).ok_or_else(singular)?;
                let bs = DVector::from_iterator(n, b.iter().map(|v| v * 2.0 / k));
                let bd: Vec<f64> = lu
                    .solve(&bs)
                    .ok_or_else(singular)?
                    .iter()
                    .copied()
                    .collect();
                let cd: Vec<f64> = ima
                    .transpose()
                    .lu()
                    .solve(&DVector::from_column_slice(c))
                    .ok_or_else(singular)?
                    .iter()
                    .copied()
                    .collect();
                let dd = d + 0.5 * c.iter().zip(&bd).map(|(x, y)| x * y).sum::<f64>();
                (ad, bd, cd, dd)
            }
        };
        if !(ad.iter().chain(&bd).chain(&cd).all(|v| v.is_finite()) && dd.is_finite()) {
            return Err(ControlError::Unstable {
                what: "state-space controller",
                detail: "discretisation overflowed".into(),
            });
        }
        // Powers of Ad: 2^20 ticks (52 s at 20 kHz).
        let mut p = ad.clone();
        for _ in 0..20 {
            p = &p * &p;
            let g = p.column_iter().map(|c| c.lp_norm(1)).fold(0.0, f64::max);
            if !(g.is_finite() && g < 1e9) {
                return Err(ControlError::Unstable {
                    what: "discretised state-space controller",
                    detail: format!("||Ad^k|| grows beyond 1e9 (reached {g:e})"),
                });
            }
        }
        Ok(Self {
            n,
            // Row-major, as the tick reads it.
            ad: ad.transpose().iter().copied().collect(),
            bd,
            cd,
            dd,
            x: vec![0.0; n],
            scratch: vec![0.0; n],
            offset_v: 0.0,
            last_out: 0.0,
        })
    }

    /// The discrete matrices `(Ad row-major, Bd, Cd, Dd)`.
    pub fn discrete(&self) -> (&[f64], &[f64], &[f64], f64) {
        (&self.ad, &self.bd, &self.cd, self.dd)
    }
}

impl Controller for StateSpaceController {
    #[inline]
    fn step(&mut self, error_m: f64, applied_v: f64, _limits: &VoltageLimits) -> f64 {
        if !error_m.is_finite() {
            return f64::NAN;
        }
        if applied_v.is_finite() && applied_v != self.last_out {
            self.offset_v += applied_v - self.last_out;
        }
        let n = self.n;
        let mut y = self.dd * error_m + self.offset_v;
        for (ci, xi) in self.cd.iter().zip(&self.x) {
            y += ci * xi;
        }
        for (i, s) in self.scratch.iter_mut().enumerate() {
            let row = &self.ad[i * n..(i + 1) * n];
            *s = row.iter().zip(&self.x).map(|(a, x)| a * x).sum::<f64>() + self.bd[i] * error_m;
        }
        core::mem::swap(&mut self.x, &mut self.scratch);
        if !y.is_finite() || !self.x.iter().all(|v| v.is_finite()) || !self.offset_v.is_finite() {
            return crate::rebase_after_overflow(self, applied_v);
        }
        self.last_out = y;
        y
    }

    fn bumpless_start(&mut self, u_now_v: f64) {
        self.x.iter_mut().for_each(|v| *v = 0.0);
        self.offset_v = u_now_v;
        self.last_out = u_now_v;
    }

    fn transfer_function(&self) -> (Vec<f64>, Vec<f64>) {
        let (ad, bd, cd, dd) = self.discrete();
        let n = bd.len();
        // C (zI - A)^-1 B = det(zI - A + B C) / det(zI - A) - 1.
        let mut abc = ad.to_vec();
        for i in 0..n {
            for j in 0..n {
                abc[i * n + j] -= bd[i] * cd[j];
            }
        }
        let den = charpoly(ad, n);
        let num = add(
            &add(
                &charpoly(&abc, n),
                &den.iter().map(|v| -v).collect::<Vec<_>>(),
            ),
            &den.iter().map(|v| v * dd).collect::<Vec<_>>(),
        );
        (num, den)
    }

    fn name(&self) -> &'static str {
        "state-space"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use selfsense_dsp::{discretise, ContinuousTf, SosFilter};

    const TS: f64 = 50e-6;

    /// The same system as a transfer function through the dsp crate (an independent
    /// discretisation: root mapping for Tustin, interpolation for ZOH).
    fn compare(a: &[Vec<f64>], b: &[f64], c: &[f64], d: f64, tf: &ContinuousTf, m: Discretisation) {
        let mut ss = StateSpaceController::new(a, b, c, d, m, TS).unwrap();
        let mut f = SosFilter::from_zpk(&discretise(tf, m, TS).unwrap()).unwrap();
        let l = VoltageLimits::symmetric(1e12);
        let mut scale = 0.0_f64;
        let mut worst = 0.0_f64;
        for k in 0..3000 {
            let e = 1e-6 * (((k * 7919) % 13) as f64 - 6.0);
            let u = ss.step(e, ss.last_out.clamp(-1e12, 1e12), &l);
            let v = f.step(e);
            scale = scale.max(v.abs());
            worst = worst.max((u - v).abs());
        }
        assert!(worst < 1e-10 * scale, "{m:?}: {worst} vs {scale}");
    }

    #[test]
    fn pi_matches_the_transfer_function() {
        // PI: kp + ki/s = (kp s + ki)/s: a = 0, b = 1, c = ki, d = kp.
        let (kp, ki) = (2e5, 3e8);
        let tf = ContinuousTf::new(kp, vec![vec![1.0, ki / kp]], vec![vec![1.0, 0.0]]).unwrap();
        for m in [
            Discretisation::Tustin,
            Discretisation::TustinPrewarp {
                prewarp_rad_s: 3688.0,
            },
        ] {
            compare(&[vec![0.0]], &[1.0], &[ki], kp, &tf, m);
        }
    }

    #[test]
    fn resonant_lag_matches_the_transfer_function() {
        // w^2/(s^2 + 2 z w s + w^2) in controllable form, plus a feedthrough.
        let (w, z) = (3000.0_f64, 0.05);
        let a = vec![vec![0.0, 1.0], vec![-w * w, -2.0 * z * w]];
        let b = [0.0, 1.0];
        let c = [w * w * 1e6, 0.0];
        let d = 2e5;
        // d + 1e6 w^2/(s^2 + 2zw s + w^2) = (d s^2 + 2zwd s + (d + 1e6) w^2) / (...).
        let tf = ContinuousTf::from_poly(
            vec![d, 2.0 * z * w * d, (d + 1e6) * w * w],
            vec![1.0, 2.0 * z * w, w * w],
        )
        .unwrap();
        for m in [
            Discretisation::Zoh,
            Discretisation::Tustin,
            Discretisation::TustinPrewarp {
                prewarp_rad_s: 3000.0,
            },
        ] {
            compare(&a, &b, &c, d, &tf, m);
        }
    }

    #[test]
    fn zoh_is_step_invariant() {
        // 1/((s+1)(s+2)) as a = [[-1, 0], [1, -2]], b = [1, 0], c = [0, 1]: the step response
        // is 1/2 - e^-t + e^-2t/2 at every sample (output before the update: t = k Ts).
        let ts = 0.1;
        let mut ss = StateSpaceController::new(
            &[vec![-1.0, 0.0], vec![1.0, -2.0]],
            &[1.0, 0.0],
            &[0.0, 1.0],
            0.0,
            Discretisation::Zoh,
            ts,
        )
        .unwrap();
        let l = VoltageLimits::symmetric(10.0);
        let mut applied = 0.0;
        for k in 0..60 {
            let t = k as f64 * ts;
            let u = ss.step(1.0, applied, &l);
            applied = u;
            let exact = 0.5 - (-t).exp() + 0.5 * (-2.0 * t).exp();
            assert!((u - exact).abs() < 1e-14, "k={k}: {u} vs {exact}");
        }
    }

    #[test]
    fn shapes_and_growth_are_checked() {
        let z = Discretisation::Zoh;
        assert!(matches!(
            StateSpaceController::new(&[vec![0.0, 1.0]], &[1.0], &[1.0], 0.0, z, TS),
            Err(ControlError::Shape(_))
        ));
        assert!(matches!(
            StateSpaceController::new(&[vec![0.0]], &[1.0, 2.0], &[1.0], 0.0, z, TS),
            Err(ControlError::Shape(_))
        ));
        assert!(matches!(
            StateSpaceController::new(&[vec![f64::NAN]], &[1.0], &[1.0], 0.0, z, TS),
            Err(ControlError::BadParameter { name: "a", .. })
        ));
        // An unstable pole at +10 rad/s grows by e^(10 * 52 s).
        assert!(matches!(
            StateSpaceController::new(&[vec![10.0]], &[1.0], &[1.0], 0.0, z, TS),
            Err(ControlError::Unstable { .. })
        ));
        // An integrator is fine.
        assert!(StateSpaceController::new(&[vec![0.0]], &[1.0], &[1.0], 0.0, z, TS).is_ok());
    }

    #[test]
    fn bumpless_and_tracking() {
        // An integrator, 1e8 V/(m s): 5e3 V/s at 50 um of error, 0.25 V per tick.
        let mut ss = StateSpaceController::new(
            &[vec![0.0]],
            &[1.0],
            &[1e8],
            0.0,
            Discretisation::Tustin,
            TS,
        )
        .unwrap();
        let mut stage = crate::testing::at_40_v(&mut ss, TS, 10);
        let l = stage.limits();
        // Saturate for 1 s (the state would reach 5000 V).
        let applied = crate::testing::drive(&mut ss, &mut stage, 50e-6, 20_000);
        assert_eq!(applied, 150.0);
        // Reverse: the output leaves the clamp at once (Tustin: the average of +50 and
        // -50 um is 0, then -0.25 V per tick; a wound-up state would hold 150 V for 0.5 s).
        let u1 = stage.apply(ss.step(-50e-6, applied, &l));
        let u2 = stage.apply(ss.step(-50e-6, u1, &l));
        assert!((u1 - 150.0).abs() < 1e-9, "{u1}");
        assert!((u2 - 149.75).abs() < 1e-9, "{u2}");
    }
}
