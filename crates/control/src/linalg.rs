//! Small dense square matrices for discretising a state-space controller at construction
//! (never used in the tick).
#![allow(clippy::needless_range_loop)] // index loops read as the matrix formulas they code

/// A dense `n x n` matrix, row-major.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Mat {
    pub(crate) n: usize,
    pub(crate) v: Vec<f64>,
}

impl Mat {
    pub(crate) fn zeros(n: usize) -> Self {
        Self {
            n,
            v: vec![0.0; n * n],
        }
    }

    pub(crate) fn identity(n: usize) -> Self {
        let mut m = Self::zeros(n);
        for i in 0..n {
            m.set(i, i, 1.0);
        }
        m
    }

    #[inline]
    pub(crate) fn get(&self, i: usize, j: usize) -> f64 {
        self.v[i * self.n + j]
    }

    #[inline]
    pub(crate) fn set(&mut self, i: usize, j: usize, x: f64) {
        self.v[i * self.n + j] = x;
    }

    pub(crate) fn mul(&self, o: &Mat) -> Mat {
        let n = self.n;
        let mut out = Mat::zeros(n);
        for i in 0..n {
            for k in 0..n {
                let a = self.get(i, k);
                if a == 0.0 {
                    continue;
                }
                for j in 0..n {
                    out.v[i * n + j] += a * o.get(k, j);
                }
            }
        }
        out
    }

    pub(crate) fn scale(&self, k: f64) -> Mat {
        Mat {
            n: self.n,
            v: self.v.iter().map(|x| x * k).collect(),
        }
    }

    pub(crate) fn add(&self, o: &Mat) -> Mat {
        Mat {
            n: self.n,
            v: self.v.iter().zip(&o.v).map(|(a, b)| a + b).collect(),
        }
    }

    pub(crate) fn transpose(&self) -> Mat {
        let mut t = Mat::zeros(self.n);
        for i in 0..self.n {
            for j in 0..self.n {
                t.set(j, i, self.get(i, j));
            }
        }
        t
    }

    /// The maximum absolute column sum.
    pub(crate) fn norm1(&self) -> f64 {
        (0..self.n)
            .map(|j| (0..self.n).map(|i| self.get(i, j).abs()).sum::<f64>())
            .fold(0.0, f64::max)
    }

    /// `e^A` by scaling and squaring with a Taylor series (the scaled norm is at most 1/2,
    /// so 30 terms are far beyond f64 precision).
    pub(crate) fn expm(&self) -> Mat {
        let norm = self.norm1();
        let mut s = 0_i32;
        while norm / 2f64.powi(s) > 0.5 && s < 1000 {
            s += 1;
        }
        let a = self.scale(1.0 / 2f64.powi(s));
        let mut sum = Mat::identity(self.n);
        let mut term = Mat::identity(self.n);
        for k in 1..=30 {
            term = term.mul(&a).scale(1.0 / k as f64);
            sum = sum.add(&term);
            if term.norm1() <= 1e-18 * sum.norm1() {
                break;
            }
        }
        for _ in 0..s {
            sum = sum.mul(&sum);
        }
        sum
    }

    /// Solves `self * x = b` by LU with partial pivoting; `None` when singular.
    pub(crate) fn solve(&self, b: &[f64]) -> Option<Vec<f64>> {
        let n = self.n;
        let mut a = self.v.clone();
        let mut x = b.to_vec();
        for col in 0..n {
            let piv =
                (col..n).max_by(|&i, &j| a[i * n + col].abs().total_cmp(&a[j * n + col].abs()))?;
            if a[piv * n + col] == 0.0 || !a[piv * n + col].is_finite() {
                return None;
            }
            if piv != col {
                for j in 0..n {
                    a.swap(col * n + j, piv * n + j);
                }
                x.swap(col, piv);
            }
            for i in col + 1..n {
                let f = a[i * n + col] / a[col * n + col];
                if f != 0.0 {
                    for j in col..n {
                        a[i * n + j] -= f * a[col * n + j];
                    }
                    x[i] -= f * x[col];
                }
            }
        }
        for i in (0..n).rev() {
            let mut acc = x[i];
            for j in i + 1..n {
                acc -= a[i * n + j] * x[j];
            }
            x[i] = acc / a[i * n + i];
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    }

    /// Solves `self * X = B` column by column.
    pub(crate) fn solve_mat(&self, b: &Mat) -> Option<Mat> {
        let n = self.n;
        let mut out = Mat::zeros(n);
        for j in 0..n {
            let col: Vec<f64> = (0..n).map(|i| b.get(i, j)).collect();
            let x = self.solve(&col)?;
            for i in 0..n {
                out.set(i, j, x[i]);
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expm_of_a_rotation_and_a_jordan_block() {
        // e^[[0, w], [-w, 0]] = [[cos w, sin w], [-sin w, cos w]].
        let w = 7.3;
        let m = Mat {
            n: 2,
            v: vec![0.0, w, -w, 0.0],
        };
        let e = m.expm();
        assert!((e.get(0, 0) - w.cos()).abs() < 1e-13);
        assert!((e.get(0, 1) - w.sin()).abs() < 1e-13);
        // e^[[a, 1], [0, a]] = e^a [[1, 1], [0, 1]].
        let a = -3.0;
        let j = Mat {
            n: 2,
            v: vec![a, 1.0, 0.0, a],
        };
        let e = j.expm();
        assert!((e.get(0, 1) - a.exp()).abs() < 1e-15);
        assert!((e.get(1, 0)).abs() < 1e-300);
    }

    #[test]
    fn solve_with_pivoting() {
        let m = Mat {
            n: 3,
            v: vec![0.0, 2.0, 1.0, 1.0, 1.0, 1.0, 4.0, -1.0, 2.0],
        };
        let x = [1.0, -2.0, 3.0];
        let b: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| m.get(i, j) * x[j]).sum())
            .collect();
        let s = m.solve(&b).unwrap();
        for i in 0..3 {
            assert!((s[i] - x[i]).abs() < 1e-14);
        }
        assert!(Mat::zeros(2).solve(&[1.0, 1.0]).is_none());
    }
}
