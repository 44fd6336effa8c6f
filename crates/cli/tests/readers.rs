//! The CLI's readers (`selfsense summary`, `selfsense metrics`) on a damaged recording: every
//! anomaly is visible, on stderr and in the summary.

use std::process::Command;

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
