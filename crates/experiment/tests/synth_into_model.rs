//! The lab workflow without hand edits: `selfsense synth` writes a controller that the
//! loader realises, put into a copy of the model file by `config::edit::replace_tables`, and
//! the shipped Fig. 13 experiment run on that model (`simulate --model`) meets the paper's
//! closed-loop specification (Section IV-B: no overshoot to speak of, settling under
//! 100 ms, zero static error) on the simulated plant's truth.

use std::path::PathBuf;

use selfsense_experiment::Experiment;
use selfsense_synth::{synthesize, tf, SynthOptions, SynthProblem, TfExt};
use selfsense_telemetry::Frame;

fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(p)
}

#[test]
fn a_synthesised_controller_loads_into_the_model_and_meets_the_specification() {
    let model_path = repo("config/paper-actuator.toml");
    let model = std::fs::read_to_string(&model_path).unwrap();
    let plan = selfsense_config::load_actuator(&model_path, &[]).unwrap();
    let d = &plan.observer.dynamics.tf;
    let problem = SynthProblem {
        plant: tf(
            d.gain * plan.observer.d_p_m_per_v * 1e6,
            d.num.clone(),
            d.den.clone(),
        ),
        ..SynthProblem::paper()
    };
    let syn = synthesize(
        &problem,
        &SynthOptions {
            sample_rate_hz: 1.0 / plan.ts_s,
            ..SynthOptions::default()
        },
    )
    .unwrap();
    // The central controller is biproper; what is written is strictly proper.
    let (nz, np) = syn.controller_tf.degrees();
    assert_eq!(nz, np);
    let (written, note) = syn.loadable_tf();
    assert!(note.is_some());
    let (wz, wp) = written.degrees();
    assert!(wz < wp, "{wz} {wp}");

    let (text, tables) = selfsense_config::edit::replace_tables(&model, &syn.to_toml()).unwrap();
    assert_eq!(tables, ["controller"]);
    let dir = tempfile::tempdir().unwrap();
    let mine = dir.path().join("my-actuator.toml");
    std::fs::write(&mine, &text).unwrap();
    let new_plan = selfsense_config::load_actuator(&mine, &[]).unwrap();
    assert_ne!(
        format!("{:?}", new_plan.controller),
        format!("{:?}", plan.controller),
        "the controller was replaced"
    );

    let exp = Experiment::load_with_model(
        &repo("experiments/fig13-closed-loop-steps.toml"),
        Some(&mine),
    )
    .unwrap();
    assert_eq!(exp.plan.source, mine);
    let frames = exp.frames().unwrap();
    // The 5 -> 10 um step at 0.6 s, on the true tip.
    let step: Vec<&Frame> = frames
        .iter()
        .filter(|f| f.t_s >= 0.6 && f.t_s < 1.1)
        .collect();
    let peak = step.iter().map(|f| f.y_true_m).fold(f64::MIN, f64::max);
    let overshoot = (peak - 10e-6) / 5e-6;
    assert!(overshoot < 0.02, "overshoot {:.2} %", overshoot * 100.0);
    let settled = step
        .iter()
        .rposition(|f| (f.y_true_m - 10e-6).abs() > 0.02 * 5e-6)
        .map_or(0.0, |i| step[i].t_s - 0.6);
    assert!(settled < 0.1, "settling {settled} s");
    let last = step.last().unwrap().y_true_m;
    assert!((last - 10e-6).abs() < 0.001 * 10e-6, "static error {last}");
}
