//! Continuous-time models in pole-zero form, their parameters for the fits, and their exact
//! sampled response to a held input.

use selfsense_dsp::{Complex, ContinuousTf, Poly};

/// How many real roots and complex pairs a numerator or denominator has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Order {
    /// Real roots.
    pub real: usize,
    /// Complex-conjugate pairs.
    pub pairs: usize,
}

impl Order {
    /// The degree.
    pub fn degree(&self) -> usize {
        self.real + 2 * self.pairs
    }

    /// Parses `"R+P"` or `"R,P"`: R real roots and P complex pairs (e.g. `1+1`).
    pub fn parse(text: &str) -> Option<Self> {
        let (a, b) = text.split_once(['+', ','])?;
        Some(Self {
            real: a.trim().parse().ok()?,
            pairs: b.trim().parse().ok()?,
        })
    }
}

impl std::fmt::Display for Order {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}+{}", self.real, self.pairs)
    }
}

/// A model `K * prod(num factors) / prod(den factors)` with every factor normalised to 1 at
/// s = 0, so that the model's value at 0 is `K` (fixed by the caller). Real factors are
/// `s / w + 1` (root `-w`), pairs `s^2 / wn^2 + 2 zeta s / wn + 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoleZero {
    /// Value at s = 0.
    pub k: f64,
    /// Numerator real factors: `w` (any sign but non-zero).
    pub zeros_real: Vec<f64>,
    /// Numerator pairs: `(wn, zeta)`, zeta of any sign.
    pub zeros_pairs: Vec<(f64, f64)>,
    /// Denominator real factors: `w > 0`.
    pub poles_real: Vec<f64>,
    /// Denominator pairs: `(wn, zeta)`, zeta > 0.
    pub poles_pairs: Vec<(f64, f64)>,
}

fn classify(roots: &[Complex]) -> (Vec<f64>, Vec<(f64, f64)>) {
    let mut real = Vec::new();
    let mut pairs = Vec::new();
    for r in roots {
        if r.im.abs() <= 1e-9 * r.abs().max(1.0) {
            real.push(-r.re);
        } else if r.im > 0.0 {
            let wn = r.abs();
            pairs.push((wn, -r.re / wn));
        }
    }
    (real, pairs)
}

impl PoleZero {
    /// From a transfer function, keeping its value at 0 (which must be finite and non-zero).
    pub fn from_tf(tf: &ContinuousTf) -> Option<Self> {
        let (zeros_real, zeros_pairs) = classify(&tf.zeros().ok()?);
        let (poles_real, poles_pairs) = classify(&tf.poles().ok()?);
        let k = tf.dc_gain();
        if !k.is_finite() || k == 0.0 || zeros_real.contains(&0.0) {
            return None;
        }
        Some(Self {
            k,
            zeros_real,
            zeros_pairs,
            poles_real,
            poles_pairs,
        })
    }

    /// The numerator's and denominator's orders.
    pub fn orders(&self) -> (Order, Order) {
        (
            Order {
                real: self.zeros_real.len(),
                pairs: self.zeros_pairs.len(),
            },
            Order {
                real: self.poles_real.len(),
                pairs: self.poles_pairs.len(),
            },
        )
    }

    /// The fit parameters: zeros real `w`, zeros pairs `(ln wn, zeta)`, poles real `ln w`,
    /// poles pairs `(ln wn, zeta)`.
    pub fn params(&self) -> Vec<f64> {
        let mut p = Vec::new();
        p.extend(self.zeros_real.iter().copied());
        for (wn, z) in &self.zeros_pairs {
            p.push(wn.ln());
            p.push(*z);
        }
        p.extend(self.poles_real.iter().map(|w| w.ln()));
        for (wn, z) in &self.poles_pairs {
            p.push(wn.ln());
            p.push(*z);
        }
        p
    }

    /// For each parameter of [`params`](Self::params): the magnitude of its root (real
    /// root `|w|`, pair `wn`), rad/s.
    pub fn param_frequencies(&self) -> Vec<f64> {
        let mut f = Vec::new();
        f.extend(self.zeros_real.iter().map(|w| w.abs()));
        for (wn, _) in &self.zeros_pairs {
            f.push(*wn);
            f.push(*wn);
        }
        f.extend(self.poles_real.iter().map(|w| w.abs()));
        for (wn, _) in &self.poles_pairs {
            f.push(*wn);
            f.push(*wn);
        }
        f
    }

    /// The model with parameters `p` (layout of [`params`](Self::params)) and the same
    /// orders and `k`; None if a pole would not be stable or a zero sits at 0.
    pub fn with_params(&self, p: &[f64]) -> Option<Self> {
        let mut it = p.iter().copied();
        let mut m = self.clone();
        for w in m.zeros_real.iter_mut() {
            *w = it.next()?;
            if *w == 0.0 || !w.is_finite() {
                return None;
            }
        }
        for pair in m.zeros_pairs.iter_mut() {
            *pair = (it.next()?.exp(), it.next()?);
        }
        for w in m.poles_real.iter_mut() {
            *w = it.next()?.exp();
        }
        for pair in m.poles_pairs.iter_mut() {
            *pair = (it.next()?.exp(), it.next()?);
            if pair.1 <= 0.0 {
                return None;
            }
        }
        let finite = m
            .zeros_pairs
            .iter()
            .chain(&m.poles_pairs)
            .all(|(a, b)| a.is_finite() && b.is_finite())
            && m.poles_real.iter().all(|w| w.is_finite() && *w > 0.0);
        finite.then_some(m)
    }

    /// The zeros as complex numbers.
    pub fn zeros(&self) -> Vec<Complex> {
        roots(&self.zeros_real, &self.zeros_pairs)
    }

    /// The poles as complex numbers.
    pub fn poles(&self) -> Vec<Complex> {
        roots(&self.poles_real, &self.poles_pairs)
    }

    /// In the config form: monic factors `[1, w]` and `[1, 2 zeta wn, wn^2]`, and the gain.
    pub fn to_tf(&self) -> ContinuousTf {
        let mut gain = self.k;
        let mut num = Vec::new();
        let mut den = Vec::new();
        for w in &self.zeros_real {
            num.push(vec![1.0, *w]);
            gain /= w;
        }
        for (wn, z) in &self.zeros_pairs {
            num.push(vec![1.0, 2.0 * z * wn, wn * wn]);
            gain /= wn * wn;
        }
        for w in &self.poles_real {
            den.push(vec![1.0, *w]);
            gain *= w;
        }
        for (wn, z) in &self.poles_pairs {
            den.push(vec![1.0, 2.0 * z * wn, wn * wn]);
            gain *= wn * wn;
        }
        ContinuousTf { gain, num, den }
    }

    /// The sampled response to `b`, where `b[k]` is the input held over the interval that
    /// ended at sample k (the recordings' `u_v` convention), from rest, exact for a held
    /// input (zero-order hold through the partial fractions). None if two poles coincide.
    pub fn simulate(&self, b: &[f64], ts_s: f64) -> Option<Vec<f64>> {
        let tf = self.to_tf();
        let num = tf.numerator();
        let den = tf.denominator();
        let poles = self.poles();
        let n = poles.len();
        let d = if num.trimmed().degree() == n && n > 0 {
            num.trimmed().0[0] / den.0[0]
        } else if n == 0 {
            self.k
        } else {
            0.0
        };
        // Residues of the strictly proper part at the poles with im >= 0.
        let mut modes: Vec<(Complex, Complex, Complex, bool)> = Vec::new();
        for (i, p) in poles.iter().enumerate() {
            if p.im < 0.0 {
                continue;
            }
            let mut dd = Complex::real(den.0[0]);
            for (j, q) in poles.iter().enumerate() {
                if j != i {
                    let diff = *p - *q;
                    if diff.abs() <= 1e-12 * p.abs().max(1.0) {
                        return None;
                    }
                    dd = dd * diff;
                }
            }
            let c = num.eval(*p) / dd;
            let e = (*p * ts_s).exp();
            let g = (e - Complex::real(1.0)) / *p;
            modes.push((c, e, g, p.im > 0.0));
        }
        // Real arithmetic on (re, im) pairs: this loop is the fits' inner loop.
        let m: Vec<[f64; 7]> = modes
            .iter()
            .map(|(c, e, g, pair)| {
                let w = if *pair { 2.0 } else { 1.0 };
                [w * c.re, w * c.im, e.re, e.im, g.re, g.im, 0.0]
            })
            .collect();
        let mut xr = vec![0.0; m.len()];
        let mut xi = vec![0.0; m.len()];
        let mut y = Vec::with_capacity(b.len());
        for k in 0..b.len() {
            let mut acc = d * b[k];
            for j in 0..m.len() {
                acc += m[j][0] * xr[j] - m[j][1] * xi[j];
            }
            y.push(acc);
            if let Some(next) = b.get(k + 1) {
                for j in 0..m.len() {
                    let (er, ei, gr, gi) = (m[j][2], m[j][3], m[j][4], m[j][5]);
                    let nr = er * xr[j] - ei * xi[j] + gr * next;
                    let ni = er * xi[j] + ei * xr[j] + gi * next;
                    xr[j] = nr;
                    xi[j] = ni;
                }
            }
        }
        Some(y)
    }
}

fn roots(real: &[f64], pairs: &[(f64, f64)]) -> Vec<Complex> {
    let mut r: Vec<Complex> = real.iter().map(|w| Complex::real(-w)).collect();
    for (wn, z) in pairs {
        if z.abs() < 1.0 {
            let im = wn * (1.0 - z * z).sqrt();
            r.push(Complex::new(-z * wn, im));
            r.push(Complex::new(-z * wn, -im));
        } else {
            let s = (z * z - 1.0).sqrt();
            r.push(Complex::real(-wn * (z - s)));
            r.push(Complex::real(-wn * (z + s)));
        }
    }
    r
}

/// The config-form factors of a real polynomial (highest power first) from its roots:
/// `[1, -r]` for a real root, `[1, -2 re, |r|^2]` for a pair; and its leading coefficient.
pub fn factor(p: &Poly) -> Option<(f64, Vec<Vec<f64>>)> {
    let p = p.trimmed();
    let lead = p.0[0];
    let mut factors = Vec::new();
    for r in p.roots().ok()? {
        if r.im.abs() <= 1e-9 * r.abs().max(1.0) {
            factors.push(vec![1.0, -r.re]);
        } else if r.im > 0.0 {
            factors.push(vec![1.0, -2.0 * r.re, r.re * r.re + r.im * r.im]);
        }
    }
    Some((lead, factors))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_of_a_lag_is_exact() {
        // 1 / (s / 100 + 1): y(t_k) = 1 - exp(-100 t_k) for a unit step held from t_0.
        let m = PoleZero {
            k: 1.0,
            zeros_real: vec![],
            zeros_pairs: vec![],
            poles_real: vec![100.0],
            poles_pairs: vec![],
        };
        let ts = 1e-3;
        let b: Vec<f64> = (0..50).map(|k| if k >= 1 { 1.0 } else { 0.0 }).collect();
        let y = m.simulate(&b, ts).unwrap();
        for (k, v) in y.iter().enumerate() {
            let t = k as f64 * ts;
            assert!((v - (1.0 - (-100.0 * t).exp())).abs() < 1e-12, "{k}: {v}");
        }
    }

    #[test]
    fn the_paper_d_round_trips_and_rings_at_its_resonance() {
        let d = ContinuousTf {
            gain: 5.752e-3,
            num: vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
            den: vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
        };
        let m = PoleZero::from_tf(&d).unwrap();
        assert_eq!(
            m.orders(),
            (Order { real: 1, pairs: 1 }, Order { real: 1, pairs: 1 })
        );
        let back = m.to_tf();
        assert!((back.dc_gain() - d.dc_gain()).abs() < 1e-12);
        assert!((back.den[1][2] - 1.36e7).abs() < 1e-3 && (back.num[1][1] + 1.95e4).abs() < 1e-6);
        let again = m.with_params(&m.params()).unwrap();
        assert!((again.poles_pairs[0].0 - 1.36e7_f64.sqrt()).abs() < 1e-9);
        // Biproper: the first sample after a step is D(inf), the end value D(0).
        let ts = 5e-5;
        let b: Vec<f64> = (0..40000).map(|k| if k >= 1 { 1.0 } else { 0.0 }).collect();
        let y = m.simulate(&b, ts).unwrap();
        assert!(y[0] == 0.0);
        assert!((y[39999] - d.dc_gain()).abs() < 1e-9, "{}", y[39999]);
    }
}
