//! Closed-loop analysis of a SISO loop e = r - y, u = K e, y = G u: frequency responses,
//! the mixed-sensitivity norm, stability margins and step metrics.

use nalgebra::Complex;

use crate::linalg::{blocks, eigenvalues, Mat};
use crate::ss::StateSpace;
use crate::tf::{Tf, TfExt};
use crate::SynthError;

/// Closed-loop transfer functions at one frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopResponse {
    /// Frequency, rad/s.
    pub w_rad_s: f64,
    /// Sensitivity S = 1 / (1 + G K).
    pub s: Complex<f64>,
    /// K S (reference to control voltage), V/um.
    pub ks: Complex<f64>,
    /// Complementary sensitivity T = G K S.
    pub t: Complex<f64>,
    /// Loop gain L = G K.
    pub l: Complex<f64>,
}

/// Anything with a SISO frequency response (a factored transfer function is much cheaper to
/// evaluate than a state space).
pub trait FrequencyResponse {
    /// Value at the complex frequency s; None where it cannot be evaluated (at a pole).
    fn at(&self, s: Complex<f64>) -> Option<Complex<f64>>;
}

impl FrequencyResponse for Tf {
    fn at(&self, s: Complex<f64>) -> Option<Complex<f64>> {
        let v = self.eval_at(s);
        (v.re.is_finite() && v.im.is_finite()).then_some(v)
    }
}

impl FrequencyResponse for StateSpace {
    fn at(&self, s: Complex<f64>) -> Option<Complex<f64>> {
        self.eval_siso(s)
    }
}

/// A controller followed by a pure delay, K(s) e^(-s delay): for margins of the sampled loop.
#[derive(Debug, Clone, Copy)]
pub struct Delayed<'a, K: ?Sized> {
    /// The controller.
    pub k: &'a K,
    /// The delay, seconds.
    pub delay_s: f64,
}

impl<K: FrequencyResponse + ?Sized> FrequencyResponse for Delayed<'_, K> {
    fn at(&self, s: Complex<f64>) -> Option<Complex<f64>> {
        Some(self.k.at(s)? * (-s * self.delay_s).exp())
    }
}

/// Evaluates S, KS, T, L at frequency w (rad/s); None at a pole of K.
pub fn loop_response<K: FrequencyResponse + ?Sized>(
    g: &Tf,
    k: &K,
    w_rad_s: f64,
) -> Option<LoopResponse> {
    let s = Complex::new(0.0, w_rad_s);
    let gj = g.eval_at(s);
    let kj = k.at(s)?;
    let l = gj * kj;
    let sens = Complex::new(1.0, 0.0) / (Complex::new(1.0, 0.0) + l);
    Some(LoopResponse {
        w_rad_s,
        s: sens,
        ks: kj * sens,
        t: l * sens,
        l,
    })
}

/// Logarithmic grid from `lo` to `hi` with `per_decade` points per decade.
pub fn log_grid(lo: f64, hi: f64, per_decade: usize) -> Vec<f64> {
    let n = ((hi / lo).log10() * per_decade as f64).ceil() as usize + 1;
    (0..n)
        .map(|i| lo * 10f64.powf(i as f64 / per_decade as f64))
        .collect()
}

/// Supremum over frequency of f(w) (dense log grid from 1e-6 to 1e8 rad/s, then
/// golden-section refinement around the largest local maxima). Returns (value, w).
pub fn sup_over_frequency(f: impl Fn(f64) -> f64) -> (f64, f64) {
    let grid = log_grid(1e-6, 1e8, 100);
    let vals: Vec<f64> = grid.iter().map(|&w| f(w)).collect();
    let mut peaks: Vec<usize> = (0..vals.len())
        .filter(|&i| {
            (i == 0 || vals[i] >= vals[i - 1]) && (i + 1 == vals.len() || vals[i] >= vals[i + 1])
        })
        .collect();
    peaks.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let mut best = (f64::NEG_INFINITY, grid[0]);
    for &i in peaks.iter().take(6) {
        let mut a = grid[i.saturating_sub(1)].ln();
        let mut b = grid[(i + 1).min(grid.len() - 1)].ln();
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        let mut x1 = b - phi * (b - a);
        let mut x2 = a + phi * (b - a);
        let (mut f1, mut f2) = (f(x1.exp()), f(x2.exp()));
        for _ in 0..40 {
            if f1 > f2 {
                b = x2;
                x2 = x1;
                f2 = f1;
                x1 = b - phi * (b - a);
                f1 = f(x1.exp());
            } else {
                a = x1;
                x1 = x2;
                f1 = f2;
                x2 = a + phi * (b - a);
                f2 = f(x2.exp());
            }
        }
        for (v, w) in [(vals[i], grid[i]), (f1, x1.exp()), (f2, x2.exp())] {
            if v > best.0 {
                best = (v, w);
            }
        }
    }
    best
}

/// Largest singular value of a system's frequency response at w (rad/s).
pub fn sigma_max_at(sys: &StateSpace, w_rad_s: f64) -> Option<f64> {
    let m = sys.eval(Complex::new(0.0, w_rad_s))?;
    if m.ncols() == 1 || m.nrows() == 1 {
        return Some(m.iter().map(|z| z.norm_sqr()).sum::<f64>().sqrt());
    }
    Some(
        m.svd(false, false)
            .singular_values
            .iter()
            .copied()
            .fold(0.0, f64::max),
    )
}

/// The H-infinity norm of a stable system, certified by the Hamiltonian test
/// (Boyd-Balakrishnan / Bruinsma-Steinbuch): starting from a frequency-grid lower bound,
/// gamma = (1 + 2 rel_tol) lb is an upper bound when
///
/// ```text
/// H = [ A - B R^-1 D'C      -gamma B R^-1 B'      ]     R = D'D - gamma^2 I
///     [ gamma C' S^-1 C     -A' + C'D R^-1 B'     ]     S = DD' - gamma^2 I
/// ```
///
/// has no imaginary eigenvalue; otherwise its imaginary eigenvalues bracket the frequencies
/// where sigma_max(G(jw)) > gamma, and the midpoints raise the lower bound. Returns
/// (norm, frequency of the peak) with norm within `rel_tol` below the true value, or None if
/// the test could not be run (non-finite eigenvalues, gamma at sigma_max(D)).
pub fn hinf_norm(sys: &StateSpace, rel_tol: f64) -> Option<(f64, f64)> {
    let (mut lb, mut w_peak) =
        sup_over_frequency(|w| sigma_max_at(sys, w).unwrap_or(f64::INFINITY));
    let d_norm = crate::linalg::sigma_max(&sys.d);
    if d_norm > lb {
        lb = d_norm;
        w_peak = f64::INFINITY;
    }
    let (p, m) = sys.d.shape();
    for _ in 0..30 {
        let g = lb * (1.0 + 2.0 * rel_tol);
        let g2 = g * g;
        let mut r = sys.d.transpose() * &sys.d;
        for i in 0..m {
            r[(i, i)] -= g2;
        }
        let mut sm = &sys.d * sys.d.transpose();
        for i in 0..p {
            sm[(i, i)] -= g2;
        }
        let ri = crate::linalg::inv(&r)?;
        let si = crate::linalg::inv(&sm)?;
        let a11 = &sys.a - &sys.b * &ri * sys.d.transpose() * &sys.c;
        let a12 = -(&sys.b * &ri * sys.b.transpose()) * g;
        let a21 = sys.c.transpose() * &si * &sys.c * g;
        let a22 = -sys.a.transpose() + sys.c.transpose() * &sys.d * &ri * sys.b.transpose();
        let h = blocks(&[&[&a11, &a12], &[&a21, &a22]]);
        let ev = eigenvalues(&h);
        if ev.iter().any(|z| !z.re.is_finite()) {
            return None;
        }
        let mut ws: Vec<f64> = ev
            .iter()
            .filter(|z| z.im >= 0.0 && z.re.abs() <= 1e-7 * z.norm().max(1e-12))
            .map(|z| z.im)
            .collect();
        if ws.is_empty() {
            return Some((lb, w_peak));
        }
        ws.sort_by(f64::total_cmp);
        let mut cands: Vec<f64> = ws.windows(2).map(|p| 0.5 * (p[0] + p[1])).collect();
        cands.extend(ws.iter().copied());
        let mut raised = false;
        for w in cands {
            if let Some(v) = sigma_max_at(sys, w) {
                if v > lb {
                    lb = v;
                    w_peak = w;
                    raised = true;
                }
            }
        }
        if !raised {
            // Imaginary eigenvalues without a higher value between them: round-off at a
            // tangency; the bound is as good as the tolerance allows.
            return Some((lb, w_peak));
        }
    }
    Some((lb, w_peak))
}

/// Stability margins of the loop L = G K.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Margins {
    /// Smallest gain margin in dB over the phase crossovers (|20 log10 (1/|L|)| smallest;
    /// negative means the loop tolerates only a gain decrease), None without a crossover.
    pub gain_margin_db: Option<f64>,
    /// Frequency of that phase crossover, rad/s.
    pub phase_crossover_rad_s: Option<f64>,
    /// Smallest phase margin in degrees over the gain crossovers, None without a crossover.
    pub phase_margin_deg: Option<f64>,
    /// Frequency of that gain crossover, rad/s.
    pub gain_crossover_rad_s: Option<f64>,
    /// Modulus margin min |1 + L| = 1 / ||S||_inf.
    pub modulus_margin: f64,
    /// Peak of |S|.
    pub s_peak: f64,
    /// Peak of |T|.
    pub t_peak: f64,
}

fn refine_root(f: &dyn Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let mut fa = f(a);
    for _ in 0..50 {
        let m = (a * b).sqrt();
        let fm = f(m);
        if (fm < 0.0) == (fa < 0.0) {
            a = m;
            fa = fm;
        } else {
            b = m;
        }
    }
    (a * b).sqrt()
}

/// Gain, phase and modulus margins of L = G K from a dense grid with refined crossings.
pub fn margins<K: FrequencyResponse + ?Sized>(g: &Tf, k: &K) -> Margins {
    let lf = |w: f64| loop_response(g, k, w).map_or(Complex::new(f64::NAN, 0.0), |r| r.l);
    let grid = log_grid(1e-6, 1e8, 200);
    let ls: Vec<Complex<f64>> = grid.iter().map(|&w| lf(w)).collect();
    let mut m = Margins::default();
    // Gain crossovers: |L| = 1.
    let mag = |w: f64| lf(w).norm().ln();
    let mut best_pm: Option<(f64, f64)> = None;
    for i in 1..grid.len() {
        let (a, b) = (ls[i - 1].norm().ln(), ls[i].norm().ln());
        if a.is_finite() && b.is_finite() && (a < 0.0) != (b < 0.0) {
            let w = refine_root(&mag, grid[i - 1], grid[i]);
            let pm = 180.0 + lf(w).arg().to_degrees();
            let pm = if pm > 180.0 { pm - 360.0 } else { pm };
            if best_pm.is_none_or(|(p, _)| pm.abs() < p.abs()) {
                best_pm = Some((pm, w));
            }
        }
    }
    if let Some((pm, w)) = best_pm {
        m.phase_margin_deg = Some(pm);
        m.gain_crossover_rad_s = Some(w);
    }
    // Phase crossovers: Im L = 0 with Re L < 0.
    let im = |w: f64| lf(w).im;
    let mut best_gm: Option<(f64, f64)> = None;
    for i in 1..grid.len() {
        let (a, b) = (ls[i - 1], ls[i]);
        if a.im.is_finite() && b.im.is_finite() && (a.im < 0.0) != (b.im < 0.0) {
            let w = refine_root(&im, grid[i - 1], grid[i]);
            let l = lf(w);
            if l.re < 0.0 {
                let gm = -20.0 * l.norm().log10();
                if best_gm.is_none_or(|(g, _)| gm.abs() < g.abs()) {
                    best_gm = Some((gm, w));
                }
            }
        }
    }
    if let Some((gm, w)) = best_gm {
        m.gain_margin_db = Some(gm);
        m.phase_crossover_rad_s = Some(w);
    }
    m.s_peak =
        sup_over_frequency(|w| loop_response(g, k, w).map_or(f64::INFINITY, |r| r.s.norm())).0;
    m.t_peak =
        sup_over_frequency(|w| loop_response(g, k, w).map_or(f64::INFINITY, |r| r.t.norm())).0;
    m.modulus_margin = 1.0 / m.s_peak;
    m
}

/// The closed loop r -> (y, u) in state space, states [x_G; x_K].
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    /// State matrix.
    pub a: Mat,
    /// Input (reference) matrix.
    pub b: Mat,
    /// Output rows: [y; u].
    pub c: Mat,
    /// Feedthrough: [y; u].
    pub d: Mat,
}

/// Builds the loop e = r - y, u = K e, y = G u.
pub fn close_loop(g: &StateSpace, k: &StateSpace) -> Result<ClosedLoop, SynthError> {
    let dg = g.d[(0, 0)];
    let dk = k.d[(0, 0)];
    let den = 1.0 + dk * dg;
    if den.abs() < 1e-12 {
        return Err(SynthError::Numerical(
            "the loop is not well posed: 1 + D_K D_G = 0".into(),
        ));
    }
    let mi = 1.0 / den;
    // u = mi (CK xK - DK CG xG + DK r)
    let cu = blocks(&[&[&(-&g.c * (dk * mi)), &(&k.c * mi)]]);
    let du = dk * mi;
    // e = r - CG xG - DG u
    let ce = blocks(&[&[&(-&g.c), &Mat::zeros(1, k.order())]]) - &cu * dg;
    let de = 1.0 - dg * du;
    let z1 = Mat::zeros(g.order(), k.order());
    let z2 = Mat::zeros(k.order(), g.order());
    let a0 = blocks(&[&[&g.a, &z1], &[&z2, &k.a]]);
    let bg = blocks(&[&[&g.b], &[&Mat::zeros(k.order(), 1)]]);
    let bk = blocks(&[&[&Mat::zeros(g.order(), 1)], &[&k.b]]);
    let a = a0 + &bg * &cu + &bk * &ce;
    let b = &bg * du + &bk * de;
    // y = r - e
    let cy = -&ce;
    let dy = 1.0 - de;
    Ok(ClosedLoop {
        a,
        b,
        c: blocks(&[&[&cy], &[&cu]]),
        d: Mat::from_row_slice(2, 1, &[dy, du]),
    })
}

/// Step response metrics of the continuous closed loop, per um of reference step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepMetrics {
    /// Overshoot above the final value, percent.
    pub overshoot_pct: f64,
    /// Undershoot below zero (non-minimum-phase dip), percent of the final value.
    pub undershoot_pct: f64,
    /// 2 % settling time, seconds.
    pub settling_time_s: f64,
    /// 10-90 % rise time, seconds.
    pub rise_time_s: f64,
    /// Static error 1 - T(0), um per um.
    pub static_error: f64,
    /// Peak |U| per um of reference step, V/um.
    pub peak_u_v_per_um: f64,
    /// Simulated horizon, seconds.
    pub horizon_s: f64,
}

/// Exact (sampled) step response of the closed loop: the matrix exponential over segments
/// whose step doubles, from 1/20 of the fastest time constant to the horizon (12 time
/// constants of the slowest pole, within [1 ms, 100 s]).
pub fn step_metrics(cl: &ClosedLoop) -> Result<StepMetrics, SynthError> {
    let n = cl.a.nrows();
    let poles = eigenvalues(&cl.a);
    let fastest = poles.iter().map(|p| p.norm()).fold(1.0, f64::max);
    let slowest = poles.iter().map(|p| -p.re).fold(f64::INFINITY, f64::min);
    if slowest.is_nan() || slowest <= 0.0 {
        return Err(SynthError::UnstableClosedLoop { max_real: -slowest });
    }
    let horizon = (12.0 / slowest).clamp(1e-3, 100.0);
    let y_final = {
        let x =
            cl.a.clone()
                .lu()
                .solve(&cl.b)
                .ok_or_else(|| SynthError::Numerical("singular closed-loop A".into()))?;
        cl.d[(0, 0)] - (cl.c.row(0) * x)[(0, 0)]
    };
    let mut x = Mat::zeros(n, 1);
    let mut t = 0.0;
    let mut h = 0.05 / fastest;
    let mut ts = vec![0.0];
    let mut ys = vec![cl.d[(0, 0)]];
    let mut peak_u = cl.d[(1, 0)].abs();
    while t < horizon {
        // exp([A B; 0 0] h) = [Phi Gamma; 0 I]
        let mut m = Mat::zeros(n + 1, n + 1);
        m.view_mut((0, 0), (n, n)).copy_from(&(&cl.a * h));
        m.view_mut((0, n), (n, 1)).copy_from(&(&cl.b * h));
        let e = m.exp();
        let phi = e.view((0, 0), (n, n)).into_owned();
        let gam = e.view((0, n), (n, 1)).into_owned();
        for _ in 0..400 {
            x = &phi * &x + &gam;
            t += h;
            let out = &cl.c * &x + &cl.d;
            ts.push(t);
            ys.push(out[(0, 0)]);
            peak_u = peak_u.max(out[(1, 0)].abs());
        }
        h *= 2.0;
    }
    if !ys.iter().all(|y| y.is_finite()) {
        return Err(SynthError::Numerical("step response not finite".into()));
    }
    let yf = y_final;
    let ymax = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let ymin = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let band = 0.02 * yf.abs();
    let last_out = ys.iter().rposition(|y| (y - yf).abs() > band);
    let settling = last_out.map_or(0.0, |i| ts[(i + 1).min(ts.len() - 1)]);
    let cross = |lvl: f64| ys.iter().position(|y| *y >= lvl * yf).map(|i| ts[i]);
    let rise = match (cross(0.1), cross(0.9)) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    };
    Ok(StepMetrics {
        overshoot_pct: (100.0 * (ymax - yf) / yf.abs()).max(0.0) + 0.0,
        undershoot_pct: (-100.0 * ymin / yf.abs()).max(0.0) + 0.0,
        settling_time_s: settling,
        rise_time_s: rise,
        static_error: 1.0 - yf,
        peak_u_v_per_um: peak_u,
        horizon_s: t,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tf::{tf, TfExt};

    #[test]
    fn hinf_norm_of_lightly_damped_mode() {
        // 1 / (s^2 + 2 zeta w s + w^2) with zeta = 0.0074, w = 3688 rad/s: the peak is
        // 1 / (2 zeta sqrt(1 - zeta^2) w^2) at w sqrt(1 - 2 zeta^2).
        let (z, w) = (0.0074f64, 3688.0f64);
        let g_tf = tf(1.0, vec![], vec![vec![1.0, 2.0 * z * w, w * w]]);
        let ss = g_tf.to_state_space().expect("ss");
        let (n, wp) = hinf_norm(&ss, 1e-9).expect("norm");
        let want = 1.0 / (2.0 * z * (1.0 - z * z).sqrt() * w * w);
        assert!((n / want - 1.0).abs() < 1e-8, "{n} vs {want}");
        assert!(
            (wp / (w * (1.0 - 2.0 * z * z).sqrt()) - 1.0).abs() < 1e-4,
            "{wp}"
        );
    }

    #[test]
    fn hinf_norm_of_first_order_is_dc_gain() {
        let ss = tf(3.0, vec![], vec![vec![1.0, 2.0]])
            .to_state_space()
            .expect("ss");
        let (n, _) = hinf_norm(&ss, 1e-9).expect("norm");
        assert!((n - 1.5).abs() < 1e-8, "{n}");
    }
}
