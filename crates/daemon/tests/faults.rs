//! Fault injection on a live daemon (docs/safety.md): the simulated plant's faults set over
//! the socket (`sim-fault`), an overrun storm (R15, `debug-delay`), a stalled logger (R17,
//! `debug-logger-stall`) and a full disk (R18: a real full tmpfs when run as root, and a file
//! size limit, which fails the same write, without root). The real `selfsensed` on the
//! simulated plant, driven by the real `selfsense` CLI; no timing is asserted: waits poll the
//! status, checks read the recording.

mod common;

use std::path::Path;

use common::{assert_ticks_accounted, read_recording, serial, Daemon, Opts};
use selfsense_telemetry::{events, Frame, Mode};
use serde_json::Value;

/// Stops the recording and the daemon (exit 0), then reads the recording back: every line
/// whole, no reader warning.
fn stop_and_read(d: &mut Daemon, rec: &Path) -> Vec<Frame> {
    d.ok(&["record", "stop"]);
    d.shutdown();
    let (frames, warnings) = read_recording(rec);
    assert!(warnings.is_empty(), "{warnings:?}");
    frames
}

/// The ramp-down step per tick: 2000 V/s at 20 kHz.
const RAMP_STEP_V: f64 = 0.1;

fn code(v: &Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("none")
}

fn message(v: &Value) -> String {
    v["error"]["message"].as_str().unwrap_or("").to_string()
}

fn state(st: &Value) -> &str {
    st["loop_state"]["state"].as_str().unwrap_or("?")
}

fn debug_daemon(extra: Opts) -> Daemon {
    Daemon::start(Opts {
        daemon: "debug_commands = true\n".into(),
        ..extra
    })
}

/// `sim fault` on a running loop: a 5-tick ADC read error is bridged on exactly 5 rows
/// (R1/R2 live), a persistent one faults the loop at the 11th (R3/R4 live), `sim fault clear`
/// then `clear-fault` bring the channel to `off`; bad tables get precise errors.
#[test]
fn sim_fault_injects_into_the_running_loop_and_clear_removes_it() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let rec = d.record_start("simfault.csv");
    d.ok(&["ref", "16V"]);
    d.run_ticks(2_000);
    let out = d.ok(&["sim", "fault", "adc-read-error", "--ticks", "5"]);
    assert!(out.contains("adc_read_error"), "{out}");
    d.run_ticks(2_000);
    assert_eq!(state(&d.status()), "active");
    // Persistent: the 11th error in a row faults every channel.
    d.ok(&["sim", "fault", "adc-read-error"]);
    let st = d.wait_status("the read-error fault", |s| state(s) == "fault");
    let reason = st["loop_state"]["reason"].as_str().unwrap_or("");
    // The engine's first cause, not a generic text.
    assert!(
        reason.starts_with("repeated ADC read errors: outputs ramped to 0 V"),
        "{st}"
    );
    // The status shows the table in force, as asked.
    let shown = &st["sim_faults"][0];
    assert_eq!(shown["source"], "socket", "{st}");
    assert_eq!(shown["origin"], "now", "{st}");
    assert!(shown["faults"]["adc_read_error"].is_object(), "{st}");
    let text = d.ok(&["status"]);
    assert!(
        text.contains("SIM FAULT channel 0: {\"adc_read_error\""),
        "{text}"
    );
    // Mode commands are refused while in fault.
    let e = d.fails(&["mode", "observe"]);
    assert!(e.contains("clear it first"), "{e}");
    d.ok(&["sim", "fault", "clear"]);
    let st = d.status();
    assert!(st["sim_faults"][0].is_null(), "{st}");
    assert!(!d.ok(&["status"]).contains("SIM FAULT"));
    d.run_ticks(500);
    d.ok(&["clear-fault"]);
    let st = d.wait_status("off after clear-fault", |s| state(s) == "inactive");
    assert_eq!(st["modes"][0], "off", "{st}");
    d.run_ticks(1_000);
    // Still off: the cleared table injects nothing more.
    assert_eq!(state(&d.status()), "inactive");

    // Bad input, each with its error; nothing reaches the loop.
    let bad = [
        (
            r#"{"v":1,"cmd":"sim-fault","faults":{"adc_reed_error":{"start_tick":0}}}"#,
            "bad-value",
            "adc_reed_error",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","faults":{"adc_read_error":{"start_tick":0,"ticks":0}}}"#,
            "bad-value",
            "faults.adc_read_error.ticks",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","faults":{"uo_stuck":{"start_tick":0,"repeat_every_ticks":9}}}"#,
            "bad-value",
            "persistent fault cannot repeat",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","faults":{},"clear":true}"#,
            "bad-value",
            "not both",
        ),
        (r#"{"v":1,"cmd":"sim-fault"}"#, "missing-field", "'faults'"),
        (
            r#"{"v":1,"cmd":"sim-fault","faults":[1]}"#,
            "bad-field",
            "must be an object",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","clear":true,"origin":"later"}"#,
            "bad-value",
            "origin",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","clear":true,"channel":3}"#,
            "bad-value",
            "channel 3 does not exist",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","clear":true,"when":1}"#,
            "unknown-field",
            "allowed fields are v, id, cmd, channel, faults, clear, origin",
        ),
        (
            r#"{"v":1,"cmd":"debug-delay","compute_delay_us":80}"#,
            "not-permitted",
            "daemon.debug_commands = true",
        ),
        (
            r#"{"v":1,"cmd":"debug-logger-stall","stall_ms":80}"#,
            "not-permitted",
            "daemon.debug_commands = true",
        ),
    ];
    for (line, want, text) in bad {
        let v = d.try_request(line).unwrap();
        assert_eq!(code(&v), want, "{line}: {v}");
        assert!(message(&v).contains(text), "{line}: {v}");
    }
    let e = d.fails(&["sim", "fault", "noise-burst", "--ticks", "5"]);
    assert!(e.contains("needs --rms"), "{e}");
    let e = d.fails(&["sim", "fault", "noise-burst", "--rms", "50", "--ticks", "5"]);
    assert!(e.contains("no unit"), "{e}");
    let e = d.fails(&["sim", "fault", "table", "adc_read_error = {"]);
    assert!(e.contains("not a TOML table"), "{e}");
    let e = d.fails(&["sim", "fault", "uo-stuck", "--every", "10"]);
    assert!(e.contains("--ticks"), "{e}");
    // The table form, as in the config: a negative rail for 20 ticks, from now.
    d.ok(&["mode", "observe"]);
    d.ok(&["ref", "16V"]);
    d.run_ticks(1_000);
    d.ok(&[
        "sim",
        "fault",
        "table",
        "uo_at_rail = { window = { start_tick = 0, ticks = 20 }, rail = \"negative\" }",
    ]);
    d.run_ticks(2_000);
    let frames = stop_and_read(&mut d, &rec);
    assert_ticks_accounted(&frames, 1);
    let read_errors: Vec<&Frame> = frames
        .iter()
        .filter(|f| f.events & events::IO_READ_ERROR != 0)
        .collect();
    // The 5-tick window: 5 consecutive rows, bridged, in observe.
    let first = read_errors.first().expect("no read error was injected");
    let burst: Vec<&&Frame> = read_errors
        .iter()
        .take_while(|f| f.tick < first.tick + 100)
        .collect();
    assert_eq!(
        burst.len(),
        5,
        "{:?}",
        burst.iter().map(|f| f.tick).collect::<Vec<_>>()
    );
    for (k, f) in burst.iter().enumerate() {
        assert_eq!(f.tick, first.tick + k as u64);
        assert_eq!(f.mode, Mode::Observe);
        assert!(f.events & events::BRIDGING != 0);
    }
    // The persistent one: 10 errors are bridged, the 11th row is in fault.
    let start = read_errors[5].tick;
    let run: Vec<&Frame> = frames
        .iter()
        .filter(|f| f.tick >= start && f.tick < start + 11)
        .collect();
    assert!(run.iter().all(|f| f.events & events::IO_READ_ERROR != 0));
    assert!(run[..10].iter().all(|f| f.mode == Mode::Observe));
    assert_eq!(run[10].mode, Mode::Fault, "tick {}", run[10].tick);
    // The railed window: 20 rows from the first railed one, each railed or bridged (the
    // automatic reset closes the relay, RESET_RELAY, within them), none after; the loop went
    // on in observe.
    let i0 = frames
        .iter()
        .position(|f| f.events & events::UO_AT_RAIL != 0)
        .expect("no railed row");
    let window = &frames[i0..i0 + 20];
    assert!(window.iter().all(
        |f| f.events & (events::UO_AT_RAIL | events::BRIDGING) != 0 && f.mode == Mode::Observe
    ));
    assert!(frames[i0..i0 + 60]
        .iter()
        .any(|f| f.events & events::RESET_RELAY != 0));
    assert!(frames[i0 + 20..]
        .iter()
        .all(|f| f.events & events::UO_AT_RAIL == 0 && f.mode == Mode::Observe));
}

/// The overrun limit of the overrun-storm test.
const LIMIT: u64 = 100;

/// R15, G6: a compute delay beyond the 50 us period makes every tick overrun; after
/// `overrun_limit` (100 here) in a row the loop faults and the outputs ramp to 0 V; without the
/// delay, `clear-fault` brings the channel to `off`.
#[test]
fn overrun_storm_faults_and_ramps_to_zero() {
    let _machine = serial();
    // 100, not the default 20: a loaded test machine can produce 20 overruns in a row on its
    // own (issue 13, defect 9), which would fault the loop before the injected storm.
    let mut d = debug_daemon(Opts {
        overrun_limit: LIMIT,
        ..Opts::default()
    });
    let rec = d.record_start("storm.csv");
    d.ok(&["ref", "20V"]);
    d.run_ticks(3_000);
    // Control, bumpless from 20 V: the controller holds the present estimate.
    d.ok(&["mode", "control"]);
    d.ok(&["contact-mode", "free"]);
    d.run_ticks(2_000);
    let before = d.status();
    assert_eq!(before["modes"][0], "control", "{before}");
    let u0 = before["channels"][0]["u_v"].as_f64().unwrap();
    assert!(u0 > 15.0, "U {u0} V before the storm");
    let overruns_before = before["timing"]["overruns"].as_u64().unwrap();
    let out = d.ok(&["debug", "delay", "80us"]);
    assert!(out.contains("80 us"), "{out}");
    let st = d.wait_status("the overrun fault", |s| state(s) == "fault");
    let reason = st["loop_state"]["reason"].as_str().unwrap_or("");
    assert!(
        reason.contains(&format!(
            "{LIMIT} consecutive overruns (limit {LIMIT}): outputs ramped to 0 V"
        )),
        "{st}"
    );
    assert_eq!(st["compute_delay_us"], 80, "{st}");
    // Issue 13, defect 8: the overrun-storm fault wrote nothing to the log.
    d.wait_status("the fault in the log", |_| {
        d.log().contains(&format!(
            "ERROR selfsensed: FAULT: {LIMIT} consecutive overruns (limit {LIMIT})"
        ))
    });
    let text = d.ok(&["status"]);
    assert!(
        text.contains(&format!("FAULT: {LIMIT} consecutive overruns"))
            && text.contains("DEBUG: compute delay"),
        "{text}"
    );
    // The ramp to 0 V goes on while every tick still overruns.
    let st = d.wait_status("0 V", |s| {
        s["channels"][0]["u_v"]
            .as_f64()
            .is_some_and(|u| u.abs() < 1e-9)
    });
    let t = &st["timing"];
    assert!(
        t["overruns"].as_u64().unwrap() >= overruns_before + LIMIT,
        "{t}"
    );
    assert!(
        t["max_consecutive_overruns"].as_u64().unwrap() >= LIMIT,
        "{t}"
    );
    assert!(t["skipped_periods"].as_u64().unwrap() > 0, "{t}");
    // The delay ends; clear-fault leaves the channel off at 0 V.
    d.ok(&["debug", "delay", "0"]);
    d.run_ticks(1_000);
    d.ok(&["clear-fault"]);
    let st = d.wait_status("off after clear-fault", |s| state(s) == "inactive");
    assert_eq!(st["modes"][0], "off", "{st}");
    assert_eq!(st["compute_delay_us"], 0, "{st}");
    d.run_ticks(1_000);
    let frames = stop_and_read(&mut d, &rec);
    assert_ticks_accounted(&frames, 1);
    let i_fault = frames
        .iter()
        .position(|f| f.mode == Mode::Fault)
        .expect("no fault row");
    // The fault row ends a run of exactly LIMIT rows flagged OVERRUN (itself included), the
    // earlier ones still in control.
    let run = frames[..=i_fault]
        .iter()
        .rev()
        .take_while(|f| f.events & events::OVERRUN != 0)
        .count();
    assert_eq!(run as u64, LIMIT, "overrun rows ending at the fault row");
    assert!(frames[i_fault + 1 - LIMIT as usize..i_fault]
        .iter()
        .all(|f| f.mode == Mode::Control));
    // In fault: U falls by one ramp step per row at most, monotonically, to 0 V. (A row's
    // `u_v` is the voltage in effect at its sample, written the tick before: the first fault
    // row still shows control's last output, the ramp starts on the row after it.)
    let faulted: Vec<&Frame> = frames[i_fault..]
        .iter()
        .take_while(|f| f.mode == Mode::Fault)
        .collect();
    assert!(faulted.len() > 150, "{} fault rows", faulted.len());
    let ramp = &faulted[1..];
    for w in ramp.windows(2) {
        let du = w[1].u_v.abs() - w[0].u_v.abs();
        assert!(
            du <= 1e-9 && -du <= RAMP_STEP_V + 1e-9,
            "tick {}: U {} -> {} V",
            w[1].tick,
            w[0].u_v,
            w[1].u_v
        );
    }
    let at_zero = ramp.iter().position(|f| f.u_v.abs() < 1e-9).expect("0 V");
    let expect = (ramp[0].u_v.abs() / RAMP_STEP_V).ceil() as usize;
    assert!(
        at_zero.abs_diff(expect) <= 1,
        "0 V after {at_zero} rows, expected {expect}"
    );
    assert!(ramp[at_zero..].iter().all(|f| f.u_v.abs() < 1e-9));
    eprintln!(
        "measured: fault at tick {} after {run} overrun rows; {} V to 0 V in {at_zero} rows",
        frames[i_fault].tick, ramp[0].u_v
    );
    // After clear-fault: off at 0 V.
    let last = frames.last().unwrap();
    assert_eq!(last.mode, Mode::Off);
    assert!(last.u_v.abs() < 1e-9, "last U {} V", last.u_v);
}

/// Issue 13, defect 3: SIGSTOP for 2 s counted as one overrun with 40,000 skipped periods
/// and no event. Now the gap is a stall: event `STALL` on the row that ends it, its duration
/// in `status`, the log and the recording's `.timing.json`, and past `daemon.stall_limit_ms`
/// (500 ms here) a fault that ramps the 25 V to 0 V, logged at error level.
#[test]
fn sigstop_for_2_s_is_a_stall_event_logged_recorded_and_a_fault_past_the_bound() {
    use nix::sys::signal::Signal;
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        stall_limit_ms: 500.0,
        ..Opts::default()
    });
    let rec = d.record_start("stall.csv");
    d.ok(&["ref", "25V"]);
    d.run_ticks(4_000);
    d.signal(Signal::SIGSTOP);
    std::thread::sleep(std::time::Duration::from_secs(2));
    d.signal(Signal::SIGCONT);
    let st = d.wait_status("the stall fault", |s| state(s) == "fault");
    let reason = st["loop_state"]["reason"].as_str().unwrap_or("");
    assert!(
        reason.contains("the loop stalled for 2.") && reason.contains("stall_limit_ms = 500"),
        "{st}"
    );
    let t = &st["timing"];
    assert!(t["stalls"].as_u64().unwrap() >= 1, "{t}");
    assert!(
        t["longest_stall_ns"].as_u64().unwrap() >= 1_900_000_000,
        "{t}"
    );
    let text = d.ok(&["status"]);
    assert!(text.contains("STALLS: "), "{text}");
    d.wait_status("0 V", |s| {
        s["channels"][0]["u_v"]
            .as_f64()
            .is_some_and(|u| u.abs() < 1e-9)
    });
    // The main thread logs what it sees at its next poll (0.1 s).
    d.wait_status("the stall and the fault in the log", |_| {
        let log = d.log();
        log.contains("WARN selfsensed: the loop stalled: no tick for 2.")
            && log.contains("ERROR selfsensed: FAULT: the loop stalled for 2.")
    });
    let frames = stop_and_read(&mut d, &rec);
    assert_ticks_accounted(&frames, 1);
    // The row after the gap faults and carries STALL (a loaded machine may have shown short
    // stalls before: those have no fault).
    let i = frames
        .iter()
        .position(|f| f.mode == Mode::Fault)
        .expect("no fault row");
    assert!(
        frames[i].events & events::STALL != 0,
        "the fault row has no STALL"
    );
    assert!((frames[i - 1].u_v - 25.0).abs() < 0.5, "U before the stall");
    let zero = frames[i..]
        .iter()
        .position(|f| f.u_v.abs() < 1e-9)
        .expect("0 V after the stall");
    assert!(zero <= 260, "25 V took {zero} rows to 0 V");
    let timing: selfsense_proto::status::LoopTiming = serde_json::from_str(
        &std::fs::read_to_string(d.dir.path().join("stall.timing.json")).unwrap(),
    )
    .unwrap();
    assert!(timing.stalls >= 1 && timing.longest_stall_ns >= 1_900_000_000);
}

/// R17, G7: the logger sleeps 200 ms after every batch with a 1024-frame ring (51 ms of
/// ticks): the loop runs on without waiting, the ring overflows, and every lost frame is
/// counted where it was lost (the `dropped` column), in the sidecar and in `status`.
#[test]
fn stalled_logger_drops_frames_and_counts_every_one() {
    let _machine = serial();
    // No overrun limit: this test is not about overruns, and a loaded machine must not
    // fault it (issue 13, defect 9: it failed in 2 of 4 full runs with 20 overruns in a row).
    let mut d = debug_daemon(Opts {
        overrun_limit: 0,
        ring_frames: 1024,
        ..Opts::default()
    });
    let rec = d.dir.path().join("stall.csv");
    d.ok(&["ref", "10V"]);
    d.run_ticks(2_000);
    d.ok(&["record", "start", &d.rec_name(&rec)]);
    d.run_ticks(2_000);
    let dropped0 = d.status()["telemetry_dropped"].as_u64().unwrap();
    let out = d.ok(&["debug", "logger-stall", "200ms"]);
    assert!(out.contains("200 ms"), "{out}");
    let t0 = d.ticks();
    // One second of loop time: about five batches of at most 1024 frames get through.
    d.run_ticks(20_000);
    let st = d.status();
    assert_eq!(st["logger_stall_ms"], 200, "{st}");
    assert_eq!(state(&st), "active", "{st}");
    d.ok(&["debug", "logger-stall", "0"]);
    let st = d.wait_status("the logger to catch up", |s| {
        s["logger_stall_ms"] == 0 && s["telemetry_dropped"].as_u64().unwrap() > dropped0
    });
    // A loaded machine slows the loop (skipped periods), so the logger's 200 ms naps cover
    // fewer ticks: the counts are bounded loosely, the accounting exactly (below).
    let dropped = st["telemetry_dropped"].as_u64().unwrap() - dropped0;
    assert!(dropped > 2_000, "only {dropped} frames dropped");
    d.run_ticks(2_000);
    let st = d.status();
    assert_eq!(state(&st), "active", "{st}");
    assert!(st["ticks"].as_u64().unwrap() >= t0 + 22_000);
    let frames = stop_and_read(&mut d, &rec);
    // Rows + dropped = ticks elapsed, and each gap is its row's dropped count.
    assert_ticks_accounted(&frames, 1);
    let in_file: u64 = frames.iter().map(|f| u64::from(f.dropped)).sum();
    assert!(
        in_file >= dropped,
        "{in_file} dropped in the file, {dropped} in status"
    );
    let gaps = frames.iter().filter(|f| f.dropped > 0).count();
    assert!(gaps >= 3, "{gaps} gaps");
    let ticks = frames.last().unwrap().tick - frames[0].tick + 1;
    // During the stall (the 20 000 ticks from t0) thousands of frames did not get through;
    // the ticks before and after it are all recorded, however long a loaded machine takes.
    let stalled = frames
        .iter()
        .filter(|f| f.tick >= t0 && f.tick < t0 + 20_000)
        .count();
    assert!(
        stalled < 18_000,
        "{stalled} rows for the 20000 ticks of the stall"
    );
    // The loop never waited for the logger: no fault, the voltage held throughout.
    assert!(frames
        .iter()
        .all(|f| f.mode == Mode::Observe && (f.u_v - 10.0).abs() < 1e-9));
    let meta = selfsense_record::RecordingMeta::read(&d.dir.path().join("stall.meta.json"))
        .expect("sidecar");
    assert!(meta.complete, "{meta:?}");
    assert_eq!(meta.frames, frames.len() as u64);
    assert_eq!(meta.ring_dropped_frames, in_file, "{meta:?}");
    assert_eq!(meta.dropped_frames, in_file);
    assert_eq!(meta.writer_dropped_frames, 0);
    eprintln!(
        "measured: {} rows and {in_file} dropped frames over {ticks} ticks, {gaps} gaps; \
         status counted {dropped} during the stall",
        frames.len()
    );
}

/// What a full disk must leave: an error in `status` naming the cause, the loop running on,
/// a CSV whose rows are whole and consecutive up to the failed write, and a new recording that
/// works once there is room. `fill` starts the recording in `dir` and returns the cause's
/// text; `free` makes room again.
fn full_disk_case(d: &Daemon, dir: &Path, cause: &str, free: impl FnOnce()) {
    let rec = dir.join("full.csv");
    d.ok(&["ref", "12V"]);
    d.run_ticks(1_000);
    d.ok(&["record", "start", &d.rec_name(&rec)]);
    let st = d.wait_status("the recording error", |s| s["recording_error"].is_string());
    let e = st["recording_error"].as_str().unwrap().to_string();
    assert!(
        e.contains("recording stopped") && e.contains(cause) && e.contains("full.csv"),
        "{e}"
    );
    let text = d.ok(&["status"]);
    assert!(
        text.contains("recording ERROR: recording stopped"),
        "{text}"
    );
    // The loop goes on.
    let t = d.ticks();
    d.run_ticks(4_000);
    let st = d.status();
    assert_eq!(state(&st), "active", "{st}");
    assert!(d.ticks() >= t + 4_000);
    // Stopping closes the files; the incomplete recording is reported.
    let stop_err = d.fails(&["record", "stop"]);
    assert!(
        stop_err.contains("incomplete") || stop_err.contains(cause),
        "{stop_err}"
    );
    // Every row in the file is whole (a cut last line at most, which the reader skips with a
    // warning), and the rows are consecutive ticks from the start.
    let bytes = std::fs::read(&rec).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    let lines: Vec<&str> = text.split_terminator('\n').collect();
    let header = lines[0].split(',').count();
    let whole = if bytes.ends_with(b"\n") {
        lines.len()
    } else {
        lines.len() - 1
    };
    for (i, l) in lines[..whole].iter().enumerate() {
        assert_eq!(l.split(',').count(), header, "line {} is cut: {l}", i + 1);
    }
    // At most the cut line, and the reader's summary saying so: no other anomaly.
    let (frames, warnings) = read_recording(&rec);
    assert!(
        warnings.len() <= 2
            && warnings
                .iter()
                .all(|w| w.contains(selfsense_record::TRUNCATED_WARNING)
                    || w.ends_with("ANOMALIES: 1 cut line(s) skipped")),
        "{warnings:?}"
    );
    assert_eq!(frames.len(), whole - 1);
    assert!(frames.len() > 500, "{} rows", frames.len());
    assert_ticks_accounted(&frames, 1);
    assert_eq!(frames.iter().map(|f| u64::from(f.dropped)).sum::<u64>(), 0);
    assert!(frames.iter().all(|f| (f.u_v - 12.0).abs() < 1e-9));
    // The sidecar: the final one records the error and the rows if there was room for it,
    // else the start one stays; either way it does not claim a complete recording.
    let meta = selfsense_record::RecordingMeta::read(&dir.join("full.meta.json")).unwrap();
    assert!(!meta.complete, "{meta:?}");
    // Issue 13, defect 7: a full disk left a 0-byte timing.json and a .meta.json.tmp.
    // Nothing is left half-written: no temporary file, no empty file of the set.
    for entry in std::fs::read_dir(dir).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.starts_with("full.") {
            continue;
        }
        assert!(!name.ends_with(".tmp"), "{name} left behind");
        assert!(entry.metadata().unwrap().len() > 0, "{name} is empty");
    }
    if meta.error.is_some() {
        assert_eq!(meta.frames, frames.len() as u64, "{meta:?}");
        assert!(meta.writer_dropped_frames > 0, "{meta:?}");
    }
    eprintln!(
        "measured: {} whole rows ({} bytes) before the failed write: {e}; record stop: {}",
        frames.len(),
        bytes.len(),
        stop_err.trim()
    );
    // Room again: a new recording starts (the error is cleared) and closes complete.
    free();
    let rec2 = dir.join("again.csv");
    d.ok(&["record", "start", &d.rec_name(&rec2)]);
    let st = d.status();
    assert!(st["recording_error"].is_null(), "{st}");
    d.run_ticks(2_000);
    d.ok(&["record", "stop"]);
    let meta = selfsense_record::RecordingMeta::read(&dir.join("again.meta.json")).unwrap();
    assert!(meta.complete, "{meta:?}");
    let (frames, _) = read_recording(&rec2);
    assert!(frames.len() >= 2_000);
    assert_ticks_accounted(&frames, 1);
}

fn is_root() -> bool {
    nix::unistd::geteuid().is_root()
}

/// R18, G8 on a real full file system: a 4 MiB tmpfs, 3.5 MiB of it taken by a filler file,
/// fills during the recording (ENOSPC). Needs root to mount (CI runs as root); skipped
/// otherwise, with the reason printed. The file-size-limit test covers the path without root.
#[test]
fn full_disk_stops_the_recording_with_an_error_and_the_loop_goes_on() {
    if !is_root() {
        eprintln!("skipped: mounting a tmpfs needs root (the file-size-limit test covers it)");
        return;
    }
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let mnt = d.dir.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let ok = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=4m,mode=0755", "tmpfs"])
        .arg(&mnt)
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        eprintln!("skipped: mount -t tmpfs failed (no CAP_SYS_ADMIN in this container?)");
        return;
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = std::process::Command::new("umount")
                .arg("-l")
                .arg(self.0)
                .status();
        }
    }
    let _unmount = Unmount(&mnt);
    let filler = mnt.join("filler");
    std::fs::write(&filler, vec![0u8; 3584 * 1024]).unwrap();
    full_disk_case(&d, &mnt, "No space left on device", || {
        std::fs::remove_file(&filler).unwrap();
        std::fs::remove_file(mnt.join("full.csv")).unwrap();
    });
    d.shutdown();
}

/// R18 without root: the daemon runs under a 4 MiB file size limit (RLIMIT_FSIZE, SIGXFSZ
/// ignored), so a recording's write fails past it (EFBIG) as on a full disk; a new file starts
/// from 0 bytes again.
#[test]
fn file_size_limit_stops_the_recording_like_a_full_disk() {
    let _machine = serial();
    // `ulimit -f` counts 512-byte blocks in dash, 1024-byte ones in bash: 4 or 8 MiB.
    let mut d = Daemon::start(Opts {
        shell_prefix: Some("trap '' XFSZ; ulimit -f 8192;".into()),
        ..Opts::default()
    });
    full_disk_case(&d, d.dir.path(), "File too large", || {});
    d.shutdown();
}
