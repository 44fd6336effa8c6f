//! The hold fit: the leakage resistance R_fp and the dielectric absorption k_DA, tau_DA from
//! long free holds recorded with a displacement sensor (docs/identification.md, "Leakage and
//! dielectric absorption").
//!
//! The measured charge `q = C_r U - C U_o` of a free actuator is `(C_r - C H(s)) U_eq + L +
//! Q_DA` (+ a constant input current and offsets); through `N(s)^-1` its quasi-static part is
//! `alpha y + N^-1 [L + Q_DA]`, with `y` the displacement (hysteresis and actuator creep
//! included: both move the tip). So on block means after each step has settled
//!
//! ```text
//! q_s = alpha y + (1 / R_fp) integral U dt + k_DA / (1 + tau_DA s) U + I_0 t + q_0
//! ```
//!
//! linear in `alpha, 1 / R_fp, k_DA, I_0, q_0` for a given `tau_DA` (variable projection: a
//! scan of ln tau_DA, then golden-section refinement). `N^-1` is left out of the leakage and
//! absorption regressors: its dynamics (tens of ms) move them by less than a pC.

use nalgebra::{DMatrix, DVector};

use crate::fits::{block_means, blocks_by, constant_runs, lag_block_means, quality, Charges};
use crate::linalg::lstsq;
use crate::{Estimate, HoldFit, IdentifyError, Signals};

/// The estimated parameters in the order of [`HoldFit::correlation`]'s names.
pub(crate) const NAMES: [&str; 5] = ["alpha", "1/R_fp", "k_DA", "tau_DA", "I_0"];

/// A value counts as identified when it is this many standard errors away from zero.
pub(crate) const SIGNIFICANT_SE: f64 = 3.0;

/// Points of the ln tau_DA scan.
const SCAN: usize = 49;

pub(crate) fn fit_hold(
    s: &Signals,
    c: &Charges,
    settle_s: f64,
    block_s: f64,
) -> Result<HoldFit, IdentifyError> {
    let data_err = |message: String| IdentifyError::Data {
        file: s.source.clone(),
        message,
    };
    if !s.has_displacement() {
        return Err(data_err(
            "no displacement column (y_true_m, y_ext_m, y_m, y_um or y_nm): the hold fit needs \
             it, without it the dielectric absorption cannot be told from the actuator creep \
             (both are charge lags of U; only the creep moves the tip)"
                .into(),
        ));
    }
    let ts = s.ts_s;
    let n = s.len();
    // Pieces: constant U within one reset segment, after the settling time, with a
    // displacement sample.
    let (key, changes) = crate::fits::constant_pieces(s, c, settle_s, true);
    if changes == 0 || changes > 400 {
        return Err(data_err(format!(
            "column u_v: the hold record must be a few long voltage holds (found {changes} changes of U)"
        )));
    }
    let resets = c
        .segment
        .iter()
        .filter(|g| **g != usize::MAX)
        .max()
        .copied()
        .unwrap_or(0);
    let block = ((block_s / ts).round() as usize).max(1);
    let blocks = blocks_by(&key, block);
    let bl: Vec<(usize, usize)> = blocks.iter().map(|(a, b, _)| (*a, *b)).collect();
    if bl.len() < 100 {
        return Err(data_err(format!(
            "{} steady blocks of {block_s} s after the voltage steps: too few for a hold fit (hold each level for minutes)",
            bl.len()
        )));
    }
    let span = n as f64 * ts;
    let mut pieces: Vec<usize> = blocks.iter().map(|(_, _, p)| *p).collect();
    pieces.dedup();
    // The observer's leakage integral: Ts times the sum of U up to and including each row.
    let mut acc = 0.0;
    let integral: Vec<f64> = s
        .u_v
        .iter()
        .map(|u| {
            acc += u * ts;
            acc
        })
        .collect();
    let yb = block_means(&s.y_m, &bl);
    let ib = block_means(&integral, &bl);
    let tb: Vec<f64> = bl
        .iter()
        .map(|(a, b)| 0.5 * (a + b - 1) as f64 * ts)
        .collect();
    let zb = block_means(&c.qs, &bl);
    let runs = constant_runs(&s.u_v);
    let lag = |tau: f64| lag_block_means(&runs, &bl, tau, ts);
    let m = bl.len();
    // Columns: alpha (y), 1/R (integral), k_DA (lag), I_0 (t), q_0 (1).
    let design = |lagb: &[f64]| {
        DMatrix::from_fn(m, 5, |i, j| match j {
            0 => yb[i],
            1 => ib[i],
            2 => lagb[i],
            3 => tb[i],
            _ => 1.0,
        })
    };
    let b = DVector::from_vec(zb.clone());
    let solve = |tau: f64| -> (DVector<f64>, f64) {
        let a = design(&lag(tau));
        let x = lstsq(&a, &b);
        let ss = (&b - &a * &x).norm_squared();
        (x, ss)
    };
    // Variable projection over ln tau_DA: a scan, then golden section around the best point.
    let lo = (1.0_f64).max(5.0 * block_s).ln();
    let hi = (10.0 * span).ln();
    let grid: Vec<f64> = (0..SCAN)
        .map(|i| lo + (hi - lo) * i as f64 / (SCAN - 1) as f64)
        .collect();
    let costs: Vec<f64> = grid.iter().map(|lt| solve(lt.exp()).1).collect();
    let ib_best = (0..SCAN)
        .min_by(|i, j| costs[*i].total_cmp(&costs[*j]))
        .unwrap_or(0);
    let (mut a_lt, mut b_lt) = (
        grid[ib_best.saturating_sub(1)],
        grid[(ib_best + 1).min(SCAN - 1)],
    );
    let g = 0.5 * (5.0_f64.sqrt() - 1.0);
    let mut c_lt = b_lt - g * (b_lt - a_lt);
    let mut d_lt = a_lt + g * (b_lt - a_lt);
    let (mut fc, mut fd) = (solve(c_lt.exp()).1, solve(d_lt.exp()).1);
    for _ in 0..60 {
        if fc < fd {
            b_lt = d_lt;
            d_lt = c_lt;
            fd = fc;
            c_lt = b_lt - g * (b_lt - a_lt);
            fc = solve(c_lt.exp()).1;
        } else {
            a_lt = c_lt;
            c_lt = d_lt;
            fc = fd;
            d_lt = a_lt + g * (b_lt - a_lt);
            fd = solve(d_lt.exp()).1;
        }
        if (b_lt - a_lt).abs() < 1e-7 {
            break;
        }
    }
    let lt = 0.5 * (a_lt + b_lt);
    let tau = lt.exp();
    let lagb = lag(tau);
    let a = design(&lagb);
    let x = lstsq(&a, &b);
    let fit = &a * &x;
    let q = quality(&zb, fit.as_slice());
    let ss = (&b - &fit).norm_squared();
    let k_da = x[2];
    // Linearised covariance: the design with the derivative over ln tau_DA, sigma^2 from the
    // residual (block residuals taken as independent).
    let h = 1e-4;
    let dlag: Vec<f64> = lag((lt + h).exp())
        .iter()
        .zip(lag((lt - h).exp()))
        .map(|(p, q)| k_da * (p - q) / (2.0 * h))
        .collect();
    let jac = DMatrix::from_fn(m, 6, |i, j| match j {
        0 => yb[i],
        1 => ib[i],
        2 => lagb[i],
        3 => dlag[i],
        4 => tb[i],
        _ => 1.0,
    });
    let (js, scale) = crate::linalg::unit_columns(&jac);
    // The block residuals are not white: the DAC's quantisation (the recorded U is the
    // command) leaves a constant charge per hold, and a bench adds drift. Their lag-1
    // autocorrelation rho (between neighbouring blocks of one hold) scales the variance by
    // (1 + rho) / (1 - rho), the effective sample count of an AR(1) residual.
    let res: Vec<f64> = (0..m).map(|i| b[i] - fit[i]).collect();
    let (mut num, mut den) = (0.0, 0.0);
    for i in 0..m {
        den += res[i] * res[i];
        if i + 1 < m && blocks[i].2 == blocks[i + 1].2 {
            num += res[i] * res[i + 1];
        }
    }
    let rho = if den > 0.0 {
        (num / den).clamp(0.0, 0.999)
    } else {
        0.0
    };
    let sigma2 = ss / (m as f64 - 6.0).max(1.0) * (1.0 + rho) / (1.0 - rho);
    let info = js.transpose() * &js;
    let inv = info.clone().try_inverse().unwrap_or_else(|| {
        // Singular (no absorption at all makes the tau column zero): the pseudo-inverse.
        info.pseudo_inverse(1e-12)
            .unwrap_or_else(|_| DMatrix::zeros(6, 6))
    });
    let cov = DMatrix::from_fn(6, 6, |i, j| sigma2 * inv[(i, j)] / (scale[i] * scale[j]));
    // Parameter order of NAMES in the Jacobian's columns (ln tau at 3, I_0 at 4).
    let col = [0usize, 1, 2, 3, 4];
    let se = |i: usize| cov[(col[i], col[i])].max(0.0).sqrt();
    let corr: Vec<(&'static str, &'static str, f64)> = (0..5)
        .flat_map(|i| ((i + 1)..5).map(move |j| (i, j)))
        .map(|(i, j)| {
            let d = se(i) * se(j);
            let r = if d > 0.0 {
                cov[(col[i], col[j])] / d
            } else {
                f64::NAN
            };
            (NAMES[i], NAMES[j], r)
        })
        .collect();
    let conductance = Estimate {
        value: x[1],
        se: se(1),
    };
    let k = Estimate {
        value: k_da,
        se: se(2),
    };
    let tau_est = Estimate {
        value: tau,
        se: tau * se(3),
    };
    let da_detected = k.value.abs() > SIGNIFICANT_SE * k.se;
    let at_bound = ib_best == 0 || ib_best == SCAN - 1;
    if da_detected && at_bound {
        return Err(IdentifyError::Fit(format!(
            "{}: the dielectric absorption's time constant ran to the search bound ({:.3} s; \
             searched {:.3} s to {:.0} s): with holds of this length it cannot be told from \
             {}; hold each level for two to three times tau_DA",
            s.source,
            tau,
            lo.exp(),
            hi.exp(),
            if ib_best == 0 {
                "the displacement's own step"
            } else {
                "the leakage"
            }
        )));
    }
    let leak_detected = conductance.value > SIGNIFICANT_SE * conductance.se;
    let u_max = s.u_v.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let i_max = integral.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    Ok(HoldFit {
        alpha_c_per_m: Estimate {
            value: x[0],
            se: se(0),
        },
        leak_conductance_s: conductance,
        r_leak_ohm: leak_detected.then(|| 1.0 / conductance.value),
        k_da_c_per_v: k,
        tau_da_s: tau_est,
        da_detected,
        drift_current_a: Estimate {
            value: x[3],
            se: se(4),
        },
        correlation: corr,
        quality: q,
        leak_charge_c: conductance.value * i_max,
        da_charge_c: k.value * u_max,
        holds: pieces.len(),
        residual_rho: rho,
        resets,
        span_s: span,
    })
}
