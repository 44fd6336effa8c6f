//! Property tests (issue 7): every filter the observer accepts is stable, and the complete
//! observer gives bounded, finite estimates on bounded inputs; an unstable dynamics model,
//! charge-amplifier model or creep filter is refused with `ObserverError::Unstable`.
//!
//! Random models perturb the paper's (`ObserverParams::paper_defaults`): the resonance and
//! the real pole of D(s) (kept normalised, D(0) = 1), the poles of H(s), and an added creep
//! filter of one to three factors, each stable or not.

use proptest::prelude::*;
use selfsense_dsp::{ContinuousTf, Discretisation};
use selfsense_observer::{
    CompleteObserver, ContactMode, FilterSpec, ObserverError, ObserverParams,
};

const TS: f64 = 50e-6;

/// `s + p` (stable when p > 0) or `s^2 + a1 s + a0` (stable when a1 > 0 and a0 > 0).
fn factor(stable: bool) -> impl Strategy<Value = Vec<f64>> {
    let (lo, hi) = if stable { (0.05, 1.0) } else { (-0.9, -0.005) };
    prop_oneof![
        (1.0..2e4_f64).prop_map(move |p| vec![1.0, if stable { p } else { -p }]),
        (lo..hi, 10.0..2e4_f64).prop_map(|(zeta, w)| vec![1.0, 2.0 * zeta * w, w * w]),
    ]
}

fn method() -> impl Strategy<Value = Discretisation> {
    prop_oneof![
        Just(Discretisation::Zoh),
        Just(Discretisation::Tustin),
        (100.0..2e4_f64).prop_map(|w| Discretisation::TustinPrewarp { prewarp_rad_s: w }),
    ]
}

/// A creep filter with `dc_c_per_v` at s = 0 (the config's units: C/V).
fn creep(den: Vec<Vec<f64>>, dc_c_per_v: f64, method: Discretisation) -> FilterSpec {
    let unit = ContinuousTf::new(1.0, vec![], den.clone()).unwrap();
    FilterSpec {
        tf: ContinuousTf::new(dc_c_per_v / unit.dc_gain(), vec![], den).unwrap(),
        method,
    }
}

/// The paper's D(s) with the resonance at `wn`, damping `zeta` and the real pole at `p`
/// (all may make it unstable), normalised to D(0) = 1.
fn dynamics(wn: f64, zeta: f64, p: f64, method: Discretisation) -> FilterSpec {
    let num = vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]];
    let den = vec![vec![1.0, p], vec![1.0, 2.0 * zeta * wn, wn * wn]];
    let unit = ContinuousTf::new(1.0, num.clone(), den.clone()).unwrap();
    FilterSpec {
        tf: ContinuousTf::new(1.0 / unit.dc_gain(), num, den).unwrap(),
        method,
    }
}

fn is_unstable_error(e: &ObserverError) -> bool {
    matches!(e, ObserverError::Unstable { .. })
}

/// Drives the observer with a bounded random walk (|U| <= 150 V, |U_o| <= 9 V) and checks
/// every estimate: finite, and within 10 mm (the actuator moves ~100 um; an unstable mode
/// would pass any bound within the run, a stable one is bounded by its l1 gain).
fn drive_bounded(obs: &mut CompleteObserver, steps: &[(f64, f64)]) -> Result<(), TestCaseError> {
    for (i, (u, uo)) in steps.iter().enumerate() {
        let e = obs.step(*u, *uo, i % 997 == 500);
        prop_assert!(
            e.y_hat_m.is_finite() && e.f_hat_n.is_finite(),
            "tick {}: {:?}",
            i,
            e
        );
        prop_assert!(e.y_hat_m.abs() < 1e-2, "tick {}: y_hat {}", i, e.y_hat_m);
    }
    prop_assert!(obs.is_finite());
    Ok(())
}

fn bounded_inputs() -> impl Strategy<Value = Vec<(f64, f64)>> {
    prop::collection::vec((-150.0..150.0_f64, -9.0..9.0_f64, 1..200_usize), 1..30).prop_map(
        |segs| {
            segs.into_iter()
                .flat_map(|(u, uo, n)| std::iter::repeat_n((u, uo), n))
                .collect()
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn a_stable_creep_filter_is_accepted_and_the_estimate_stays_bounded(
        den in prop::collection::vec(factor(true), 1..4),
        dc in -2e-9..2e-9_f64,
        m in method(),
        inputs in bounded_inputs(),
        contact in any::<bool>(),
    ) {
        let mut p = ObserverParams::paper_defaults(TS);
        p.creep = Some(creep(den, dc, m));
        let mut obs = CompleteObserver::new(&p).unwrap();
        prop_assert!(obs.dynamics_observer().delta_zpk().is_stable());
        obs.set_contact_mode(if contact { ContactMode::Contact } else { ContactMode::Free });
        drive_bounded(&mut obs, &inputs)?;
    }

    #[test]
    fn an_unstable_creep_filter_is_refused(
        good in prop::collection::vec(factor(true), 0..3),
        bad in factor(false),
        dc in prop_oneof![-2e-9..-1e-12_f64, 1e-12..2e-9_f64],
        m in method(),
    ) {
        let mut den = good;
        den.push(bad);
        let mut p = ObserverParams::paper_defaults(TS);
        p.creep = Some(creep(den, dc, m));
        let e = CompleteObserver::new(&p).unwrap_err();
        prop_assert!(is_unstable_error(&e), "{}", e);
    }

    /// Whatever D(s) within wide bounds: refused when unstable; when accepted, the
    /// dynamics observer Delta (built from D and H) is stable and the estimate bounded.
    #[test]
    fn every_accepted_dynamics_model_gives_a_stable_observer(
        wn in 1e3..1e4_f64,
        zeta in -0.05..0.5_f64,
        pole in prop_oneof![-2e4..-100.0_f64, 100.0..2e4_f64],
        m in method(),
        inputs in bounded_inputs(),
    ) {
        let mut p = ObserverParams::paper_defaults(TS);
        p.dynamics = dynamics(wn, zeta, pole, m);
        let unstable = zeta <= 0.0 || pole <= 0.0;
        match CompleteObserver::new(&p) {
            Ok(mut obs) => {
                prop_assert!(!unstable, "an unstable D was accepted");
                prop_assert!(obs.dynamics_observer().delta_zpk().is_stable());
                drive_bounded(&mut obs, &inputs)?;
            }
            Err(e) => {
                // Refused for instability (of D itself or of the resulting Delta) only.
                prop_assert!(is_unstable_error(&e), "{}", e);
            }
        }
    }

    #[test]
    fn an_unstable_charge_amplifier_model_is_refused(
        bad in factor(false),
        m in method(),
    ) {
        let mut p = ObserverParams::paper_defaults(TS);
        let mut den = p.charge_amp.tf.den.clone();
        den[0] = bad;
        p.charge_amp.tf = ContinuousTf::new(p.charge_amp.tf.gain, p.charge_amp.tf.num.clone(), den).unwrap();
        p.charge_amp.method = m;
        let e = CompleteObserver::new(&p).unwrap_err();
        prop_assert!(is_unstable_error(&e), "{}", e);
    }
}
