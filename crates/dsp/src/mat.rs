//! Small dense matrices for the once-at-load discretisation (never used in a tick).
#![allow(clippy::needless_range_loop)] // index loops read as the matrix formulas they code

use crate::Complex;

/// A square matrix, row-major.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Mat {
    pub n: usize,
    pub a: Vec<f64>,
}

impl Mat {
    pub fn zeros(n: usize) -> Self {
        Self {
            n,
            a: vec![0.0; n * n],
        }
    }

    pub fn identity(n: usize) -> Self {
        let mut m = Self::zeros(n);
        for i in 0..n {
            m.a[i * n + i] = 1.0;
        }
        m
    }

    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.a[i * self.n + j]
    }

    pub fn set(&mut self, i: usize, j: usize, v: f64) {
        self.a[i * self.n + j] = v;
    }

    pub fn mul(&self, o: &Mat) -> Mat {
        let n = self.n;
        let mut out = Mat::zeros(n);
        for i in 0..n {
            for k in 0..n {
                let v = self.a[i * n + k];
                if v == 0.0 {
                    continue;
                }
                for j in 0..n {
                    out.a[i * n + j] += v * o.a[k * n + j];
                }
            }
        }
        out
    }

    pub fn norm1(&self) -> f64 {
        (0..self.n)
            .map(|j| (0..self.n).map(|i| self.get(i, j).abs()).sum::<f64>())
            .fold(0.0, f64::max)
    }

    /// The matrix exponential by scaling and squaring with a Taylor series.
    pub fn expm(&self) -> Mat {
        let norm = self.norm1();
        let mut s = 0_i32;
        if norm > 0.25 {
            s = (norm / 0.25).log2().ceil() as i32;
        }
        let scale = 0.5_f64.powi(s);
        let a = Mat {
            n: self.n,
            a: self.a.iter().map(|v| v * scale).collect(),
        };
        let mut sum = Mat::identity(self.n);
        let mut term = Mat::identity(self.n);
        for k in 1..=30 {
            term = term.mul(&a);
            let inv = 1.0 / k as f64;
            term.a.iter_mut().for_each(|v| *v *= inv);
            sum.a
                .iter_mut()
                .zip(term.a.iter())
                .for_each(|(s, t)| *s += t);
            if term.norm1() < 1e-18 * sum.norm1() {
                break;
            }
        }
        for _ in 0..s {
            sum = sum.mul(&sum);
        }
        sum
    }

    /// Osborne balancing: a diagonal similarity (powers of two) that evens row and column
    /// norms. Returns the scaled matrix and the diagonal `d` (A' = D^-1 A D).
    pub fn balance(&self) -> (Mat, Vec<f64>) {
        let n = self.n;
        let mut m = self.clone();
        let mut d = vec![1.0; n];
        for _ in 0..100 {
            let mut done = true;
            for i in 0..n {
                let c: f64 = (0..n).filter(|&k| k != i).map(|k| m.get(k, i).abs()).sum();
                let r: f64 = (0..n).filter(|&k| k != i).map(|k| m.get(i, k).abs()).sum();
                if c == 0.0 || r == 0.0 {
                    continue;
                }
                let mut f = 1.0;
                let (mut cc, mut rr) = (c, r);
                while cc < rr / 2.0 {
                    cc *= 2.0;
                    rr /= 2.0;
                    f *= 2.0;
                }
                while cc > rr * 2.0 {
                    cc /= 2.0;
                    rr *= 2.0;
                    f /= 2.0;
                }
                if (cc + rr) < 0.95 * (c + r) {
                    done = false;
                    d[i] *= f;
                    for k in 0..n {
                        let v = m.get(i, k) / f;
                        m.set(i, k, v);
                        let v = m.get(k, i) * f;
                        m.set(k, i, v);
                    }
                }
            }
            if done {
                break;
            }
        }
        (m, d)
    }
}

/// Solves `(z I - a) x = b` for complex `z` by Gaussian elimination with partial pivoting.
pub(crate) fn solve_shifted(a: &Mat, z: Complex, b: &[f64]) -> Option<Vec<Complex>> {
    let n = a.n;
    let mut m: Vec<Complex> = (0..n * n)
        .map(|k| {
            let (i, j) = (k / n, k % n);
            let v = Complex::real(-a.a[k]);
            if i == j {
                v + z
            } else {
                v
            }
        })
        .collect();
    let mut x: Vec<Complex> = b.iter().map(|v| Complex::real(*v)).collect();
    for col in 0..n {
        let piv =
            (col..n).max_by(|&p, &q| m[p * n + col].abs().total_cmp(&m[q * n + col].abs()))?;
        if m[piv * n + col].abs() == 0.0 {
            return None;
        }
        if piv != col {
            for j in 0..n {
                m.swap(piv * n + j, col * n + j);
            }
            x.swap(piv, col);
        }
        let p = m[col * n + col];
        for r in col + 1..n {
            let f = m[r * n + col] / p;
            if f.abs() == 0.0 {
                continue;
            }
            for j in col..n {
                m[r * n + j] = m[r * n + j] - f * m[col * n + j];
            }
            x[r] = x[r] - f * x[col];
        }
    }
    for r in (0..n).rev() {
        let mut acc = x[r];
        for j in r + 1..n {
            acc = acc - m[r * n + j] * x[j];
        }
        x[r] = acc / m[r * n + r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expm_of_a_rotation() {
        let w = 3.0_f64;
        let mut m = Mat::zeros(2);
        m.set(0, 1, w);
        m.set(1, 0, -w);
        let e = m.expm();
        assert!((e.get(0, 0) - w.cos()).abs() < 1e-13);
        assert!((e.get(0, 1) - w.sin()).abs() < 1e-13);
        assert!((e.get(1, 0) + w.sin()).abs() < 1e-13);
    }
}
