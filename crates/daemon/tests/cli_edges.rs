//! Issue 14's rough edges of the CLI that need a daemon: the real `selfsense` against the
//! real `selfsensed` on the simulated plant. (The others: `crates/cli/tests/edges.rs`.)

mod common;

use common::{serial, Daemon, Opts};

/// `ref -5um` needed `--`: now the daemon gets -5 um.
#[test]
fn issue14_a_negative_reference_reaches_the_daemon() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    d.ok(&["mode", "control"]);
    let out = d.ok(&["ref", "-5um"]);
    assert!(out.contains("reference set"), "{out}");
    d.wait_status("y_ref -5 um", |s| {
        s["channels"][0]["y_ref_m"]
            .as_f64()
            .is_some_and(|y| (y + 5e-6).abs() < 1e-12)
    });
    d.ok(&["ref", "step", "-2um"]);
    d.wait_status("y_ref -2 um", |s| {
        s["channels"][0]["y_ref_m"]
            .as_f64()
            .is_some_and(|y| (y + 2e-6).abs() < 1e-12)
    });
    d.shutdown();
}

/// `limits` printed -59.99999999999999 um (the model's -60 um through SI and back).
#[test]
fn issue14_limits_are_printed_rounded() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let out = d.ok(&["limits"]);
    assert!(out.contains("reference range    -60 to 60 um\n"), "{out}");
    assert!(!out.contains("9999") && !out.contains("0001"), "{out}");
    d.shutdown();
}

/// `clear-fault` with no fault said "fault cleared (channels off)" and nothing changed: now
/// it says there was none; with a fault it clears it as before.
#[test]
fn issue14_clear_fault_without_a_fault_says_so() {
    let _machine = serial();
    // No overrun limit: on a loaded machine an overrun storm must not fault the daemon
    // before the first command (CI saw it); the fault below is a persistent ADC error.
    let mut d = Daemon::start(Opts::default());
    let out = d.ok(&["clear-fault"]);
    assert!(
        out.contains("there was no fault to clear; nothing changed"),
        "{out}"
    );
    assert_eq!(d.status()["channels"][0]["mode"], "observe");
    d.ok(&["sim", "fault", "adc-read-error"]);
    d.wait_status("the read-error fault", |s| {
        s["loop_state"]["state"] == "fault"
    });
    d.ok(&["sim", "fault", "clear"]);
    let out = d.ok(&["clear-fault"]);
    assert!(out.contains("fault cleared (channels off)"), "{out}");
    d.wait_status("off", |s| s["channels"][0]["mode"] == "off");
    d.shutdown();
}

/// `sim contact 8um --stiffness 2000N/m` refused the unit; it takes it (and N/mm).
#[test]
fn issue14_sim_contact_stiffness_with_its_unit() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let out = d.ok(&["sim", "contact", "8um", "--stiffness", "2000N/m"]);
    assert!(out.contains("object at 8um, 2000 N/m"), "{out}");
    let out = d.ok(&["sim", "contact", "8um", "--stiffness", "1.5N/mm"]);
    assert!(out.contains("object at 8um, 1500 N/m"), "{out}");
    d.shutdown();
}

/// `watch` wrote escape codes when piped: with stdout not a terminal it prints plain lines.
#[test]
fn issue14_watch_piped_prints_plain_lines() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let out = d.ok(&["watch", "--count", "3", "--rate", "50"]);
    assert!(!out.contains('\x1b'), "{out:?}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 3, "{out}");
    assert!(
        lines
            .iter()
            .all(|l| l.starts_with("t=") && l.contains("ch0 y_hat=")),
        "{out}"
    );
    d.shutdown();
}

/// `summary` of a daemon recording printed "wall time 0.00 s": now the time from its start
/// to its end.
#[test]
fn issue14_summary_of_a_daemon_recording_has_a_wall_time() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let rec = d.record_start("wall.csv");
    d.run_ticks(4_000);
    d.ok(&["record", "stop"]);
    let out = d.ok(&["summary", &rec.display().to_string()]);
    let wall: f64 = out
        .split("wall time ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no wall time: {out}"));
    // 4000 ticks at 20 kHz are 0.2 s of loop time: the wall time is at least that.
    assert!(wall >= 0.19, "{out}");
    d.shutdown();
}

/// `watch` on a terminal: tmux gives the real binary a real 40 x 16 terminal. The view (on
/// the alternate screen) fits it, showing each value with its unit; `q` quits, exit 0, and
/// the terminal's own screen is back. Skipped where tmux is not installed.
#[test]
fn issue14_watch_on_a_40_column_terminal_fits_and_quits_on_q() {
    use std::process::Command;
    use std::time::{Duration, Instant};
    if Command::new("tmux").arg("-V").output().is_err() {
        eprintln!("skipped: no tmux here");
        return;
    }
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    // A tmux server of this test's own.
    let server = format!("selfsense-test-{}", std::process::id());
    let tmux = |args: &[&str]| {
        Command::new("tmux")
            .arg("-L")
            .arg(&server)
            .args(args)
            .output()
            .expect("running tmux")
    };
    let done = d.dir.path().join("watch.exit");
    let cmd = format!(
        "SELFSENSE_SOCKET='{}' '{}' watch --rate 20; echo $? > '{}'; sleep 600",
        d.socket.display(),
        common::selfsense().display(),
        done.display()
    );
    let o = tmux(&["new-session", "-d", "-x", "40", "-y", "16", &cmd]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let screen = || String::from_utf8_lossy(&tmux(&["capture-pane", "-p"]).stdout).into_owned();
    let wait = |what: &str, pred: &dyn Fn() -> bool| {
        let t0 = Instant::now();
        while !pred() {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "{what} within 60 s:\n{}",
                screen()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    wait("the view", &|| {
        let s = screen();
        s.contains("channel 0  free") && s.contains(" V ") && s.contains("quit")
    });
    let s = screen();
    for (line, unit) in [("y_hat", " um "), ("F_hat", " mN "), ("U  ", " V ")] {
        assert!(
            s.lines()
                .any(|l| l.trim_start().starts_with(line) && l.contains(unit)),
            "{line}:\n{s}"
        );
    }
    assert!(s.lines().all(|l| l.chars().count() <= 40), "{s}");
    tmux(&["send-keys", "q"]);
    // The shell creates the file, then writes the code: wait for the line, not the file
    // (CI once read it empty in between).
    wait("the exit", &|| {
        std::fs::read_to_string(&done).is_ok_and(|s| s.ends_with('\n'))
    });
    let code = std::fs::read_to_string(&done).unwrap();
    let after = screen();
    tmux(&["kill-server"]);
    assert_eq!(code.trim(), "0");
    assert!(
        !after.contains("channel 0"),
        "the alternate screen was not left:\n{after}"
    );
    d.shutdown();
}
