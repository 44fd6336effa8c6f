//! The CLI's readers (`selfsense summary`, `selfsense metrics`) on a damaged recording: every
//! anomaly is visible, on stderr and in the summary.

use std::process::Command;

use selfsense_record::testing::ramp_recording;

const HEADER: &str =
    "tick,t_s,channel,mode,y_ref_m,u_v,uo_v,y_hat_m,f_hat_n,y_hat_qs_m,y_true_m,f_true_n,dropped,events";

fn row(tick: u64, channel: u8, u: &str) -> String {
    format!(
        "{tick},{},{channel},observe,nan,{u},-0.2,1e-6,0.0,1e-6,1e-6,0.0,0,0\n",
        tick as f64 * 5e-5
    )
}

/// Issue 13, defect 8: `summary` accepted a 100-row gap with dropped = 0, a duplicated tick,
/// a stray channel 9 and U = 1e300, and the cut last line's warning was printed by nobody
/// (no log subscriber). Now the summary says ANOMALIES and stderr lists each one.
#[test]
fn summary_and_metrics_show_every_anomaly_of_a_damaged_recording() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("bad.csv");
    let mut text = format!("{HEADER}\n");
    for t in 0..500 {
        text.push_str(&row(t, 0, "10.0"));
    }
    for t in 600..700 {
        text.push_str(&row(t, 0, "10.0")); // 100 rows gone, dropped 0
    }
    text.push_str(&row(699, 0, "10.0")); // duplicated
    text.push_str(&row(700, 9, "10.0")); // stray channel
    text.push_str(&row(700, 0, "1e300")); // not physical
    text.push_str("701,0.03505,0,obs"); // cut
    std::fs::write(&csv, text).unwrap();
    // A sidecar listing channel 0, as the daemon writes it.
    std::fs::write(
        dir.path().join("bad.meta.json"),
        r#"{"format":"selfsense-csv-1","columns":[],"experiment":"damaged","software_version":"t",
"recorder_version":"t","start_time_utc":"2026-01-01T00:00:00Z","end_time_utc":null,
"sample_rate_hz":20000.0,"channels":[0],"config":"","complete":false,"frames":0,"ticks":0,
"dropped_frames":0,"ring_dropped_frames":0,"writer_dropped_frames":0,"error":null}"#,
    )
    .unwrap();
    for cmd in ["summary", "metrics"] {
        let out = Command::new(env!("CARGO_BIN_EXE_selfsense"))
            .arg(cmd)
            .arg(&csv)
            .env_remove("SELFSENSE_LOG")
            .env_remove("RUST_LOG")
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{cmd}: {stdout}\n{stderr}");
        assert!(
            stdout.contains(
                "ANOMALIES: 1 cut line(s) skipped, 100 frame(s) missing in 1 gap(s) not counted \
                 as dropped, 1 duplicated or out-of-order row(s), 1 row(s) of a channel the \
                 sidecar does not list, 1 row(s) with a non-physical value"
            ),
            "{cmd}: {stdout}"
        );
        for w in [
            "last line truncated",
            "100 frame(s) missing before tick 600",
            "tick 699 channel 0 repeats",
            "channel 9 is not one of the sidecar's channels [0]",
            "'u_v': 1e300 V is not physical",
        ] {
            assert!(stderr.contains(w), "{cmd}: no '{w}' on stderr:\n{stderr}");
        }
    }
}

/// Issue 13, defect 8 (the replay): `selfsense replay` carried U = 1e300 into y_hat for the
/// rest of the run. On the same files, `summary` counts the 1e300 row as non-physical and
/// refuses the NaN in U_o naming it; `replay` refuses both rows, naming the line and the
/// column, and writes nothing.
#[test]
fn replay_and_summary_report_u_1e300_and_uo_nan_by_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let config =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-actuator.toml");
    let run = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(env!("CARGO_BIN_EXE_selfsense"))
            .args(args)
            .env_remove("SELFSENSE_LOG")
            .env_remove("RUST_LOG")
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let huge = dir.path().join("huge.csv");
    std::fs::write(&huge, ramp_recording(Some((100, "u_v", "1e300")))).unwrap();
    let nan = dir.path().join("nan.csv");
    std::fs::write(&nan, ramp_recording(Some((150, "uo_v", "nan")))).unwrap();
    let (ok, stdout, stderr) = run(&["summary".as_ref(), huge.as_os_str()]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stdout.contains("ANOMALIES: 1 row(s) with a non-physical value"),
        "{stdout}"
    );
    assert!(
        stderr.contains("line 102: column 'u_v': 1e300 V is not physical"),
        "{stderr}"
    );
    let (ok, stdout, stderr) = run(&["summary".as_ref(), nan.as_os_str()]);
    assert!(!ok, "{stdout}");
    assert!(
        stderr.contains("line 152, column 'uo_v'") && stderr.contains("must be finite"),
        "{stderr}"
    );
    for (input, want) in [
        (
            &huge,
            "line 102, column 'u_v': 1e300 V is not physical (beyond 1e4 V)",
        ),
        (&nan, "line 152, column 'uo_v'"),
    ] {
        let out = dir.path().join("out");
        let (ok, stdout, stderr) = run(&[
            "replay".as_ref(),
            input.as_os_str(),
            "--config".as_ref(),
            config.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ]);
        assert!(!ok, "{stdout}");
        assert!(stderr.contains(want), "{stderr}");
        assert!(!out.exists(), "replay wrote {}", out.display());
    }
}
