//! Continuous-time state-space systems (small, dense).

use nalgebra::{Complex, DMatrix};

use crate::linalg::{blkdiag, blocks, eigenvalues, inv, Mat};

/// A continuous-time system x' = A x + B u, y = C x + D u.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    /// State matrix, n x n.
    pub a: Mat,
    /// Input matrix, n x m.
    pub b: Mat,
    /// Output matrix, p x n.
    pub c: Mat,
    /// Feedthrough, p x m.
    pub d: Mat,
}

/// The input and output blocks of a generalized plant (see [`StateSpace::blocks`]): w and u
/// the exogenous and control inputs, z and y the performance outputs and the measurements.
#[derive(Debug, Clone, PartialEq)]
pub struct Blocks {
    /// w to the state.
    pub b1: Mat,
    /// u to the state.
    pub b2: Mat,
    /// The state to z.
    pub c1: Mat,
    /// The state to y.
    pub c2: Mat,
    /// w to z.
    pub d11: Mat,
    /// u to z.
    pub d12: Mat,
    /// w to y.
    pub d21: Mat,
    /// u to y.
    pub d22: Mat,
}

impl StateSpace {
    /// A static SISO gain (no state).
    pub fn gain(k: f64) -> Self {
        Self {
            a: Mat::zeros(0, 0),
            b: Mat::zeros(0, 1),
            c: Mat::zeros(1, 0),
            d: Mat::from_element(1, 1, k),
        }
    }

    /// Number of states.
    pub fn order(&self) -> usize {
        self.a.nrows()
    }

    /// `other` followed by `self` (u -> other -> self -> y).
    pub fn series_after(&self, other: &StateSpace) -> StateSpace {
        let bc = &self.b * &other.c;
        let z = Mat::zeros(other.order(), self.order());
        StateSpace {
            a: blocks(&[&[&other.a, &z], &[&bc, &self.a]]),
            b: blocks(&[&[&other.b], &[&(&self.b * &other.d)]]),
            c: blocks(&[&[&(&self.d * &other.c), &self.c]]),
            d: &self.d * &other.d,
        }
    }

    /// Parallel sum of two systems with the same inputs and outputs.
    pub fn parallel(&self, other: &StateSpace) -> StateSpace {
        StateSpace {
            a: blkdiag(&self.a, &other.a),
            b: blocks(&[&[&self.b], &[&other.b]]),
            c: blocks(&[&[&self.c, &other.c]]),
            d: &self.d + &other.d,
        }
    }

    /// Applies the state transformation x = T z (T invertible).
    pub fn transform(&self, t: &Mat, tinv: &Mat) -> StateSpace {
        StateSpace {
            a: tinv * &self.a * t,
            b: tinv * &self.b,
            c: &self.c * t,
            d: self.d.clone(),
        }
    }

    /// Diagonal balancing of the states (Osborne iteration with powers of two), so that each
    /// state's row (A off-diagonal and B) and column (A off-diagonal and C) have similar norms.
    /// Returns the scaling s (new state = diag(s) old state).
    #[allow(clippy::needless_range_loop)]
    pub fn balance(&mut self) -> Vec<f64> {
        let n = self.order();
        let mut scale = vec![1.0; n];
        for _ in 0..100 {
            let mut changed = false;
            for i in 0..n {
                let mut r = 0.0;
                let mut c = 0.0;
                for j in 0..n {
                    if j != i {
                        r += self.a[(i, j)].abs();
                        c += self.a[(j, i)].abs();
                    }
                }
                r += self.b.row(i).iter().map(|x| x.abs()).sum::<f64>();
                c += self.c.column(i).iter().map(|x| x.abs()).sum::<f64>();
                if r == 0.0 || c == 0.0 {
                    continue;
                }
                // s_i scales row i by s_i and column i by 1/s_i: want s r = c / s.
                let want = (c / r).sqrt();
                let f = 2f64.powi(want.log2().round() as i32);
                if f != 1.0 && (r * f + c / f) < 0.95 * (r + c) {
                    changed = true;
                    scale[i] *= f;
                    for j in 0..n {
                        self.a[(i, j)] *= f;
                        self.a[(j, i)] /= f;
                    }
                    for j in 0..self.b.ncols() {
                        self.b[(i, j)] *= f;
                    }
                    for j in 0..self.c.nrows() {
                        self.c[(j, i)] /= f;
                    }
                }
            }
            if !changed {
                break;
            }
        }
        scale
    }

    /// Frequency response C (sI - A)^-1 B + D.
    pub fn eval(&self, s: Complex<f64>) -> Option<DMatrix<Complex<f64>>> {
        let n = self.order();
        let cx = |m: &Mat| m.map(|x| Complex::new(x, 0.0));
        let d = cx(&self.d);
        if n == 0 {
            return Some(d);
        }
        let m = DMatrix::<Complex<f64>>::identity(n, n) * s - cx(&self.a);
        let x = m.lu().solve(&cx(&self.b))?;
        Some(cx(&self.c) * x + d)
    }

    /// SISO frequency response.
    pub fn eval_siso(&self, s: Complex<f64>) -> Option<Complex<f64>> {
        self.eval(s).map(|m| m[(0, 0)])
    }

    /// Poles (eigenvalues of A).
    pub fn poles(&self) -> Vec<Complex<f64>> {
        eigenvalues(&self.a)
    }

    /// Static gain -C A^-1 B + D (SISO); None if A is singular.
    pub fn dc_gain(&self) -> Option<f64> {
        if self.order() == 0 {
            return Some(self.d[(0, 0)]);
        }
        let x = self.a.clone().lu().solve(&self.b)?;
        Some(self.d[(0, 0)] - (&self.c * x)[(0, 0)])
    }

    /// Relative degree of a SISO system and its leading (high-frequency) coefficient: D if
    /// D is significant, else the first significant Markov parameter C A^(k-1) B.
    pub fn relative_degree(&self) -> (usize, f64) {
        let n = self.order();
        let d = self.d[(0, 0)];
        let anorm = self.a.norm().max(f64::MIN_POSITIVE);
        let scale = self.b.norm() * self.c.norm();
        // Compare each Markov parameter with the scale it would have at frequency ||A||.
        if d.abs() > 1e-11 * scale / anorm || n == 0 {
            return (0, d);
        }
        let mut v = self.b.clone();
        for k in 1..=n {
            let m = (&self.c * &v)[(0, 0)];
            if m.abs() > 1e-11 * scale * anorm.powi(k as i32 - 1) {
                return (k, m);
            }
            v = &self.a * v;
        }
        (n, 0.0)
    }

    /// Transmission zeros of a SISO system: eigenvalues of A - B C / D when biproper,
    /// otherwise the finite eigenvalues of the pencil ([A B; C D], [I 0; 0 0]) through a
    /// shift-and-invert.
    pub fn zeros_siso(&self) -> Vec<Complex<f64>> {
        let n = self.order();
        let (r, lead) = self.relative_degree();
        if n == 0 || lead == 0.0 {
            return Vec::new();
        }
        if r == 0 {
            return eigenvalues(&(&self.a - &self.b * &self.c / lead));
        }
        let nz = n - r;
        if nz == 0 {
            return Vec::new();
        }
        let m = blocks(&[&[&self.a, &self.b], &[&self.c, &self.d]]);
        let mut e = Mat::zeros(n + 1, n + 1);
        for i in 0..n {
            e[(i, i)] = 1.0;
        }
        let anorm = self.a.norm().max(1.0);
        for k in 0..8 {
            let sigma = anorm * (0.3719 + 0.613 * k as f64);
            let Some(mi) = inv(&(&m - &e * sigma)) else {
                continue;
            };
            let mut mu = eigenvalues(&(mi * &e));
            mu.sort_by(|a, b| b.norm().total_cmp(&a.norm()));
            return mu
                .iter()
                .take(nz)
                .map(|u| Complex::new(sigma, 0.0) + Complex::new(1.0, 0.0) / u)
                .collect();
        }
        Vec::new()
    }

    /// The blocks of a plant P = [A B1 B2; C1 D11 D12; C2 D21 D22] whose last `ny` outputs
    /// are the measurements and last `nu` inputs the control inputs.
    ///
    /// # Panics
    /// If the plant has fewer than `ny` outputs or `nu` inputs.
    pub fn blocks(&self, ny: usize, nu: usize) -> Blocks {
        let (p, m) = self.d.shape();
        let (nz, nw) = (p - ny, m - nu);
        Blocks {
            b1: self.b.columns(0, nw).into_owned(),
            b2: self.b.columns(nw, nu).into_owned(),
            c1: self.c.rows(0, nz).into_owned(),
            c2: self.c.rows(nz, ny).into_owned(),
            d11: self.d.view((0, 0), (nz, nw)).into_owned(),
            d12: self.d.view((0, nw), (nz, nu)).into_owned(),
            d21: self.d.view((nz, 0), (ny, nw)).into_owned(),
            d22: self.d.view((nz, nw), (ny, nu)).into_owned(),
        }
    }

    /// Lower LFT of a plant P = [A B1 B2; C1 D11 D12; C2 D21 D22] (split by `nu` control
    /// inputs and `ny` measurements) with the controller K (u = K y). None if I - D22 DK is
    /// singular.
    pub fn lower_lft(&self, k: &StateSpace, ny: usize, nu: usize) -> Option<StateSpace> {
        let n = self.order();
        let (p, m) = self.d.shape();
        let (nz, nw) = (p - ny, m - nu);
        let Blocks {
            b1,
            b2,
            c1,
            c2,
            d11,
            d12,
            d21,
            d22,
        } = self.blocks(ny, nu);
        // y = C2 x + D21 w + D22 u, u = CK xk + DK y
        // => u = M^-1 (DK C2 x + CK xk + DK D21 w), M = I - DK D22.
        let mi = inv(&(Mat::identity(nu, nu) - &k.d * &d22))?;
        let cu = &mi * blocks(&[&[&(&k.d * &c2), &k.c]]);
        let du = &mi * &k.d * &d21;
        // y = [C2 0] xc + D21 w + D22 u
        let zk = Mat::zeros(ny, k.order());
        let cy = blocks(&[&[&c2, &zk]]) + &d22 * &cu;
        let dy = &d21 + &d22 * &du;
        let z1 = Mat::zeros(n, k.order());
        let z2 = Mat::zeros(k.order(), n);
        let a0 = blocks(&[&[&self.a, &z1], &[&z2, &k.a]]);
        let bu = blocks(&[&[&b2], &[&Mat::zeros(k.order(), nu)]]);
        let by = blocks(&[&[&Mat::zeros(n, ny)], &[&k.b]]);
        let a = a0 + &bu * &cu + &by * &cy;
        let b = blocks(&[&[&b1], &[&Mat::zeros(k.order(), nw)]]) + &bu * &du + &by * &dy;
        let zc = Mat::zeros(nz, k.order());
        let c = blocks(&[&[&c1, &zc]]) + &d12 * &cu;
        let d = &d11 + &d12 * &du;
        Some(StateSpace { a, b, c, d })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lft_with_static_gain_is_feedback() {
        // P: z = G u + w, y = -(G u + w) ... use G = 1/(s+1): closed loop with u = k y.
        let g = StateSpace {
            a: Mat::from_element(1, 1, -1.0),
            b: Mat::from_element(1, 1, 1.0),
            c: Mat::from_element(1, 1, 1.0),
            d: Mat::zeros(1, 1),
        };
        // P = [A, 0, B; C, 1, 0; -C, 1, 0]: z = C x + w? Simple check: z = y_plant, y = w - y_plant.
        let p = StateSpace {
            a: g.a.clone(),
            b: blocks(&[&[&Mat::zeros(1, 1), &g.b]]),
            c: blocks(&[&[&g.c], &[&(-&g.c)]]),
            d: Mat::from_row_slice(2, 2, &[0.0, 0.0, 1.0, 0.0]),
        };
        let cl = p.lower_lft(&StateSpace::gain(4.0), 1, 1).expect("lft");
        // T = 4/(s+5): DC 0.8, pole -5.
        assert!((cl.dc_gain().expect("dc") - 0.8).abs() < 1e-12);
        assert!((cl.poles()[0].re + 5.0).abs() < 1e-12);
    }
}
