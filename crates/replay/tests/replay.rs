//! Replay tests: reproduction of a simulator recording, the independent linear actuator of
//! scripts/replay/make_input.py, and the located input errors.

use std::path::{Path, PathBuf};

use selfsense_analysis::Window;
use selfsense_experiment::Experiment;
use selfsense_record::testing::ramp_recording;
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo, RecordingReader};
use selfsense_replay::summary::WindowErrors;
use selfsense_replay::{
    replay_to_dir, ColumnMap, GapPolicy, ReplayError, ReplayOptions, ReplayOutcome,
};
use selfsense_telemetry::{events, Frame};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn frames(csv: &Path) -> Vec<Frame> {
    RecordingReader::open(csv)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap()
}

fn replay(input: &Path, config: &Path, out: &Path, opts: &ReplayOptions) -> ReplayOutcome {
    replay_to_dir(input, config, out, opts, &mut |_, _| {}).unwrap()
}

/// The rows of a replay's recording.
fn replayed(input: &Path, config: &Path, out: &Path, opts: &ReplayOptions) -> Vec<Frame> {
    frames(&replay(input, config, out, opts).recording)
}

/// Channel 0's errors over the window `name` of a replay.
fn errors_in<'a>(o: &'a ReplayOutcome, name: &str) -> &'a WindowErrors {
    o.summary.channels[0]
        .error_windows
        .iter()
        .find(|e| e.window.name == name)
        .unwrap()
}

/// max |a - b| / max |b| over the rows.
fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let m = b.iter().map(|y| y.abs()).fold(0.0, f64::max);
    d / m
}

/// A simulator run with a charge-amplifier reset (U_o passes 90 % of the rail), an object at
/// the tip (contact detected, force terms blended in) and a mode change.
const EXPERIMENT: &str = r#"
name = "replay-reproduction"
model = "../config/paper-actuator.toml"
duration_s = 0.5
seed = 6

[[mode]]
at_s = 0.0
mode = "observe"

[[mode]]
at_s = 0.45
mode = "control"

[voltage_v]
kind = "linear"
points = [[0.0, 0.0], [0.4, 80.0]]

[reference_um]
kind = "steps"
points = [[0.0, 30.0]]

[contact]
k_env_n_per_m = 1000.0
position_um = { kind = "steps", points = [[0.0, 20.0]] }
"#;

#[test]
fn replaying_a_simulate_recording_reproduces_its_estimates() {
    let exp = Experiment::parse(&root().join("experiments/replay-test.toml"), EXPERIMENT).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let info = RecordingInfo {
        experiment: "replay-reproduction".into(),
        software_version: "test".into(),
        sample_rate_hz: 1.0 / exp.plan.ts_s,
        channels: vec![0],
        config: exp.plan.text.clone(),
    };
    let mut rec = CsvRecorder::create(dir.path(), "sim", &info, RecorderOptions::ATOMIC).unwrap();
    exp.run(&mut |f| rec.write_frame(f).map_err(|e| e.to_string()))
        .unwrap();
    let sim = rec.finish().unwrap().csv_path;
    let out = dir.path().join("replayed");
    let o = replay(
        &sim,
        &root().join("config/paper-actuator.toml"),
        &out,
        &ReplayOptions::default(),
    );
    let a = frames(&sim);
    let b = frames(&o.recording);
    assert_eq!(a.len(), 10_000);
    assert_eq!(b.len(), a.len());
    // The run exercised the reset bridge and contact.
    assert!(a.iter().any(|f| f.events & events::RESET_RELAY != 0));
    assert!(a.iter().any(|f| f.events & events::CONTACT != 0));
    assert!(a.iter().any(|f| f.events & events::CONTACT == 0));
    let col = |v: &[Frame], g: fn(&Frame) -> f64| v.iter().map(g).collect::<Vec<_>>();
    let ry = rel(&col(&b, |f| f.y_hat_m), &col(&a, |f| f.y_hat_m));
    let rf = rel(&col(&b, |f| f.f_hat_n), &col(&a, |f| f.f_hat_n));
    let rq = rel(&col(&b, |f| f.y_hat_qs_m), &col(&a, |f| f.y_hat_qs_m));
    eprintln!("reproduction: y_hat {ry:e}, F_hat {rf:e}, y_hat_qs {rq:e} (relative)");
    assert!(ry <= 1e-12 && rf <= 1e-12 && rq <= 1e-12, "{ry} {rf} {rq}");
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.tick, y.tick);
        assert_eq!(x.events, y.events, "tick {}", x.tick);
        assert_eq!(x.y_true_m.to_bits(), y.y_true_m.to_bits());
        assert_eq!(x.mode, y.mode);
    }
    // The sidecar holds the same config: no warning.
    assert!(
        o.summary.replay.warnings.is_empty(),
        "{:?}",
        o.summary.replay.warnings
    );
    let change = o.summary.replay.change_from_recorded.unwrap();
    assert_eq!(change.rows, 10_000);
    assert!(change.y_hat_m.relative.unwrap() <= 1e-12);
    assert!(change.f_hat_n.relative.unwrap() <= 1e-12);

    // Two channels in one recording: channel 1 carries the same signals, channel 0 zeros.
    let mut two = CsvRecorder::create(dir.path(), "two", &info, RecorderOptions::ATOMIC).unwrap();
    for f in &a {
        let zero = Frame {
            u_v: 0.0,
            uo_v: 0.0,
            y_hat_m: 0.0,
            f_hat_n: 0.0,
            y_hat_qs_m: 0.0,
            events: 0,
            ..*f
        };
        two.write_frame(&zero).unwrap();
        two.write_frame(&Frame { channel: 1, ..*f }).unwrap();
    }
    let two = two.finish().unwrap().csv_path;
    let o1 = replay(
        &two,
        &root().join("config/paper-actuator.toml"),
        &dir.path().join("ch1"),
        &ReplayOptions {
            channel: 1,
            ..ReplayOptions::default()
        },
    );
    let c1 = frames(&o1.recording);
    assert_eq!(c1.len(), a.len());
    assert!(c1.iter().all(|f| f.channel == 1));
    for (x, y) in a.iter().zip(&c1) {
        assert_eq!(x.y_hat_m.to_bits(), y.y_hat_m.to_bits());
    }

    // The paper's literal form, on the same data, differs in contact only.
    let o = replay(
        &sim,
        &root().join("config/paper-actuator.toml"),
        &dir.path().join("paper"),
        &ReplayOptions {
            overrides: vec![selfsense_replay::variant_override(
                selfsense_observer::ForceCorrection::Paper,
            )],
            ..ReplayOptions::default()
        },
    );
    let c = o.summary.replay.change_from_recorded.unwrap();
    assert!(c.y_hat_m.max_abs_diff > 1e-8, "{c:?}");
    assert!(
        o.summary.replay.warnings[0].contains("is not the one in"),
        "{:?}",
        o.summary.replay.warnings
    );
    // A config at another rate is refused, naming the sidecar's rate.
    let e = replay_to_dir(
        &sim,
        &root().join("config/paper-actuator.toml"),
        &dir.path().join("rate"),
        &ReplayOptions {
            overrides: vec!["sample_rate_hz=10000.0".into()],
            ..ReplayOptions::default()
        },
        &mut |_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("at 20000 Hz") && e.contains("sample_rate_hz=20000"),
        "{e}"
    );
    assert_eq!(
        c.f_hat_n.max_abs_diff, 0.0,
        "F_hat does not depend on the variant"
    );
}

fn linear() -> (PathBuf, PathBuf) {
    (
        root().join("tests/data/replay-linear.csv"),
        root().join("tests/data/replay-linear-actuator.toml"),
    )
}

fn w(name: &str, a: f64, b: f64) -> Window {
    Window {
        name: name.into(),
        t_start_s: a,
        t_end_s: b,
    }
}

/// The steady windows of make_input.py's scenario: (window, U, F).
fn steady_windows() -> Vec<(Window, f64, f64)> {
    vec![
        (w("free 40 V", 0.5, 1.0), 40.0, 0.0),
        // The charge-amplifier reset (2.000-2.004 s) lies inside this window.
        (w("contact 40 V, 2 mN", 1.6, 2.5), 40.0, 2e-3),
        (w("contact 60 V, 2 mN", 2.8, 3.0), 60.0, 2e-3),
        (w("free 60 V", 3.6, 4.0), 60.0, 0.0),
    ]
}

const D_P: f64 = 0.5e-6;
const S_P: f64 = 1.5e-3;
const BETA_OVER_ALPHA: f64 = 1.0e-6 / 0.0352;
/// Tolerances at steady state (the estimates are exact there up to round-off).
const Y_TOL_M: f64 = 1e-11;
const F_TOL_N: f64 = 1e-9;

#[test]
fn independent_linear_actuator_matches_the_known_truth_at_steady_state() {
    let (input, config) = linear();
    let dir = tempfile::tempdir().unwrap();
    let windows: Vec<Window> = steady_windows().into_iter().map(|x| x.0).collect();
    let o = replay(
        &input,
        &config,
        &dir.path().join("corrected"),
        &ReplayOptions {
            windows: windows.clone(),
            ..ReplayOptions::default()
        },
    );
    let fr = frames(&o.recording);
    assert_eq!(fr.len(), 4001);
    for (win, u, f) in steady_windows() {
        let rows: Vec<&Frame> = fr
            .iter()
            .filter(|x| x.t_s >= win.t_start_s && x.t_s <= win.t_end_s)
            .collect();
        // The external sensors are the analytic truth (converted from um and mN).
        let y = D_P * u - S_P * f;
        for r in &rows {
            assert!(
                (r.y_true_m - y).abs() < 1e-15,
                "{}: {}",
                win.name,
                r.y_true_m
            );
            assert!((r.f_true_n - f).abs() < 1e-15);
            assert!(
                (r.y_hat_m - y).abs() < Y_TOL_M,
                "{} t={}: y_hat {}",
                win.name,
                r.t_s,
                r.y_hat_m
            );
            assert!(
                (r.f_hat_n - f).abs() < F_TOL_N,
                "{} t={}: F_hat {}",
                win.name,
                r.t_s,
                r.f_hat_n
            );
            // Eq. 4 ignores the force: d_p U + (beta / alpha) F.
            let qs = D_P * u + BETA_OVER_ALPHA * f;
            assert!(
                (r.y_hat_qs_m - qs).abs() < Y_TOL_M,
                "{} qs {}",
                win.name,
                r.y_hat_qs_m
            );
            assert_eq!(
                r.events & events::CONTACT != 0,
                f > 0.0,
                "{} t={}",
                win.name,
                r.t_s
            );
        }
        let stats = errors_in(&o, &win.name);
        assert_eq!(stats.y_error_m.samples, rows.len() as u64);
        eprintln!(
            "{}: max |y_hat - y| = {:e} m, max |F_hat - F| = {:e} N",
            win.name,
            stats.y_error_m.max_abs.unwrap(),
            stats.f_error_n.max_abs.unwrap()
        );
    }
    // The reset relay closed for 5 samples: the observer bridged (and 1 ms of settling, then
    // the 5 ms of the averaged re-baseline: 1 + 5 samples at 1 kHz).
    let bridged = fr
        .iter()
        .filter(|x| x.events & events::BRIDGING != 0)
        .count();
    assert_eq!(bridged, 11);

    // The paper's literal form: biased by Delta(0) (beta / alpha) F in contact, Delta(0) = 1.
    let o = replay(
        &input,
        &config,
        &dir.path().join("paper"),
        &ReplayOptions {
            overrides: vec!["observer.force_correction=paper".into()],
            windows,
            ..ReplayOptions::default()
        },
    );
    assert_eq!(o.summary.replay.force_correction, "paper");
    for (win, _, f) in steady_windows() {
        let e = errors_in(&o, &win.name);
        let bias = BETA_OVER_ALPHA * f;
        let mean = e.y_error_m.mean.unwrap();
        assert!(
            (mean - bias).abs() < Y_TOL_M,
            "{}: {mean} vs {bias}",
            win.name
        );
        assert!(e.f_error_n.max_abs.unwrap() < F_TOL_N);
    }
}

#[test]
fn resampling_and_units_give_the_same_estimates() {
    let (input, config) = linear();
    let dir = tempfile::tempdir().unwrap();
    let base = replayed(
        &input,
        &config,
        &dir.path().join("a"),
        &ReplayOptions::default(),
    );

    // The same data in other units and header styles.
    let text = std::fs::read_to_string(&input).unwrap();
    let mut conv = String::from("time [ms],U [V],Uo (mV),reset,laser,f_ext_un\n");
    for line in text.lines().skip(1) {
        let c: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        conv.push_str(&format!(
            "{},{},{},{},{},{}\n",
            c[0] * 1e3,
            c[1],
            c[2] * 1e3,
            c[3],
            c[4] * 1e-3,
            c[5] * 1e3
        ));
    }
    let other = dir.path().join("units.csv");
    std::fs::write(&other, conv).unwrap();
    let mut columns = ColumnMap::new();
    columns.add("y_ext=laser:mm").unwrap();
    let b = replayed(
        &other,
        &config,
        &dir.path().join("b"),
        &ReplayOptions {
            columns,
            ..ReplayOptions::default()
        },
    );
    assert_eq!(b.len(), base.len());
    let col = |v: &[Frame], g: fn(&Frame) -> f64| v.iter().map(g).collect::<Vec<_>>();
    assert!(rel(&col(&b, |f| f.y_hat_m), &col(&base, |f| f.y_hat_m)) < 1e-9);
    assert!(rel(&col(&b, |f| f.f_hat_n), &col(&base, |f| f.f_hat_n)) < 1e-9);
    assert!(rel(&col(&b, |f| f.y_true_m), &col(&base, |f| f.y_true_m)) < 1e-12);

    // The U column as the voltage written at each row (the next row's held voltage), read
    // with --u-timing written: the observer gets the same inputs.
    let lines: Vec<&str> = text.lines().collect();
    let mut written = format!("{}\n", lines[0]);
    for k in 1..lines.len() {
        let mut c: Vec<&str> = lines[k].split(',').collect();
        let next = lines.get(k + 1).unwrap_or(&lines[k]);
        c[1] = next.split(',').nth(1).unwrap();
        written.push_str(&c.join(","));
        written.push('\n');
    }
    let written_csv = dir.path().join("written.csv");
    std::fs::write(&written_csv, written).unwrap();
    let c = replayed(
        &written_csv,
        &config,
        &dir.path().join("w"),
        &ReplayOptions {
            u_timing: selfsense_replay::UTiming::Written,
            ..ReplayOptions::default()
        },
    );
    for (x, y) in c.iter().zip(&base) {
        assert_eq!(x.u_v.to_bits(), y.u_v.to_bits(), "t={}", x.t_s);
        assert_eq!(x.y_hat_m.to_bits(), y.y_hat_m.to_bits(), "t={}", x.t_s);
    }

    // Without --resample, a config at 500 Hz refuses the 1 kHz input; with it, the rows fall
    // on every other sample and the steady state is the same.
    let slow = |resample| ReplayOptions {
        overrides: vec!["sample_rate_hz=500.0".into()],
        resample,
        windows: steady_windows().into_iter().map(|x| x.0).collect(),
        ..ReplayOptions::default()
    };
    let e = replay_to_dir(
        &input,
        &config,
        &dir.path().join("c"),
        &slow(false),
        &mut |_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("line 3, column 't_s'") && e.contains("periods off"),
        "{e}"
    );
    assert!(e.contains("--resample"), "{e}");
    let o = replay(&input, &config, &dir.path().join("d"), &slow(true));
    assert_eq!(o.summary.frames, 2001);
    for (win, _, _) in steady_windows() {
        let e = errors_in(&o, &win.name);
        assert!(
            e.y_error_m.max_abs.unwrap() < Y_TOL_M,
            "{}: {:?}",
            win.name,
            e.y_error_m
        );
        assert!(
            e.f_error_n.max_abs.unwrap() < F_TOL_N,
            "{}: {:?}",
            win.name,
            e.f_error_n
        );
    }
}

#[test]
fn the_time_window_selects_rows_after_running_from_the_start() {
    let (input, config) = linear();
    let dir = tempfile::tempdir().unwrap();
    let all = replayed(
        &input,
        &config,
        &dir.path().join("a"),
        &ReplayOptions::default(),
    );
    let o = replay(
        &input,
        &config,
        &dir.path().join("b"),
        &ReplayOptions {
            from_s: Some(1.6),
            to_s: Some(2.5),
            ..ReplayOptions::default()
        },
    );
    let part = frames(&o.recording);
    assert_eq!(part.len(), 901, "1.600 .. 2.500 s, both ends included");
    assert_eq!(o.summary.replay.ticks_stepped, 2501);
    for f in &part {
        let g = all.iter().find(|a| a.tick == f.tick).unwrap();
        assert_eq!(g.y_hat_m.to_bits(), f.y_hat_m.to_bits());
    }
    let win = &o.summary.channels[0].error_windows[0].window;
    assert_eq!((win.t_start_s, win.t_end_s), (part[0].t_s, 2.5));
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn fails(text: &str, opts: &ReplayOptions) -> String {
    let dir = tempfile::tempdir().unwrap();
    let input = write(dir.path(), "in.csv", text);
    let out = dir.path().join("out");
    let (_, config) = linear();
    let e = replay_to_dir(&input, &config, &out, opts, &mut |_, _| {}).unwrap_err();
    // Nothing is left behind: no output directory, no staging directory.
    assert!(!out.exists(), "{e}");
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, vec!["in.csv".to_owned()], "{e}");
    e.to_string()
}

#[test]
fn input_errors_name_the_line_and_the_column_and_write_nothing() {
    let d = ReplayOptions::default();
    // Each input and what its error must say.
    let cases: &[(&str, &[&str])] = &[
        (
            "t_s,u_v\n0,0\n",
            &["line 1, column 'uo_v'", "missing column"],
        ),
        (
            "t_s,U,uo_v\n0,0,0\n",
            &["line 1, column 'U'", "needs a unit"],
        ),
        (
            "t_s,u_v,uo_v\n0,0,0\n0.001,0,0\n0.002,nan,0\n",
            &["line 4, column 'u_v'", "must be finite"],
        ),
        (
            "t_s,u_v,uo_v\n0,0,0\n0.001,0,\n",
            &["line 3, column 'uo_v'", "empty cell"],
        ),
        (
            "t_s,u_v,uo_v\n0,0,0\n0.001,0,0\n0.002,0,0\n0.0015,0,0\n",
            &["line 5, column 't_s'", "does not come after"],
        ),
        // 2 kHz data for a 1 kHz config.
        (
            "t_s,u_v,uo_v\n0,0,0\n0.0005,0,0\n",
            &["line 3, column 't_s'", "0.500 periods off"],
        ),
        // 500 Hz data for a 1 kHz config: on the grid, but every other sample.
        (
            "t_s,u_v,uo_v\n0,0,0\n0.002,0,0\n",
            &["line 3, column 't_s'", "sample period is 2000 us"],
        ),
        // A sample missing at 0.002 s.
        (
            "t_s,u_v,uo_v\n0,0,0\n0.001,0,0\n0.003,0,0\n",
            &["line 4", "1 samples missing"],
        ),
    ];
    for (text, says) in cases {
        let e = fails(text, &d);
        assert!(says.iter().all(|s| e.contains(s)), "{text:?}: {e}");
    }
    let e = fails("tick,u_v,uo_v\n0,0,0\n", &d);
    assert!(e.contains("--tick-period-s"), "{e}");
    let ch1 = ReplayOptions {
        channel: 1,
        ..ReplayOptions::default()
    };
    let e = fails("t_s,u_v,uo_v\n0,0,0\n", &ch1);
    assert!(
        e.contains("--channel") && e.contains("no 'channel' column"),
        "{e}"
    );
    let e = fails("t_s,channel,u_v,uo_v\n0,0,0,0\n", &ch1);
    assert!(
        e.contains("no rows for channel 1 (channels in the file: 0)"),
        "{e}"
    );
}

#[test]
fn gaps_bridge_and_ticks_with_a_period_are_accepted_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let (_, config) = linear();
    let input = write(
        dir.path(),
        "gap.csv",
        "t_s,u_v,uo_v\n0,0,0\n0.001,1,-0.2\n0.004,1,-0.2\n",
    );
    let o = replay(
        &input,
        &config,
        &dir.path().join("o"),
        &ReplayOptions {
            gaps: GapPolicy::Bridge,
            ..ReplayOptions::default()
        },
    );
    assert_eq!(o.summary.replay.bridged_ticks, 2);
    assert_eq!(o.summary.frames, 3);
    let input = write(
        dir.path(),
        "ticks.csv",
        "tick,u_v,uo_v\n10,0,0\n11,0,0\n12,0,0\n",
    );
    let o = replay(
        &input,
        &config,
        &dir.path().join("t"),
        &ReplayOptions {
            tick_period_s: Some(1e-3),
            ..ReplayOptions::default()
        },
    );
    let f = frames(&o.recording);
    assert_eq!(
        f.iter().map(|x| x.tick).collect::<Vec<_>>(),
        vec![10, 11, 12]
    );
    assert!((f[2].t_s - 0.012).abs() < 1e-15);
    let e = replay_to_dir(
        &input,
        &config,
        &dir.path().join("t2"),
        &ReplayOptions {
            tick_period_s: Some(0.5e-3),
            ..ReplayOptions::default()
        },
        &mut |_, _| {},
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            ReplayError::Option {
                option: "--tick-period-s",
                ..
            }
        ),
        "{e}"
    );
}

/// Issue 13, defect 8: `replay` carried U = 1e300 (a row the reader counts as non-physical)
/// into y_hat for the rest of the run. A replay now refuses a row whose U, U_o or external
/// sensor is non-physical or infinite, naming the line and the column, and writes nothing; a
/// NaN in U_o is refused the same way (the reader's "must be finite"). The clean recording
/// replays.
#[test]
fn replay_of_u_1e300_or_uo_nan_refuses_the_row_instead_of_carrying_it_into_y_hat() {
    let d = ReplayOptions::default();
    let config = root().join("config/paper-actuator.toml");
    let run = |text: &str| {
        let dir = tempfile::tempdir().unwrap();
        let input = write(dir.path(), "in.csv", text);
        let out = dir.path().join("out");
        let r = replay_to_dir(&input, &config, &out, &d, &mut |_, _| {});
        if r.is_err() {
            assert!(!out.exists(), "an output was left behind");
            let left = std::fs::read_dir(dir.path()).unwrap().count();
            assert_eq!(left, 1, "a staging directory was left behind");
        }
        r.map(|o| frames(&o.recording))
    };
    let clean = run(&ramp_recording(None)).unwrap();
    assert_eq!(clean.len(), 200);
    assert!(clean
        .iter()
        .all(|f| f.y_hat_m.is_finite() && f.f_hat_n.is_finite()));
    assert!(
        clean[199].y_hat_m > 1e-6,
        "y_hat {} m at 20 V",
        clean[199].y_hat_m
    );
    // The row of tick 100 is line 102 (the header is line 1).
    let e = run(&ramp_recording(Some((100, "u_v", "1e300"))))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 102, column 'u_v': 1e300 V is not physical (beyond 1e4 V)"),
        "{e}"
    );
    let e = run(&ramp_recording(Some((150, "uo_v", "nan"))))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 152, column 'uo_v'") && e.contains("must be finite"),
        "{e}"
    );
    let e = run(&ramp_recording(Some((120, "y_true_m", "inf"))))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 122, column 'y_true_m': inf m is not physical"),
        "{e}"
    );
    // A NaN sensor is "not measured": accepted (the clean recording has only NaN sensors).
    // A generic CSV: the column is named by its header.
    let e = fails(
        "t_s,U [kV],uo_v\n0,0,0\n0.001,0,0\n0.002,-20,0\n",
        &ReplayOptions::default(),
    );
    assert!(
        e.contains("line 4, column 'U [kV]': -2e4 V is not physical"),
        "{e}"
    );
}
