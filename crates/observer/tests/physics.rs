//! The observer against the physics it models: a charge amplifier fed by a discretised H,
//! with dielectric absorption, leakage and a force on the charge (docs/model.md sections 3, 6).

mod common;

use common::{d0, linear, ChargeAmp};
use selfsense_dsp::{ContinuousTf, Discretisation, PrandtlIshlinskii};
use selfsense_observer::{
    CompleteObserver, ContactMode, Estimate, FilterSpec, ForceCorrection, ObserverParams,
    QuasiStaticObserver, StaticObserver,
};

const TS: f64 = 50e-6;

#[test]
fn free_conditions_gain_is_d_p_and_force_is_zero() {
    // A long step at a large tick (10 ms) so that the absorption (tau 60 s) develops fully:
    // 600 s, 10 time constants. Only the static observer: it does not need D.
    let ts = 1e-2;
    let p = linear(ts);
    let mut obs = StaticObserver::new(&p).unwrap();
    let mut amp = ChargeAmp::new(&p);
    let u = 50.0;
    let mut last = Default::default();
    for k in 0..60_000 {
        let uk = if k == 0 { 0.0 } else { u };
        last = obs.step(uk, amp.uo(uk, uk, 0.0));
    }
    let gain = last.y_s_free_m / u;
    eprintln!("free: y_s_free/U = {gain:e} m/V, F_s = {:e} N", last.f_s_n);
    // d_p = 0.690 um/V; alpha is printed with 6 digits, so the observer's steady-state gain
    // (C_r - C H(0)) / alpha differs from d_p by about 6e-8 relative.
    assert!((gain - 0.690e-6).abs() < 1e-6 * 0.690e-6, "{gain}");
    // The absorption alone is k_DA U / beta = -33.7 mN here: F_s must not carry it.
    let da_bias = p.k_da_c_per_v * u / p.beta_c_per_n;
    assert!(da_bias.abs() > 0.03);
    assert!(last.f_s_n.abs() < 1e-6, "F_s = {} N", last.f_s_n);
    // The charge the observer removed as absorption is the absorption's steady state.
    assert!((last.q_da_c - p.k_da_c_per_v * u).abs() < 1e-4 * (p.k_da_c_per_v * u).abs());
}

#[test]
fn free_conditions_transient_has_no_force() {
    // At the real tick, through H's slow poles (12.9 and 224 rad/s): Q_cr carries
    // C (H(s) - H(0)), so F_s stays at zero during the transient, not only at the end.
    let p = linear(TS);
    let mut obs = StaticObserver::new(&p).unwrap();
    let mut amp = ChargeAmp::new(&p);
    let mut worst_f = 0.0_f64;
    let mut y = 0.0;
    for k in 0..40_000 {
        // A 20 V step, then a 5 Hz sine on top after 0.5 s.
        let t = k as f64 * TS;
        let uk = if k == 0 { 0.0 } else { 20.0 }
            + if t > 0.5 {
                10.0 * (31.4 * t).sin()
            } else {
                0.0
            };
        let e = obs.step(uk, amp.uo(uk, uk, 0.0));
        worst_f = worst_f.max(e.f_s_n.abs());
        if k == 9_999 {
            y = e.y_s_free_m;
        }
    }
    eprintln!(
        "free transient: max |F_s| = {worst_f:e} N, y_s_free(0.5 s)/U = {:e}",
        y / 20.0
    );
    // Without the C (H - H(0)) term F_s would swing by C |H - H(0)| U / beta, about
    // 10 mN at the step; what is left is the one-tick lag of the ZOH absorption filter.
    assert!(worst_f < 1e-6, "{worst_f}");
    // After 0.5 s (6 time constants of the slowest pole) y_s_free is d_p U to 0.3 %.
    assert!((y / 20.0 - 0.690e-6).abs() < 3e-3 * 0.690e-6, "{y}");
}

#[test]
fn paper_hysteresis_in_the_charge_gives_no_force_at_rest() {
    // The paper's 15 plays. The plant's quasi-static free displacement is Gamma(U) / alpha
    // (an independent operator instance), i.e. U_eq = Gamma(U) / (alpha d_p). Up to 75 V,
    // down to 35 V: the plays hold memory. At rest after each move F_s returns to 0 and
    // y_s_free to Gamma(U) / alpha.
    let p = ObserverParams::paper_defaults(TS);
    let mut obs = StaticObserver::new(&p).unwrap();
    let mut amp = ChargeAmp::new(&p);
    let mut gamma =
        PrandtlIshlinskii::new(&p.hysteresis_thresholds_v, &p.hysteresis_weights_c_per_v).unwrap();
    let adp = p.alpha_c_per_m * p.d_p_m_per_v;
    let mut check = |target: f64, obs: &mut StaticObserver, amp: &mut ChargeAmp| {
        let mut e = Default::default();
        let mut g = 0.0;
        for k in 0..30_000 {
            // A 0.1 s ramp, then hold 1.4 s.
            let u = target * (k as f64 / 2000.0).min(1.0)
                + prev(target) * (1.0 - (k as f64 / 2000.0).min(1.0));
            g = gamma.step(u);
            e = obs.step(u, amp.uo(u, g / adp, 0.0));
        }
        (e, g)
    };
    fn prev(t: f64) -> f64 {
        if t == 75.0 {
            0.0
        } else {
            75.0
        }
    }
    for target in [75.0, 35.0] {
        let (e, g) = check(target, &mut obs, &mut amp);
        eprintln!(
            "PI at {target} V: F_s = {:e} N, y_s_free = {:e} m",
            e.f_s_n, e.y_s_free_m
        );
        // The absorption (time constant 60 s) is still building up: it is in the model, so
        // F_s does not see it; the leftover is H's slowest mode times U_eq - U.
        assert!(e.f_s_n.abs() < 2e-6, "{target} V: F_s = {}", e.f_s_n);
        let want = g / p.alpha_c_per_m;
        assert!(
            (e.y_s_free_m - want).abs() < 1e-4 * want.abs(),
            "{target} V: {}",
            e.y_s_free_m
        );
    }
}

#[test]
fn leakage_is_the_exact_sum() {
    // 600 s at 100.1 V on a 1 ms tick (600 000 ticks): L = (Ts / R_fp) sum U, and the sum
    // is exact: N times the f64 value of 100.1, computed with integers.
    let ts = 1e-3;
    let p = linear(ts);
    let mut qs = QuasiStaticObserver::new(&p).unwrap();
    let u = 100.1_f64;
    let n: u64 = 600_000;
    let mut y = 0.0;
    for _ in 0..n {
        y = qs.step(u, 0.0);
    }
    // 100.1 = m 2^e exactly; N m is an exact integer in i128, rounded once to f64.
    let bits = u.to_bits();
    let e = ((bits >> 52) & 0x7ff) as i32 - 1075;
    let m = (bits & ((1 << 52) - 1)) | (1 << 52);
    let exact_sum = (i128::from(m) * i128::from(n)) as f64 * 2f64.powi(e);
    let want = ts / p.r_leak_ohm * exact_sum;
    let l = qs.leakage_c();
    eprintln!(
        "leakage after 600 s at 100.1 V: {l:e} C, want {want:e} C, rel {:e}",
        (l - want) / want
    );
    assert!(
        (l - want).abs() <= 2.0 * f64::EPSILON * want,
        "{l} vs {want}"
    );
    // A naive f64 sum of the same values drifts by much more than that.
    let naive = (0..n).fold(0.0_f64, |s, _| s + u);
    assert!((naive - exact_sum).abs() > 1e3 * f64::EPSILON * exact_sum);
    // docs/model.md section 3: over 600 s at 100 V the leakage is about 5.6 um of
    // displacement. With U_o = 0 (a probe that reads nothing)
    // y_s_free = (C_r U - Q_DA - L) / alpha.
    let l_um = want / p.alpha_c_per_m * 1e6;
    assert!((l_um - 5.57).abs() < 0.01, "{l_um}");
    let qda = p.k_da_c_per_v * u * (1.0 - (-600.0 / p.tau_da_s).exp());
    let y_want = (p.c_reference_f * u - qda - want) / p.alpha_c_per_m;
    assert!((y - y_want).abs() < 1e-6 * y_want.abs(), "{y} vs {y_want}");
}

/// Runs the complete observer on a step of `u_v` with a constant force `f_n` on the charge.
fn run_force(p: &ObserverParams, u_v: f64, f_n: f64, ticks: usize) -> Estimate {
    let mut obs = CompleteObserver::new(p).unwrap();
    let mut amp = ChargeAmp::new(p);
    let mut e = Estimate::default();
    for k in 0..ticks {
        let u = if k == 0 { 0.0 } else { u_v };
        e = obs.step(u, amp.uo(u, u, f_n), false);
    }
    e
}

#[test]
fn force_converges_and_contact_estimate_is_d_p_u_minus_s_p_f() {
    let mut p = linear(TS);
    p.contact.mode = ContactMode::Contact;
    let (u, f) = (20.0, 1e-3);
    // 1.5 s: 20 time constants of the slowest pole (-13.3 rad/s).
    let e = run_force(&p, u, f, 30_000);
    let want = p.d_p_m_per_v * d0() * u - p.s_p_m_per_n * f;
    eprintln!(
        "contact, corrected: F_s = {:e} N, y_hat = {:e} m (want {want:e}), c = {}",
        e.f_s_n, e.y_hat_m, e.contact_weight
    );
    assert!((e.f_s_n - f).abs() < 1e-4 * f, "F_s = {}", e.f_s_n);
    assert_eq!(e.contact_weight, 1.0);
    assert!(e.in_contact);
    assert!(
        (e.y_hat_m - want).abs() < 1e-4 * want.abs(),
        "{} vs {want}",
        e.y_hat_m
    );
    // The quasi-static estimate carries the force's own charge: + beta F / alpha.
    let qs_want = p.d_p_m_per_v * u + p.beta_c_per_n * f / p.alpha_c_per_m;
    assert!(
        (e.y_hat_qs_m - qs_want).abs() < 1e-4 * qs_want,
        "{}",
        e.y_hat_qs_m
    );

    // The paper's literal form: biased by Delta(0) beta / alpha per newton, 0.0415 um/mN.
    p.force_correction = ForceCorrection::Paper;
    let e_paper = run_force(&p, u, f, 30_000);
    let bias_um_per_mn = (e_paper.y_hat_m - want) / f * 1e3;
    eprintln!("contact, paper form: bias = {bias_um_per_mn} um/mN");
    let expect = d0() * p.beta_c_per_n / p.alpha_c_per_m * 1e3;
    assert!(
        (bias_um_per_mn - expect).abs() < 1e-3 * expect,
        "{bias_um_per_mn} vs {expect}"
    );
    assert!((0.035..0.045).contains(&bias_um_per_mn));
}

#[test]
fn free_mode_ignores_the_force_terms() {
    let mut p = linear(TS);
    p.contact.mode = ContactMode::Free;
    let (u, f) = (20.0, 1e-3);
    let e = run_force(&p, u, f, 30_000);
    // y_hat = Delta * y_s_free = D(0) (d_p U + beta F / alpha); F_hat is still reported.
    let want = d0() * (p.d_p_m_per_v * u + p.beta_c_per_n * f / p.alpha_c_per_m);
    assert!(
        (e.y_hat_m - want).abs() < 1e-4 * want,
        "{} vs {want}",
        e.y_hat_m
    );
    assert!((e.f_hat_n - f).abs() < 1e-4 * f);
    assert_eq!(e.contact_weight, 0.0);
    assert!(!e.in_contact);
}

#[test]
fn auto_contact_detects_debounces_and_blends_without_a_jump() {
    // Free motion at 20 V; a push that builds up to 1 mN over 20 ms from 0.5 s, held, and
    // released over 20 ms from 1.0 s.
    let p = linear(TS);
    assert_eq!(p.contact.mode, ContactMode::Auto);
    let mut obs = CompleteObserver::new(&p).unwrap();
    let mut amp = ChargeAmp::new(&p);
    let (on_k, off_k) = (10_000_usize, 20_000_usize);
    let force = |k: usize| -> f64 {
        let ramp = |d: usize| (d as f64 / 400.0).min(1.0);
        if k < on_k {
            0.0
        } else if k < off_k {
            1e-3 * ramp(k - on_k)
        } else {
            1e-3 * (1.0 - ramp(k - off_k))
        }
    };
    let mut first_on = None;
    let mut first_full = None;
    let mut first_off = None;
    let mut prev = Estimate::default();
    let mut worst_blend_step = 0.0_f64;
    let mut at = Vec::new();
    for k in 0..30_000 {
        let u = if k == 0 { 0.0 } else { 20.0 };
        let e = obs.step(u, amp.uo(u, u, force(k)), false);
        if e.in_contact && first_on.is_none() {
            first_on = Some(k);
        }
        if e.contact_weight == 1.0 && first_full.is_none() {
            first_full = Some(k);
        }
        if first_on.is_some() && !e.in_contact && first_off.is_none() {
            first_off = Some(k);
        }
        if k > 1 && e.contact_weight != prev.contact_weight {
            worst_blend_step = worst_blend_step.max((e.y_hat_m - prev.y_hat_m).abs());
        }
        if k == off_k - 1 || k == 29_999 {
            at.push(e);
        }
        prev = e;
    }
    let (on, full, off) = (first_on.unwrap(), first_full.unwrap(), first_off.unwrap());
    eprintln!(
        "auto contact: on at +{}, c = 1 at +{}, off at +{}; max step of y_hat while blending {worst_blend_step:e} m",
        on - on_k,
        full - on_k,
        off - off_k
    );
    // On: F reaches 0.2 mN after 80 ticks; the 50 Hz low-pass lags by 1/(2 pi 50) = 3.2 ms
    // (64 ticks) on a ramp; then 5 ms of debounce (100 ticks).
    assert!((on_k + 200..on_k + 300).contains(&on), "{on}");
    // The weight ramps over 20 ms (400 ticks).
    assert_eq!(full - on, 399);
    // Off: F falls below 0.1 mN after 360 ticks, plus the lag and the debounce.
    assert!((off_k + 480..off_k + 580).contains(&off), "{off}");
    // While the weight ramps, y_hat moves by the ramp's share of the force terms,
    // (1/400) (s_p + beta/alpha) F = 3.3 nm per tick at 1 mN, plus the push itself: never
    // a jump (switching without a blend would move y_hat by 1.33 um in one tick).
    let share = (p.s_p_m_per_n + p.beta_c_per_n / p.alpha_c_per_m) * 1e-3 / 400.0;
    assert!(
        worst_blend_step < 1.5 * share,
        "{worst_blend_step} vs {share}"
    );
    // In contact: d_p D(0) U - s_p F; free again: d_p D(0) U.
    let (contact, free) = (at[0], at[1]);
    let want_c = p.d_p_m_per_v * d0() * 20.0 - p.s_p_m_per_n * 1e-3;
    assert!(
        (contact.y_hat_m - want_c).abs() < 1e-4 * want_c,
        "{}",
        contact.y_hat_m
    );
    let want_f = p.d_p_m_per_v * d0() * 20.0;
    assert!(
        (free.y_hat_m - want_f).abs() < 1e-4 * want_f,
        "{}",
        free.y_hat_m
    );
}

#[test]
fn declared_mode_switch_ramps_the_weight() {
    let mut p = linear(TS);
    p.contact.mode = ContactMode::Free;
    let mut obs = CompleteObserver::new(&p).unwrap();
    let mut amp = ChargeAmp::new(&p);
    let mut tick = move |obs: &mut CompleteObserver| obs.step(1.0, amp.uo(1.0, 1.0, 0.0), false);
    for _ in 0..10 {
        tick(&mut obs);
    }
    obs.set_contact_mode(ContactMode::Contact);
    let c: Vec<f64> = (0..401).map(|_| tick(&mut obs).contact_weight).collect();
    assert!((c[0] - 1.0 / 400.0).abs() < 1e-15);
    assert!((c[199] - 0.5).abs() < 1e-15);
    assert_eq!(c[399], 1.0);
    assert_eq!(c[400], 1.0);
    obs.set_contact_mode(ContactMode::Auto);
    // Auto starts from the current state (contact) and, with F_s about 0, leaves it after
    // the debounce; the weight then ramps down.
    let e: Vec<Estimate> = (0..600).map(|_| tick(&mut obs)).collect();
    assert!(e[0].in_contact);
    assert!(!e[599].in_contact);
    assert!(e[599].contact_weight < 1.0);
}

#[test]
fn actuator_creep_in_the_model_removes_its_force_bias() {
    // An actuator creep of Eq. 30 form, 5 % of d_p with a 50 ms time constant, in the
    // plant's quasi-static free displacement: y_qs_free = d_p U + k_c / (1 + tau_c s) U.
    // The observer's creep operator is that creep in charge units, alpha k_c / (1 + tau_c s).
    let k_c = 0.05 * 0.690e-6;
    let tau_c = 0.05;
    let run = |with_creep: bool| {
        let mut p = linear(TS);
        if with_creep {
            p.creep = Some(FilterSpec {
                tf: ContinuousTf::new(p.alpha_c_per_m * k_c, vec![], vec![vec![tau_c, 1.0]])
                    .unwrap(),
                method: Discretisation::Zoh,
            });
        }
        let mut obs = StaticObserver::new(&p).unwrap();
        let mut amp = ChargeAmp::new(&p);
        let a = (-TS / tau_c).exp();
        let mut creep_m = 0.0;
        let mut e = Default::default();
        for k in 0..20_000 {
            let u = if k == 0 { 0.0 } else { 20.0 };
            creep_m = a * creep_m + (1.0 - a) * k_c * u;
            let u_eq = u + creep_m / p.d_p_m_per_v;
            e = obs.step(u, amp.uo(u, u_eq, 0.0));
        }
        (p, e)
    };
    let (p, with) = run(true);
    let (_, without) = run(false);
    let bias = p.alpha_c_per_m * k_c * 20.0 / p.beta_c_per_n;
    eprintln!(
        "creep: F_s = {:e} N with the creep operator, {:e} N without (+alpha k_c U / beta = {bias:e})",
        with.f_s_n, without.f_s_n
    );
    assert!(with.f_s_n.abs() < 1e-6, "{}", with.f_s_n);
    assert!(
        (without.f_s_n - bias).abs() < 1e-3 * bias,
        "{}",
        without.f_s_n
    );
    // y_s_free takes the creep from the measurement, with or without the operator.
    let want = (p.d_p_m_per_v + k_c) * 20.0;
    assert!((with.y_s_free_m - want).abs() < 1e-5 * want);
    assert_eq!(with.y_s_free_m, without.y_s_free_m);
}

#[test]
fn quasi_static_observer_is_the_complete_observers_y_hat_qs() {
    // Eq. 4 on its own and inside the complete observer: the same numbers, tick by tick.
    let p = ObserverParams::paper_defaults(TS);
    let mut qs = QuasiStaticObserver::new(&p).unwrap();
    let mut obs = CompleteObserver::new(&p).unwrap();
    let mut amp = ChargeAmp::new(&p);
    for k in 0..4_000 {
        let u = 30.0 * (k as f64 * 2e-3).sin();
        let uo = amp.uo(u, u, 0.0);
        let a = qs.step(u, uo);
        let e = obs.step(u, uo, false);
        assert!(
            (a - e.y_hat_qs_m).abs() <= 1e-15 * a.abs().max(1e-9),
            "tick {k}"
        );
        assert_eq!(e.y_hat_qs_m, e.y_s_free_m);
    }
    assert!(obs.is_finite());
    // A non-finite voltage poisons the states: the health check says so; reset recovers.
    obs.step(f64::NAN, 0.0, false);
    assert!(!obs.is_finite());
    obs.reset();
    assert!(obs.is_finite());
    assert_eq!(obs.step(0.0, 0.0, false).y_hat_m, 0.0);
}
