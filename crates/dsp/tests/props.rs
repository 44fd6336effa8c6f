//! Property tests of the maths (issue 7): discretisation keeps stability and the DC gain,
//! a stable filter gives bounded output on bounded input (bounded by the l1 norm of its
//! impulse response, computed by an independent direct-form recursion), and the play and
//! Prandtl-Ishlinskii operators have their known properties: rate independence, the
//! wiping-out of minor loops, the initial loading curve, odd symmetry and the weighted
//! envelope.

use proptest::prelude::*;
use selfsense_dsp::{
    discretise, ContinuousTf, DiscreteZpk, Discretisation, PlayOperator, PrandtlIshlinskii,
    SosFilter,
};

const TS: f64 = 50e-6;

/// A denominator or numerator factor: `s + p` or `s^2 + 2 zeta w s + w^2`.
#[derive(Debug, Clone)]
enum Factor {
    Real(f64),
    Pair { zeta: f64, w: f64 },
}

impl Factor {
    fn coeffs(&self) -> Vec<f64> {
        match *self {
            Factor::Real(p) => vec![1.0, p],
            Factor::Pair { zeta, w } => vec![1.0, 2.0 * zeta * w, w * w],
        }
    }

    fn order(&self) -> usize {
        match self {
            Factor::Real(_) => 1,
            Factor::Pair { .. } => 2,
        }
    }
}

/// A stable factor: real pole in [-2e4, -500] rad/s, or a pair with w in [500, 2e4] rad/s
/// and damping in [0.05, 1] (every mode decays within ~800 samples at 20 kHz).
fn stable_factor() -> impl Strategy<Value = Factor> {
    prop_oneof![
        (500.0..2e4_f64).prop_map(Factor::Real),
        (0.05..1.0_f64, 500.0..2e4_f64).prop_map(|(zeta, w)| Factor::Pair { zeta, w }),
    ]
}

/// An unstable factor: a real pole at +[50, 2e4] rad/s or a pair with negative damping.
fn unstable_factor() -> impl Strategy<Value = Factor> {
    prop_oneof![
        (50.0..2e4_f64).prop_map(|p| Factor::Real(-p)),
        (-0.9..-0.01_f64, 200.0..2e4_f64).prop_map(|(zeta, w)| Factor::Pair { zeta, w }),
    ]
}

/// A zero factor anywhere (non-minimum-phase allowed).
fn any_zero() -> impl Strategy<Value = Factor> {
    prop_oneof![
        prop_oneof![-3e4..-10.0_f64, 10.0..3e4_f64].prop_map(Factor::Real),
        (-0.9..0.9_f64, 100.0..3e4_f64).prop_map(|(zeta, w)| Factor::Pair { zeta, w }),
    ]
}

fn method() -> impl Strategy<Value = Discretisation> {
    prop_oneof![
        Just(Discretisation::Zoh),
        Just(Discretisation::Tustin),
        (100.0..3e4_f64).prop_map(|w| Discretisation::TustinPrewarp { prewarp_rad_s: w }),
    ]
}

/// A proper TF from `den` and as many zeros as fit; the gain makes |H(0)| = `dc`.
fn tf(den: &[Factor], zeros: &[Factor], dc: f64) -> ContinuousTf {
    let n: usize = den.iter().map(Factor::order).sum();
    let mut num = Vec::new();
    let mut m = 0;
    for z in zeros {
        if m + z.order() <= n {
            m += z.order();
            num.push(z.coeffs());
        }
    }
    let den: Vec<Vec<f64>> = den.iter().map(Factor::coeffs).collect();
    let unit = ContinuousTf::new(1.0, num.clone(), den.clone()).unwrap();
    let g = dc / unit.dc_gain();
    ContinuousTf::new(g, num, den).unwrap()
}

fn sys() -> impl Strategy<Value = (Vec<Factor>, Vec<Factor>, f64)> {
    (
        prop::collection::vec(stable_factor(), 1..4),
        prop::collection::vec(any_zero(), 0..4),
        prop_oneof![-10.0..-0.1_f64, 0.1..10.0_f64],
    )
}

/// The impulse response by the direct-form recursion of `zpk.to_tf()` (independent of the
/// second-order sections).
fn impulse_direct(zpk: &DiscreteZpk, n: usize) -> Vec<f64> {
    let d = zpk.to_tf();
    let mut x = vec![0.0; n];
    x[0] = 1.0;
    let mut y = vec![0.0; n];
    for k in 0..n {
        let mut acc = 0.0;
        for (i, b) in d.b.iter().enumerate() {
            if k >= i {
                acc += b * x[k - i];
            }
        }
        for (i, a) in d.a.iter().enumerate().skip(1) {
            if k >= i {
                acc -= a * y[k - i];
            }
        }
        y[k] = acc;
    }
    y
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn stable_continuous_filters_stay_stable_and_keep_their_dc_gain(
        (den, zeros, dc) in sys(), m in method(),
    ) {
        let h = tf(&den, &zeros, dc);
        let zpk = discretise(&h, m, TS).unwrap();
        prop_assert!(zpk.is_stable(), "{:?}: radius {}", m, zpk.spectral_radius());
        // ZOH and Tustin both map s = 0 to z = 1.
        prop_assert!((zpk.dc_gain() - dc).abs() <= 1e-6 * dc.abs(), "{} vs {}", zpk.dc_gain(), dc);
    }

    #[test]
    fn unstable_continuous_filters_stay_unstable(
        bad in unstable_factor(),
        (den, zeros, dc) in sys(),
        m in method(),
    ) {
        let mut den = den;
        den.push(bad);
        let h = tf(&den, &zeros, dc);
        prop_assert!(!h.is_stable().unwrap());
        let zpk = discretise(&h, m, TS).unwrap();
        prop_assert!(!zpk.is_stable(), "{:?}: radius {}", m, zpk.spectral_radius());
        prop_assert!(zpk.spectral_radius() > 1.0);
    }

    #[test]
    fn bounded_input_gives_output_bounded_by_the_l1_norm(
        (den, zeros, dc) in sys(),
        m in method(),
        input in prop::collection::vec(-1.0..1.0_f64, 1..200),
        hold in 1..40_usize,
    ) {
        let h = tf(&den, &zeros, dc);
        let zpk = discretise(&h, m, TS).unwrap();
        let Ok(mut f) = SosFilter::from_zpk(&zpk) else {
            // The observer's own pairing builds every causal zpk; this one may refuse.
            return Ok(());
        };
        // Modes decay within ~800 samples: 20000 samples of impulse response bound it.
        let ir = impulse_direct(&zpk, 20_000);
        let l1: f64 = ir.iter().map(|v| v.abs()).sum();
        prop_assert!(l1.is_finite());
        let mut peak = 0.0_f64;
        for x in input.iter().flat_map(|x| std::iter::repeat_n(*x, hold)) {
            peak = peak.max(f.step(x).abs());
        }
        // The bound of a BIBO-stable filter for |x| <= 1 (with room for round-off).
        prop_assert!(peak <= l1 * (1.0 + 1e-6) + 1e-9, "peak {} > l1 {}", peak, l1);
        // And the sections agree with the direct form on the impulse response.
        f.reset();
        let first: Vec<f64> = (0..64).map(|k| f.step(if k == 0 { 1.0 } else { 0.0 })).collect();
        let scale = ir[..64].iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        for (a, b) in first.iter().zip(&ir) {
            prop_assert!((a - b).abs() <= 1e-7 * scale + 1e-12, "{} vs {}", a, b);
        }
    }
}

/// A path through `points`, each segment sampled with `steps` intermediate values.
fn refine(points: &[f64], steps: &[usize]) -> (Vec<f64>, Vec<usize>) {
    let mut out = vec![points[0]];
    let mut at = vec![0];
    for (i, w) in points.windows(2).enumerate() {
        let n = steps[i % steps.len()];
        for j in 1..=n {
            let t = j as f64 / (n + 1) as f64;
            out.push(w[0] + t * (w[1] - w[0]));
        }
        out.push(w[1]);
        at.push(out.len() - 1);
    }
    (out, at)
}

fn pi_shape() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    prop::collection::vec((0.1..20.0_f64, -1.0..1.0_f64), 1..12).prop_map(|v| {
        let mut r = 0.0;
        let mut th = Vec::new();
        let mut w = Vec::new();
        for (i, (dr, wi)) in v.into_iter().enumerate() {
            th.push(if i == 0 { 0.0 } else { r });
            r += dr;
            w.push(wi);
        }
        (th, w)
    })
}

fn path() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-150.0..150.0_f64, 2..40)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Rate independence: sampling each monotone segment more finely (a slower input with
    /// the same turning points) gives exactly the same output at the turning points.
    #[test]
    fn prandtl_ishlinskii_is_rate_independent(
        (th, w) in pi_shape(), u in path(), steps in prop::collection::vec(0..20_usize, 1..8),
    ) {
        let mut a = PrandtlIshlinskii::new(&th, &w).unwrap();
        let mut b = a.clone();
        let coarse: Vec<f64> = u.iter().map(|x| a.step(*x)).collect();
        let (fine, at) = refine(&u, &steps);
        let fine_out: Vec<f64> = fine.iter().map(|x| b.step(*x)).collect();
        for (k, i) in at.iter().enumerate() {
            prop_assert_eq!(coarse[k], fine_out[*i]);
        }
    }

    /// Wiping-out: once the input rises to a new maximum (beyond every earlier value and
    /// every threshold), the state no longer depends on the history before it: two
    /// different histories give identical outputs from then on.
    #[test]
    fn prandtl_ishlinskii_wipes_out_minor_loops(
        (th, w) in pi_shape(), h1 in path(), h2 in path(), tail in path(), extra in 0.0..50.0_f64,
    ) {
        let r_max = th[th.len() - 1];
        let peak = h1.iter().chain(&h2).fold(r_max, |m, v| m.max(*v)) + extra;
        let mut a = PrandtlIshlinskii::new(&th, &w).unwrap();
        let mut b = a.clone();
        for x in &h1 { a.step(*x); }
        for x in &h2 { b.step(*x); }
        prop_assert_eq!(a.step(peak), b.step(peak));
        for x in &tail {
            prop_assert_eq!(a.step(*x), b.step(*x));
        }
        // The same for the downward extreme.
        let low = -h1.iter().chain(&h2).chain(&tail).fold(r_max, |m, v| m.max(v.abs())) - extra;
        for x in &h1 { a.step(*x); }
        for x in &h2 { b.step(*x); }
        prop_assert_eq!(a.step(low), b.step(low));
    }

    /// The weighted envelope: every play stays within its threshold of the input, so the
    /// operator stays within `sum |w_i| r_i` of `(sum w_i) u`; for each play exactly
    /// `u - r <= p(u) <= u + r`.
    #[test]
    fn prandtl_ishlinskii_stays_within_the_weighted_envelope((th, w) in pi_shape(), u in path()) {
        let mut pi = PrandtlIshlinskii::new(&th, &w).unwrap();
        let slope: f64 = w.iter().sum();
        let width: f64 = th.iter().zip(&w).map(|(r, w)| r * w.abs()).sum();
        let mut plays: Vec<PlayOperator> = th.iter().map(|r| PlayOperator::new(*r, 0.0)).collect();
        for x in &u {
            let y = pi.step(*x);
            let tol = 1e-9 * (slope.abs() + width) * (1.0 + x.abs());
            prop_assert!((y - slope * x).abs() <= width + tol, "{} at {}", y, x);
            for p in &mut plays {
                let v = p.step(*x);
                prop_assert!(v >= x - p.threshold() && v <= x + p.threshold());
            }
        }
    }

    /// From the virgin state a rising input follows the initial loading curve
    /// `sum w_i max(0, u - r_i)`, and the operator is odd: -u gives -P(u).
    #[test]
    fn prandtl_ishlinskii_loading_curve_and_odd_symmetry((th, w) in pi_shape(), u in path()) {
        let mut pi = PrandtlIshlinskii::new(&th, &w).unwrap();
        let mut top = 0.0_f64;
        let mut rising: Vec<f64> = u.iter().map(|x| x.abs()).collect();
        rising.sort_by(f64::total_cmp);
        for x in &rising {
            top = *x;
            let y = pi.step(top);
            let phi: f64 = th.iter().zip(&w).map(|(r, w)| w * (top - r).max(0.0)).sum();
            prop_assert!((y - phi).abs() <= 1e-12 * (1.0 + phi.abs() + top), "{} vs {}", y, phi);
        }
        let _ = top;
        let mut pos = PrandtlIshlinskii::new(&th, &w).unwrap();
        let mut neg = PrandtlIshlinskii::new(&th, &w).unwrap();
        for x in &u {
            prop_assert_eq!(pos.step(*x), -neg.step(-*x));
        }
    }
}
