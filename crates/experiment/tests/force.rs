//! The force mode on the simulated plant: a step of the force reference against a soft and a
//! stiff object, the true force compared with the discrete closed loop that
//! `scripts/force/reference.py` (python-control) computes for the model's
//! `[force_control]` design (tests/golden/force/reference.json).

use std::path::PathBuf;

use selfsense_experiment::Experiment;
use selfsense_telemetry::{Frame, Mode};

fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(p)
}

/// The step from 0.5 to 2 mN at 0.3 s, force control entered at 0.2 s from 5 V in
/// observation against an object of `k` N/m 3 um from the tip.
fn force_step(k: f64) -> Vec<Frame> {
    let text = format!(
        r#"
name = "force-step"
model = "{model}"
duration_s = 0.6
seed = 5
[[mode]]
at_s = 0.0
mode = "observe"
[[mode]]
at_s = 0.2
mode = "force"
[voltage_v]
kind = "linear"
points = [[0.0, 0.0], [0.1, 5.0]]
[force_mn]
kind = "steps"
points = [[0.0, 0.5], [0.3, 2.0]]
[contact]
k_env_n_per_m = {k}
position_um = {{ kind = "steps", points = [[0.0, 3.0]] }}
"#,
        model = repo("config/paper-actuator.toml").display()
    );
    let exp = Experiment::parse(&repo("experiments/force-step.toml"), &text).unwrap();
    exp.frames().unwrap()
}

/// Overshoot (% of the step) and 2 % settling time (of the step, ms) of the true force
/// after the step at 0.3 s, both about the force it settles at (the mean over the last 100
/// ms: the loop's dynamics), and the steady error of that force (% of 2 mN: the
/// self-sensing's accuracy).
fn step_metrics(frames: &[Frame]) -> (f64, f64, f64) {
    let (from, to, t0) = (0.5e-3, 2e-3, 0.3);
    let after: Vec<&Frame> = frames.iter().filter(|f| f.t_s >= t0).collect();
    let tail: Vec<f64> = after
        .iter()
        .filter(|f| f.t_s >= 0.5)
        .map(|f| f.f_true_n)
        .collect();
    let settled = tail.iter().sum::<f64>() / tail.len() as f64;
    let peak = after.iter().map(|f| f.f_true_n).fold(f64::MIN, f64::max);
    let overshoot = ((peak - settled) / (to - from) * 100.0).max(0.0);
    let band = 0.02 * (to - from);
    let settle_s = after
        .iter()
        .rposition(|f| (f.f_true_n - settled).abs() > band)
        .map_or(0.0, |i| after[(i + 1).min(after.len() - 1)].t_s - t0);
    (overshoot, settle_s * 1e3, (settled - to) / to * 100.0)
}

fn reference(k: f64) -> (f64, f64) {
    let text = std::fs::read_to_string(repo("tests/golden/force/reference.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let row = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| (r["k_n_per_m"].as_f64().unwrap() - k).abs() < 1e-6 * k)
        .expect("a row for this stiffness");
    let q = &row["quasi-static"];
    (
        q["overshoot_pct"].as_f64().unwrap(),
        q["settle_2pct_ms"].as_f64().unwrap(),
    )
}

#[test]
fn a_force_step_settles_as_the_designed_loop_predicts_on_a_soft_and_a_stiff_object() {
    for k in [200.0, 5000.0] {
        let frames = force_step(k);
        // Entered at 0.2 s, bumplessly: no jump of U at the switch.
        let at = frames.iter().position(|f| f.mode == Mode::Force).unwrap();
        let jump = (frames[at + 1].u_v - frames[at - 1].u_v).abs();
        assert!(
            jump < 0.05,
            "k {k}: U jumped {jump} V entering force control"
        );
        assert!(frames[at..].iter().all(|f| f.mode == Mode::Force));
        assert!(frames[at..].iter().all(|f| f.f_ref_n.is_finite()));
        let (os, settle_ms, steady_pct) = step_metrics(&frames);
        let (os_ref, settle_ref_ms) = reference(k);
        eprintln!(
            "k {k} N/m: overshoot {os:.2} % (loop {os_ref:.2} %), settled in {settle_ms:.1} ms \
             (loop {settle_ref_ms:.1} ms), steady error {steady_pct:.2} %"
        );
        // The plant is not the model (its hysteresis and creep change dF/dU by some per
        // cent, and F_hat carries the free-charge model's error): the shape agrees with the
        // linear loop, the steady force within the self-sensing's accuracy.
        assert!(os <= os_ref + 3.0, "k {k}: overshoot {os} %");
        assert!(
            settle_ms <= 1.3 * settle_ref_ms + 5.0 && settle_ms >= 0.5 * settle_ref_ms,
            "k {k}: settled in {settle_ms} ms, the loop in {settle_ref_ms} ms"
        );
        assert!(steady_pct.abs() < 3.0, "k {k}: steady error {steady_pct} %");
    }
}
