//! Dense matrices for the once-at-load discretisation (never used in a tick): nalgebra's
//! `DMatrix`, the one matrix type of the workspace, with the two operations it lacks here.

use nalgebra::{Complex as NaComplex, DMatrix};

use crate::Complex;

/// A dense real matrix.
pub type Mat = DMatrix<f64>;

/// Parlett-Reinsch balancing (nalgebra's, radix 2): returns `A' = D^-1 A D` and the
/// diagonal `d`, so that `B' = D^-1 B` and `C' = C D`.
pub(crate) fn balance(a: &Mat) -> (Mat, Vec<f64>) {
    let mut m = a.clone();
    let d = nalgebra::linalg::balancing::balance_parlett_reinsch(&mut m);
    (m, d.iter().copied().collect())
}

/// Solves `(z I - a) x = b` for complex `z` (LU with partial pivoting); `None` when singular.
pub(crate) fn solve_shifted(a: &Mat, z: Complex, b: &[f64]) -> Option<Vec<Complex>> {
    let n = a.nrows();
    let zc = NaComplex::new(z.re, z.im);
    let m = DMatrix::from_fn(n, n, |i, j| {
        let v = NaComplex::new(-a[(i, j)], 0.0);
        if i == j {
            v + zc
        } else {
            v
        }
    });
    let rhs = nalgebra::DVector::from_iterator(n, b.iter().map(|v| NaComplex::new(*v, 0.0)));
    let x = m.lu().solve(&rhs)?;
    let out: Vec<Complex> = x.iter().map(|c| Complex::new(c.re, c.im)).collect();
    out.iter().all(|c| c.is_finite()).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expm_of_a_rotation() {
        let w = 3.0_f64;
        let mut m = Mat::zeros(2, 2);
        m[(0, 1)] = w;
        m[(1, 0)] = -w;
        let e = m.exp();
        assert!((e[(0, 0)] - w.cos()).abs() < 1e-13);
        assert!((e[(0, 1)] - w.sin()).abs() < 1e-13);
        assert!((e[(1, 0)] + w.sin()).abs() < 1e-13);
    }

    #[test]
    fn balancing_is_a_similarity_and_the_shifted_solve_inverts() {
        let mut a = Mat::zeros(3, 3);
        a[(0, 0)] = -1.0;
        a[(0, 1)] = 1e6;
        a[(1, 2)] = 1.0;
        a[(2, 0)] = -1e-6;
        a[(2, 2)] = -3.0;
        let (ab, d) = balance(&a);
        for i in 0..3 {
            for j in 0..3 {
                let back = ab[(i, j)] * d[i] / d[j];
                assert!((back - a[(i, j)]).abs() <= 1e-12 * a[(i, j)].abs().max(1.0));
            }
        }
        let z = Complex::new(0.5, 2.0);
        let b = [1.0, -2.0, 0.25];
        let x = solve_shifted(&a, z, &b).unwrap();
        for i in 0..3 {
            let mut r = z * x[i] - Complex::real(b[i]);
            for (j, xj) in x.iter().enumerate() {
                r = r - *xj * a[(i, j)];
            }
            assert!(r.abs() < 1e-9, "row {i}: {r:?}");
        }
    }
}
