//! Contact onset (issue 11, item 5) with the shipped detection: on
//! `experiments/campaign-contact-onset.toml` (20 noise seeds of the default plant, 1 mV of ADC
//! noise, a 1500 N/m object touched at 20 um/s) contact is flagged within 5 ms of the touch,
//! y_hat's error during the onset stays within 100 nm and its noise in contact within 15 nm;
//! and the fast detector adds no false contact to Fig. 14's high-voltage steps in automatic
//! detection, which it would without its slew gate (docs/self-calibration.md, "Contact onset
//! and noise").

use std::path::{Path, PathBuf};

use selfsense_experiment::campaign::Campaign;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(p)
}

#[test]
fn contact_is_flagged_within_5_ms_with_at_most_100_nm_of_onset_error() {
    let c = Campaign::load(&repo("experiments/campaign-contact-onset.toml")).unwrap();
    let all: Vec<usize> = (0..c.raw.plants).collect();
    let runs = c.run(&all, 2, &mut |_, _, _| {});
    assert_eq!(runs.len(), 20);
    for r in &runs {
        assert!(r.error.is_empty(), "{}", r.error);
        assert_eq!(r.false_contacts + r.faults, 0, "draw {}", r.index);
        // Measured 2.0 ms median, 3.4 ms worst; 67 / 82 nm; 13.9 / 14.4 nm.
        assert!(
            r.contact_delay_ms > 0.0 && r.contact_delay_ms <= 5.0,
            "draw {}: flagged {} ms after the touch",
            r.index,
            r.contact_delay_ms
        );
        assert!(
            r.onset_err_nm <= 100.0,
            "draw {}: {} nm of error during the onset",
            r.index,
            r.onset_err_nm
        );
        assert!(
            r.y_hat_sd_nm <= 15.0,
            "draw {}: {} nm rms",
            r.index,
            r.y_hat_sd_nm
        );
    }
}

/// Fig. 14's first 60 s (steps of the reference to 20, 45 and 10 um, up to about 70 V) in
/// automatic detection, with `extra` model overrides: the false contacts of one run.
fn fig14_false_contacts(dir: &Path, extra: &[&str]) -> u32 {
    let text = std::fs::read_to_string(repo("experiments/fig14-long-high-voltage.toml"))
        .unwrap()
        .replace(
            "model = \"../config/paper-actuator.toml\"",
            &format!(
                "model = \"{}\"",
                repo("config/paper-actuator.toml").display()
            ),
        )
        .replace("duration_s = 200.0", "duration_s = 60.0");
    assert!(text.contains("duration_s = 60.0"));
    std::fs::write(dir.join("fig14.toml"), text).unwrap();
    let mut overrides = vec!["'observer.contact.mode=\"auto\"'".to_string()];
    overrides.extend(extra.iter().map(|o| format!("'{o}'")));
    let path = dir.join("c.toml");
    std::fs::write(
        &path,
        format!(
            "name = \"f14\"\nexperiment = \"fig14.toml\"\nplants = 1\nseed = 14\nmodel_overrides = [{}]\n",
            overrides.join(", ")
        ),
    )
    .unwrap();
    let c = Campaign::load(&path).unwrap();
    let r = c.run(&[0], 1, &mut |_, _, _| {});
    assert!(r[0].error.is_empty(), "{}", r[0].error);
    r[0].false_contacts
}

#[test]
fn the_fast_detector_adds_no_false_contact_on_fig14_and_its_slew_gate_is_why() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = fig14_false_contacts(dir.path(), &[]);
    let without = fig14_false_contacts(dir.path(), &["observer.contact.fast.enabled=false"]);
    assert!(
        shipped <= without,
        "{shipped} false contacts against {without}"
    );
    let ungated = fig14_false_contacts(
        dir.path(),
        &[
            "observer.contact.fast.slew_gate_v_per_s=1e9",
            "observer.contact.fast.holdoff_ms=0",
        ],
    );
    assert!(ungated > without, "{ungated} ungated against {without}");
}
