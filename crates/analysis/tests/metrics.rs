//! Metrics against closed-form step responses, and the plots.

use std::f64::consts::{LN_2, PI};

use selfsense_analysis::metrics::SpecError;
use selfsense_analysis::{
    plot_recording, plot_recording_with, summarize_recording, Metrics, MetricsSpec, StepWindow,
    Window,
};
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo};
use selfsense_telemetry::{Frame, Mode};

const TS: f64 = 5e-5;

fn frame(tick: u64, channel: u8) -> Frame {
    Frame {
        tick,
        t_s: tick as f64 * TS,
        channel,
        mode: Mode::Control,
        ..Frame::EMPTY
    }
}

fn step(t0: f64, t1: f64, from: f64, to: f64) -> StepWindow {
    StepWindow {
        t_start_s: t0,
        t_end_s: t1,
        from_m: from,
        to_m: to,
        steady_s: None,
    }
}

#[test]
fn first_order_step_has_no_overshoot_and_settles_in_tau_ln_50() {
    let tau = 0.010;
    let t0 = 0.1;
    // Channel 0: 0 -> 5 um, exact first order. Channel 1: 5 -> 1 um, ending 2 nm below the
    // target. Channel 2: bench (no truth): the same response in y_hat only.
    let (d1, to1, from1) = (-2e-9, 1e-6, 5e-6);
    let spec = MetricsSpec {
        steps: vec![step(t0, 0.4, 0.0, 5e-6), step(t0, 0.4, from1, to1)],
        error_windows: vec![],
    };
    let mut m = Metrics::new(spec).unwrap();
    for k in 0..=8000u64 {
        let t = k as f64 * TS;
        let x = ((t - t0) / tau).max(0.0);
        let a = Frame {
            y_true_m: 5e-6 * (1.0 - (-x).exp()),
            y_hat_m: 0.0,
            ..frame(k, 0)
        };
        let b = Frame {
            y_true_m: to1 + d1 + (from1 - to1 - d1) * (-x).exp(),
            ..frame(k, 1)
        };
        let c = Frame {
            y_hat_m: a.y_true_m,
            y_true_m: f64::NAN,
            ..frame(k, 2)
        };
        m.push(&a);
        m.push(&b);
        m.push(&c);
    }
    let s = m.finish(1.5);
    assert_eq!((s.ticks, s.frames, s.wall_time_s), (8001, 24003, 1.5));
    assert!((s.duration_s - 0.4).abs() < 1e-12);
    let settle0 = tau * 50f64.ln(); // 39.12 ms
    for ch in [0, 2] {
        let st = &s.channels[ch].steps[0];
        assert_eq!(st.signal, if ch == 0 { "y_true_m" } else { "y_hat_m" });
        assert_eq!(st.samples, 6001);
        assert_eq!(st.overshoot_pct, Some(0.0));
        // Interpolated between samples: far better than the 50 us sample period.
        let ts = st.settling_time_s.unwrap();
        assert!((ts - settle0).abs() < 1e-7, "{ts} vs {settle0}");
        assert!(st.steady_state_error_m.unwrap().abs() < 1e-17);
    }
    // Channel 1: y - to = d1 + (from - to - d1) e^-x, decreasing through +2 % of the 4 um
    // step when e^-x = (band - d1) / (from - to - d1).
    let st = &s.channels[1].steps[1];
    let band = 0.02 * (from1 - to1);
    let settle1 = tau * ((from1 - to1 - d1) / (band - d1)).ln();
    let ts = st.settling_time_s.unwrap();
    assert!((ts - settle1).abs() < 1e-7, "{ts} vs {settle1}");
    // It ends 2 nm past the target in the step's direction: 2 nm / 4 um = 0.05 %.
    assert!((st.overshoot_pct.unwrap() - 0.05).abs() < 1e-9);
    assert!((st.steady_state_error_m.unwrap() - d1).abs() < 1e-15);
    assert!((st.steady_state_error_pct.unwrap() - (-0.05)).abs() < 1e-9);
    // Channel 0's step 1 (5 -> 1 um) never happens there: it never settles.
    assert_eq!(s.channels[0].steps[1].settling_time_s, None);
}

/// Unit step response of w^2 / (s^2 + 2 z w s + w^2).
fn second_order(t: f64, z: f64, w: f64) -> f64 {
    if t <= 0.0 {
        return 0.0;
    }
    let wd = w * (1.0 - z * z).sqrt();
    1.0 - (-z * w * t).exp() * ((wd * t).cos() + z / (1.0 - z * z).sqrt() * (wd * t).sin())
}

#[test]
fn second_order_overshoot_matches_exp_of_minus_zeta_pi_over_sqrt() {
    let (z, w) = (0.3, 2.0 * PI * 50.0);
    let (t0, t1, a) = (0.02, 0.3, 3e-6);
    let mut m = Metrics::new(MetricsSpec {
        steps: vec![step(t0, t1, 0.0, a)],
        error_windows: vec![],
    })
    .unwrap();
    for k in 0..=(t1 / TS) as u64 {
        let t = k as f64 * TS;
        m.push(&Frame {
            y_true_m: a * second_order(t - t0, z, w),
            ..frame(k, 0)
        });
    }
    let s = m.finish(0.0);
    let st = &s.channels[0].steps[0];
    let expected = 100.0 * (-z * PI / (1.0 - z * z).sqrt()).exp(); // 37.23 %
    let got = st.overshoot_pct.unwrap();
    assert!((got - expected).abs() < 0.01, "{got} vs {expected}");
    // The continuous response leaves the 2 % band for the last time where |y - 1| = 0.02:
    // find it by bisection on a fine scan of the closed form, backwards from the end.
    let e = |t: f64| (second_order(t, z, w) - 1.0).abs() - 0.02;
    let mut hi = t1 - t0;
    while e(hi) <= 0.0 {
        hi -= 1e-6;
    }
    let (mut lo, mut up) = (hi, hi + 1e-6);
    for _ in 0..60 {
        let mid = 0.5 * (lo + up);
        if e(mid) > 0.0 {
            lo = mid
        } else {
            up = mid
        }
    }
    let ts = st.settling_time_s.unwrap();
    assert!((ts - lo).abs() < 2e-6, "{ts} vs {lo}");
    // The envelope estimate 4 / (z w) brackets it loosely.
    assert!(ts > 0.5 * 4.0 / (z * w) && ts < 1.5 * 4.0 / (z * w));
    assert!(st.steady_state_error_m.unwrap().abs() < 1e-3 * a);
}

#[test]
fn estimation_errors_over_windows() {
    let (amp, f, bias) = (20e-9, 100.0, -3e-4);
    let spec = MetricsSpec {
        steps: vec![],
        error_windows: vec![
            Window {
                name: "first 100 ms".into(),
                t_start_s: 0.0,
                t_end_s: 0.1 - TS / 2.0, // 10 whole periods: 2000 samples
            },
            Window {
                name: "after the run".into(),
                t_start_s: 5.0,
                t_end_s: 6.0,
            },
            Window {
                name: "half without truth".into(),
                t_start_s: 0.1,
                t_end_s: 0.2 - TS / 2.0,
            },
        ],
    };
    let mut m = Metrics::new(spec).unwrap();
    for k in 0..4000u64 {
        let t = k as f64 * TS;
        let y = 1e-6 * (7.0 * t).sin();
        let truth = k < 3000;
        m.push(&Frame {
            y_true_m: if truth { y } else { f64::NAN },
            y_hat_m: y + amp * (2.0 * PI * f * t).sin(),
            f_true_n: if truth { 1e-3 } else { f64::NAN },
            f_hat_n: 1e-3 + bias,
            u_v: if k == 1234 { -150.0 } else { 10.0 * LN_2 },
            dropped: u32::from(k == 10) * 7,
            ..frame(k, 0)
        });
    }
    let s = m.finish(0.0);
    assert_eq!(s.dropped_frames, 7);
    let c = &s.channels[0];
    assert_eq!(c.peak_abs_u_v, 150.0);
    let w0 = &c.error_windows[0];
    assert_eq!(w0.y_error_m.samples, 2000);
    assert!((w0.y_error_m.max_abs.unwrap() - amp).abs() < 1e-6 * amp);
    assert!((w0.y_error_m.rms.unwrap() - amp / 2f64.sqrt()).abs() < 1e-6 * amp);
    assert!(w0.y_error_m.mean.unwrap().abs() < 1e-6 * amp);
    assert!((w0.f_error_n.max_abs.unwrap() - bias.abs()).abs() < 1e-12);
    assert!((w0.f_error_n.rms.unwrap() - bias.abs()).abs() < 1e-12);
    assert!((w0.f_error_n.mean.unwrap() - bias).abs() < 1e-12);
    let w1 = &c.error_windows[1];
    assert_eq!(w1.y_error_m.samples, 0);
    assert_eq!(w1.y_error_m.rms, None);
    let w2 = &c.error_windows[2];
    assert_eq!(w2.y_error_m.samples, 1000);
    assert_eq!(w2.f_error_n.samples, 1000);
    let json = serde_json::to_value(&s).unwrap();
    assert_eq!(json["channels"][0]["peak_abs_u_v"], 150.0);
    assert!(json["channels"][0]["error_windows"][1]["y_error_m"]["max_abs"].is_null());
}

#[test]
fn a_diverged_estimate_is_never_settled() {
    // A bench run (no truth) whose estimate goes NaN at the end: not settled, NaN error.
    let mut m = Metrics::new(MetricsSpec {
        steps: vec![step(0.0, 0.1, 0.0, 1e-6)],
        error_windows: vec![],
    })
    .unwrap();
    for k in 0..2000u64 {
        m.push(&Frame {
            y_hat_m: if k < 1990 { 1e-6 } else { f64::NAN },
            ..frame(k, 0)
        });
    }
    let s = m.finish(0.0);
    let st = &s.channels[0].steps[0];
    assert_eq!(st.signal, "y_hat_m");
    assert_eq!(st.settling_time_s, None);
    assert!(st.steady_state_error_m.unwrap().is_nan());
}

#[test]
fn invalid_specs_are_refused() {
    let bad = |steps: Vec<StepWindow>, windows: Vec<Window>| {
        Metrics::new(MetricsSpec {
            steps,
            error_windows: windows,
        })
        .unwrap_err()
    };
    assert!(matches!(
        bad(vec![step(1.0, 1.0, 0.0, 1.0)], vec![]),
        SpecError::BadWindow { .. }
    ));
    assert!(matches!(
        bad(vec![step(0.0, 1.0, 2e-6, 2e-6)], vec![]),
        SpecError::BadStep { .. }
    ));
    let mut s = step(0.0, 1.0, 0.0, 1e-6);
    s.steady_s = Some(2.0);
    assert!(matches!(bad(vec![s], vec![]), SpecError::BadSteady { .. }));
    let w = Window {
        name: "x".into(),
        t_start_s: f64::NAN,
        t_end_s: 1.0,
    };
    let e = bad(vec![], vec![w]);
    assert!(e.to_string().contains("error window 0"), "{e}");
}

fn write_demo(dir: &std::path::Path, seconds: f64) -> std::path::PathBuf {
    let info = RecordingInfo {
        experiment: "Fig. 9: closed-loop steps".into(),
        software_version: "test".into(),
        sample_rate_hz: 1.0 / TS,
        channels: vec![0, 1],
        config: String::new(),
    };
    let mut rec = CsvRecorder::create(dir, "recording", &info, RecorderOptions::ATOMIC).unwrap();
    let n = (seconds / TS) as u64;
    for k in 0..n {
        let t = k as f64 * TS;
        let r = if t < 0.05 { f64::NAN } else { 5e-6 };
        let y = 5e-6 * second_order(t - 0.05, 0.3, 2.0 * PI * 30.0);
        let noise = 3e-8 * ((k * 2_654_435_761) % 1000) as f64 / 1000.0;
        for ch in 0..2u8 {
            rec.write_frame(&Frame {
                y_ref_m: r,
                f_ref_n: f64::NAN,
                y_true_m: if ch == 0 { y } else { f64::NAN },
                y_hat_m: y + noise,
                y_hat_qs_m: 0.9 * y,
                f_true_n: if ch == 0 {
                    1e-4 * (40.0 * t).sin()
                } else {
                    f64::NAN
                },
                f_hat_n: 1e-4 * (40.0 * t).sin() + 1e-5,
                u_v: 7.0 * y / 1e-6,
                uo_v: -1.3 * y / 1e-6,
                ..frame(k, ch)
            })
            .unwrap();
        }
    }
    rec.finish().unwrap().csv_path
}

#[test]
fn summary_from_the_file_equals_the_streamed_one() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_demo(dir.path(), 0.3);
    let spec = MetricsSpec {
        steps: vec![step(0.05, 0.3, 0.0, 5e-6)],
        error_windows: vec![Window {
            name: "all".into(),
            t_start_s: 0.0,
            t_end_s: 0.3,
        }],
    };
    let from_file = summarize_recording(&csv, spec.clone(), 2.0).unwrap();
    let mut m = Metrics::new(spec).unwrap();
    for f in selfsense_record::RecordingReader::open(&csv).unwrap() {
        m.push(&f.unwrap());
    }
    assert_eq!(from_file, m.finish(2.0));
    assert_eq!(from_file.channels.len(), 2);
    assert_eq!(from_file.channels[0].steps[0].signal, "y_true_m");
    assert_eq!(from_file.channels[1].steps[0].signal, "y_hat_m");
    // 30 Hz, zeta 0.3: 37.2 % overshoot (sampled at 20 kHz).
    let os = from_file.channels[0].steps[0].overshoot_pct.unwrap();
    assert!((os - 37.23).abs() < 0.05, "{os}");
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

#[test]
fn plot_writes_three_pngs_per_channel() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_demo(dir.path(), 0.2);
    let out = dir.path().join("plots");
    // Small images: PNG encoding is slow in unoptimised test builds.
    let opts = selfsense_analysis::PlotOptions {
        width: 480,
        height: 240,
    };
    let files = plot_recording_with(&csv, &out, &opts).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "ch0_displacement.png",
            "ch0_force.png",
            "ch0_voltage.png",
            "ch1_displacement.png",
            "ch1_force.png",
            "ch1_voltage.png"
        ]
    );
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        assert_eq!(png_size(&bytes), (480, 240));
        // A blank image compresses to a few hundred bytes; axes, text and curves take more.
        assert!(
            bytes.len() > 5_000,
            "{} is {} bytes",
            f.display(),
            bytes.len()
        );
    }
    // An empty recording is an error, not an empty plot.
    let empty = tempfile::tempdir().unwrap();
    let info = RecordingInfo {
        experiment: String::new(),
        software_version: String::new(),
        sample_rate_hz: 1.0,
        channels: vec![],
        config: String::new(),
    };
    let rec = CsvRecorder::create(empty.path(), "e", &info, RecorderOptions::ATOMIC).unwrap();
    let csv = rec.finish().unwrap().csv_path;
    assert!(matches!(
        plot_recording(&csv, empty.path()),
        Err(selfsense_analysis::PlotError::Empty(_))
    ));
}
