//! Controller order reduction: balanced truncation (square-root method) of the stable part,
//! with the slow (near-integrator) poles kept out of the reduction.

use crate::linalg::{blocks, eigenvalues, inv, lyapunov, matrix_sign, max_real_eig, Mat};
use crate::ss::StateSpace;
use crate::SynthError;

/// A reduced controller.
#[derive(Debug, Clone)]
pub struct Reduced {
    /// The reduced controller (slow part plus truncated fast part).
    pub k: StateSpace,
    /// Hankel singular values of the fast part, descending.
    pub hankel_singular_values: Vec<f64>,
    /// Number of slow poles kept as they are.
    pub kept_slow: usize,
    /// The H-infinity error bound of the truncation, 2 * sum of the discarded Hankel values.
    pub error_bound: f64,
}

/// Balanced truncation of `k` to `order` states. Poles with |p| < `slow_rad_s` (such as the
/// near-integrator from W1's pole at -0.001) are split off first (spectral projection by the
/// sign function of A + slow_rad_s I) and kept exactly; the rest must be stable and is
/// balanced and truncated.
pub fn balanced_truncation(
    k: &StateSpace,
    order: usize,
    slow_rad_s: f64,
) -> Result<Reduced, SynthError> {
    let n = k.order();
    let err = |s: String| SynthError::Reduction(s);
    if order >= n {
        return Err(err(format!(
            "target order {order} is not below the controller order {n}"
        )));
    }
    let poles = eigenvalues(&k.a);
    let n_slow = poles.iter().filter(|p| p.norm() < slow_rad_s).count();
    let n_right = poles.iter().filter(|p| p.re > -slow_rad_s).count();
    if n_right != n_slow {
        return Err(err(format!(
            "K has {} pole(s) with real part above -{slow_rad_s} rad/s but only {n_slow} of \
             modulus below it: balanced truncation needs the remaining part stable and \
             separated (poles: {:?})",
            n_right,
            poles
                .iter()
                .map(|p| format!("{:.4e}{:+.4e}j", p.re, p.im))
                .collect::<Vec<_>>()
        )));
    }
    if order < n_slow {
        return Err(err(format!(
            "target order {order} is below the {n_slow} slow pole(s) kept out of the reduction"
        )));
    }
    // Split: range of (I + sign(A + sI))/2 is the slow invariant subspace.
    let (ks, kf) = if n_slow == 0 {
        (None, k.clone())
    } else {
        let shifted = &k.a + Mat::identity(n, n) * slow_rad_s;
        let s = matrix_sign(&shifted).map_err(|e| err(format!("spectral split: {e}")))?;
        let p_slow = (Mat::identity(n, n) + &s) * 0.5;
        let p_fast = (Mat::identity(n, n) - &s) * 0.5;
        let basis = |p: &Mat, r: usize| -> Mat {
            let svd = p.clone().svd(true, false);
            let u = svd.u.unwrap_or_else(|| Mat::identity(n, n));
            let mut idx: Vec<usize> = (0..n).collect();
            idx.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
            let mut out = Mat::zeros(n, r);
            for (j, &i) in idx.iter().take(r).enumerate() {
                out.set_column(j, &u.column(i));
            }
            out
        };
        let t = blocks(&[&[&basis(&p_slow, n_slow), &basis(&p_fast, n - n_slow)]]);
        let ti = inv(&t).ok_or_else(|| err("singular modal basis".into()))?;
        let kt = decouple(&k.transform(&t, &ti), n_slow).map_err(err)?;
        let nf = n - n_slow;
        let slow = StateSpace {
            a: kt.a.view((0, 0), (n_slow, n_slow)).into_owned(),
            b: kt.b.rows(0, n_slow).into_owned(),
            c: kt.c.columns(0, n_slow).into_owned(),
            d: Mat::zeros(1, 1),
        };
        let fast = StateSpace {
            a: kt.a.view((n_slow, n_slow), (nf, nf)).into_owned(),
            b: kt.b.rows(n_slow, nf).into_owned(),
            c: kt.c.columns(n_slow, nf).into_owned(),
            d: kt.d.clone(),
        };
        (Some(slow), fast)
    };
    let nf = kf.order();
    let rf = order - n_slow;
    if max_real_eig(&kf.a) >= 0.0 {
        return Err(err("the fast part of K is not stable".into()));
    }
    let wc = lyapunov(&kf.a, &(&kf.b * kf.b.transpose())).map_err(|e| err(e.to_string()))?;
    let wo =
        lyapunov(&kf.a.transpose(), &(kf.c.transpose() * &kf.c)).map_err(|e| err(e.to_string()))?;
    let sqrt_factor = |w: &Mat| -> Mat {
        let e = crate::linalg::sym(w).symmetric_eigen();
        let mut l = e.eigenvectors.clone();
        for j in 0..l.ncols() {
            let s = e.eigenvalues[j].max(0.0).sqrt();
            for i in 0..l.nrows() {
                l[(i, j)] *= s;
            }
        }
        l
    };
    let lc = sqrt_factor(&wc);
    let lo = sqrt_factor(&wo);
    let svd = (lo.transpose() * &lc).svd(true, true);
    let (u, vt) = match (svd.u, svd.v_t) {
        (Some(u), Some(v)) => (u, v),
        _ => return Err(err("SVD failed".into())),
    };
    let mut idx: Vec<usize> = (0..nf).collect();
    idx.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let hsv: Vec<f64> = idx.iter().map(|&i| svd.singular_values[i]).collect();
    if rf > 0 && hsv[rf - 1] <= 1e-14 * hsv[0] {
        return Err(err(format!(
            "Hankel singular value {} is numerically zero: order {order} is above the \
             minimal order",
            rf
        )));
    }
    let mut tr = Mat::zeros(nf, rf);
    let mut tl = Mat::zeros(rf, nf);
    for (j, &i) in idx.iter().take(rf).enumerate() {
        let s = svd.singular_values[i].sqrt();
        tr.set_column(j, &(&lc * vt.row(i).transpose() / s));
        tl.set_row(j, &(u.column(i).transpose() * lo.transpose() / s));
    }
    let kr = StateSpace {
        a: &tl * &kf.a * &tr,
        b: &tl * &kf.b,
        c: &kf.c * &tr,
        d: kf.d.clone(),
    };
    let error_bound = 2.0 * hsv.iter().skip(rf).sum::<f64>();
    let k = match ks {
        Some(s) => s.parallel(&kr),
        None => kr,
    };
    Ok(Reduced {
        k,
        hankel_singular_values: hsv,
        kept_slow: n_slow,
        error_bound,
    })
}

/// Solves M X - X N = R (Kronecker form, small sizes).
fn sylvester(m: &Mat, n: &Mat, r: &Mat) -> Option<Mat> {
    let (p, q) = r.shape();
    let mut k = Mat::zeros(p * q, p * q);
    for j in 0..q {
        for i in 0..p {
            let row = j * p + i;
            for l in 0..p {
                k[(row, j * p + l)] += m[(i, l)];
            }
            for l in 0..q {
                k[(row, l * p + i)] -= n[(l, j)];
            }
        }
    }
    let rhs = nalgebra::DVector::from_column_slice(r.as_slice());
    let x = k.lu().solve(&rhs)?;
    Some(Mat::from_column_slice(p, q, x.as_slice()))
}

/// Removes the residual coupling between the first `ns` states and the rest of a system
/// that is block diagonal up to round-off: [I 0; P I] then [I Q; 0 I] similarity, with
/// A22 P - P A11 = -A21 + P A12 P (fixed point) and A11 Q - Q A22 = -A12.
fn decouple(k: &StateSpace, ns: usize) -> Result<StateSpace, String> {
    let n = k.order();
    let nf = n - ns;
    let a = &k.a;
    let a11 = a.view((0, 0), (ns, ns)).into_owned();
    let a12 = a.view((0, ns), (ns, nf)).into_owned();
    let a21 = a.view((ns, 0), (nf, ns)).into_owned();
    let a22 = a.view((ns, ns), (nf, nf)).into_owned();
    let mut p = Mat::zeros(nf, ns);
    for _ in 0..3 {
        p = sylvester(&a22, &a11, &(-&a21 + &p * &a12 * &p)).ok_or_else(|| {
            "singular Sylvester equation (slow and fast poles overlap)".to_string()
        })?;
    }
    let eye_s = Mat::identity(ns, ns);
    let eye_f = Mat::identity(nf, nf);
    let zsf = Mat::zeros(ns, nf);
    let t1 = blocks(&[&[&eye_s, &zsf], &[&p, &eye_f]]);
    let t1i = blocks(&[&[&eye_s, &zsf], &[&(-&p), &eye_f]]);
    let k1 = k.transform(&t1, &t1i);
    let a11 = k1.a.view((0, 0), (ns, ns)).into_owned();
    let a12 = k1.a.view((0, ns), (ns, nf)).into_owned();
    let a22 = k1.a.view((ns, ns), (nf, nf)).into_owned();
    let q = sylvester(&a11, &a22, &(-a12))
        .ok_or_else(|| "singular Sylvester equation (slow and fast poles overlap)".to_string())?;
    let zfs = Mat::zeros(nf, ns);
    let t2 = blocks(&[&[&eye_s, &q], &[&zfs, &eye_f]]);
    let t2i = blocks(&[&[&eye_s, &(-&q)], &[&zfs, &eye_f]]);
    Ok(k1.transform(&t2, &t2i))
}
