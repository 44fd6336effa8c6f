//! Issue 14's rough edges of the CLI that need no daemon, each against the real `selfsense`
//! binary. The ones that talk to a daemon are in `crates/daemon/tests/cli_edges.rs`.

use std::path::Path;
use std::process::{Command, Output};

fn selfsense(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_selfsense"))
        .args(args)
        .env_remove("SELFSENSE_LOG")
        .env_remove("RUST_LOG")
        .env_remove("SELFSENSE_SOCKET")
        .output()
        .expect("running selfsense")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A recording of the format before force control (no `f_ref_n`): `ticks` rows of channel 0
/// observing at a constant `u_v`, at 20 kHz.
fn observe_csv(ticks: u64, u_v: f64) -> String {
    let mut text = String::from(
        "tick,t_s,channel,mode,y_ref_m,u_v,uo_v,y_hat_m,f_hat_n,y_hat_qs_m,y_true_m,f_true_n,dropped,events\n",
    );
    for t in 0..ticks {
        text.push_str(&format!(
            "{t},{},0,observe,nan,{u_v:?},-0.2,1e-6,0.0,1e-6,1e-6,0.0,0,0\n",
            t as f64 * 5e-5
        ));
    }
    text
}

fn repo(p: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(p)
        .display()
        .to_string()
}

/// `--channel -1` was "unexpected argument '-1'" (a flag to clap) unless after `--`; now it
/// is a value, refused as out of range, where every subcommand takes a channel.
#[test]
fn issue14_a_negative_channel_is_a_value_out_of_range() {
    for args in [
        &["mode", "control", "--channel", "-1"][..],
        &["ref", "5um", "--channel", "-1"],
        &["limits", "--channel", "-1"],
        &["calibration", "show", "--channel", "-1"],
        &["sim", "contact", "8um", "--channel", "-1"],
    ] {
        let o = selfsense(args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(64), "{args:?}: {e}");
        assert!(
            e.contains("invalid value '-1' for '--channel") && e.contains("not in 0..8"),
            "{args:?}: {e}"
        );
    }
}

/// `ref -5um` needed `ref -- -5um`: now it is the value; without a daemon the CLI gets as far
/// as connecting (not a usage error).
#[test]
fn issue14_a_negative_reference_needs_no_double_dash() {
    let sock = "/nonexistent-selfsense-test/selfsensed.sock";
    for args in [
        &["ref", "-5um", "--socket", sock][..],
        &["ref", "step", "-5um", "--socket", sock],
        &["ref", "ramp", "-5um", "--duration", "1s", "--socket", sock],
        &[
            "ref",
            "sine",
            "--amplitude",
            "1um",
            "--frequency",
            "2Hz",
            "--offset",
            "-5um",
            "--socket",
            sock,
        ],
    ] {
        let o = selfsense(args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(e.contains("cannot connect to"), "{args:?}: {e}");
    }
}

/// Each cause was printed twice ("No such file or directory (os error 2): No such file or
/// directory (os error 2)"): an error that shows its source, and the source again.
#[test]
fn issue14_an_error_cause_is_printed_once() {
    for args in [
        &["summary", "/nonexistent-selfsense-test"][..],
        &["plot", "/nonexistent-selfsense-test"],
        &[
            "simulate",
            "/nonexistent-selfsense-test.toml",
            "--out",
            "/tmp/x",
        ],
        &["synth", "--config", "/nonexistent-selfsense-test.toml"],
    ] {
        let o = selfsense(args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert_eq!(
            e.matches("No such file or directory").count(),
            1,
            "{args:?}: {e}"
        );
    }
}

/// `metrics DIR` failed where `summary DIR` and `plot DIR` take a run directory.
#[test]
fn issue14_metrics_takes_a_directory_as_summary_and_plot_do() {
    let dir = tempfile::tempdir().unwrap();
    let text = observe_csv(400, 10.0);
    std::fs::write(dir.path().join("recording.csv"), text).unwrap();
    let by_dir = selfsense(&["metrics", &dir.path().display().to_string()]);
    assert!(by_dir.status.success(), "{}", stderr(&by_dir));
    let by_file = selfsense(&[
        "metrics",
        &dir.path().join("recording.csv").display().to_string(),
    ]);
    assert!(by_file.status.success(), "{}", stderr(&by_file));
    assert_eq!(stdout(&by_dir), stdout(&by_file));
    assert!(!stdout(&by_dir).is_empty());
}

/// `replay --config config/selfsensed.toml` said "unknown field backend": now it says that is
/// the daemon's config and names the actuator model in it.
#[test]
fn issue14_a_daemon_config_where_a_model_is_expected_is_named_so() {
    let cfg = repo("config/selfsensed.toml");
    for args in [
        vec!["replay", "in.csv", "--config", &cfg, "--out", "/tmp/x"],
        vec!["synth", "--config", &cfg],
    ] {
        let o = selfsense(&args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(
            e.contains("this is a daemon config (selfsensed --config)")
                && e.contains("takes an actuator model")
                && e.contains("paper-actuator.toml"),
            "{e}"
        );
    }
}

/// probe's error named the daemon's feature (`comedi` of selfsensed): now the CLI's.
#[test]
fn issue14_probe_names_the_feature_of_the_cli() {
    let o = selfsense(&["probe", "/dev/comedi-selfsense-test"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    if e.contains("without Comedi support") {
        assert!(
            e.contains("feature `comedi` of selfsense-cli") && !e.contains("selfsensed"),
            "{e}"
        );
    }
}

/// `--rms 50` suggested `50V` where the help says mV.
#[test]
fn issue14_rms_without_unit_suggests_millivolts() {
    let o = selfsense(&["sim", "fault", "noise-burst", "--rms", "50"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("--rms '50' has no unit: write e.g. 50mV"), "{e}");
}

/// `sim contact --stiffness` takes the unit every other value needs; a wrong one is named.
#[test]
fn issue14_stiffness_takes_a_unit() {
    let o = selfsense(&["sim", "contact", "8um", "--stiffness", "2000N/s"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("unknown unit 'N/s'") && e.contains("2000N/m"),
        "{e}"
    );
    // With the unit it gets as far as the socket.
    let o = selfsense(&[
        "sim",
        "contact",
        "8um",
        "--stiffness",
        "2000N/m",
        "--socket",
        "/nonexistent-selfsense-test/s.sock",
    ]);
    assert!(stderr(&o).contains("cannot connect to"), "{}", stderr(&o));
}

/// A socket path longer than a Unix address holds got "is selfsensed running?".
#[test]
fn issue14_a_too_long_socket_path_is_named() {
    let long = format!("/tmp/{}/selfsensed.sock", "d".repeat(120));
    let o = selfsense(&["status", "--socket", &long]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("bytes long: a Unix socket's path holds at most 107 bytes")
            && !e.contains("is selfsensed running"),
        "{e}"
    );
}

/// `watch --rate 0` waited for ever (the daemon stops the stream at 0); rates outside 1 to
/// 50 are refused before anything is sent.
#[test]
fn issue14_watch_rates_are_checked() {
    for r in ["0", "51", "-3", "nan"] {
        let o = selfsense(&["watch", "--rate", r, "--socket", "/nonexistent/s.sock"]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{r}: {e}");
        assert!(e.contains("use 1 to 50 frames per second"), "{r}: {e}");
    }
}

/// `synth --gamma` below the optimum said only "infeasible": now it gives the optimum.
#[test]
fn issue14_synth_below_the_optimum_says_the_optimum() {
    let o = selfsense(&[
        "synth",
        "--config",
        &repo("config/paper-actuator.toml"),
        "--gamma",
        "0.1",
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("gamma = 0.1 is infeasible")
            && e.contains("the optimum for these weights is gamma = 0.290"),
        "{e}"
    );
}

/// `summary` of a daemon recording printed "wall time 0.00 s": the wall time is now from the
/// sidecar's start and end (a recording cut off before its end has none: "-").
#[test]
fn issue14_summary_of_a_recording_gives_its_wall_time() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("run.csv");
    let text = observe_csv(200, 1.0);
    std::fs::write(&csv, text).unwrap();
    let meta = |end: &str| {
        format!(
            r#"{{"format":"selfsense-csv-1","columns":[],"experiment":"selfsensed test","software_version":"t",
"recorder_version":"t","start_time_utc":"2026-12-31T23:59:58.250Z","end_time_utc":{end},
"sample_rate_hz":20000.0,"channels":[0],"config":"","complete":true,"frames":200,"ticks":200,
"dropped_frames":0,"ring_dropped_frames":0,"writer_dropped_frames":0,"error":null}}"#
        )
    };
    std::fs::write(
        dir.path().join("run.meta.json"),
        meta("\"2027-01-01T00:00:10.750Z\""),
    )
    .unwrap();
    let o = selfsense(&["summary", &csv.display().to_string()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("wall time 12.50 s"), "{}", stdout(&o));
    std::fs::write(dir.path().join("run.meta.json"), meta("null")).unwrap();
    let o = selfsense(&["summary", &csv.display().to_string()]);
    assert!(stdout(&o).contains("wall time - s"), "{}", stdout(&o));
}
