//! The H-infinity (sub)optimal controller of a generalized plant: Glover-Doyle (1988)
//! state-space formulas in the general form of Zhou, Doyle and Glover ("Robust and Optimal
//! Control", 1996, section 17: D11 != 0, D22 != 0, D12 and D21 normalised by SVD), two
//! Riccati equations, and gamma bisection.

use crate::linalg::{
    blocks, care, inv, min_sym_eig, orth_complement, sigma_max, spectral_radius_psd_product, Mat,
    RiccatiError,
};
use crate::ss::StateSpace;

/// A generalized plant P: inputs [w (m1); u (m2)], outputs [z (p1); y (p2)].
#[derive(Debug, Clone, PartialEq)]
pub struct GeneralizedPlant {
    /// The state-space data of P.
    pub sys: StateSpace,
    /// Number of control inputs u (m2).
    pub n_u: usize,
    /// Number of measurements y (p2).
    pub n_y: usize,
}

/// Why the gamma test failed at a given gamma (not an error of the input: gamma too small).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Infeasible {
    /// gamma does not exceed the bound set by D11.
    #[error("gamma at or below the D11 bound {0:.6e}")]
    D11Bound(f64),
    /// The X Riccati equation has no stabilising solution.
    #[error("X Riccati: {0}")]
    XRiccati(RiccatiError),
    /// The Y Riccati equation has no stabilising solution.
    #[error("Y Riccati: {0}")]
    YRiccati(RiccatiError),
    /// X is not positive semidefinite.
    #[error("X not positive semidefinite (min eigenvalue {0:.3e})")]
    XIndefinite(f64),
    /// Y is not positive semidefinite.
    #[error("Y not positive semidefinite (min eigenvalue {0:.3e})")]
    YIndefinite(f64),
    /// The coupling condition rho(X Y) < gamma^2 fails.
    #[error("rho(XY) = {rho:.6e} >= gamma^2 = {g2:.6e}")]
    Coupling {
        /// Spectral radius of X Y.
        rho: f64,
        /// gamma squared.
        g2: f64,
    },
    /// A matrix that must be invertible or positive definite at this gamma is not.
    #[error("singular {0}")]
    Singular(&'static str),
}

/// Why a generalized plant cannot be handled at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// Dimensions violate m1 >= p2 or p1 >= m2.
    #[error("dimensions: need p1 >= m2 and m1 >= p2 (p1 = {p1}, m1 = {m1}, m2 = {m2}, p2 = {p2})")]
    Dimensions {
        /// Number of performance outputs z.
        p1: usize,
        /// Number of exogenous inputs w.
        m1: usize,
        /// Number of control inputs u.
        m2: usize,
        /// Number of measurements y.
        p2: usize,
    },
    /// D12 is not of full column rank (the control is not penalised at high frequency).
    #[error("D12 is not of full column rank (smallest singular value {0:.3e})")]
    D12Rank(f64),
    /// D21 is not of full row rank.
    #[error("D21 is not of full row rank (smallest singular value {0:.3e})")]
    D21Rank(f64),
}

/// The plant after normalisation: D12 = [0; I], D21 = [0 I], D22 = 0, with the input and
/// output scalings to map the controller back.
#[derive(Debug, Clone)]
pub struct Normalised {
    a: Mat,
    b1: Mat,
    b2: Mat,
    c1: Mat,
    c2: Mat,
    d11: Mat,
    /// u = tu u~
    tu: Mat,
    /// y~ = ty y
    ty: Mat,
    /// The original D22 (loop-shifted out).
    d22: Mat,
    /// The D11 bound: gamma must exceed it.
    pub gamma_min: f64,
}

/// The SVD `M = U S V'` of a tall `m`, as `(U, S^-1, V')`; `rank_error(smallest singular
/// value)` unless `m` has full column rank (no column: full rank).
fn full_rank_svd(m: Mat, rank_error: fn(f64) -> PlantError) -> Result<(Mat, Mat, Mat), PlantError> {
    let cols = m.ncols();
    let svd = m.svd(true, true);
    let smin = svd
        .singular_values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let smax = svd.singular_values.iter().copied().fold(0.0, f64::max);
    if cols > 0 && (smin.is_nan() || smin <= 1e-12 * smax.max(1.0)) {
        return Err(rank_error(smin));
    }
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v)) => (u, v),
        _ => return Err(rank_error(0.0)),
    };
    let s_inv = Mat::from_diagonal(&svd.singular_values.map(|x| 1.0 / x));
    Ok((u, s_inv, v_t))
}

impl Normalised {
    /// Normalises a generalized plant (SVD of D12 and D21; orthogonal rotations of z and w,
    /// which leave the closed-loop norm unchanged; scalings of u and y).
    pub fn new(p: &GeneralizedPlant) -> Result<Self, PlantError> {
        let s = &p.sys;
        let (np_, m) = s.d.shape();
        let (m2, p2) = (p.n_u, p.n_y);
        if m2 > np_ || p2 > m || np_ - p2 < m2 || m - m2 < p2 {
            return Err(PlantError::Dimensions {
                p1: np_.saturating_sub(p2),
                m1: m.saturating_sub(m2),
                m2,
                p2,
            });
        }
        let (p1, m1) = (np_ - p2, m - m2);
        let blk = s.blocks(p2, m2);

        // D12 = U1 S1 V1': theta1 = [U1perp'; U1'], tu = V1 S1^-1.
        let (u1, s1inv, v1t) = full_rank_svd(blk.d12, PlantError::D12Rank)?;
        let tu = v1t.transpose() * s1inv;
        let u1perp = orth_complement(&u1);
        let theta1 = blocks(&[&[&u1perp.transpose()], &[&u1.transpose()]]);

        // D21' = U2 S2 V2' (D21 = V2 S2 U2'): theta2 = [U2perp, U2], ty = S2^-1 V2'.
        let (u2, s2inv, v2t) = full_rank_svd(blk.d21.transpose(), PlantError::D21Rank)?;
        let ty = s2inv * v2t;
        let u2perp = orth_complement(&u2);
        let theta2 = blocks(&[&[&u2perp, &u2]]);

        let d11n = &theta1 * &blk.d11 * &theta2;
        let nd1 = p1 - m2;
        let nd2 = m1 - p2;
        let gamma_min = sigma_max(&d11n.rows(0, nd1).into_owned())
            .max(sigma_max(&d11n.columns(0, nd2).into_owned()));
        Ok(Self {
            a: s.a.clone(),
            b1: &blk.b1 * &theta2,
            b2: &blk.b2 * &tu,
            c1: &theta1 * &blk.c1,
            c2: &ty * &blk.c2,
            d11: d11n,
            tu,
            ty,
            d22: blk.d22,
            gamma_min,
        })
    }

    fn dims(&self) -> (usize, usize, usize, usize) {
        (
            self.c1.nrows(),
            self.b1.ncols(),
            self.b2.ncols(),
            self.c2.nrows(),
        )
    }

    /// D12 = [0; I] and D21 = [0 I] of the normalised plant.
    fn d12(&self) -> Mat {
        let (p1, _, m2, _) = self.dims();
        let mut d = Mat::zeros(p1, m2);
        for i in 0..m2 {
            d[(p1 - m2 + i, i)] = 1.0;
        }
        d
    }

    fn d21(&self) -> Mat {
        let (_, m1, _, p2) = self.dims();
        let mut d = Mat::zeros(p2, m1);
        for i in 0..p2 {
            d[(i, m1 - p2 + i)] = 1.0;
        }
        d
    }

    /// The gamma test: both Riccati solutions, their definiteness and the coupling condition.
    pub fn solve(&self, gamma: f64) -> Result<Solution, Infeasible> {
        if gamma <= self.gamma_min * (1.0 + 1e-12) || gamma <= 0.0 {
            return Err(Infeasible::D11Bound(self.gamma_min));
        }
        let (p1, m1, _, _) = self.dims();
        let g2 = gamma * gamma;
        let b = blocks(&[&[&self.b1, &self.b2]]);
        let c = blocks(&[&[&self.c1], &[&self.c2]]);
        let d1dot = blocks(&[&[&self.d11, &self.d12()]]);
        let ddot1 = blocks(&[&[&self.d11], &[&self.d21()]]);
        let mut r = d1dot.transpose() * &d1dot;
        for i in 0..m1 {
            r[(i, i)] -= g2;
        }
        let mut rt = &ddot1 * ddot1.transpose();
        for i in 0..p1 {
            rt[(i, i)] -= g2;
        }
        let ri = inv(&r).ok_or(Infeasible::Singular("R"))?;
        let rti = inv(&rt).ok_or(Infeasible::Singular("R~"))?;

        // X: A_x' X + X A_x - X (B R^-1 B') X + C1'(I - D1. R^-1 D1.') C1 = 0.
        let ax = &self.a - &b * &ri * d1dot.transpose() * &self.c1;
        let gx = &b * &ri * b.transpose();
        let qx = self.c1.transpose()
            * (Mat::identity(p1, p1) - &d1dot * &ri * d1dot.transpose())
            * &self.c1;
        let x = care(&ax, &crate::linalg::sym(&gx), &crate::linalg::sym(&qx))
            .map_err(Infeasible::XRiccati)?;
        // Y: A_y Y + Y A_y' - Y (C' R~^-1 C) Y + B1 (I - D.1' R~^-1 D.1) B1' = 0.
        let ay = &self.a - &self.b1 * ddot1.transpose() * &rti * &c;
        let gy = c.transpose() * &rti * &c;
        let qy = &self.b1
            * (Mat::identity(m1, m1) - ddot1.transpose() * &rti * &ddot1)
            * self.b1.transpose();
        let y = care(
            &ay.transpose(),
            &crate::linalg::sym(&gy),
            &crate::linalg::sym(&qy),
        )
        .map_err(Infeasible::YRiccati)?;

        let xs = x.norm().max(1.0);
        let ys = y.norm().max(1.0);
        let xmin = min_sym_eig(&x);
        if xmin < -1e-9 * xs {
            return Err(Infeasible::XIndefinite(xmin));
        }
        let ymin = min_sym_eig(&y);
        if ymin < -1e-9 * ys {
            return Err(Infeasible::YIndefinite(ymin));
        }
        let rho = spectral_radius_psd_product(&x, &y);
        if rho >= g2 * (1.0 - 1e-9) {
            return Err(Infeasible::Coupling { rho, g2 });
        }
        let f = -(&ri * (d1dot.transpose() * &self.c1 + b.transpose() * &x));
        let l = -((&self.b1 * ddot1.transpose() + &y * c.transpose()) * &rti);
        Ok(Solution { gamma, x, y, f, l })
    }

    /// The central controller at the gamma of `sol`, for the original (un-normalised) plant
    /// with its D22: u = K y.
    pub fn central_controller(&self, sol: &Solution) -> Result<StateSpace, Infeasible> {
        let (p1, m1, m2, p2) = self.dims();
        let nd1 = p1 - m2;
        let nd2 = m1 - p2;
        let n = self.a.nrows();
        let g2 = sol.gamma * sol.gamma;
        let d = &self.d11;
        let d1111 = d.view((0, 0), (nd1, nd2)).into_owned();
        let d1112 = d.view((0, nd2), (nd1, p2)).into_owned();
        let d1121 = d.view((nd1, 0), (m2, nd2)).into_owned();
        let d1122 = d.view((nd1, nd2), (m2, p2)).into_owned();
        let eye = |k: usize| Mat::identity(k, k);
        // (gamma^2 I - D1111 D1111')^-1 and (gamma^2 I - D1111' D1111)^-1
        let g1 = inv(&(eye(nd1) * g2 - &d1111 * d1111.transpose()))
            .ok_or(Infeasible::Singular("gamma^2 I - D1111 D1111'"))?;
        let g2m = inv(&(eye(nd2) * g2 - d1111.transpose() * &d1111))
            .ok_or(Infeasible::Singular("gamma^2 I - D1111' D1111"))?;
        let d11h = -(&d1121 * d1111.transpose() * &g1 * &d1112) - &d1122;
        let m12 = eye(m2) - &d1121 * &g2m * d1121.transpose();
        let m21 = eye(p2) - d1112.transpose() * &g1 * &d1112;
        let d12h = crate::linalg::sym(&m12)
            .cholesky()
            .ok_or(Infeasible::Singular("D12hat (not positive definite)"))?
            .l();
        let d21h = crate::linalg::sym(&m21)
            .cholesky()
            .ok_or(Infeasible::Singular("D21hat (not positive definite)"))?
            .l()
            .transpose();
        let d12hi = inv(&d12h).ok_or(Infeasible::Singular("D12hat"))?;
        let d21hi = inv(&d21h).ok_or(Infeasible::Singular("D21hat"))?;
        let z = inv(&(eye(n) - &sol.y * &sol.x / g2)).ok_or(Infeasible::Singular("Z"))?;
        let f = &sol.f;
        let l = &sol.l;
        let f12 = f.rows(nd2, p2).into_owned();
        let f2 = f.rows(m1, m2).into_owned();
        let l12 = l.columns(nd1, m2).into_owned();
        let l2 = l.columns(p1, p2).into_owned();
        let b = blocks(&[&[&self.b1, &self.b2]]);
        let b2h = &z * (&self.b2 + &l12) * &d12h;
        let c2h = -(&d21h * (&self.c2 + &f12));
        let b1h = -(&z * &l2) + &b2h * &d12hi * &d11h;
        let c1h = &f2 + &d11h * &d21hi * &c2h;
        let ah = &self.a + &b * f + &b1h * &d21hi * &c2h;
        // Controller of the normalised plant: u~ = Kn y~. Back: u = tu Kn ty y.
        let k0 = StateSpace {
            a: ah,
            b: &b1h * &self.ty,
            c: &self.tu * &c1h,
            d: &self.tu * &d11h * &self.ty,
        };
        loop_shift(&k0, &self.d22).ok_or(Infeasible::Singular("I + DK D22"))
    }
}

/// K = K0 (I + D22 K0)^-1: the controller for y = y0 + D22 u from the one for D22 = 0.
fn loop_shift(k0: &StateSpace, d22: &Mat) -> Option<StateSpace> {
    let nu = k0.d.nrows();
    let mi = inv(&(Mat::identity(nu, nu) + &k0.d * d22))?;
    let ny = k0.d.ncols();
    Some(StateSpace {
        a: &k0.a - &k0.b * d22 * &mi * &k0.c,
        b: &k0.b * (Mat::identity(ny, ny) - d22 * &mi * &k0.d),
        c: &mi * &k0.c,
        d: &mi * &k0.d,
    })
}

/// The two Riccati solutions at one gamma.
#[derive(Debug, Clone)]
pub struct Solution {
    /// The gamma tested.
    pub gamma: f64,
    /// X-infinity.
    pub x: Mat,
    /// Y-infinity.
    pub y: Mat,
    /// State feedback F = -R^-1 (D1.' C1 + B' X).
    pub f: Mat,
    /// Output injection L = -(B1 D.1' + Y C') R~^-1.
    pub l: Mat,
}

/// Result of the gamma bisection.
#[derive(Debug, Clone)]
pub struct GammaSearch {
    /// Smallest gamma found feasible.
    pub gamma_opt: f64,
    /// Largest gamma found infeasible (or the D11 bound).
    pub gamma_infeasible: f64,
    /// Number of gamma tests.
    pub iterations: usize,
}

/// Bisection (geometric) on gamma between the D11 bound and a feasible upper value found by
/// doubling from `start`, to the relative tolerance `rel_tol`.
pub fn bisect_gamma(
    np: &Normalised,
    start: f64,
    gamma_max: f64,
    rel_tol: f64,
) -> Option<GammaSearch> {
    let mut iterations = 0;
    let mut hi = start.max(np.gamma_min * 2.0).max(f64::MIN_POSITIVE);
    loop {
        iterations += 1;
        if np.solve(hi).is_ok() {
            break;
        }
        hi *= 2.0;
        if hi > gamma_max {
            return None;
        }
    }
    let mut lo = if np.gamma_min > 0.0 {
        np.gamma_min
    } else {
        hi * 1e-8
    };
    // Walk the lower bound down if it is feasible itself (only when there is no D11 bound).
    while np.gamma_min == 0.0 && np.solve(lo).is_ok() {
        iterations += 1;
        hi = lo;
        lo *= 1e-4;
        if lo < 1e-300 {
            break;
        }
    }
    while hi / lo - 1.0 > rel_tol {
        iterations += 1;
        let mid = (lo * hi).sqrt();
        if np.solve(mid).is_ok() {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(GammaSearch {
        gamma_opt: hi,
        gamma_infeasible: lo,
        iterations,
    })
}
