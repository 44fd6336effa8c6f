//! The four fits: creep (long step), hysteresis (sweep), dynamics (step), compliance and
//! force-charge coefficient (force series).

use nalgebra::{DMatrix, DVector};
use selfsense_dsp::{ContinuousTf, PlayOperator, Poly};
use selfsense_observer::{ObserverParams, StaticObserver};

use crate::linalg::{levenberg_marquardt, lstsq, nelder_mead, nnls};
use crate::lti::{factor, PoleZero};
use crate::{CreepFit, DynamicsFit, ForceFit, HysteresisFit, IdentifyError, Quality, Signals};

/// The charges of one recording, computed by the observer's own static part (so that the
/// identified Gamma and creep are exactly what the observer subtracts).
#[derive(Debug, Clone)]
pub(crate) struct Charges {
    /// The quasi-static charge `N(s)^-1 [q - L - Q_DA]` with `N = (C_r - C H(s)) / (C_r -
    /// C H(0))`, the charge-amplifier resets stitched: `(C_r - C H(0)) U_eq`, what
    /// `Gamma(U) + CR(U)` must reproduce at any speed, C.
    pub qs: Vec<f64>,
    /// `q - L - Q_DA`: the charge of the displacement (and of the force), C.
    pub qp: Vec<f64>,
    /// Segment of each row (a new one after each run of invalid rows); `usize::MAX`:
    /// invalid row.
    pub segment: Vec<usize>,
    /// Whether segment 0 starts at rest (U = 0 on the first row): its charge is absolute.
    pub absolute_first: bool,
}

pub(crate) fn charges(base: &ObserverParams, s: &Signals) -> Result<Charges, IdentifyError> {
    charges_of(base, s, true)
}

/// As [`charges`], but `qp` is the measured charge `q` itself when `remove_leak_da` is false
/// (the hold fit identifies the leakage and the absorption from it).
pub(crate) fn charges_of(
    base: &ObserverParams,
    s: &Signals,
    remove_leak_da: bool,
) -> Result<Charges, IdentifyError> {
    let mut p = base.clone();
    p.ts_s = s.ts_s;
    p.hysteresis_thresholds_v = vec![0.0];
    p.hysteresis_weights_c_per_v = vec![0.0];
    p.creep = None;
    let mut so = StaticObserver::new(&p).map_err(|e| IdentifyError::Model(e.to_string()))?;
    let mut qp = Vec::with_capacity(s.len());
    let mut segment = Vec::with_capacity(s.len());
    let mut seg = 0;
    let mut in_gap = false;
    let mut any = false;
    for k in 0..s.len() {
        let e = so.step(s.u_v[k], s.uo_v[k]);
        qp.push(if remove_leak_da {
            e.q_c - e.leakage_c - e.q_da_c
        } else {
            e.q_c
        });
        if s.invalid[k] {
            if any {
                in_gap = true;
            }
            segment.push(usize::MAX);
        } else {
            if in_gap {
                seg += 1;
                in_gap = false;
            }
            any = true;
            segment.push(seg);
        }
    }
    let qs = quasi_static(&p, &qp, &segment)?;
    Ok(Charges {
        qs,
        qp,
        segment,
        absolute_first: s.u_v.first().is_some_and(|u| *u == 0.0) && !s.invalid[0],
    })
}

/// Stitches the charge across each run of invalid rows (the offset a reset leaves, from
/// straight lines through the 40 valid samples on either side, met at the gap's middle;
/// the gap filled linearly), then filters it by `N(s)^-1`.
fn quasi_static(
    p: &ObserverParams,
    qp: &[f64],
    segment: &[usize],
) -> Result<Vec<f64>, IdentifyError> {
    let mut q = qp.to_vec();
    let n = q.len();
    let line = |idx: &[usize], q: &[f64]| -> (f64, f64) {
        let m = idx.len() as f64;
        let mx = idx.iter().map(|i| *i as f64).sum::<f64>() / m;
        let my = idx.iter().map(|i| q[*i]).sum::<f64>() / m;
        let sxx: f64 = idx.iter().map(|i| (*i as f64 - mx).powi(2)).sum();
        let sxy: f64 = idx.iter().map(|i| (*i as f64 - mx) * (q[*i] - my)).sum();
        let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        (my - b * mx, b)
    };
    let mut k = 0;
    while k < n {
        if segment[k] != usize::MAX {
            k += 1;
            continue;
        }
        let a = k;
        while k < n && segment[k] == usize::MAX {
            k += 1;
        }
        let b = k;
        let left: Vec<usize> = (a.saturating_sub(40)..a).collect();
        let right: Vec<usize> = (b..(b + 40).min(n)).collect();
        if left.len() < 2 || right.len() < 2 {
            // A gap at either end: hold the nearest valid value.
            let v = if left.is_empty() {
                q.get(b).copied().unwrap_or(0.0)
            } else {
                q[a - 1]
            };
            for x in q[a..b].iter_mut() {
                *x = v;
            }
            continue;
        }
        let (la, lb) = line(&left, &q);
        let (ra, rb) = line(&right, &q);
        let mid = 0.5 * (a + b) as f64;
        let offset = (la + lb * mid) - (ra + rb * mid);
        for x in q[b..].iter_mut() {
            *x += offset;
        }
        let (y0, y1) = (la + lb * (a as f64 - 1.0), q[b]);
        for (j, x) in q[a..b].iter_mut().enumerate() {
            let f = (j + 1) as f64 / (b - a + 1) as f64;
            *x = y0 + f * (y1 - y0);
        }
    }
    let h = &p.charge_amp.tf;
    let c_r = p.c_reference_f;
    let c = p.c_feedback_f;
    let k0 = c_r - c * h.dc_gain();
    let inv = ContinuousTf {
        gain: k0,
        num: h.den.clone(),
        den: vec![h.denominator().scale(c_r).add(&h.numerator().scale(-c)).0],
    };
    let zpk = selfsense_dsp::discretise(&inv, p.charge_amp.method, p.ts_s)
        .map_err(|e| IdentifyError::Model(format!("N(s)^-1: {e}")))?;
    let mut f = selfsense_dsp::SosFilter::from_zpk(&zpk)
        .map_err(|e| IdentifyError::Model(format!("N(s)^-1: {e}")))?;
    Ok(q.iter().map(|v| f.step(*v)).collect())
}

pub(crate) fn quality(data: &[f64], fit: &[f64]) -> Quality {
    let n = data.len().max(1) as f64;
    let mean = data.iter().sum::<f64>() / n;
    let var = data.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let res: Vec<f64> = data.iter().zip(fit).map(|(d, f)| d - f).collect();
    let rm = res.iter().sum::<f64>() / n;
    let rvar = res.iter().map(|v| (v - rm).powi(2)).sum::<f64>() / n;
    Quality {
        samples: data.len(),
        rms: (res.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        max_abs: res.iter().fold(0.0, |m, v| m.max(v.abs())),
        vaf_percent: if var > 0.0 {
            100.0 * (1.0 - rvar / var)
        } else {
            f64::NAN
        },
    }
}

/// First-order lag `1 / (tau s + 1)` of `u`, zero-order hold, in the observer's convention
/// (output at k from inputs up to k - 1, as the discretised creep filter runs).
fn lag(u: &[f64], tau: f64, ts: f64) -> Vec<f64> {
    let a = (-ts / tau).exp();
    let mut x = 0.0;
    let mut out = Vec::with_capacity(u.len());
    for v in u {
        out.push(x);
        x = a * x + (1.0 - a) * v;
    }
    out
}

/// The runs of constant value of `u`: (start, end, value).
pub(crate) fn constant_runs(u: &[f64]) -> Vec<(usize, usize, f64)> {
    let mut runs = Vec::new();
    let mut a = 0;
    for k in 1..=u.len() {
        if k == u.len() || u[k] != u[a] {
            runs.push((a, k, u[a]));
            a = k;
        }
    }
    runs
}

/// Block means of [`lag`] over `blocks` (sorted, each inside one run), in closed form per
/// run of constant input: within a run of value U from row s, x[s + j] = U + (x[s] - U) a^j.
pub(crate) fn lag_block_means(
    runs: &[(usize, usize, f64)],
    blocks: &[(usize, usize)],
    tau: f64,
    ts: f64,
) -> Vec<f64> {
    let a = (-ts / tau).exp();
    let mut out = Vec::with_capacity(blocks.len());
    let mut x = 0.0;
    let mut bi = 0;
    for (start, end, u) in runs {
        while bi < blocks.len() && blocks[bi].0 < *end {
            let (b0, b1) = blocks[bi];
            let n = (b1 - b0) as f64;
            let decay = a.powi((b0 - start) as i32);
            let mean_pow = if a < 1.0 {
                (1.0 - a.powf(n)) / (n * (1.0 - a))
            } else {
                1.0
            };
            out.push(u + (x - u) * decay * mean_pow);
            bi += 1;
        }
        x = u + (x - u) * a.powi((end - start) as i32);
    }
    out
}

/// Block means of `x` over the rows of `blocks` (start, end).
pub(crate) fn block_means(x: &[f64], blocks: &[(usize, usize)]) -> Vec<f64> {
    blocks
        .iter()
        .map(|(a, b)| x[*a..*b].iter().sum::<f64>() / (b - a) as f64)
        .collect()
}

/// Blocks of `len` rows inside runs of rows with the same `key` (`usize::MAX`: skip).
pub(crate) fn blocks_by(key: &[usize], len: usize) -> Vec<(usize, usize, usize)> {
    let mut out = Vec::new();
    let mut k = 0;
    while k < key.len() {
        if key[k] == usize::MAX {
            k += 1;
            continue;
        }
        let start = k;
        while k < key.len() && key[k] == key[start] && k - start < len {
            k += 1;
        }
        if k - start == len || (k - start >= len / 2 && k - start > 0) {
            out.push((start, k, key[start]));
        }
    }
    out
}

/// Subtracts the mean per group from each column and the target (the least-squares
/// solution with one free offset per group), groups in `free_groups`.
fn demean(
    cols: &mut [Vec<f64>],
    target: &mut [f64],
    group: &[usize],
    free: &dyn Fn(usize) -> bool,
) {
    let ng = group.iter().copied().max().map_or(0, |m| m + 1);
    let mut count = vec![0.0; ng];
    for g in group {
        count[*g] += 1.0;
    }
    let center = |x: &mut [f64]| {
        let mut sum = vec![0.0; ng];
        for (v, g) in x.iter().zip(group) {
            sum[*g] += v;
        }
        for (v, g) in x.iter_mut().zip(group) {
            if free(*g) {
                *v -= sum[*g] / count[*g];
            }
        }
    };
    for c in cols.iter_mut() {
        center(c);
    }
    center(target);
}

/// The pieces of a record where U is constant: `key[k]` numbers the (reset segment, level)
/// run of sample k, or is `usize::MAX` for the first `settle_s` after each change of U, out of
/// a segment, or (with `need_y`) without a displacement sample. Returns the keys and the
/// number of changes of U.
pub(crate) fn constant_pieces(
    s: &Signals,
    c: &Charges,
    settle_s: f64,
    need_y: bool,
) -> (Vec<usize>, usize) {
    let settle = (settle_s / s.ts_s).ceil() as usize;
    let mut key = vec![usize::MAX; s.len()];
    let mut piece = 0;
    let mut since = 0usize;
    let mut changes = 0;
    for (k, slot) in key.iter_mut().enumerate() {
        if k > 0 && s.u_v[k] != s.u_v[k - 1] {
            since = 0;
            piece += 1;
            changes += 1;
        } else {
            since += 1;
        }
        if k > 0 && c.segment[k] != c.segment[k - 1] {
            piece += 1;
        }
        if since >= settle && c.segment[k] != usize::MAX && (!need_y || s.y_m[k].is_finite()) {
            *slot = piece;
        }
    }
    (key, changes)
}

/// The creep of a long-step record: `z = Gamma(U) + sum_j g_j / (tau_j s + 1) U`, with Gamma
/// constant (one free level) on every interval where U is constant; the first `settle_s`
/// after each change of U are left out (the charge amplifier's and H's own transients).
pub(crate) fn fit_creep(
    s: &Signals,
    c: &Charges,
    terms: usize,
    settle_s: f64,
) -> Result<CreepFit, IdentifyError> {
    let ts = s.ts_s;
    let (key, changes) = constant_pieces(s, c, settle_s, false);
    if changes == 0 || changes > 20 {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: format!(
                "column u_v: the creep record must be a few long voltage steps (found {changes} changes of U)"
            ),
        });
    }
    let span = (s.len() as f64) * ts;
    let block = ((0.01 / ts).round() as usize).max(1);
    let blocks = blocks_by(&key, block);
    let bl: Vec<(usize, usize)> = blocks.iter().map(|(a, b, _)| (*a, *b)).collect();
    let group_raw: Vec<usize> = blocks.iter().map(|(_, _, g)| *g).collect();
    // Renumber groups densely.
    let mut ids: Vec<usize> = group_raw.clone();
    ids.sort_unstable();
    ids.dedup();
    let group: Vec<usize> = group_raw
        .iter()
        .map(|g| ids.binary_search(g).unwrap_or(0))
        .collect();
    if blocks.len() < 10 * (terms + 1) {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: "too few steady samples after the voltage steps to fit a creep".into(),
        });
    }
    let zb = block_means(&c.qs, &bl);
    let runs = constant_runs(&s.u_v);
    let solve = |taus: &[f64]| -> (Vec<f64>, f64, Vec<f64>) {
        let mut cols: Vec<Vec<f64>> = taus
            .iter()
            .map(|tau| lag_block_means(&runs, &bl, *tau, ts))
            .collect();
        let mut t = zb.clone();
        demean(&mut cols, &mut t, &group, &|_| true);
        // A few columns: normal equations (scaled), solved by the SVD.
        let n = cols.len();
        let scale: Vec<f64> = cols
            .iter()
            .map(|c| {
                c.iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt()
                    .max(f64::MIN_POSITIVE)
            })
            .collect();
        let ata = DMatrix::from_fn(n, n, |i, j| {
            cols[i]
                .iter()
                .zip(&cols[j])
                .map(|(a, b)| a * b)
                .sum::<f64>()
                / (scale[i] * scale[j])
        });
        let atb = DVector::from_fn(n, |i, _| {
            cols[i].iter().zip(&t).map(|(a, b)| a * b).sum::<f64>() / scale[i]
        });
        let xs = lstsq(&ata, &atb);
        let x: Vec<f64> = xs.iter().zip(&scale).map(|(v, sc)| v / sc).collect();
        let mut ss = 0.0;
        let fit: Vec<f64> = (0..t.len())
            .map(|r| {
                let f: f64 = (0..n).map(|j| x[j] * cols[j][r]).sum();
                ss += (t[r] - f).powi(2);
                f
            })
            .collect();
        (x, ss, fit)
    };
    // Variable projection over ln tau, several starts spread over the record's length.
    let mut best: Option<(Vec<f64>, f64)> = None;
    for start in 0..3 {
        let x0: Vec<f64> = (0..terms)
            .map(|j| {
                let frac = (j as f64 + 1.0) / (terms as f64 + 1.0);
                (span * 0.02 * (50.0_f64).powf(frac) * [0.5, 1.0, 2.0][start]).ln()
            })
            .collect();
        let cost = |lt: &[f64]| -> f64 {
            let taus: Vec<f64> = lt.iter().map(|v| v.exp()).collect();
            if taus.iter().any(|t| *t < 5.0 * ts || *t > 20.0 * span) {
                return f64::INFINITY;
            }
            solve(&taus).1
        };
        let x = nelder_mead(&cost, &x0, &vec![0.5; terms], 300);
        let v = cost(&x);
        if best.as_ref().is_none_or(|(_, b)| v < *b) {
            best = Some((x, v));
        }
    }
    let (lt, _) = best.ok_or_else(|| IdentifyError::Fit("creep: no solution".into()))?;
    let mut taus: Vec<f64> = lt.iter().map(|v| v.exp()).collect();
    taus.sort_by(f64::total_cmp);
    let (gains, _, fit) = solve(&taus);
    let mut t = zb.clone();
    let mut none: Vec<Vec<f64>> = Vec::new();
    demean(&mut none, &mut t, &group, &|_| true);
    let q = quality(&t, &fit);
    Ok(CreepFit {
        tf: creep_tf(&taus, &gains),
        time_constants_s: taus,
        gains_c_per_v: gains,
        quality: q,
    })
}

/// `sum_j g_j / (tau_j s + 1)` as one factored transfer function: gain = the DC gain,
/// numerator normalised to 1 at s = 0, den = prod (tau_j s + 1).
pub(crate) fn creep_tf(taus: &[f64], gains: &[f64]) -> ContinuousTf {
    let mut num = Poly(vec![0.0]);
    for (j, g) in gains.iter().enumerate().take(taus.len()) {
        let mut term = Poly(vec![*g]);
        for (i, t) in taus.iter().enumerate() {
            if i != j {
                term = term.mul(&Poly(vec![*t, 1.0]));
            }
        }
        num = num.add(&term);
    }
    let num = num.trimmed();
    let g0 = num.eval_real(0.0);
    let den: Vec<Vec<f64>> = taus.iter().map(|t| vec![*t, 1.0]).collect();
    if g0 == 0.0 || num.degree() == 0 {
        return ContinuousTf {
            gain: g0,
            num: vec![],
            den,
        };
    }
    let mut c: Vec<f64> = num.0.iter().map(|v| v / g0).collect();
    while c.len() > 1 && c[0].abs() <= 1e-14 * c.iter().fold(0.0_f64, |m, v| m.max(v.abs())) {
        c.remove(0);
    }
    ContinuousTf {
        gain: g0,
        num: if c.len() > 1 { vec![c] } else { vec![] },
        den,
    }
}

/// The thresholds of an `n`-play operator over inputs up to `u_max`:
/// `r_i = u_max (i / n)^power`, i = 0 .. n-1 (the r = 0 play is the linear part; power 1 is
/// a uniform grid, power 2 puts the thresholds closer together at low voltage).
pub fn default_thresholds(n: usize, u_max: f64, power: f64) -> Vec<f64> {
    (0..n)
        .map(|i| u_max * (i as f64 / n as f64).powf(power))
        .collect()
}

/// Prandtl-Ishlinskii weights (non-negative least squares) so that `Gamma(U) = z - CR(U)` on
/// a sweep, one free charge offset per segment after a reset (and for the first if the
/// record does not start at rest).
pub(crate) fn fit_hysteresis(
    s: &Signals,
    c: &Charges,
    thresholds: &[f64],
    creep: Option<&ContinuousTfRunner>,
) -> Result<HysteresisFit, IdentifyError> {
    let ts = s.ts_s;
    let block = ((1e-3 / ts).round() as usize).max(1);
    let blocks = blocks_by(&c.segment, block);
    let bl: Vec<(usize, usize)> = blocks.iter().map(|(a, b, _)| (*a, *b)).collect();
    let group: Vec<usize> = blocks.iter().map(|(_, _, g)| *g).collect();
    if blocks.len() < 4 * thresholds.len() {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: "too few valid samples for a hysteresis fit".into(),
        });
    }
    let mut target: Vec<f64> = c.qs.clone();
    if let Some(cr) = creep {
        for (t, v) in target.iter_mut().zip(cr.run(&s.u_v)) {
            *t -= v;
        }
    }
    let mut cols: Vec<Vec<f64>> = thresholds
        .iter()
        .map(|r| {
            let mut p = PlayOperator::new(*r, 0.0);
            let full: Vec<f64> = s.u_v.iter().map(|u| p.step(*u)).collect();
            block_means(&full, &bl)
        })
        .collect();
    let mut t = block_means(&target, &bl);
    let abs0 = c.absolute_first;
    demean(&mut cols, &mut t, &group, &|g| !(g == 0 && abs0));
    let a = DMatrix::from_fn(t.len(), cols.len(), |i, j| cols[j][i]);
    let b = DVector::from_vec(t.clone());
    let w = nnls(&a, &b, &vec![false; thresholds.len()]);
    let fit = &a * &w;
    let q = quality(&t, fit.as_slice());
    Ok(HysteresisFit {
        thresholds_v: thresholds.to_vec(),
        weights_c_per_v: w.iter().copied().collect(),
        quality: q,
    })
}

/// A continuous filter run on a held input in the observer's convention (for the creep).
#[derive(Debug, Clone)]
pub(crate) struct ContinuousTfRunner {
    pub taus: Vec<f64>,
    pub gains: Vec<f64>,
    pub ts: f64,
}

impl ContinuousTfRunner {
    pub(crate) fn run(&self, u: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; u.len()];
        for (tau, g) in self.taus.iter().zip(&self.gains) {
            for (o, v) in out.iter_mut().zip(lag(u, *tau, self.ts)) {
                *o += g * v;
            }
        }
        out
    }
}

/// The basis signals of a piecewise-constant input: one per change of level, 0 before it,
/// rising like U through the change, 1 after. A rate-independent hysteresis keeps its
/// output constant between changes, so any such input's quasi-static response is
/// `offset + sum_k A_k b_k` whatever the hysteresis does.
pub(crate) fn step_bases(s: &Signals) -> Result<Vec<Vec<f64>>, IdentifyError> {
    let u = &s.u_v;
    let mut bases = Vec::new();
    let mut k = 1;
    while k < u.len() {
        if u[k] == u[k - 1] {
            k += 1;
            continue;
        }
        let start = k;
        let before = u[k - 1];
        while k < u.len() && u[k] != u[k - 1] {
            k += 1;
        }
        let after = u[k - 1];
        if after == before {
            continue;
        }
        let mut b = vec![0.0; u.len()];
        for (j, v) in b.iter_mut().enumerate().skip(start) {
            *v = if j < k {
                (u[j] - before) / (after - before)
            } else {
                1.0
            };
        }
        bases.push(b);
        if bases.len() > 64 {
            return Err(IdentifyError::Data {
                file: s.source.clone(),
                message: "column u_v: the step record must be piecewise constant (steps or a PRBS with at most 64 changes)".into(),
            });
        }
    }
    if bases.is_empty() {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: "column u_v: no voltage step in the record".into(),
        });
    }
    Ok(bases)
}

#[allow(clippy::too_many_arguments)]
/// Output-error fit of `data = offset_seg + sum_k A_k M[b_k] (+ A_c M[extra])` over the
/// model `M` (its value at 0 fixed), parameters by Levenberg-Marquardt, amplitudes and
/// offsets by linear least squares for each trial (variable projection).
pub(crate) fn fit_dynamics(
    data: &[f64],
    rows: &[usize],
    segment: &[usize],
    bases: &[Vec<f64>],
    n_steps: usize,
    init: &PoleZero,
    ts: f64,
    scan_resonance: bool,
) -> Result<DynamicsFit, IdentifyError> {
    let nseg = rows.iter().map(|r| segment[*r]).max().map_or(1, |m| m + 1);
    let solve = |m: &PoleZero| -> Option<(Vec<f64>, Vec<f64>, f64)> {
        let resp: Vec<Vec<f64>> = bases
            .iter()
            .map(|b| m.simulate(b, ts))
            .collect::<Option<_>>()?;
        // Normal equations accumulated row by row (columns: the responses, then one
        // indicator per segment), columns scaled to unit norm.
        let nr = resp.len();
        let ncol = nr + nseg;
        let mut ata = DMatrix::<f64>::zeros(ncol, ncol);
        let mut atb = DVector::<f64>::zeros(ncol);
        let mut row = vec![0.0; ncol];
        for r in rows {
            for (j, v) in row.iter_mut().enumerate().take(nr) {
                *v = resp[j][*r];
            }
            for v in row[nr..].iter_mut() {
                *v = 0.0;
            }
            row[nr + segment[*r]] = 1.0;
            let d = data[*r];
            for i in 0..ncol {
                let ri = row[i];
                if ri == 0.0 {
                    continue;
                }
                atb[i] += ri * d;
                for j in i..ncol {
                    ata[(i, j)] += ri * row[j];
                }
            }
        }
        for i in 0..ncol {
            for j in 0..i {
                ata[(i, j)] = ata[(j, i)];
            }
        }
        let scale: Vec<f64> = (0..ncol)
            .map(|j| ata[(j, j)].sqrt().max(f64::MIN_POSITIVE))
            .collect();
        let an = DMatrix::from_fn(ncol, ncol, |i, j| ata[(i, j)] / (scale[i] * scale[j]));
        let bn = DVector::from_fn(ncol, |i, _| atb[i] / scale[i]);
        let xs = match an.clone().cholesky() {
            Some(ch) => ch.solve(&bn),
            None => lstsq(&an, &bn),
        };
        let x: Vec<f64> = xs.iter().zip(&scale).map(|(v, sc)| v / sc).collect();
        let mut ss = 0.0;
        let mut fit = Vec::with_capacity(rows.len());
        for r in rows {
            let mut f = x[nr + segment[*r]];
            for (j, rj) in resp.iter().enumerate() {
                f += x[j] * rj[*r];
            }
            ss += (data[*r] - f).powi(2);
            fit.push(f);
        }
        if !ss.is_finite() {
            return None;
        }
        Some((x, fit, ss))
    };
    let mut start = init.clone();
    if scan_resonance && !start.poles_pairs.is_empty() {
        // The lightly damped mode makes the cost ripple in frequency: scan it first.
        let mut best = (f64::INFINITY, 1.0);
        for i in -20..=20 {
            let f = 1.0 + 0.005 * i as f64;
            let mut m = init.clone();
            m.poles_pairs[0].0 *= f;
            if let Some((_, _, ss)) = solve(&m) {
                if ss < best.0 {
                    best = (ss, f);
                }
            }
        }
        start.poles_pairs[0].0 *= best.1;
    }
    let scale = {
        let b: Vec<f64> = rows.iter().map(|r| data[*r]).collect();
        b.iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()))
            .max(f64::MIN_POSITIVE)
    };
    // Roots beyond half the Nyquist frequency cannot be identified from the samples: they
    // keep their initial (base model) values.
    let full0 = start.params();
    let limit = 0.5 * std::f64::consts::PI / ts;
    let free: Vec<usize> = start
        .param_frequencies()
        .iter()
        .enumerate()
        .filter(|(_, f)| **f < limit)
        .map(|(i, _)| i)
        .collect();
    let expand = |p: &[f64]| -> Vec<f64> {
        let mut full = full0.clone();
        for (k, i) in free.iter().enumerate() {
            full[*i] = p[k];
        }
        full
    };
    let residual = |p: &[f64]| -> Option<Vec<f64>> {
        let m = start.with_params(&expand(p))?;
        let (x, fit, _) = solve(&m)?;
        let _ = x;
        Some(
            rows.iter()
                .zip(&fit)
                .map(|(r, f)| (data[*r] - f) / scale)
                .collect(),
        )
    };
    let p0: Vec<f64> = free.iter().map(|i| full0[*i]).collect();
    let lm = levenberg_marquardt(&residual, &p0, 200).ok_or_else(|| {
        IdentifyError::Fit("dynamics: the initial model cannot be simulated".into())
    })?;
    let model = start
        .with_params(&expand(&lm.theta))
        .ok_or_else(|| IdentifyError::Fit("dynamics: no admissible model".into()))?;
    let (x, fit, _) = solve(&model).ok_or_else(|| {
        IdentifyError::Fit("dynamics: the fitted model cannot be simulated".into())
    })?;
    let d: Vec<f64> = rows.iter().map(|r| data[*r]).collect();
    Ok(DynamicsFit {
        tf: model.to_tf(),
        amplitudes: x[..n_steps].to_vec(),
        quality: quality(&d, &fit),
        iterations: lm.iterations,
        model,
    })
}

/// H(s) from the normalised charge response `N(s) = (C_r - C H(s)) / (C_r - C H(0))` and
/// `S = C_r - C H(0)`: `H = (C_r - S N) / C`.
pub(crate) fn h_from_n(n: &PoleZero, c_r: f64, c: f64, s_slope: f64) -> Option<ContinuousTf> {
    let tf = n.to_tf();
    let num = tf.numerator();
    let den = tf.denominator();
    let hn = den.scale(c_r).add(&num.scale(-s_slope)).scale(1.0 / c);
    let (lead_n, num_f) = factor(&hn)?;
    let (lead_d, den_f) = factor(&den)?;
    Some(ContinuousTf {
        gain: lead_n / lead_d,
        num: num_f,
        den: den_f,
    })
}

/// s_p and beta from a force series at constant voltage: block means where the force is
/// steady, `y = y0 - s_p F`, `q - L - Q_DA = q0 + beta F` (one offset per segment).
pub(crate) fn fit_force(s: &Signals, c: &Charges) -> Result<ForceFit, IdentifyError> {
    if !s.has_force() {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: "no force column (f_true_n, f_ext_n, f_n, f_mn or f_un)".into(),
        });
    }
    let u_span = s.u_v.iter().fold(f64::NEG_INFINITY, |m, v| m.max(*v))
        - s.u_v.iter().fold(f64::INFINITY, |m, v| m.min(*v));
    if u_span > 1e-3 {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: format!("column u_v: the force series must hold the voltage constant (it spans {u_span:.3} V)"),
        });
    }
    let ts = s.ts_s;
    let block = ((0.01 / ts).round() as usize).max(2);
    let f_ok: Vec<usize> = (0..s.len())
        .map(|k| {
            if s.f_n[k].is_finite() && c.segment[k] != usize::MAX {
                c.segment[k]
            } else {
                usize::MAX
            }
        })
        .collect();
    let blocks = blocks_by(&f_ok, block);
    let f_max = s
        .f_n
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0_f64, |m, v| m.max(*v));
    let f_min = s
        .f_n
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0_f64, |m, v| m.min(*v));
    let span = f_max - f_min;
    if span <= 0.0 {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: "column f: the force never changes".into(),
        });
    }
    let steady: Vec<(usize, usize, usize)> = blocks
        .into_iter()
        .filter(|(a, b, _)| {
            let w = &s.f_n[*a..*b];
            let hi = w.iter().fold(f64::NEG_INFINITY, |m, v| m.max(*v));
            let lo = w.iter().fold(f64::INFINITY, |m, v| m.min(*v));
            hi - lo < 0.002 * span
        })
        .collect();
    let bl: Vec<(usize, usize)> = steady.iter().map(|(a, b, _)| (*a, *b)).collect();
    let group: Vec<usize> = steady.iter().map(|(_, _, g)| *g).collect();
    let fb = block_means(&s.f_n, &bl);
    let loaded = fb.iter().filter(|f| f.abs() > 0.2 * span).count();
    if loaded < 10 {
        return Err(IdentifyError::Data {
            file: s.source.clone(),
            message: "too few steady loaded samples in the force series".into(),
        });
    }
    // Compliance: one offset for all (the sensor's zero), slope -s_p.
    let (s_p, qy) = if s.has_displacement() {
        let yb = block_means(&s.y_m, &bl);
        let a = DMatrix::from_fn(fb.len(), 2, |i, j| if j == 0 { 1.0 } else { fb[i] });
        let x = lstsq(&a, &DVector::from_vec(yb.clone()));
        let fit = &a * &x;
        (Some(-x[1]), Some(quality(&yb, fit.as_slice())))
    } else {
        (None, None)
    };
    let mut cols = vec![fb.clone()];
    let mut t = block_means(&c.qp, &bl);
    let abs0 = c.absolute_first;
    demean(&mut cols, &mut t, &group, &|g| !(g == 0 && abs0));
    let a = DMatrix::from_fn(t.len(), 1, |i, _| cols[0][i]);
    let x = lstsq(&a, &DVector::from_vec(t.clone()));
    let fit = &a * &x;
    Ok(ForceFit {
        s_p_m_per_n: s_p,
        beta_c_per_n: x[0],
        compliance_quality: qy,
        charge_quality: quality(&t, fit.as_slice()),
        force_span_n: span,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_lag_block_means_match_the_recursion() {
        let u: Vec<f64> = (0..3000)
            .map(|k| match k {
                0..=99 => 0.0,
                100 => 20.0,
                101..=1999 => 40.0,
                _ => -5.0,
            })
            .collect();
        let blocks: Vec<(usize, usize)> =
            vec![(10, 20), (150, 160), (500, 530), (1990, 2000), (2400, 2410)];
        let runs = constant_runs(&u);
        let fast = lag_block_means(&runs, &blocks, 0.3, 1e-3);
        let slow = block_means(&lag(&u, 0.3, 1e-3), &blocks);
        for (a, b) in fast.iter().zip(&slow) {
            assert!((a - b).abs() < 1e-12 * 40.0, "{a} vs {b}");
        }
    }
}
