//! Small dense algebra on top of nalgebra: block assembly, the matrix sign function, the
//! continuous algebraic Riccati equation, Lyapunov equations, spectral helpers.

use nalgebra::{Complex, DMatrix};

/// Dense real matrix used throughout the crate.
pub type Mat = DMatrix<f64>;

/// Why a Riccati or Lyapunov solve failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RiccatiError {
    /// The Hamiltonian has eigenvalues on (or numerically at) the imaginary axis: the sign
    /// iteration hit a singular iterate or did not converge.
    #[error("the Hamiltonian has eigenvalues on the imaginary axis ({0})")]
    ImaginaryAxisEigenvalues(&'static str),
    /// The stable invariant subspace is not the graph of a matrix (X1 singular): no finite
    /// stabilising solution.
    #[error("no finite stabilising solution (X1 singular, rcond {rcond:.3e})")]
    NoFiniteSolution {
        /// Reciprocal condition of [X1; X2]'s basis system.
        rcond: f64,
    },
    /// The computed solution does not stabilise A - G X.
    #[error("the solution does not stabilise A - G X (max real part {max_real:.3e})")]
    NotStabilising {
        /// Largest real part of the eigenvalues of A - G X.
        max_real: f64,
    },
    /// The relative residual of the equation stayed too large.
    #[error("Riccati residual too large: {residual:.3e} (relative)")]
    Residual {
        /// Relative residual ||A'X + XA - XGX + Q|| / (||A'X|| + ||XA|| + ||XGX|| + ||Q||).
        residual: f64,
    },
    /// The Lyapunov (Kronecker) system is singular: M and -M share an eigenvalue.
    #[error("singular Lyapunov equation")]
    SingularLyapunov,
}

/// Assembles a block matrix from rows of blocks. Every block of a row must have the same
/// number of rows and every block column the same number of columns (zero-size blocks are
/// allowed and take their size from the others).
pub fn blocks(rows: &[&[&Mat]]) -> Mat {
    let nr: Vec<usize> = rows
        .iter()
        .map(|r| r.iter().map(|b| b.nrows()).max().unwrap_or(0))
        .collect();
    let ncols = rows.first().map_or(0, |r| r.len());
    let nc: Vec<usize> = (0..ncols)
        .map(|j| rows.iter().map(|r| r[j].ncols()).max().unwrap_or(0))
        .collect();
    let mut out = Mat::zeros(nr.iter().sum(), nc.iter().sum());
    let mut i0 = 0;
    for (i, r) in rows.iter().enumerate() {
        let mut j0 = 0;
        for (j, b) in r.iter().enumerate() {
            if b.nrows() == nr[i] && b.ncols() == nc[j] && nr[i] > 0 && nc[j] > 0 {
                out.view_mut((i0, j0), (nr[i], nc[j])).copy_from(*b);
            }
            j0 += nc[j];
        }
        i0 += nr[i];
    }
    out
}

/// Block-diagonal matrix.
pub fn blkdiag(a: &Mat, b: &Mat) -> Mat {
    let mut out = Mat::zeros(a.nrows() + b.nrows(), a.ncols() + b.ncols());
    out.view_mut((0, 0), a.shape()).copy_from(a);
    out.view_mut(a.shape(), b.shape()).copy_from(b);
    out
}

/// Complex eigenvalues of a square real matrix (empty for a 0x0 matrix): diagonal balancing,
/// Hessenberg reduction, then the Francis double-shift QR iteration with exceptional shifts
/// (nalgebra's own Schur iteration can fail to converge on the badly scaled matrices met
/// here). Entries that are not finite give NaN eigenvalues.
pub fn eigenvalues(a: &Mat) -> Vec<Complex<f64>> {
    let n = a.nrows();
    if n == 0 {
        return Vec::new();
    }
    if !a.iter().all(|x| x.is_finite()) {
        return vec![Complex::new(f64::NAN, f64::NAN); n];
    }
    let mut b = a.clone();
    balance_matrix(&mut b);
    let mut h = if n > 2 { b.hessenberg().h() } else { b };
    hqr(&mut h).unwrap_or_else(|| vec![Complex::new(f64::NAN, f64::NAN); n])
}

/// Diagonal similarity balancing (row and column norms equalised, powers of two).
fn balance_matrix(a: &mut Mat) {
    let n = a.nrows();
    for _ in 0..100 {
        let mut done = true;
        for i in 0..n {
            let mut r = 0.0;
            let mut c = 0.0;
            for j in 0..n {
                if j != i {
                    r += a[(i, j)].abs();
                    c += a[(j, i)].abs();
                }
            }
            if r == 0.0 || c == 0.0 {
                continue;
            }
            let f = 2f64.powi(((c / r).sqrt()).log2().round() as i32);
            if f != 1.0 && (r * f + c / f) < 0.95 * (r + c) {
                done = false;
                for j in 0..n {
                    a[(i, j)] *= f;
                    a[(j, i)] /= f;
                }
            }
        }
        if done {
            break;
        }
    }
}

/// Eigenvalues of an upper Hessenberg matrix by the double-shift QR iteration (the classic
/// EISPACK `hqr` scheme). None if an eigenvalue needs more than 60 iterations.
#[allow(clippy::many_single_char_names)]
fn hqr(a: &mut Mat) -> Option<Vec<Complex<f64>>> {
    let n = a.nrows();
    let mut wr = vec![0.0; n];
    let mut wi = vec![0.0; n];
    let mut anorm = 0.0;
    for i in 0..n {
        for j in i.saturating_sub(1)..n {
            anorm += a[(i, j)].abs();
        }
    }
    let sign = |x: f64, y: f64| if y >= 0.0 { x.abs() } else { -x.abs() };
    let mut nn = n as isize - 1;
    let mut t = 0.0;
    let (mut p, mut q, mut r, mut s, mut w, mut x, mut y, mut z);
    while nn >= 0 {
        let mut its = 0;
        loop {
            let nu = nn as usize;
            let mut l = nu;
            while l >= 1 {
                s = a[(l - 1, l - 1)].abs() + a[(l, l)].abs();
                if s == 0.0 {
                    s = anorm;
                }
                if a[(l, l - 1)].abs() + s == s {
                    a[(l, l - 1)] = 0.0;
                    break;
                }
                l -= 1;
            }
            x = a[(nu, nu)];
            if l == nu {
                wr[nu] = x + t;
                wi[nu] = 0.0;
                nn -= 1;
            } else {
                y = a[(nu - 1, nu - 1)];
                w = a[(nu, nu - 1)] * a[(nu - 1, nu)];
                if l == nu - 1 {
                    p = 0.5 * (y - x);
                    q = p * p + w;
                    z = q.abs().sqrt();
                    x += t;
                    if q >= 0.0 {
                        z = p + sign(z, p);
                        wr[nu - 1] = x + z;
                        wr[nu] = x + z;
                        if z != 0.0 {
                            wr[nu] = x - w / z;
                        }
                        wi[nu - 1] = 0.0;
                        wi[nu] = 0.0;
                    } else {
                        wr[nu - 1] = x + p;
                        wr[nu] = x + p;
                        wi[nu - 1] = z;
                        wi[nu] = -z;
                    }
                    nn -= 2;
                } else {
                    if its == 60 {
                        return None;
                    }
                    if its == 10 || its == 20 || its == 40 {
                        t += x;
                        for i in 0..=nu {
                            a[(i, i)] -= x;
                        }
                        s = a[(nu, nu - 1)].abs() + a[(nu - 1, nu - 2)].abs();
                        x = 0.75 * s;
                        y = x;
                        w = -0.4375 * s * s;
                    }
                    its += 1;
                    let mut m = nu - 2;
                    loop {
                        z = a[(m, m)];
                        r = x - z;
                        s = y - z;
                        p = (r * s - w) / a[(m + 1, m)] + a[(m, m + 1)];
                        q = a[(m + 1, m + 1)] - z - r - s;
                        r = a[(m + 2, m + 1)];
                        s = p.abs() + q.abs() + r.abs();
                        p /= s;
                        q /= s;
                        r /= s;
                        if m == l {
                            break;
                        }
                        let u = a[(m, m - 1)].abs() * (q.abs() + r.abs());
                        let v =
                            p.abs() * (a[(m - 1, m - 1)].abs() + z.abs() + a[(m + 1, m + 1)].abs());
                        if u + v == v {
                            break;
                        }
                        m -= 1;
                    }
                    for i in (m + 2)..=nu {
                        a[(i, i - 2)] = 0.0;
                        if i != m + 2 {
                            a[(i, i - 3)] = 0.0;
                        }
                    }
                    x = 0.0;
                    for k in m..nu {
                        if k != m {
                            p = a[(k, k - 1)];
                            q = a[(k + 1, k - 1)];
                            r = 0.0;
                            if k != nu - 1 {
                                r = a[(k + 2, k - 1)];
                            }
                            x = p.abs() + q.abs() + r.abs();
                            if x != 0.0 {
                                p /= x;
                                q /= x;
                                r /= x;
                            }
                        }
                        s = sign((p * p + q * q + r * r).sqrt(), p);
                        if s != 0.0 {
                            if k == m {
                                if l != m {
                                    a[(k, k - 1)] = -a[(k, k - 1)];
                                }
                            } else {
                                a[(k, k - 1)] = -s * x;
                            }
                            p += s;
                            x = p / s;
                            y = q / s;
                            z = r / s;
                            q /= p;
                            r /= p;
                            for j in k..=nu {
                                p = a[(k, j)] + q * a[(k + 1, j)];
                                if k != nu - 1 {
                                    p += r * a[(k + 2, j)];
                                    a[(k + 2, j)] -= p * z;
                                }
                                a[(k + 1, j)] -= p * y;
                                a[(k, j)] -= p * x;
                            }
                            let mmin = if nu < k + 3 { nu } else { k + 3 };
                            for i in l..=mmin {
                                p = x * a[(i, k)] + y * a[(i, k + 1)];
                                if k != nu - 1 {
                                    p += z * a[(i, k + 2)];
                                    a[(i, k + 2)] -= p * r;
                                }
                                a[(i, k + 1)] -= p * q;
                                a[(i, k)] -= p;
                            }
                        }
                    }
                }
            }
            if nn < 1 || (l as isize) >= nn - 1 {
                break;
            }
        }
    }
    Some(
        wr.iter()
            .zip(wi.iter())
            .map(|(&re, &im)| Complex::new(re, im))
            .collect(),
    )
}

/// Largest real part of the eigenvalues (negative infinity for an empty matrix).
pub fn max_real_eig(a: &Mat) -> f64 {
    eigenvalues(a)
        .iter()
        .map(|z| z.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Spectral radius.
pub fn spectral_radius(a: &Mat) -> f64 {
    eigenvalues(a).iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// Spectral radius of X Y for symmetric positive semidefinite X and Y: the largest
/// eigenvalue of the symmetric L' Y L with X = L L'.
pub fn spectral_radius_psd_product(x: &Mat, y: &Mat) -> f64 {
    if x.nrows() == 0 {
        return 0.0;
    }
    let e = sym(x).symmetric_eigen();
    let mut l = e.eigenvectors.clone();
    for j in 0..l.ncols() {
        let s = e.eigenvalues[j].max(0.0).sqrt();
        for i in 0..l.nrows() {
            l[(i, j)] *= s;
        }
    }
    let m = sym(&(l.transpose() * y * &l));
    m.symmetric_eigen()
        .eigenvalues
        .iter()
        .copied()
        .fold(0.0, f64::max)
}

/// Smallest eigenvalue of the symmetric part of `a`.
pub fn min_sym_eig(a: &Mat) -> f64 {
    if a.nrows() == 0 {
        return 0.0;
    }
    let s = (a + a.transpose()) * 0.5;
    s.symmetric_eigen()
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// Largest singular value (0 for an empty matrix).
pub fn sigma_max(a: &Mat) -> f64 {
    if a.nrows() == 0 || a.ncols() == 0 {
        return 0.0;
    }
    a.clone()
        .svd(false, false)
        .singular_values
        .iter()
        .copied()
        .fold(0.0, f64::max)
}

/// Symmetric part.
pub fn sym(a: &Mat) -> Mat {
    (a + a.transpose()) * 0.5
}

/// Inverse of a square matrix; a 0x0 matrix is its own inverse.
pub fn inv(a: &Mat) -> Option<Mat> {
    if a.nrows() == 0 {
        return Some(a.clone());
    }
    let r = a.clone().try_inverse()?;
    r.iter().all(|x| x.is_finite()).then_some(r)
}

/// Orthonormal basis of the orthogonal complement of the range of `u` (whose columns are
/// orthonormal), by Gram-Schmidt against the unit vectors.
pub fn orth_complement(u: &Mat) -> Mat {
    let n = u.nrows();
    let k = u.ncols();
    let mut basis: Vec<nalgebra::DVector<f64>> = (0..k).map(|j| u.column(j).into_owned()).collect();
    let mut extra = Vec::new();
    while basis.len() < n {
        // The unit vector with the largest residual against the current basis.
        let mut best: Option<(f64, nalgebra::DVector<f64>)> = None;
        for i in 0..n {
            let mut v = nalgebra::DVector::<f64>::zeros(n);
            v[i] = 1.0;
            for _ in 0..2 {
                for b in &basis {
                    let d = b.dot(&v);
                    v -= b * d;
                }
            }
            let nv = v.norm();
            if best.as_ref().is_none_or(|(bn, _)| nv > *bn) {
                best = Some((nv, v / nv.max(f64::MIN_POSITIVE)));
            }
        }
        match best {
            Some((_, v)) => {
                basis.push(v.clone());
                extra.push(v);
            }
            None => break,
        }
    }
    let mut out = Mat::zeros(n, extra.len());
    for (j, v) in extra.iter().enumerate() {
        out.set_column(j, v);
    }
    out
}

/// Matrix sign function by Newton's iteration with determinant scaling
/// (Z <- (c Z + (c Z)^-1) / 2, c = |det Z|^(-1/n)), switched off near convergence.
pub fn matrix_sign(h: &Mat) -> Result<Mat, RiccatiError> {
    let n = h.nrows();
    let mut z = h.clone();
    let mut scaling = true;
    let mut converged = false;
    for _ in 0..100 {
        let lu = z.clone().lu();
        let u = lu.u();
        let mut logdet = 0.0;
        for i in 0..n {
            let d = u[(i, i)].abs();
            if d == 0.0 || !d.is_finite() {
                return Err(RiccatiError::ImaginaryAxisEigenvalues("singular iterate"));
            }
            logdet += d.ln();
        }
        let zinv = lu
            .try_inverse()
            .ok_or(RiccatiError::ImaginaryAxisEigenvalues("singular iterate"))?;
        let c = if scaling {
            (-logdet / n as f64).exp()
        } else {
            1.0
        };
        let znew = (&z * c + zinv / c) * 0.5;
        let diff = (&znew - &z).norm();
        let nrm = znew.norm();
        z = znew;
        if !nrm.is_finite() {
            return Err(RiccatiError::ImaginaryAxisEigenvalues("diverged"));
        }
        if converged {
            break;
        }
        if diff <= 1e-13 * nrm {
            converged = true; // one more iteration, then stop
        } else if diff < 1e-2 * nrm {
            scaling = false;
        }
    }
    let err = (&z * &z - Mat::identity(n, n)).norm() / (n as f64).sqrt();
    if !converged || err > 1e-6 {
        return Err(RiccatiError::ImaginaryAxisEigenvalues("no convergence"));
    }
    Ok(z)
}

/// Solves M X + X M' + Q = 0 by the Kronecker form (small n only).
pub fn lyapunov(m: &Mat, q: &Mat) -> Result<Mat, RiccatiError> {
    let n = m.nrows();
    if n == 0 {
        return Ok(Mat::zeros(0, 0));
    }
    let n2 = n * n;
    let mut k = Mat::zeros(n2, n2);
    for j in 0..n {
        for i in 0..n {
            let row = j * n + i;
            for kk in 0..n {
                // (I kron M): X[kk, j] -> M[i, kk]
                k[(row, j * n + kk)] += m[(i, kk)];
                // (M kron I): X[i, l] -> M[j, l]
                k[(row, kk * n + i)] += m[(j, kk)];
            }
        }
    }
    let rhs = nalgebra::DVector::from_iterator(n2, q.iter().map(|x| -x));
    let sol = k.lu().solve(&rhs).ok_or(RiccatiError::SingularLyapunov)?;
    if !sol.iter().all(|x| x.is_finite()) {
        return Err(RiccatiError::SingularLyapunov);
    }
    Ok(Mat::from_column_slice(n, n, sol.as_slice()))
}

/// Residual A'X + XA - XGX + Q.
pub fn care_residual(a: &Mat, g: &Mat, q: &Mat, x: &Mat) -> Mat {
    a.transpose() * x + x * a - x * g * x + q
}

fn rel_residual(a: &Mat, g: &Mat, q: &Mat, x: &Mat) -> f64 {
    let r = care_residual(a, g, q, x).norm();
    let scale = (a.transpose() * x).norm() * 2.0 + (x * g * x).norm() + q.norm();
    if scale == 0.0 {
        r
    } else {
        r / scale
    }
}

/// The stabilising solution X of A'X + XA - XGX + Q = 0 (G, Q symmetric, G may be indefinite),
/// such that A - G X is stable: sign function of the Hamiltonian [A -G; -Q -A'], the graph of
/// its stable subspace by least squares, then Newton (Kleinman) refinement steps.
pub fn care(a: &Mat, g: &Mat, q: &Mat) -> Result<Mat, RiccatiError> {
    let n = a.nrows();
    if n == 0 {
        return Ok(Mat::zeros(0, 0));
    }
    let mg = -g;
    let mq = -q;
    let mat = -a.transpose();
    let h = blocks(&[&[a, &mg], &[&mq, &mat]]);
    let w = matrix_sign(&h)?;
    let eye = Mat::identity(n, n);
    let w11 = w.view((0, 0), (n, n)).into_owned();
    let w12 = w.view((0, n), (n, n)).into_owned();
    let w21 = w.view((n, 0), (n, n)).into_owned();
    let w22 = w.view((n, n), (n, n)).into_owned();
    let lhs = blocks(&[&[&w12], &[&(w22 + &eye)]]);
    let rhs = -blocks(&[&[&(w11 + &eye)], &[&w21]]);
    let svd = lhs.svd(true, true);
    let smax = svd.singular_values.iter().copied().fold(0.0, f64::max);
    let smin = svd
        .singular_values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let rcond = if smax > 0.0 { smin / smax } else { 0.0 };
    if rcond < 1e-13 {
        return Err(RiccatiError::NoFiniteSolution { rcond });
    }
    let mut x = svd
        .solve(&rhs, 0.0)
        .map_err(|_| RiccatiError::NoFiniteSolution { rcond })?;
    x = sym(&x);
    if !x.iter().all(|v| v.is_finite()) {
        return Err(RiccatiError::NoFiniteSolution { rcond });
    }
    // Newton refinement: (A - G X)' D + D (A - G X) = -R(X).
    let mut res = rel_residual(a, g, q, &x);
    for _ in 0..4 {
        if res < 1e-14 {
            break;
        }
        let ac = a - g * &x;
        let r = care_residual(a, g, q, &x);
        let Ok(d) = lyapunov(&ac.transpose(), &r) else {
            break;
        };
        let xn = sym(&(&x + d));
        let rn = rel_residual(a, g, q, &xn);
        if rn < res {
            x = xn;
            res = rn;
        } else {
            break;
        }
    }
    if res > 1e-8 {
        return Err(RiccatiError::Residual { residual: res });
    }
    let max_real = max_real_eig(&(a - g * &x));
    if max_real >= 0.0 {
        return Err(RiccatiError::NotStabilising { max_real });
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_of_diagonalisable_matrix() {
        // T diag(-3, 2, -0.001) T^-1 has sign T diag(-1, 1, -1) T^-1.
        let t = Mat::from_row_slice(3, 3, &[1.0, 2.0, 0.0, 0.0, 1.0, 3.0, 1.0, 0.0, 1.0]);
        let ti = inv(&t).expect("invertible");
        let d = Mat::from_diagonal(&nalgebra::DVector::from_vec(vec![-3.0, 2.0, -0.001]));
        let s = Mat::from_diagonal(&nalgebra::DVector::from_vec(vec![-1.0, 1.0, -1.0]));
        let got = matrix_sign(&(&t * d * &ti)).expect("sign");
        assert!((got - &t * s * &ti).amax() < 1e-10);
    }

    #[test]
    fn eigenvalues_of_badly_scaled_matrix() {
        // Companion matrix of (s + 1e-3)(s + 3976)(s^2 + 54 s + 1.36e7).
        let mut p = selfsense_dsp::Poly::one();
        for f in [vec![1.0, 1e-3], vec![1.0, 3976.0], vec![1.0, 54.0, 1.36e7]] {
            p = p.mul(&selfsense_dsp::Poly(f));
        }
        let p = p.0;
        let mut c = Mat::zeros(4, 4);
        for j in 0..4 {
            c[(0, j)] = -p[j + 1];
        }
        for i in 1..4 {
            c[(i, i - 1)] = 1.0;
        }
        let mut ev = eigenvalues(&c);
        ev.sort_by(|a, b| a.norm().total_cmp(&b.norm()));
        assert!((ev[0].re + 1e-3).abs() < 1e-9, "{ev:?}");
        assert!((ev[3].re + 3976.0).abs() < 1e-6, "{ev:?}");
        let wd = (1.36e7f64 - 729.0).sqrt();
        for e in &ev[1..3] {
            assert!(
                (e.re + 27.0).abs() < 1e-6 && (e.im.abs() - wd).abs() < 1e-6,
                "{ev:?}"
            );
        }
    }

    #[test]
    fn sign_fails_on_imaginary_axis() {
        let h = Mat::from_row_slice(2, 2, &[0.0, 1.0, -1.0, 0.0]);
        assert!(matrix_sign(&h).is_err());
    }

    #[test]
    fn scalar_riccati() {
        // a x + x a - g x^2 + q = 0 with a = 1, g = 1, q = 3: x = 3 (stabilising: 1 - 3 < 0).
        let x = care(
            &Mat::from_element(1, 1, 1.0),
            &Mat::from_element(1, 1, 1.0),
            &Mat::from_element(1, 1, 3.0),
        )
        .expect("care");
        assert!((x[(0, 0)] - 3.0).abs() < 1e-12);
    }

    #[test]
    fn double_integrator_lqr() {
        // A = [0 1; 0 0], B = [0; 1], Q = I, R = 1: X = [sqrt3 1; 1 sqrt3].
        let a = Mat::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let g = Mat::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 1.0]);
        let q = Mat::identity(2, 2);
        let x = care(&a, &g, &q).expect("care");
        let s3 = 3f64.sqrt();
        let want = Mat::from_row_slice(2, 2, &[s3, 1.0, 1.0, s3]);
        assert!((x - want).amax() < 1e-12);
    }

    /// An H-infinity-like Riccati equation: eigenvalues from -1e-3 to -8e4 and an indefinite
    /// G = B2 B2' - B1 B1' / gamma^2. Reference X from scipy (ordered Schur of the
    /// Hamiltonian, residual 7e-11).
    fn hinf_like(gamma: f64) -> (Mat, Mat, Mat) {
        let a = Mat::from_row_slice(
            3,
            3,
            &[-1e-3, 0.0, 0.0, 1.0, -54.0, -3688.0, 0.0, 3688.0, -8e4],
        );
        let b1 = Mat::from_row_slice(3, 1, &[1.0, 0.0, 1.0]);
        let b2 = Mat::from_row_slice(3, 1, &[1.0, 100.0, 1.0]);
        let g = &b2 * b2.transpose() - &b1 * b1.transpose() / (gamma * gamma);
        let c = Mat::from_row_slice(1, 3, &[1.0, 0.5, 0.0]);
        (a, g, c.transpose() * c)
    }

    #[test]
    fn badly_scaled_indefinite_riccati_matches_scipy() {
        let (a, g, q) = hinf_like(1.0);
        let x = care(&a, &g, &q).expect("care");
        let want = Mat::from_row_slice(
            3,
            3,
            &[
                4.078_061_605_311_3,
                1.201_339_937_392_353e-3,
                -5.524_882_596_212_583e-5,
                1.201_339_937_392_353e-3,
                5.521_006_453_055_414e-4,
                -2.537_894_920_224_445e-5,
                -5.524_882_596_212_583e-5,
                -2.537_894_920_224_445e-5,
                1.169_927_587_401_708e-6,
            ],
        );
        for (got, w) in x.iter().zip(want.iter()) {
            assert!((got - w).abs() <= 1e-7 * w.abs() + 1e-12, "{got} vs {w}");
        }
        assert!(rel_residual(&a, &g, &q, &x) < 1e-12);
        // Closed-loop eigenvalue nearest the axis: -0.0206 (scipy).
        assert!((max_real_eig(&(&a - &g * &x)) + 0.020648785).abs() < 1e-6);
    }

    #[test]
    fn indefinite_riccati_without_stabilising_solution_is_refused() {
        // gamma = 0.3: scipy's ordered Schur finds only 2 stable eigenvalues of 6.
        let (a, g, q) = hinf_like(0.3);
        assert!(care(&a, &g, &q).is_err());
    }

    #[test]
    fn lyapunov_known_solution() {
        // M = diag(-1, -2), Q = [2 3; 3 4]: X_ij = Q_ij / -(m_i + m_j).
        let m = Mat::from_row_slice(2, 2, &[-1.0, 0.0, 0.0, -2.0]);
        let q = Mat::from_row_slice(2, 2, &[2.0, 3.0, 3.0, 4.0]);
        let x = lyapunov(&m, &q).expect("lyap");
        let want = Mat::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        assert!((x - want).amax() < 1e-14);
    }
}
