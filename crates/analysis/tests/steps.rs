//! The steps and segments that `spec_from_recording` finds in a daemon-like recording.

use std::path::{Path, PathBuf};

use selfsense_analysis::spec_from_recording;
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo};
use selfsense_telemetry::{Frame, Mode};

/// A daemon-like recording at 20 kHz: control at 0 um, a step to 10 um at 0.1 s, a true
/// contact force from 0.3 s (the observer reports no contact), a step back at 0.5 s.
fn recording(dir: &Path) -> PathBuf {
    let info = RecordingInfo {
        experiment: "spec".into(),
        software_version: "test".into(),
        sample_rate_hz: 20_000.0,
        channels: vec![0],
        config: String::new(),
    };
    let mut rec = CsvRecorder::create(dir, "r", &info, RecorderOptions::ATOMIC).unwrap();
    for tick in 0..14_000u64 {
        let t = tick as f64 / 20_000.0;
        let y_ref = if (0.1..0.5).contains(&t) { 10e-6 } else { 0.0 };
        let force = if (0.3..0.6).contains(&t) { 1e-3 } else { 0.0 };
        rec.write_frame(&Frame {
            tick,
            t_s: t,
            mode: Mode::Control,
            y_ref_m: y_ref,
            f_ref_n: f64::NAN,
            y_hat_m: y_ref,
            y_true_m: y_ref,
            f_true_n: force,
            ..Frame::EMPTY
        })
        .unwrap();
    }
    rec.finish().unwrap().csv_path
}

#[test]
fn a_step_window_ends_where_the_true_contact_starts() {
    let dir = tempfile::tempdir().unwrap();
    let spec = spec_from_recording(&recording(dir.path())).unwrap();
    let steps: Vec<_> = spec
        .steps
        .iter()
        .map(|s| (s.t_start_s, s.t_end_s, s.to_m))
        .collect();
    assert_eq!(steps.len(), 2, "{steps:?}");
    // The 0 -> 10 um step is evaluated up to the last row before the contact at 0.3 s,
    // not to 0.5 s.
    let last = |t: f64| t - 1.0 / 20_000.0;
    assert!((steps[0].0 - 0.1).abs() < 1e-9 && (steps[0].1 - last(0.3)).abs() < 1e-9);
    assert_eq!(steps[0].2, 10e-6);
    // The step back at 0.5 s happens in contact and ends where the force goes, 0.6 s.
    assert!((steps[1].0 - 0.5).abs() < 1e-9 && (steps[1].1 - last(0.6)).abs() < 1e-9);
    let names: Vec<_> = spec.error_windows.iter().map(|w| w.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "control 0.000-0.300 s",
            "control contact 0.300-0.600 s",
            "control 0.600-0.700 s"
        ]
    );
}
