//! `CompleteObserver::new` refuses bad parameters and names them.

use selfsense_dsp::ContinuousTf;
use selfsense_observer::{CompleteObserver, ObserverError, ObserverParams};

fn err(p: &ObserverParams) -> ObserverError {
    CompleteObserver::new(p).expect_err("must be refused")
}

/// `p` is refused as unstable, the filter `name` with a spectral radius above 1.
fn assert_unstable(p: &ObserverParams, name: &str) {
    match err(p) {
        ObserverError::Unstable {
            name: n,
            spectral_radius,
        } => {
            assert_eq!(n, name);
            assert!(spectral_radius > 1.0);
        }
        other => panic!("{other}"),
    }
}

#[test]
fn paper_defaults_build() {
    assert!(CompleteObserver::new(&ObserverParams::paper_defaults(50e-6)).is_ok());
}

#[test]
fn scalar_parameters_are_named() {
    let base = ObserverParams::paper_defaults(50e-6);
    type Edit = Box<dyn Fn(&mut ObserverParams)>;
    let cases: Vec<(&str, Edit)> = vec![
        ("ts_s", Box::new(|p| p.ts_s = 0.0)),
        ("alpha_c_per_m", Box::new(|p| p.alpha_c_per_m = f64::NAN)),
        ("beta_c_per_n", Box::new(|p| p.beta_c_per_n = 0.0)),
        ("c_feedback_f", Box::new(|p| p.c_feedback_f = -47e-9)),
        ("r_leak_ohm", Box::new(|p| p.r_leak_ohm = 0.0)),
        ("tau_da_s", Box::new(|p| p.tau_da_s = f64::INFINITY)),
        ("rail_v", Box::new(|p| p.rail_v = 0.0)),
        ("s_p_m_per_n", Box::new(|p| p.s_p_m_per_n = -1.0)),
        ("reset_settle_s", Box::new(|p| p.reset_settle_s = -1e-3)),
        (
            "contact.blend_s",
            Box::new(|p| p.contact.blend_s = f64::NAN),
        ),
        (
            "contact.detect_lowpass_hz",
            Box::new(|p| p.contact.detect_lowpass_hz = 2e4),
        ),
        (
            "hysteresis",
            Box::new(|p| p.hysteresis_weights_c_per_v.pop().map(drop).unwrap_or(())),
        ),
    ];
    for (name, f) in cases {
        let mut p = base.clone();
        f(&mut p);
        let msg = err(&p).to_string();
        assert!(msg.contains(name), "{name}: {msg}");
    }
}

#[test]
fn unstable_filters_are_refused_with_their_name() {
    // H with a pole in the right half plane.
    let mut p = ObserverParams::paper_defaults(50e-6);
    p.charge_amp.tf =
        ContinuousTf::new(-0.158, vec![vec![1.0, 236.0]], vec![vec![1.0, -224.0]]).unwrap();
    assert_unstable(&p, "charge_amp");
    // A D that is fine on its own but a prewarp above Nyquist.
    let mut p = ObserverParams::paper_defaults(50e-6);
    p.dynamics.method = selfsense_dsp::Discretisation::TustinPrewarp { prewarp_rad_s: 1e6 };
    let msg = err(&p).to_string();
    assert!(msg.contains("dynamics"), "{msg}");
}

#[test]
fn an_unstable_delta_is_refused() {
    // H = 0.1 (s + 100) / (s + 5) is stable, but C_r - C H(s) =
    // ((C_r - 0.1 C) s + 5 C_r - 10 C) / (s + 5) has its root at s = +122 rad/s
    // (C_r - 0.1 C = 3.5 nF > 0, 5 C_r - 10 C < 0): Delta = G1 / (G2 + G3) is unstable.
    let mut p = ObserverParams::paper_defaults(50e-6);
    p.charge_amp.tf = ContinuousTf::new(0.1, vec![vec![1.0, 100.0]], vec![vec![1.0, 5.0]]).unwrap();
    assert_unstable(&p, "delta");
}
