//! Several channels in one experiment, and the object between two of them: the shipped
//! `gripper-squeeze` run through the engine and the simulated plant, checked against the
//! plant's truth and against statics (the forces on the object equal and opposite).

use std::path::PathBuf;

use selfsense_experiment::Experiment;
use selfsense_telemetry::Frame;

fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(p)
}

#[test]
fn two_fingers_squeeze_one_object_with_equal_and_opposite_forces_each_self_sensed() {
    let exp = Experiment::load(&repo("experiments/gripper-squeeze.toml")).unwrap();
    assert_eq!(exp.channels(), 2);
    let mut frames: [Vec<Frame>; 2] = [Vec::new(), Vec::new()];
    exp.run(&mut |f| {
        frames[f.channel as usize].push(*f);
        Ok(())
    })
    .unwrap();
    assert_eq!(frames[0].len(), frames[1].len());
    let squeezed = |f: &&Frame| f.t_s >= 1.5 && f.t_s < 2.0;
    let (mut n, mut worst_pair, mut worst_est) = (0, 0.0_f64, 0.0_f64);
    for (a, b) in frames[0]
        .iter()
        .filter(squeezed)
        .zip(frames[1].iter().filter(squeezed))
    {
        assert_eq!(a.tick, b.tick);
        // Both press the object (F > 0 on each finger's own axis): 1500 N/m, 5 um away.
        assert!(a.f_true_n > 5e-3 && b.f_true_n > 5e-3, "{a:?} {b:?}");
        worst_pair = worst_pair.max((a.f_true_n - b.f_true_n).abs() / a.f_true_n);
        worst_est = worst_est
            .max((a.f_hat_n - a.f_true_n).abs() / a.f_true_n)
            .max((b.f_hat_n - b.f_true_n).abs() / b.f_true_n);
        n += 1;
    }
    assert!(n > 9_000);
    // Equal and opposite (the object does not move: same voltage on mirrored fingers).
    assert!(worst_pair < 1e-9, "{worst_pair}");
    // Each finger's own self-sensing sees its force within 3 %.
    assert!(worst_est < 0.03, "{worst_est}");
    // Open again: no force at the end.
    assert_eq!(frames[0].last().unwrap().f_true_n, 0.0);
    assert_eq!(frames[1].last().unwrap().f_true_n, 0.0);
}

#[test]
fn a_channel_s_errors_name_it() {
    let text = std::fs::read_to_string(repo("experiments/gripper-squeeze.toml")).unwrap();
    let bad = text.replacen(
        "[[channel]]\n\n[[channel]]",
        "[[channel]]\n\n[[channel]]\nvoltage_v = { kind = \"linear\", points = [[0.0, 900.0]] }",
        1,
    );
    let e = Experiment::parse(&repo("experiments/gripper-squeeze.toml"), &bad).unwrap_err();
    assert!(e.to_string().contains("channel[1].voltage_v"), "{e}");
    let bad = text.replace("fingers = [0, 1]", "fingers = [0, 2]");
    let e = Experiment::parse(&repo("experiments/gripper-squeeze.toml"), &bad).unwrap_err();
    assert!(e.to_string().contains("object.fingers"), "{e}");
}

/// `simulate --model` on a gripper: both fingers, which name no model of their own, take
/// the given model; a channel that names its own keeps it.
#[test]
fn another_model_replaces_every_channel_that_names_none_of_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo("config/paper-actuator.toml")).unwrap();
    assert!(text.contains("beta_nc_per_mn = 1.03\n"));
    let mine = dir.path().join("mine.toml");
    std::fs::write(
        &mine,
        text.replace("beta_nc_per_mn = 1.03\n", "beta_nc_per_mn = 1.05\n"),
    )
    .unwrap();
    let beta = |exp: &Experiment| -> Vec<f64> {
        std::iter::once(exp.plan.observer.beta_c_per_n)
            .chain(exp.others.iter().map(|(p, _)| p.observer.beta_c_per_n))
            .collect()
    };
    let grasp = repo("experiments/grasp-2mn.toml");
    let exp = Experiment::load_with_model(&grasp, Some(&mine)).unwrap();
    assert_eq!(exp.channels(), 2);
    for b in beta(&exp) {
        assert!((b - 1.05e-6).abs() < 1e-15, "{b}");
    }
    // Channel 1 names the shipped model itself: it keeps it.
    let named = std::fs::read_to_string(&grasp).unwrap().replacen(
        "[[channel]]\n\n[[channel]]\n",
        "[[channel]]\n\n[[channel]]\nmodel = \"../config/paper-actuator.toml\"\n",
        1,
    );
    assert!(named.contains("model = \"../config/paper-actuator.toml\"\n\n[object]"));
    let exp = Experiment::parse_with_model(&grasp, &named, Some(&mine)).unwrap();
    let b = beta(&exp);
    assert!(
        (b[0] - 1.05e-6).abs() < 1e-15 && (b[1] - 1.03e-6).abs() < 1e-15,
        "{b:?}"
    );
}
