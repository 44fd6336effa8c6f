//! Real polynomials, highest power first, and their roots.

use crate::{Complex, DspError};

/// A real polynomial `c[0] x^n + c[1] x^(n-1) + ... + c[n]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Poly(pub Vec<f64>);

impl Poly {
    /// The constant polynomial 1.
    pub fn one() -> Self {
        Poly(vec![1.0])
    }

    /// Coefficients, highest power first.
    pub fn coeffs(&self) -> &[f64] {
        &self.0
    }

    /// The degree, ignoring leading zeros (0 for a constant).
    pub fn degree(&self) -> usize {
        let lead = self.0.iter().take_while(|c| **c == 0.0).count();
        self.0.len().saturating_sub(lead + 1)
    }

    /// The same polynomial without leading zero coefficients.
    pub fn trimmed(&self) -> Poly {
        let lead = self.0.iter().take_while(|c| **c == 0.0).count();
        if lead == self.0.len() {
            Poly(vec![0.0])
        } else {
            Poly(self.0[lead..].to_vec())
        }
    }

    /// The product of two polynomials.
    pub fn mul(&self, o: &Poly) -> Poly {
        if self.0.is_empty() || o.0.is_empty() {
            return Poly(vec![0.0]);
        }
        let mut out = vec![0.0; self.0.len() + o.0.len() - 1];
        for (i, a) in self.0.iter().enumerate() {
            for (j, b) in o.0.iter().enumerate() {
                out[i + j] += a * b;
            }
        }
        Poly(out)
    }

    /// The sum of two polynomials.
    pub fn add(&self, o: &Poly) -> Poly {
        let n = self.0.len().max(o.0.len());
        let mut out = vec![0.0; n];
        for (k, c) in self.0.iter().rev().enumerate() {
            out[n - 1 - k] += c;
        }
        for (k, c) in o.0.iter().rev().enumerate() {
            out[n - 1 - k] += c;
        }
        Poly(out)
    }

    /// The polynomial times a constant.
    pub fn scale(&self, k: f64) -> Poly {
        Poly(self.0.iter().map(|c| c * k).collect())
    }

    /// The value at a complex point (Horner).
    pub fn eval(&self, x: Complex) -> Complex {
        self.0
            .iter()
            .fold(Complex::default(), |acc, c| acc * x + Complex::real(*c))
    }

    /// The value at a real point.
    pub fn eval_real(&self, x: f64) -> f64 {
        self.0.iter().fold(0.0, |acc, c| acc * x + c)
    }

    /// The derivative.
    pub fn derivative(&self) -> Poly {
        let n = self.0.len();
        if n <= 1 {
            return Poly(vec![0.0]);
        }
        Poly(
            self.0[..n - 1]
                .iter()
                .enumerate()
                .map(|(i, c)| c * (n - 1 - i) as f64)
                .collect(),
        )
    }

    /// The monic polynomial with these roots (conjugate pairs give real coefficients; the
    /// imaginary residue is dropped).
    pub fn from_roots(roots: &[Complex]) -> Poly {
        let mut c = vec![Complex::real(1.0)];
        for r in roots {
            let mut next = vec![Complex::default(); c.len() + 1];
            for (i, ci) in c.iter().enumerate() {
                next[i] = next[i] + *ci;
                next[i + 1] = next[i + 1] - *ci * *r;
            }
            c = next;
        }
        Poly(c.into_iter().map(|z| z.re).collect())
    }

    /// All complex roots. Degrees 1 and 2 in closed form; higher degrees by the
    /// Aberth-Ehrlich iteration, then one Newton polish per root.
    pub fn roots(&self) -> Result<Vec<Complex>, DspError> {
        let p = self.trimmed();
        let n = p.degree();
        if p.0.iter().any(|c| !c.is_finite()) {
            return Err(DspError::NotFinite("polynomial coefficient"));
        }
        match n {
            0 => Ok(Vec::new()),
            1 => Ok(vec![Complex::real(-p.0[1] / p.0[0])]),
            2 => Ok(quadratic_roots(p.0[0], p.0[1], p.0[2]).to_vec()),
            _ => aberth(&p),
        }
    }
}

/// The two roots of `a x^2 + b x + c`, computed without cancellation.
pub fn quadratic_roots(a: f64, b: f64, c: f64) -> [Complex; 2] {
    let disc = b * b - 4.0 * a * c;
    if disc >= 0.0 {
        let sq = disc.sqrt();
        let q = -0.5 * (b + b.signum() * sq);
        if q == 0.0 {
            return [Complex::real(0.0), Complex::real(0.0)];
        }
        [Complex::real(q / a), Complex::real(c / q)]
    } else {
        let re = -b / (2.0 * a);
        let im = (-disc).sqrt() / (2.0 * a).abs();
        [Complex::new(re, im), Complex::new(re, -im)]
    }
}

fn aberth(p: &Poly) -> Result<Vec<Complex>, DspError> {
    let n = p.degree();
    let lead = p.0[0];
    let monic = p.scale(1.0 / lead);
    let dp = monic.derivative();
    // Initial guesses on a circle of the Cauchy bound radius, off the axes.
    let bound = 1.0 + monic.0[1..].iter().fold(0.0_f64, |m, c| m.max(c.abs()));
    let radius = bound.min(
        monic.0[1..]
            .iter()
            .enumerate()
            .map(|(k, c)| (c.abs() * 2.0).powf(1.0 / (k + 1) as f64))
            .fold(0.0_f64, f64::max)
            .max(1e-12),
    );
    let mut z: Vec<Complex> = (0..n)
        .map(|k| Complex::unit(2.0 * core::f64::consts::PI * k as f64 / n as f64 + 0.4) * radius)
        .collect();
    for _ in 0..500 {
        let mut max_step = 0.0_f64;
        for i in 0..n {
            let pv = monic.eval(z[i]);
            if pv.abs() == 0.0 {
                continue;
            }
            let ratio = pv / dp.eval(z[i]);
            let mut sum = Complex::default();
            for (j, zj) in z.iter().enumerate() {
                if j != i {
                    sum = sum + (z[i] - *zj).recip();
                }
            }
            let w = ratio / (Complex::real(1.0) - ratio * sum);
            if w.is_finite() {
                z[i] = z[i] - w;
                max_step = max_step.max(w.abs() / z[i].abs().max(1e-300));
            }
        }
        if max_step < 1e-15 {
            break;
        }
    }
    for zi in z.iter_mut() {
        let step = monic.eval(*zi) / dp.eval(*zi);
        if step.is_finite() {
            *zi = *zi - step;
        }
        if zi.im.abs() <= 1e-13 * zi.abs() {
            zi.im = 0.0;
        }
    }
    if z.iter().any(|r| !r.is_finite()) {
        return Err(DspError::RootsDidNotConverge { degree: n });
    }
    Ok(pair_conjugates(z))
}

/// Orders roots so that complex roots come in adjacent conjugate pairs (positive imaginary
/// part first) and makes each pair exactly conjugate; real roots follow, by increasing
/// modulus.
pub fn pair_conjugates(mut z: Vec<Complex>) -> Vec<Complex> {
    let mut out = Vec::with_capacity(z.len());
    let mut reals = Vec::new();
    z.sort_by(|a, b| b.im.total_cmp(&a.im));
    let mut used = vec![false; z.len()];
    for i in 0..z.len() {
        if used[i] {
            continue;
        }
        if z[i].im == 0.0 {
            used[i] = true;
            reals.push(z[i]);
            continue;
        }
        // Find the closest conjugate among the unused.
        let target = z[i].conj();
        let mut best = None;
        let mut best_d = f64::INFINITY;
        for (j, zj) in z.iter().enumerate() {
            if j != i && !used[j] {
                let d = (*zj - target).abs();
                if d < best_d {
                    best_d = d;
                    best = Some(j);
                }
            }
        }
        used[i] = true;
        match best {
            Some(j) if best_d <= 1e-6 * z[i].abs().max(1e-300) => {
                used[j] = true;
                let re = 0.5 * (z[i].re + z[j].re);
                let im = 0.5 * (z[i].im.abs() + z[j].im.abs());
                out.push(Complex::new(re, im));
                out.push(Complex::new(re, -im));
            }
            _ => reals.push(Complex::real(z[i].re)),
        }
    }
    reals.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    out.extend(reals);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roots_of_known_polynomials() {
        // (s + 3976)(s^2 + 54.37 s + 1.36e7): the paper's D(s) denominator.
        let p = Poly(vec![1.0, 3976.0]).mul(&Poly(vec![1.0, 54.37, 1.36e7]));
        let r = p.roots().unwrap();
        let q = quadratic_roots(1.0, 54.37, 1.36e7);
        assert_eq!(r.len(), 3);
        assert!((r[0] - q[0]).abs() < 1e-9 * q[0].abs(), "{r:?}");
        assert!((r[1] - q[1]).abs() < 1e-9 * q[1].abs());
        assert!((r[2].re + 3976.0).abs() < 1e-8);
        // Back to the polynomial.
        let back = Poly::from_roots(&r);
        for (a, b) in back.0.iter().zip(p.0.iter()) {
            assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0));
        }
    }

    #[test]
    fn roots_spanning_eight_decades() {
        let roots = [-0.001, -3876.0, -4137.0, -5.0e4, -8.0e4];
        let p = Poly::from_roots(&roots.map(Complex::real));
        let mut r: Vec<f64> = p.roots().unwrap().iter().map(|z| z.re).collect();
        r.sort_by(|a, b| b.total_cmp(a));
        for (a, b) in r.iter().zip(roots.iter()) {
            assert!((a - b).abs() < 1e-7 * b.abs(), "{a} vs {b}");
        }
    }
}
