//! Least squares, non-negative least squares (Lawson-Hanson) and Levenberg-Marquardt.

use nalgebra::{DMatrix, DVector};

/// Minimum-norm least squares `min |A x - b|` through the SVD (columns scaled to unit norm
/// first, singular values below `1e-12` of the largest dropped).
pub fn lstsq(a: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    let n = a.ncols();
    let (an, scale) = unit_columns(a);
    let svd = an.svd(true, true);
    let smax = svd.singular_values.iter().fold(0.0_f64, |m, v| m.max(*v));
    let x = svd
        .solve(b, 1e-12 * smax.max(f64::MIN_POSITIVE))
        .unwrap_or_else(|_| DVector::zeros(n));
    DVector::from_iterator(n, x.iter().zip(&scale).map(|(v, s)| v / s))
}

/// `a` with every non-zero column scaled to unit norm, and the norms (1 for a zero column):
/// `a = an * diag(scale)`.
pub fn unit_columns(a: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let scale: Vec<f64> = (0..a.ncols())
        .map(|j| {
            let s = a.column(j).norm();
            if s > 0.0 {
                s
            } else {
                1.0
            }
        })
        .collect();
    let mut an = a.clone();
    for (j, s) in scale.iter().enumerate() {
        an.column_mut(j).unscale_mut(*s);
    }
    (an, scale)
}

/// Lawson-Hanson non-negative least squares: `min |A x - b|` with `x_j >= 0` for every j
/// where `free[j]` is false (free variables are unconstrained).
pub fn nnls(a: &DMatrix<f64>, b: &DVector<f64>, free: &[bool]) -> DVector<f64> {
    let n = a.ncols();
    // Work on the triangular factor: |A x - b|^2 = |R x - Q^T b|^2 + const.
    let (r, qb) = if a.nrows() > n {
        let qr = a.clone().qr();
        let r = qr.r();
        let qb = qr.q().transpose() * b;
        (r, qb)
    } else {
        (a.clone(), b.clone())
    };
    let mut passive: Vec<bool> = free.to_vec();
    let mut x = DVector::zeros(n);
    let solve_passive = |passive: &[bool]| -> DVector<f64> {
        let idx: Vec<usize> = (0..n).filter(|j| passive[*j]).collect();
        let mut z = DVector::zeros(n);
        if idx.is_empty() {
            return z;
        }
        let sub = DMatrix::from_fn(r.nrows(), idx.len(), |i, k| r[(i, idx[k])]);
        let s = lstsq(&sub, &qb);
        for (k, j) in idx.iter().enumerate() {
            z[*j] = s[k];
        }
        z
    };
    // Start from the free variables alone.
    if passive.iter().any(|p| *p) {
        x = solve_passive(&passive);
    }
    let tol = 1e-12 * (r.norm() * qb.norm()).max(f64::MIN_POSITIVE);
    for _outer in 0..(3 * n + 10) {
        let w = r.transpose() * (&qb - &r * &x);
        // The most promising constrained variable out of the passive set.
        let mut best = None;
        for j in 0..n {
            if !passive[j] && w[j] > tol && best.is_none_or(|(_, v)| w[j] > v) {
                best = Some((j, w[j]));
            }
        }
        let Some((j, _)) = best else { break };
        passive[j] = true;
        for _inner in 0..(3 * n + 10) {
            let z = solve_passive(&passive);
            let bad: Vec<usize> = (0..n)
                .filter(|k| passive[*k] && !free[*k] && z[*k] <= 0.0)
                .collect();
            if bad.is_empty() {
                x = z;
                break;
            }
            let mut step = 1.0_f64;
            for k in &bad {
                let d = x[*k] - z[*k];
                if d > 0.0 {
                    step = step.min(x[*k] / d);
                }
            }
            x = &x + (&z - &x) * step;
            for k in 0..n {
                if passive[k] && !free[k] && x[k] <= 1e-300 {
                    passive[k] = false;
                    x[k] = 0.0;
                }
            }
        }
    }
    x
}

/// What a Levenberg-Marquardt run ended with.
#[derive(Debug, Clone)]
pub struct LmResult {
    /// The parameters.
    pub theta: Vec<f64>,
    /// Half the sum of squared residuals.
    pub cost: f64,
    /// Iterations taken.
    pub iterations: usize,
}

/// Levenberg-Marquardt on `residual(theta)` (None: the parameters are not admissible, e.g.
/// an unstable filter), forward-difference Jacobian.
pub fn levenberg_marquardt(
    residual: &dyn Fn(&[f64]) -> Option<Vec<f64>>,
    theta0: &[f64],
    max_iter: usize,
) -> Option<LmResult> {
    let n = theta0.len();
    let mut theta = theta0.to_vec();
    let mut r = residual(&theta)?;
    let mut cost = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
    let mut lambda = 1e-3;
    let mut it = 0;
    while it < max_iter {
        it += 1;
        let m = r.len();
        let mut jac = DMatrix::zeros(m, n);
        for j in 0..n {
            let h = 1e-7 * (1.0 + theta[j].abs());
            let mut tp = theta.clone();
            tp[j] += h;
            let rp = match residual(&tp) {
                Some(v) => v,
                None => {
                    tp[j] = theta[j] - h;
                    let rm = residual(&tp)?;
                    for i in 0..m {
                        jac[(i, j)] = (r[i] - rm[i]) / h;
                    }
                    continue;
                }
            };
            for i in 0..m {
                jac[(i, j)] = (rp[i] - r[i]) / h;
            }
        }
        let rv = DVector::from_vec(r.clone());
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &rv;
        let mut improved = false;
        for _ in 0..30 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-30);
            }
            let Some(delta) = a.lu().solve(&(-&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let tn: Vec<f64> = theta.iter().zip(delta.iter()).map(|(t, d)| t + d).collect();
            if let Some(rn) = residual(&tn) {
                let cn = 0.5 * rn.iter().map(|v| v * v).sum::<f64>();
                if cn < cost {
                    let rel = (cost - cn) / cost.max(f64::MIN_POSITIVE);
                    theta = tn;
                    r = rn;
                    cost = cn;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = true;
                    if rel < 1e-12 {
                        return Some(LmResult {
                            theta,
                            cost,
                            iterations: it,
                        });
                    }
                    break;
                }
            }
            lambda *= 8.0;
        }
        if !improved {
            break;
        }
    }
    Some(LmResult {
        theta,
        cost,
        iterations: it,
    })
}

/// Nelder-Mead simplex minimisation of `f` from `x0` with initial steps `step`.
pub fn nelder_mead(f: &dyn Fn(&[f64]) -> f64, x0: &[f64], step: &[f64], iters: usize) -> Vec<f64> {
    let n = x0.len();
    let mut pts: Vec<Vec<f64>> = vec![x0.to_vec()];
    for i in 0..n {
        let mut p = x0.to_vec();
        p[i] += step[i];
        pts.push(p);
    }
    let mut vals: Vec<f64> = pts.iter().map(|p| f(p)).collect();
    for _ in 0..iters {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|a, b| vals[*a].total_cmp(&vals[*b]));
        pts = order.iter().map(|i| pts[*i].clone()).collect();
        vals = order.iter().map(|i| vals[*i]).collect();
        let spread = (vals[n] - vals[0]).abs();
        if spread <= 1e-11 * vals[0].abs().max(f64::MIN_POSITIVE) {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|j| pts[..n].iter().map(|p| p[j]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            (0..n)
                .map(|j| centroid[j] + t * (pts[n][j] - centroid[j]))
                .collect()
        };
        let xr = along(-1.0);
        let fr = f(&xr);
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            if fe < fr {
                pts[n] = xe;
                vals[n] = fe;
            } else {
                pts[n] = xr;
                vals[n] = fr;
            }
        } else if fr < vals[n - 1] {
            pts[n] = xr;
            vals[n] = fr;
        } else {
            let xc = if fr < vals[n] {
                along(-0.5)
            } else {
                along(0.5)
            };
            let fc = f(&xc);
            if fc < vals[n].min(fr) {
                pts[n] = xc;
                vals[n] = fc;
            } else {
                for i in 1..=n {
                    pts[i] = (0..n)
                        .map(|j| pts[0][j] + 0.5 * (pts[i][j] - pts[0][j]))
                        .collect();
                    vals[i] = f(&pts[i]);
                }
            }
        }
    }
    let best = (0..=n)
        .min_by(|a, b| vals[*a].total_cmp(&vals[*b]))
        .unwrap_or(0);
    pts[best].clone()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nnls_matches_a_known_active_set() {
        // min |x - b| with x >= 0 is max(b, 0); one free variable keeps its sign.
        let a = DMatrix::<f64>::identity(4, 4);
        let b = DVector::from_vec(vec![1.0, -2.0, 3.0, -4.0]);
        let x = nnls(&a, &b, &[false, false, false, true]);
        assert!((x[0] - 1.0).abs() < 1e-12 && x[1] == 0.0 && (x[2] - 3.0).abs() < 1e-12);
        assert!((x[3] + 4.0).abs() < 1e-12);
        // A tall correlated problem whose unconstrained solution has a negative entry:
        // the KKT conditions hold at the result.
        let a = DMatrix::from_fn(50, 3, |i, j| ((i + 1) as f64 * 0.1).powi(j as i32));
        let b = DVector::from_fn(50, |i, _| 1.0 - 0.5 * (i as f64 * 0.1) + 0.01);
        let x = nnls(&a, &b, &[false; 3]);
        let w = a.transpose() * (&b - &a * &x);
        for j in 0..3 {
            assert!(x[j] >= 0.0);
            if x[j] > 0.0 {
                assert!(w[j].abs() < 1e-9, "{w}");
            } else {
                assert!(w[j] <= 1e-9, "{w}");
            }
        }
    }

    #[test]
    fn lm_fits_an_exponential() {
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 0.05).collect();
        let y: Vec<f64> = t.iter().map(|t| 2.0 * (-t / 0.7_f64).exp()).collect();
        let res = |p: &[f64]| -> Option<Vec<f64>> {
            Some(
                t.iter()
                    .zip(&y)
                    .map(|(t, y)| p[0] * (-t / p[1]).exp() - y)
                    .collect(),
            )
        };
        let r = levenberg_marquardt(&res, &[1.0, 0.3], 200).unwrap();
        assert!((r.theta[0] - 2.0).abs() < 1e-8 && (r.theta[1] - 0.7).abs() < 1e-8);
        let m = nelder_mead(
            &|p| (p[0] - 3.0).powi(2) + (p[1] + 1.0).powi(2),
            &[0.0, 0.0],
            &[1.0, 1.0],
            500,
        );
        assert!((m[0] - 3.0).abs() < 1e-5 && (m[1] + 1.0).abs() < 1e-5);
    }
}
