//! The core against physics, end to end: short versions of the figure experiments run on
//! the simulated plant through the very engine the daemon uses, and checked against the
//! paper's claims (and against the plant's truth, which the observer never sees).

use std::path::PathBuf;

use selfsense_experiment::Experiment;
use selfsense_telemetry::Frame;

fn run(toml: &str) -> Vec<Frame> {
    let path = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../experiments/test.toml"
    ));
    let exp = Experiment::parse(&path, toml).unwrap();
    exp.frames().unwrap()
}

fn mean(frames: &[Frame], t0: f64, t1: f64, f: impl Fn(&Frame) -> f64) -> f64 {
    let sel: Vec<f64> = frames
        .iter()
        .filter(|x| x.t_s >= t0 && x.t_s < t1)
        .map(f)
        .collect();
    sel.iter().sum::<f64>() / sel.len() as f64
}

#[test]
fn fig9_complete_observer_follows_the_transient_and_the_quasi_static_does_not() {
    let frames = run(r#"
        name = "fig9-short"
        model = "../config/paper-actuator.toml"
        model_overrides = ["observer.contact.mode=free"]
        duration_s = 0.15
        [[mode]]
        at_s = 0.0
        mode = "observe"
        [voltage_v]
        kind = "steps"
        points = [[0.0, 0.0], [0.01, 20.0]]
    "#);
    // Steady state: both observers within 1 % of the true displacement (the paper's claim).
    let y = mean(&frames, 0.12, 0.15, |f| f.y_true_m);
    let yh = mean(&frames, 0.12, 0.15, |f| f.y_hat_m);
    let yq = mean(&frames, 0.12, 0.15, |f| f.y_hat_qs_m);
    assert!(y > 10e-6, "the 20 V step moved the tip {y}");
    assert!((yh - y).abs() < 0.01 * y, "y_hat {yh} vs {y}");
    assert!((yq - y).abs() < 0.01 * y, "y_hat_qs {yq} vs {y}");
    // Transient (first 5 ms of ringing at ~580 Hz): the complete observer tracks it, the
    // quasi-static one misses it by the ringing amplitude.
    let err = |g: fn(&Frame) -> f64| {
        frames
            .iter()
            .filter(|f| f.t_s > 0.0102 && f.t_s < 0.015)
            .map(|f| (g(f) - f.y_true_m).abs())
            .fold(0.0, f64::max)
    };
    let (e_complete, e_qs) = (err(|f| f.y_hat_m), err(|f| f.y_hat_qs_m));
    assert!(
        e_qs > 5e-6,
        "the quasi-static observer should miss the ringing: {e_qs}"
    );
    assert!(
        e_complete < 0.3 * e_qs,
        "complete {e_complete} vs quasi-static {e_qs}"
    );
}

#[test]
fn fig10_force_estimate_converges_to_the_true_force() {
    let frames = run(r#"
        name = "fig10-short"
        model = "../config/paper-actuator.toml"
        duration_s = 3.0
        [[mode]]
        at_s = 0.0
        mode = "observe"
        [contact]
        k_env_n_per_m = 1000.0
        position_um = { kind = "linear", points = [[0.0, 5.0], [0.5, 5.0], [1.0, -4.0]] }
    "#);
    let f = mean(&frames, 2.0, 3.0, |x| x.f_true_n);
    let fh = mean(&frames, 2.0, 3.0, |x| x.f_hat_n);
    assert!(f > 1.5e-3, "the probe pushes about 1.7 mN: {f}");
    assert!((fh - f).abs() < 0.03 * f, "F_hat {fh} vs F {f}");
    // The deflection under load is estimated too (the force terms enter y_hat in contact).
    let y = mean(&frames, 2.0, 3.0, |x| x.y_true_m);
    let yh = mean(&frames, 2.0, 3.0, |x| x.y_hat_m);
    assert!(y < -2e-6, "{y}");
    assert!((yh - y).abs() < 0.1e-6, "y_hat {yh} vs {y}");
}

#[test]
fn fig13_closed_loop_on_y_hat_meets_the_specification() {
    let frames = run(r#"
        name = "fig13-short"
        model = "../config/paper-actuator.toml"
        model_overrides = ["observer.contact.mode=free"]
        duration_s = 0.4
        [[mode]]
        at_s = 0.0
        mode = "control"
        [reference_um]
        kind = "steps"
        points = [[0.0, 0.0], [0.05, 5.0]]
    "#);
    let target = 5e-6;
    let step: Vec<&Frame> = frames.iter().filter(|f| f.t_s >= 0.05).collect();
    // Settling under 100 ms (2 %), static error well under 1 %, |U|/|y_r| <= 5 V/um, and
    // no overshoot beyond what the noise of y_hat (a few nm) puts on the true tip.
    let settled_from = step
        .iter()
        .rposition(|f| (f.y_true_m - target).abs() > 0.02 * target)
        .map_or(0.0, |i| step[i].t_s - 0.05);
    assert!(settled_from < 0.1, "2 % settling {settled_from} s");
    let overshoot = step.iter().map(|f| f.y_true_m).fold(f64::MIN, f64::max) - target;
    assert!(
        overshoot < 0.01 * target,
        "overshoot {} %",
        100.0 * overshoot / target
    );
    let y_end = mean(&frames, 0.3, 0.4, |f| f.y_true_m);
    assert!(
        (y_end - target).abs() < 0.005 * target,
        "static error {}",
        y_end - target
    );
    let peak_u = frames.iter().map(|f| f.u_v.abs()).fold(0.0, f64::max);
    assert!(peak_u / 5.0 <= 5.0, "{peak_u} V for 5 um");
}
