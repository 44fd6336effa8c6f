//! The observer against the golden vectors of `tests/golden/` (docs/golden.md), computed by
//! `scripts/golden/generate.py` in 60-digit arithmetic from scripts/golden/paper-defaults.toml
//! (the values of `ObserverParams::paper_defaults`), sharing no code with the Rust crates.
//!
//! Tolerances (docs/golden.md, "How to compare"): observer arrays against
//! `meta.scale[key]` (F_s and y_hat are small differences of charges: their natural scale is
//! max|q| / beta and max|q| / alpha); filter responses against `max|golden|`. The docs ask
//! for 1e-9; these tests hold 1e-11: the Rust observer lands within 3e-13 of the 60-digit
//! values in both forms (the float64 floor the generator reports is 6e-12), so 1e-11 still
//! leaves a margin of 30 and catches a realisation that loses digits (a direct-form order-6
//! Delta lands at 1e-9 to 2.5e-8).

use std::path::PathBuf;

use selfsense_dsp::Complex;
use selfsense_observer::{
    ChargeAmpInput, CompleteObserver, ContactMode, DynamicsForm, DynamicsObserver, ForceCorrection,
    ObserverParams,
};
use serde_json::Value;

fn load(name: &str) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn arr(v: &Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("no array {key}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn num(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("no number {key}"))
}

/// The observer's outputs in the golden files, in order.
const KEYS: [&str; 11] = [
    "q", "L", "QDA", "ys_free", "Gamma", "Qcr", "Fs", "x", "y_hat", "F_hat", "y_hat_qs",
];

/// What H's slow dynamics act on in step 6, from `meta.charge_amp_dynamics_on`: the
/// `*_qs.json` runs say "quasi-static" (on U_eq = Gamma(U) / (alpha d_p)); the older files
/// have no key and are the literal Q_cr of docs/model.md section 3, on U ("voltage").
fn charge_amp_input(file: &str, meta: &Value) -> ChargeAmpInput {
    match meta.get("charge_amp_dynamics_on").map(|v| v.as_str()) {
        None | Some(Some("voltage")) => ChargeAmpInput::Voltage,
        Some(Some("quasi-static")) => ChargeAmpInput::QuasiStatic,
        other => panic!("{file}: charge_amp_dynamics_on = {other:?}"),
    }
}

/// Runs one `observer_*.json` file; returns the largest `|rust - golden| / scale` per key.
fn run_observer(file: &str, form: DynamicsForm) -> Vec<(&'static str, f64)> {
    let g = load(file);
    let meta = &g["meta"];
    let ts = num(meta, "Ts");
    let mut p = ObserverParams::paper_defaults(ts);
    p.dynamics_form = form;
    p.charge_amp_input = charge_amp_input(file, meta);
    // The golden runs force c (0 or 1, no detection, no blend): declared modes start there.
    let c = num(meta, "c");
    p.contact.mode = if c == 0.0 {
        ContactMode::Free
    } else if c == 1.0 {
        ContactMode::Contact
    } else {
        panic!("{file}: c = {c}")
    };
    p.force_correction = match meta["force_correction"].as_str().unwrap() {
        "corrected" => ForceCorrection::Corrected,
        "paper" => ForceCorrection::Paper,
        other => panic!("{file}: {other}"),
    };
    // The golden runs are steps 1-11 without the rail check; the triangle's U_o reaches 19 V.
    p.rail_v = 1e6;
    let mut obs = CompleteObserver::new(&p).unwrap();
    let (u, uo) = (arr(&g, "u"), arr(&g, "uo"));
    let ks: Vec<usize> = arr(&g, "k").iter().map(|k| *k as usize).collect();
    let golden: Vec<Vec<f64>> = KEYS.iter().map(|k| arr(&g, k)).collect();
    let scale: Vec<f64> = KEYS.iter().map(|k| num(&meta["scale"], k)).collect();
    let mut worst = vec![0.0_f64; KEYS.len()];
    let mut next = 0;
    for k in 0..u.len() {
        let e = obs.step(u[k], uo[k], false);
        assert!(!e.bridging);
        if next < ks.len() && ks[next] == k {
            let s = obs.last_static();
            let ours = [
                s.q_c,
                s.leakage_c,
                s.q_da_c,
                e.y_s_free_m,
                s.q_hys_c,
                s.q_cr_c,
                e.f_s_n,
                obs.last_dynamics_input_m(),
                e.y_hat_m,
                e.f_hat_n,
                e.y_hat_qs_m,
            ];
            for i in 0..KEYS.len() {
                let err = (ours[i] - golden[i][next]).abs() / scale[i];
                worst[i] = worst[i].max(err);
            }
            next += 1;
        }
    }
    assert_eq!(next, ks.len(), "{file}: not every output index was reached");
    KEYS.iter().copied().zip(worst).collect()
}

fn check_observer(file: &str) {
    for form in [DynamicsForm::Loop, DynamicsForm::Rational] {
        let worst = run_observer(file, form);
        eprintln!("{file} ({form:?}): {worst:?}");
        for (key, err) in worst {
            assert!(err <= 1e-11, "{file} ({form:?}) {key}: {err:e} of scale");
        }
    }
}

#[test]
fn golden_observer_free() {
    check_observer("observer_free.json");
}

#[test]
fn golden_observer_contact_c0() {
    check_observer("observer_contact_c0.json");
}

#[test]
fn golden_observer_contact_c1_corrected() {
    check_observer("observer_contact_c1_corrected.json");
}

#[test]
fn golden_observer_contact_c1_paper() {
    check_observer("observer_contact_c1_paper.json");
}

#[test]
fn golden_observer_contact_model_c1_corrected() {
    check_observer("observer_contact_model_c1_corrected.json");
    // There the actuator matches the model: F_hat ends at the true 1 mN.
    let g = load("observer_contact_model_c1_corrected.json");
    let f_hat = arr(&g, "F_hat");
    let f_true = arr(&g, "F_true");
    let (a, b) = (f_hat[f_hat.len() - 1], f_true[f_true.len() - 1]);
    assert!((a - b).abs() < 1e-8 * b, "{a} vs {b}");
}

#[test]
fn golden_observer_triangle() {
    check_observer("observer_triangle.json");
}

#[test]
fn golden_observer_free_quasi_static() {
    check_observer("observer_free_qs.json");
}

#[test]
fn golden_observer_triangle_quasi_static() {
    check_observer("observer_triangle_qs.json");
}

#[test]
fn golden_quasi_static_files_say_so() {
    // The QS runs differ from their voltage twins only through Q_cr (and F_s): by 8e-3 and
    // 1.4e-3 of scale, far above the 1e-11 tolerance, so running them in the wrong form fails.
    for (qs, v) in [
        ("observer_free_qs.json", "observer_free.json"),
        ("observer_triangle_qs.json", "observer_triangle.json"),
    ] {
        let (gq, gv) = (load(qs), load(v));
        assert_eq!(
            charge_amp_input(qs, &gq["meta"]),
            ChargeAmpInput::QuasiStatic
        );
        assert_eq!(charge_amp_input(v, &gv["meta"]), ChargeAmpInput::Voltage);
        assert_eq!(arr(&gq, "u"), arr(&gv, "u"), "{qs}: same input as {v}");
        let scale = num(&gq["meta"]["scale"], "Qcr");
        let apart = arr(&gq, "Qcr")
            .iter()
            .zip(arr(&gv, "Qcr"))
            .map(|(a, b)| (a - b).abs() / scale)
            .fold(0.0_f64, f64::max);
        assert!(apart > 1e-4, "{qs}: Q_cr only {apart:e} from {v}");
    }
}

#[test]
fn golden_delta_step_both_forms() {
    let g = load("delta.json");
    let d = &g["discrete"];
    let want = arr(d, "step");
    let peak = want.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let p = ObserverParams::paper_defaults(num(&g["meta"], "Ts"));
    for form in [DynamicsForm::Loop, DynamicsForm::Rational] {
        let mut q = p.clone();
        q.dynamics_form = form;
        let mut obs = DynamicsObserver::new(&q).unwrap();
        let worst = want
            .iter()
            .map(|w| (obs.step(1.0) - w).abs())
            .fold(0.0_f64, f64::max);
        eprintln!("delta step ({form:?}): max err / peak = {:e}", worst / peak);
        assert!(
            worst <= 1e-11 * peak,
            "{form:?}: {worst:e} vs peak {peak:e}"
        );
    }
    // The discrete DC gain.
    let obs = DynamicsObserver::new(&p).unwrap();
    let dc = num(d, "dc_gain");
    assert!((obs.delta_zpk().dc_gain() - dc).abs() < 1e-10 * dc);
}

fn complex_list(v: &Value, prefix: &str) -> Vec<Complex> {
    let re = arr(v, &format!("{prefix}_re"));
    let im = arr(v, &format!("{prefix}_im"));
    re.iter()
        .zip(&im)
        .map(|(r, i)| Complex::new(*r, *i))
        .collect()
}

/// Every `found` root has a `want` root within `tol(want)` and the counts agree.
fn same_roots(found: &[Complex], want: &[Complex], tol: impl Fn(Complex) -> f64, what: &str) {
    assert_eq!(found.len(), want.len(), "{what}");
    for w in want {
        let best = found
            .iter()
            .map(|f| (*f - *w).abs())
            .fold(f64::INFINITY, f64::min);
        assert!(best <= tol(*w), "{what}: {w:?} closest {best:e}");
    }
}

#[test]
fn golden_delta_poles_and_gains() {
    let g = load("delta.json");
    let p = ObserverParams::paper_defaults(num(&g["meta"], "Ts"));
    // Continuous: poles to 1e-9 relative, Delta(0) and Delta(inf) to 1e-12.
    let c = selfsense_observer::continuous_delta(&p).unwrap();
    let gc = &g["continuous"];
    same_roots(
        &c.poles().unwrap(),
        &complex_list(gc, "poles"),
        |w| 1e-9 * w.abs(),
        "continuous poles",
    );
    assert!((c.dc_gain() - num(gc, "dc_gain")).abs() < 1e-12);
    assert!((c.hf_gain() - num(gc, "inf_gain")).abs() < 1e-12);
    // Discrete: the slow poles sit near z = 1 (1 - p = 6.7e-4): compare 1 - p, to 1e-9
    // relative of |1 - p| (the exact poles are roots of the exact polynomial).
    let obs = DynamicsObserver::new(&p).unwrap();
    same_roots(
        &obs.delta_zpk().poles,
        &complex_list(&g["discrete"], "poles"),
        |w| 1e-9 * (Complex::real(1.0) - w).abs(),
        "discrete poles",
    );
}
