//! The self-calibration's excitation check on `experiments/calibration-short-free.toml`:
//! after about 5 s of declared-free moves on the default plant (the truth: no model error
//! but the structure's own), an object pressed and removed leaves F_hat at rest within the
//! noise and the contact flag clears. The same run with the check off
//! (`apply_after_s = 0`) and the no-extrapolation hold off (`extrapolate_pct = 1000`) shows
//! what they prevent: F_hat biased past the contact threshold and a false contact that never
//! clears; the hold alone keeps F_hat within the noise.

use std::path::Path;

use selfsense_experiment::Experiment;
use selfsense_telemetry::events;

/// Mean F_hat and F_true over 11-12 s (the object removed at 10 s) and whether the contact
/// flag is still set at the end.
fn after_release(overrides: &[&str]) -> (f64, f64, bool) {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/calibration-short-free.toml");
    let mut text = std::fs::read_to_string(&path).unwrap();
    if !overrides.is_empty() {
        let list: Vec<String> = overrides.iter().map(|o| format!("{o:?}")).collect();
        text = text.replace(
            "seed = 9\n",
            &format!("seed = 9\nmodel_overrides = [{}]\n", list.join(", ")),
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
    let (f_hat, f_true, contact) = after_release(&[]);
    assert_eq!(f_true, 0.0);
    // The contact threshold is 0.2 mN; with the calibration off this plant gives ~0.03 mN.
    assert!(f_hat.abs() < 0.08e-3, "F_hat {:.3} mN at rest", f_hat * 1e3);
    assert!(!contact, "the contact flag stayed set with the object gone");

    // Without the check and without the no-extrapolation hold (the step to 10 um goes
    // beyond the free moves' 0-6 um): the biased F_hat and the stuck contact.
    let (f_hat, _, contact) = after_release(&[
        "observer.calibration.apply_after_s=0",
        "observer.calibration.extrapolate_pct=1000",
    ]);
    assert!(
        f_hat > 0.15e-3,
        "without the check nor the hold F_hat {:.3} mN",
        f_hat * 1e3
    );
    assert!(contact);
    // The hold alone keeps most of it out (CI measured 0.042 mN).
    let (f_hat, _, _) = after_release(&["observer.calibration.apply_after_s=0"]);
    assert!(
        f_hat.abs() < 0.08e-3,
        "with the hold only F_hat {:.3} mN",
        f_hat * 1e3
    );
}
