//! The dynamics observer Delta against the numbers of docs/model.md section 3, and loop form
//! against rational form.

use selfsense_dsp::Complex;
use selfsense_observer::{continuous_delta, DynamicsForm, DynamicsObserver, ObserverParams};

const TS: f64 = 50e-6;

fn params(form: DynamicsForm) -> ObserverParams {
    let mut p = ObserverParams::paper_defaults(TS);
    p.dynamics_form = form;
    p
}

/// docs/model.md section 3: the continuous poles of Delta.
const MODEL_POLES: [(f64, f64); 6] = [
    (-56900.7, 0.0),
    (-3976.0, 0.0),
    (-229.9, 0.0),
    (-13.3, 0.0),
    (-27.2, 3687.7),
    (-27.2, -3687.7),
];

fn assert_poles_match(found: &[Complex], what: &str) {
    assert_eq!(found.len(), 6, "{what}: {found:?}");
    for (re, im) in MODEL_POLES {
        let want = Complex::new(re, im);
        let best = found
            .iter()
            .map(|p| (*p - want).abs())
            .fold(f64::INFINITY, f64::min);
        // docs/model.md prints one decimal: half a unit of the last digit, plus a little.
        assert!(
            best < 0.06,
            "{what}: no pole near {want:?} (closest {best}): {found:?}"
        );
    }
}

#[test]
fn continuous_delta_has_the_model_poles_and_gains() {
    let d = continuous_delta(&params(DynamicsForm::Loop)).unwrap();
    assert_poles_match(&d.poles().unwrap(), "continuous");
    assert!(d.is_stable().unwrap());
    // Delta(0) = 0.99929, Delta(inf) = 6.2995e-3 (docs/model.md section 3).
    assert!((d.dc_gain() - 0.99929).abs() < 5e-6, "{}", d.dc_gain());
    let big = d.eval(Complex::new(1e12, 0.0)).re;
    assert!((big - 6.2995e-3).abs() < 5e-8, "{big}");
    assert!((d.hf_gain() - 6.2995e-3).abs() < 5e-8, "{}", d.hf_gain());
}

#[test]
fn discrete_delta_maps_back_to_the_model_poles() {
    let obs = DynamicsObserver::new(&params(DynamicsForm::Rational)).unwrap();
    let z = obs.delta_zpk();
    assert!(z.is_stable());
    // Delta(0) from the discrete filter: z = 1.
    assert!((z.dc_gain() - 0.99929).abs() < 5e-6, "{}", z.dc_gain());
    // The poles come from two discretisations: D's (prewarped Tustin at 3688 rad/s) and the
    // roots of G3 - (C/alpha) Hd(z) (plain Tustin, which maps every root of
    // C_r - C H(s) exactly). Invert each with its own bilinear constant and look for the
    // continuous poles.
    let c_plain = 2.0 / TS;
    let w = 3688.0_f64;
    let c_pre = w / (w * TS / 2.0).tan();
    let back = |p: &Complex, c: f64| {
        Complex::real(c) * (*p - Complex::real(1.0)) / (*p + Complex::real(1.0))
    };
    let mut found: Vec<Complex> = Vec::new();
    for p in &z.poles {
        let a = back(p, c_plain);
        let b = back(p, c_pre);
        // D's poles are -3976 and the resonance; the others belong to H.
        let from_d = (b.re + 3976.0).abs() < 1.0 || (b.im.abs() - 3687.7).abs() < 1.0;
        found.push(if from_d { b } else { a });
    }
    assert_poles_match(&found, "discrete, mapped back");
}

#[test]
fn loop_and_rational_forms_agree_to_round_off() {
    let mut lp = DynamicsObserver::new(&params(DynamicsForm::Loop)).unwrap();
    let mut rt = DynamicsObserver::new(&params(DynamicsForm::Rational)).unwrap();
    // An arbitrary input in metres: steps, a chirp-like tone and a slow ramp.
    let mut worst = 0.0_f64;
    let mut scale = 0.0_f64;
    let mut ys = Vec::with_capacity(6000);
    for k in 0..6000 {
        let t = k as f64 * TS;
        let x = 1e-6 * (if k >= 10 { 1.0 } else { 0.0 })
            + 0.3e-6 * (2.0 * std::f64::consts::PI * (50.0 + 2000.0 * t) * t).sin()
            - 2e-6 * t
            + if (k / 700) % 2 == 1 { -0.5e-6 } else { 0.0 };
        let a = lp.step(x);
        let b = rt.step(x);
        ys.push(a);
        scale = scale.max(a.abs());
        worst = worst.max((a - b).abs());
    }
    // Relative to the largest output.
    eprintln!(
        "loop vs rational over 6000 ticks: max diff / max |y| = {:e}",
        worst / scale
    );
    assert!(worst <= 1e-12 * scale, "worst {worst} scale {scale}");
    // The response is not trivial: the step excites the resonance.
    assert!(scale > 1e-6);
}

#[test]
fn step_response_settles_to_the_dc_gain() {
    let mut lp = DynamicsObserver::new(&params(DynamicsForm::Loop)).unwrap();
    let dc = lp.delta_zpk().dc_gain();
    let mut y = 0.0;
    // The slowest pole is -13.3 rad/s: 1.5 s is 20 time constants.
    for _ in 0..30_000 {
        y = lp.step(1.0);
    }
    assert!((y - dc).abs() < 1e-8, "{y} vs {dc}");
}
