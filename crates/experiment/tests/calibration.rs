//! The self-calibration's excitation check on `experiments/calibration-short-free.toml`:
//! after about 5 s of declared-free moves on the default plant (the truth: no model error
//! but the structure's own), an object pressed and removed leaves F_hat at rest within the
//! noise and the contact flag clears. The same run with the check off
//! (`apply_after_s = 0`) shows what it prevents: F_hat biased past the contact threshold
//! and a false contact that never clears.

use std::path::Path;

use selfsense_experiment::Experiment;
use selfsense_telemetry::events;

/// Mean F_hat and F_true over 11-12 s (the object removed at 10 s) and whether the contact
/// flag is still set at the end.
fn after_release(apply_after_s: Option<f64>) -> (f64, f64, bool) {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/calibration-short-free.toml");
    let mut text = std::fs::read_to_string(&path).unwrap();
    if let Some(s) = apply_after_s {
        text = text.replace(
            "seed = 9\n",
            &format!("seed = 9\nmodel_overrides = [\"observer.calibration.apply_after_s={s}\"]\n"),
        );
    }
    let exp = Experiment::parse(&path, &text).unwrap();
    let (mut f_hat, mut f_true, mut n, mut contact) = (0.0, 0.0, 0.0, false);
    exp.run_inspect(&mut |f, _| {
        if f.t_s >= 11.0 {
            f_hat += f.f_hat_n;
            f_true += f.f_true_n;
            n += 1.0;
        }
        contact = f.events & events::CONTACT != 0;
        Ok(())
    })
    .unwrap();
    (f_hat / n, f_true / n, contact)
}

#[test]
fn a_short_free_phase_leaves_no_force_bias_and_no_false_contact() {
    let (f_hat, f_true, contact) = after_release(None);
    assert_eq!(f_true, 0.0);
    // The contact threshold is 0.2 mN; with the calibration off this plant gives ~0.03 mN.
    assert!(f_hat.abs() < 0.08e-3, "F_hat {:.3} mN at rest", f_hat * 1e3);
    assert!(!contact, "the contact flag stayed set with the object gone");

    let (f_hat, _, contact) = after_release(Some(0.0));
    assert!(
        f_hat > 0.15e-3,
        "without the check F_hat {:.3} mN",
        f_hat * 1e3
    );
    assert!(contact);
}
