//! Continuous-time linear blocks of the truth model, integrated exactly.
//!
//! The observer runs discretised filters (Tustin, ZOH) on the sampled voltage. The plant
//! must not share that approximation, so each linear block here is the exact solution of
//! its ODE for an input that is linear in time over each sub-step (a first-order hold):
//! `x(h) = Phi x(0) + G0 u0 + G1 u1`, with `Phi = e^{A h}` and `G0`, `G1` read from the
//! exponential of an augmented matrix. The sub-step grid is fine (four per tick by
//! default) and the voltage that drives the blocks is monotone within a tick, so the
//! only approximation left is the linear interpolation of the block inputs.
//!
//! Everything here but [`TfParams`], the config form of a transfer function, is private to
//! the crate.

use serde::{Deserialize, Serialize};

/// A transfer function in the config form: `gain` times the product of the `num`
/// factors over the product of the `den` factors, each factor a polynomial in s with
/// the highest power first (`[1.0, 3976.0]` is `s + 3976`). The same form as
/// `config/paper-actuator.toml`. When a `[plant]` table overrides one, it gives all
/// three keys.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TfParams {
    /// Constant factor.
    pub gain: f64,
    /// Numerator factors (an empty list is 1).
    pub num: Vec<Vec<f64>>,
    /// Denominator factors (an empty list is 1).
    pub den: Vec<Vec<f64>>,
}

impl TfParams {
    /// The static gain num(0) / den(0); `None` if the function cannot be simulated
    /// (improper, unstable, not finite).
    pub fn dc_gain(&self) -> Option<f64> {
        dc_gain(self).ok()
    }
}

/// Largest order of one transfer function the plant accepts.
pub(crate) const MAX_ORDER: usize = 8;

/// Expands a product of polynomial factors (each highest power first) into one
/// polynomial (highest power first). An empty product is the constant 1.
pub(crate) fn expand(factors: &[Vec<f64>]) -> Vec<f64> {
    let mut p = vec![1.0];
    for f in factors {
        let mut q = vec![0.0; p.len() + f.len().saturating_sub(1)];
        for (i, a) in p.iter().enumerate() {
            for (j, b) in f.iter().enumerate() {
                q[i + j] += a * b;
            }
        }
        p = q;
    }
    p
}

/// Drops leading zeros (highest powers) so that the degree is the true degree.
fn trim(mut p: Vec<f64>) -> Vec<f64> {
    while p.len() > 1 && p[0] == 0.0 {
        p.remove(0);
    }
    p
}

/// Routh-Hurwitz test: are all roots of `p` (highest power first, `p[0] != 0`) in the
/// open left half plane? Strict: roots on the imaginary axis count as unstable.
pub(crate) fn is_hurwitz(p: &[f64]) -> bool {
    let n = p.len() - 1;
    if n == 0 {
        return true;
    }
    let sign = p[0].signum();
    let mut rows: Vec<Vec<f64>> = vec![
        p.iter().step_by(2).map(|c| c * sign).collect(),
        p.iter().skip(1).step_by(2).map(|c| c * sign).collect(),
    ];
    let width = rows[0].len();
    for r in rows.iter_mut() {
        r.resize(width + 1, 0.0);
    }
    for _ in 0..n.saturating_sub(1) {
        let a = &rows[rows.len() - 2];
        let b = &rows[rows.len() - 1];
        if b[0] <= 0.0 {
            return false;
        }
        let mut next = vec![0.0; width + 1];
        for j in 0..width {
            next[j] = (b[0] * a[j + 1] - a[0] * b[j + 1]) / b[0];
        }
        rows.push(next);
    }
    rows.iter().take(n + 1).all(|r| r[0] > 0.0)
}

/// Why a transfer function cannot be simulated.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum TfProblem {
    /// A coefficient or the gain is not finite.
    NotFinite,
    /// The leading denominator coefficient is zero, or the denominator is zero.
    ZeroDenominator,
    /// More zeros than poles.
    Improper,
    /// Order above [`MAX_ORDER`].
    TooLarge,
    /// A pole in the closed right half plane.
    Unstable,
}

impl TfProblem {
    pub(crate) fn describe(&self) -> String {
        match self {
            Self::NotFinite => "a coefficient or the gain is not finite".into(),
            Self::ZeroDenominator => "the denominator is zero".into(),
            Self::Improper => "more zeros than poles (improper transfer function)".into(),
            Self::TooLarge => format!("order above {MAX_ORDER}"),
            Self::Unstable => "a pole is not in the open left half plane (unstable)".into(),
        }
    }
}

/// Numerator and monic denominator of a transfer function, highest power first,
/// checked: finite, proper, stable, order at most [`MAX_ORDER`].
pub(crate) fn rational(tf: &TfParams) -> Result<(Vec<f64>, Vec<f64>), TfProblem> {
    let finite = tf.gain.is_finite()
        && tf
            .num
            .iter()
            .chain(tf.den.iter())
            .flatten()
            .all(|c| c.is_finite());
    if !finite {
        return Err(TfProblem::NotFinite);
    }
    let num: Vec<f64> = trim(expand(&tf.num)).iter().map(|c| c * tf.gain).collect();
    let den = trim(expand(&tf.den));
    if den[0] == 0.0 {
        return Err(TfProblem::ZeroDenominator);
    }
    let num = trim(num);
    if num.len() > den.len() {
        return Err(TfProblem::Improper);
    }
    if den.len() - 1 > MAX_ORDER {
        return Err(TfProblem::TooLarge);
    }
    if !is_hurwitz(&den) {
        return Err(TfProblem::Unstable);
    }
    let lead = den[0];
    let den: Vec<f64> = den.iter().map(|c| c / lead).collect();
    let num: Vec<f64> = num.iter().map(|c| c / lead).collect();
    Ok((num, den))
}

/// DC gain of a checked transfer function: num(0) / den(0).
pub(crate) fn dc_gain(tf: &TfParams) -> Result<f64, TfProblem> {
    let (num, den) = rational(tf)?;
    Ok(num[num.len() - 1] / den[den.len() - 1])
}

/// Dense row-major matrix exponential by scaling and squaring of a Taylor series.
/// Construction-time only (allocates).
fn expm(a: &[f64], n: usize) -> Vec<f64> {
    let norm = (0..n)
        .map(|j| (0..n).map(|i| a[i * n + j].abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let mut squarings = 0u32;
    let mut scale = 1.0;
    while norm * scale > 0.25 {
        scale *= 0.5;
        squarings += 1;
    }
    let a_s: Vec<f64> = a.iter().map(|v| v * scale).collect();
    let mut result = identity(n);
    let mut term = identity(n);
    for k in 1..=20 {
        term = matmul(&term, &a_s, n);
        let inv_k = 1.0 / k as f64;
        for v in term.iter_mut() {
            *v *= inv_k;
        }
        for (r, t) in result.iter_mut().zip(&term) {
            *r += t;
        }
    }
    for _ in 0..squarings {
        result = matmul(&result, &result, n);
    }
    result
}

fn identity(n: usize) -> Vec<f64> {
    let mut m = vec![0.0; n * n];
    for i in 0..n {
        m[i * n + i] = 1.0;
    }
    m
}

fn matmul(a: &[f64], b: &[f64], n: usize) -> Vec<f64> {
    let mut c = vec![0.0; n * n];
    for i in 0..n {
        for k in 0..n {
            let aik = a[i * n + k];
            if aik == 0.0 {
                continue;
            }
            for j in 0..n {
                c[i * n + j] += aik * b[k * n + j];
            }
        }
    }
    c
}

/// One SISO continuous-time block, exact for inputs linear over each sub-step.
#[derive(Debug, Clone)]
pub(crate) struct FohBlock {
    n: usize,
    phi: [[f64; MAX_ORDER]; MAX_ORDER],
    g0: [f64; MAX_ORDER],
    g1: [f64; MAX_ORDER],
    c: [f64; MAX_ORDER],
    d: f64,
    x: [f64; MAX_ORDER],
}

impl FohBlock {
    /// Builds the block for sub-step `h_s` (seconds). Allocates (construction only).
    pub(crate) fn new(tf: &TfParams, h_s: f64) -> Result<Self, TfProblem> {
        let (num, den) = rational(tf)?;
        let n = den.len() - 1;
        // Pad the numerator to n + 1 coefficients, highest power first.
        let mut b = vec![0.0; n + 1 - num.len()];
        b.extend_from_slice(&num);
        let d = b[0];
        // Strictly proper remainder r(s) = b(s) - d den(s), degree <= n - 1.
        let r: Vec<f64> = (1..=n).map(|i| b[i] - d * den[i]).collect();
        // Controllable canonical form in scaled time s = w s~, with w the geometric mean of
        // the pole magnitudes: keeps the companion coefficients of order one.
        let a_n = den[n].abs();
        let w = if n > 0 && a_n > 0.0 {
            a_n.powf(1.0 / n as f64)
        } else {
            1.0
        };
        let m = n + 2;
        let mut aug = vec![0.0; m * m];
        // State x_1..x_n with x_{i+1} = x~_i'; A = w A~, B = w e_n, C = r~ reversed.
        for i in 0..n.saturating_sub(1) {
            aug[i * m + (i + 1)] = w * h_s;
        }
        if n > 0 {
            for j in 0..n {
                // den~ coefficient for s~^(j): den[n - j] / w^(n - j)
                let coeff = den[n - j] / w.powi((n - j) as i32);
                aug[(n - 1) * m + j] = -w * coeff * h_s;
            }
            aug[(n - 1) * m + n] = w * h_s; // B column
        }
        aug[n * m + (n + 1)] = 1.0 * h_s; // u' = v
        let e = expm(&aug, m);
        let mut blk = Self {
            n,
            phi: [[0.0; MAX_ORDER]; MAX_ORDER],
            g0: [0.0; MAX_ORDER],
            g1: [0.0; MAX_ORDER],
            c: [0.0; MAX_ORDER],
            d,
            x: [0.0; MAX_ORDER],
        };
        for i in 0..n {
            for j in 0..n {
                blk.phi[i][j] = e[i * m + j];
            }
            // Column n: response to a constant unit input; column n + 1: to a unit ramp
            // input u(t) = t. Input u0 + (u1 - u0) t / h -> G0 = Gc - Gr / h, G1 = Gr / h.
            let gc = e[i * m + n];
            let gr = e[i * m + n + 1] / h_s;
            blk.g0[i] = gc - gr;
            blk.g1[i] = gr;
        }
        // With A = w A~ and B = w e_n the transfer is C (s - w A~)^-1 w e_n
        // = C (s~ - A~)^-1 e_n, so C_j = coefficient of s~^j in r(w s~) / w^n, which is
        // r at power j (r[n - 1 - j], highest power first) times w^(j - n).
        for j in 0..n {
            blk.c[j] = r[n - 1 - j] * w.powi(j as i32 - n as i32);
        }
        Ok(blk)
    }

    /// Advances one sub-step with the input going linearly from `u0` to `u1`; returns
    /// the output at the end of the sub-step. RT-safe: yes.
    #[inline]
    pub(crate) fn step(&mut self, u0: f64, u1: f64) -> f64 {
        let n = self.n;
        let mut xn = [0.0; MAX_ORDER];
        for (i, out) in xn.iter_mut().enumerate().take(n) {
            let mut s = self.g0[i] * u0 + self.g1[i] * u1;
            for j in 0..n {
                s += self.phi[i][j] * self.x[j];
            }
            *out = s;
        }
        self.x = xn;
        self.output(u1)
    }

    /// The output for the current state and input `u`.
    #[inline]
    pub(crate) fn output(&self, u: f64) -> f64 {
        let mut y = self.d * u;
        for j in 0..self.n {
            y += self.c[j] * self.x[j];
        }
        y
    }

    /// Back to rest (zero state).
    pub(crate) fn reset(&mut self) {
        self.x = [0.0; MAX_ORDER];
    }
}

/// First-order lag `k / (1 + tau s)`, exact for inputs linear over each sub-step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FirstOrderFoh {
    a: f64,
    k: f64,
    b_ramp: f64,
    y: f64,
}

impl FirstOrderFoh {
    /// `k / (1 + tau s)` over sub-steps of `h_s`; `tau_s > 0`.
    pub(crate) fn new(k: f64, tau_s: f64, h_s: f64) -> Self {
        let x = h_s / tau_s;
        let a = (-x).exp();
        // For u(t) = u0 + m t: y(h) = a y0 + k u0 (1 - a) + k m (h - tau (1 - a)).
        // b_ramp = (h - tau (1 - a)) / h = 1 - (1 - e^-x) / x, by its series when x is
        // small (the direct form cancels: tau_DA = 60 s against h = 12.5 us).
        let b_ramp = if x < 1e-3 {
            x / 2.0 - x * x / 6.0 + x * x * x / 24.0 - x * x * x * x / 120.0
        } else {
            1.0 + (-x).exp_m1() / x
        };
        Self {
            a,
            k,
            b_ramp,
            y: 0.0,
        }
    }

    /// Advances one sub-step, input linear from `u0` to `u1`. RT-safe: yes.
    #[inline]
    pub(crate) fn step(&mut self, u0: f64, u1: f64) -> f64 {
        self.y = self.a * self.y + self.k * (u0 * (1.0 - self.a) + (u1 - u0) * self.b_ramp);
        self.y
    }

    /// The current output.
    #[inline]
    pub(crate) fn output(&self) -> f64 {
        self.y
    }

    /// Back to rest.
    pub(crate) fn reset(&mut self) {
        self.y = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(gain: f64, num: &[&[f64]], den: &[&[f64]]) -> TfParams {
        TfParams {
            gain,
            num: num.iter().map(|f| f.to_vec()).collect(),
            den: den.iter().map(|f| f.to_vec()).collect(),
        }
    }

    #[test]
    fn expand_multiplies_factors() {
        assert_eq!(
            expand(&[vec![1.0, 2.0], vec![1.0, 3.0]]),
            vec![1.0, 5.0, 6.0]
        );
        assert_eq!(expand(&[]), vec![1.0]);
    }

    #[test]
    fn routh_hurwitz_separates_stable_from_unstable() {
        assert!(is_hurwitz(&[1.0, 3.0, 2.0]));
        assert!(is_hurwitz(&expand(&[
            vec![1.0, 5.5e4],
            vec![1.0, 224.0],
            vec![1.0, 12.9]
        ])));
        assert!(!is_hurwitz(&[1.0, -3.0, 2.0]));
        assert!(!is_hurwitz(&[1.0, 0.0, 4.0])); // poles on the axis
        assert!(!is_hurwitz(&[1.0, 1.0, 0.0])); // pole at 0
                                                // s^3 + s^2 + s + 2: one pair in the right half plane.
        assert!(!is_hurwitz(&[1.0, 1.0, 1.0, 2.0]));
        assert!(is_hurwitz(&[1.0, 2.0, 2.0, 1.0]));
    }

    #[test]
    fn first_order_block_matches_closed_form_step() {
        // 2 / (s + 4) = 0.5 / (1 + 0.25 s) for a unit step: 0.5 (1 - e^{-4 t}).
        let mut b = FohBlock::new(&tf(2.0, &[&[1.0]], &[&[1.0, 4.0]]), 1e-3).unwrap();
        let mut y = 0.0;
        for _ in 0..500 {
            y = b.step(1.0, 1.0);
        }
        let expected = 0.5 * (1.0 - (-4.0f64 * 0.5).exp());
        assert!((y - expected).abs() < 1e-12, "{y} vs {expected}");
    }

    #[test]
    fn ramp_input_is_integrated_exactly() {
        // 1/s^2-like check with a stable block: 1 / (s + 1), u = t:
        // y = t - 1 + e^{-t}.
        let mut b = FohBlock::new(&tf(1.0, &[&[1.0]], &[&[1.0, 1.0]]), 0.1).unwrap();
        let mut f = FirstOrderFoh::new(1.0, 1.0, 0.1);
        let (mut y, mut yf) = (0.0, 0.0);
        for k in 0..30 {
            let (u0, u1) = (0.1 * k as f64, 0.1 * (k + 1) as f64);
            y = b.step(u0, u1);
            yf = f.step(u0, u1);
        }
        let expected = 3.0 - 1.0 + (-3.0f64).exp();
        assert!((y - expected).abs() < 1e-12, "{y} vs {expected}");
        assert!((yf - expected).abs() < 1e-12, "{yf} vs {expected}");
    }

    #[test]
    fn second_order_block_matches_closed_form_step() {
        // wn^2 / (s^2 + 2 z wn s + wn^2), wn = 100, z = 0.1.
        let (wn, z) = (100.0f64, 0.1f64);
        let mut b = FohBlock::new(
            &tf(wn * wn, &[&[1.0]], &[&[1.0, 2.0 * z * wn, wn * wn]]),
            1e-4,
        )
        .unwrap();
        let wd = wn * (1.0 - z * z).sqrt();
        for k in 1..=400 {
            let y = b.step(1.0, 1.0);
            let t = k as f64 * 1e-4;
            let e = 1.0 - (-z * wn * t).exp() * ((wd * t).cos() + z * wn / wd * (wd * t).sin());
            assert!((y - e).abs() < 1e-11, "t = {t}: {y} vs {e}");
        }
    }

    #[test]
    fn biproper_block_has_its_dc_and_feedthrough() {
        // H of the paper: DC gain -0.18965, high-frequency gain -0.158.
        let h = tf(
            -0.158,
            &[&[1.0, 5.9e4], &[1.0, 236.0], &[1.0, 13.7]],
            &[&[1.0, 5.5e4], &[1.0, 224.0], &[1.0, 12.9]],
        );
        let mut b = FohBlock::new(&h, 12.5e-6).unwrap();
        let first = b.step(0.0, 0.0);
        assert_eq!(first, 0.0);
        // Immediately after a jump the output is the feedthrough.
        assert!((b.output(1.0) + 0.158).abs() < 1e-15);
        let mut y = 0.0;
        for _ in 0..400_000 {
            y = b.step(1.0, 1.0);
        }
        let dc = -0.158 * 5.9e4 * 236.0 * 13.7 / (5.5e4 * 224.0 * 12.9);
        assert!((y - dc).abs() < 1e-12 * dc.abs().max(1.0), "{y} vs {dc}");
        assert!((dc_gain(&h).unwrap() - dc).abs() < 1e-15);
    }

    #[test]
    fn problems_are_reported() {
        assert_eq!(
            rational(&tf(1.0, &[&[1.0, 0.0, 0.0]], &[&[1.0, 1.0]])),
            Err(TfProblem::Improper)
        );
        assert_eq!(
            rational(&tf(1.0, &[&[1.0]], &[&[1.0, -1.0]])),
            Err(TfProblem::Unstable)
        );
        assert_eq!(
            rational(&tf(f64::NAN, &[&[1.0]], &[&[1.0, 1.0]])),
            Err(TfProblem::NotFinite)
        );
        assert_eq!(
            rational(&tf(1.0, &[&[1.0]], &[&[0.0]])),
            Err(TfProblem::ZeroDenominator)
        );
    }
}
