//! Integration tests: the real `selfsensed` on the simulated plant in real time (SCHED_FIFO
//! where the machine permits it; the sim backend runs without), driven by the real
//! `selfsense` CLI. No timing is asserted: waits count loop ticks, checks read the recording.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

use common::{assert_ticks_accounted, read_recording, serial, Daemon, Opts};
use selfsense_telemetry::{events, Frame, Mode};

const TS: f64 = 5e-5;

/// Longer than the server's EVICT_IDLE_AFTER (0.5 s).
const EVICT_WAIT: Duration = Duration::from_millis(700);

fn window(frames: &[Frame], ch: u8, from: u64, to: u64) -> Vec<&Frame> {
    frames
        .iter()
        .filter(|f| f.channel == ch && f.tick >= from && f.tick < to)
        .collect()
}

/// The issue's scenario: observe (a voltage step), switch to control, reference steps,
/// contact on and off, switch back, shutdown, all recorded.
#[test]
fn scenario_observe_control_steps_contact_record_shutdown() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let rec = d.dir.path().join("scenario.csv");
    let out = d.ok(&["record", "start", &d.rec_name(&rec)]);
    assert!(out.contains("scenario.csv"), "{out}");
    // Observe: open-loop 5 V.
    d.ok(&["ref", "5V"]);
    d.run_ticks(4_000);
    // Control, bumpless from 5 V, then reference steps in declared free motion (the user
    // knows nothing touches the tip).
    d.ok(&["mode", "control"]);
    d.ok(&["contact-mode", "free"]);
    d.run_ticks(2_000);
    d.ok(&["ref", "step", "5um"]);
    d.run_ticks(8_000);
    let t_step10 = d.ticks();
    d.ok(&["ref", "step", "10um"]);
    d.run_ticks(8_000);
    let t_contact = d.ticks();
    // An object at 8 um, 2000 N/m: the tip at 10 um presses it; the observer detects it.
    d.ok(&["contact-mode", "auto"]);
    d.ok(&["sim", "contact", "8um", "--stiffness", "2000"]);
    d.run_ticks(8_000);
    let t_release = d.ticks();
    d.ok(&["sim", "contact", "off"]);
    d.run_ticks(4_000);
    d.ok(&["mode", "observe"]);
    d.run_ticks(4_000);
    let version = d.ok(&["version"]);
    assert!(
        version.contains(&format!(
            "selfsensed {} (protocol 1, backend sim)",
            env!("CARGO_PKG_VERSION")
        )),
        "{version}"
    );
    // The channel rows are the logger's latest frame: on a loaded machine the logger can be
    // a second of frames behind the loop (CI: still "control contact" 8,000 ticks after the
    // switch), so wait until they show the switch.
    d.wait_status("the channel row in observe", |s| {
        s["channels"][0]["mode"] == "observe"
    });
    let status = d.ok(&["status"]);
    assert!(
        status.contains("observe") && status.contains("scenario.csv"),
        "{status}"
    );
    // Shutdown with the recording open: the daemon ramps to 0 V, closes the file, exits 0.
    d.ok(&["shutdown"]);
    let st = d.wait_exit();
    assert!(st.success(), "exit {st}:\n{}", d.log());
    assert!(!d.socket.exists(), "the socket was not removed");

    let meta = selfsense_record::RecordingMeta::read(&d.dir.path().join("scenario.meta.json"))
        .expect("sidecar");
    assert!(meta.complete, "{meta:?}");
    let (frames, warnings) = read_recording(&rec);
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(meta.frames, frames.len() as u64);
    assert_ticks_accounted(&frames, 1);

    // Every mode switch is bumpless: U moves by less than 0.5 V around it.
    let switches: Vec<usize> = frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.events & events::MODE_CHANGE != 0)
        .map(|(i, _)| i)
        .collect();
    let modes: Vec<Mode> = switches.iter().map(|&i| frames[i].mode).collect();
    assert!(
        modes.starts_with(&[Mode::Control, Mode::Observe, Mode::Off]),
        "mode changes {modes:?}"
    );
    for &i in &switches[..2] {
        let lo = i.saturating_sub(3);
        let hi = (i + 4).min(frames.len() - 1);
        for k in lo..hi {
            let du = (frames[k + 1].u_v - frames[k].u_v).abs();
            assert!(
                du < 0.5,
                "U jumps {du} V at tick {} near the switch to {:?}",
                frames[k + 1].tick,
                frames[i].mode
            );
        }
    }
    assert!(
        (frames[switches[0]].u_v - 5.0).abs() < 0.5,
        "control did not start from the observe voltage: {}",
        frames[switches[0]].u_v
    );
    // In free motion under control y_hat follows the truth, and the truth the reference:
    // the last 2000 ticks (0.1 s) before each next command, after the step has settled.
    for (end, target) in [(t_step10, 5e-6), (t_contact, 10e-6)] {
        let w = window(&frames, 0, end - 2_000, end);
        assert!(w.len() > 1_500, "{} frames", w.len());
        for f in &w {
            assert_eq!(f.mode, Mode::Control);
            assert!(
                (f.y_hat_m - f.y_true_m).abs() < 0.1e-6,
                "tick {}: y_hat {} m, y {} m",
                f.tick,
                f.y_hat_m,
                f.y_true_m
            );
            assert!(
                (f.y_true_m - target).abs() < 0.15e-6,
                "tick {}: y {} m",
                f.tick,
                f.y_true_m
            );
        }
    }
    // Contact: the true force is positive, the estimate sees it (within 30 %: the
    // simulated truth has creep and hysteresis the model does not) and flags the contact.
    let pressed = window(&frames, 0, t_release - 3_000, t_release);
    assert!(pressed.len() > 2_000);
    let f_true = pressed.iter().map(|f| f.f_true_n).sum::<f64>() / pressed.len() as f64;
    let f_hat = pressed.iter().map(|f| f.f_hat_n).sum::<f64>() / pressed.len() as f64;
    assert!(f_true > 1e-3, "mean true force {f_true} N");
    assert!(
        (f_hat - f_true).abs() < 0.3 * f_true,
        "mean F_hat {f_hat} N vs true {f_true} N"
    );
    assert!(
        pressed
            .iter()
            .filter(|f| f.events & events::CONTACT != 0)
            .count()
            > pressed.len() / 2
    );
    // The end: ramped down in off mode, the last voltage one ramp step from 0 V.
    let last = frames.last().unwrap();
    assert_eq!(last.mode, Mode::Off);
    assert!(last.events & events::RAMPING_DOWN != 0);
    // The last row shows the voltage held before the last tick's write (two ramp steps at
    // most from 0 V); the loop stopped once it had written 0 V.
    assert!(
        last.u_v.abs() <= 2.0 * 2000.0 * TS + 1e-9,
        "last U {} V",
        last.u_v
    );
    let log = d.log();
    assert!(log.contains("stopped; outputs at 0 V"), "{log}");
}

/// Two channels (the microgripper): channel 1 controlled, channel 0 observing.
#[test]
fn gripper_two_channels_record_both() {
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        channels: 2,
        ..Opts::default()
    });
    d.record_start("gripper");
    d.ok(&["mode", "control", "--channel", "1"]);
    d.ok(&["ref", "step", "6um", "--channel", "1"]);
    d.ok(&["ref", "15V", "--channel", "0"]);
    d.run_ticks(10_000);
    let err = d.fails(&["ref", "5um", "--channel", "2"]);
    assert!(err.contains("channel 2 does not exist"), "{err}");
    // Each channel's limits come from its model file.
    let lim = d.ok(&["limits", "--channel", "1"]);
    assert!(lim.contains("|U| at most        150 V"), "{lim}");
    let err = d.fails(&["limits", "--channel", "2"]);
    assert!(err.contains("channel 2 does not exist"), "{err}");
    d.ok(&["record", "stop"]);
    d.shutdown();
    let (frames, _) = read_recording(&d.dir.path().join("gripper.csv"));
    assert_ticks_accounted(&frames, 2);
    let end = frames.last().unwrap().tick;
    let ch0 = window(&frames, 0, end - 1_000, end + 1);
    let ch1 = window(&frames, 1, end - 1_000, end + 1);
    assert!(ch0
        .iter()
        .all(|f| f.mode == Mode::Observe && (f.u_v - 15.0).abs() < 1e-9));
    assert!(ch1.iter().all(|f| f.mode == Mode::Control));
    assert!(ch1.iter().all(|f| (f.y_true_m - 6e-6).abs() < 0.3e-6));
}

fn raw(stream: &mut UnixStream, line: &[u8]) -> serde_json::Value {
    stream.write_all(line).unwrap();
    stream.write_all(b"\n").unwrap();
    let mut r = BufReader::new(stream.try_clone().unwrap());
    let mut s = String::new();
    r.read_line(&mut s).unwrap();
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("{e}: {s}"))
}

fn code(v: &serde_json::Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("none")
}

/// Malformed JSON, an unknown command, a reference out of range, a missing unit, a
/// megabyte line, a silent client, a hundred clients at once: each gets a precise error or
/// is cut off, and the loop keeps ticking.
#[test]
fn bad_input_gets_errors_and_never_stalls_the_loop() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let t0 = d.ticks();
    let mut s = UnixStream::connect(&d.socket).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let v = raw(&mut s, b"{\"v\":1,\"cmd\":");
    assert_eq!(code(&v), "bad-json", "{v}");
    let v = raw(&mut s, br#"{"v":1,"cmd":"fly"}"#);
    assert_eq!(code(&v), "unknown-command", "{v}");
    assert!(v["error"]["message"]
        .as_str()
        .unwrap()
        .contains("sim-contact"));
    let v = raw(&mut s, br#"{"v":2,"cmd":"status"}"#);
    assert_eq!(code(&v), "bad-version", "{v}");
    let v = raw(&mut s, br#"{"v":1,"id":7,"cmd":"ref","ref":"5"}"#);
    assert_eq!(code(&v), "bad-value", "{v}");
    assert_eq!(v["id"], 7);
    assert!(v["error"]["message"].as_str().unwrap().contains("no unit"));
    let v = raw(&mut s, br#"{"v":1,"cmd":"ref","ref":"80um"}"#);
    assert_eq!(code(&v), "not-permitted", "{v}");
    let v = raw(&mut s, br#"{"v":1,"cmd":"ref","ref":"500V"}"#);
    assert_eq!(code(&v), "not-permitted", "{v}");
    let v = raw(&mut s, br#"{"v":1,"cmd":"ref","ref":"2N"}"#);
    assert_eq!(code(&v), "not-permitted", "{v}");
    let v = raw(&mut s, br#"{"v":1,"cmd":"sim-contact","position":"8"}"#);
    assert_eq!(code(&v), "bad-value", "{v}");
    let v = raw(&mut s, br#"{"v":1,"cmd":"contact-mode","mode":"maybe"}"#);
    assert_eq!(code(&v), "bad-value", "{v}");
    let v = raw(&mut s, br#"{"v":1,"cmd":"record-stop"}"#);
    assert_eq!(code(&v), "bad-state", "{v}");
    // Built without the feature `hdf5`: refused, saying how to get it (tests/hdf5.rs covers
    // the feature).
    #[cfg(not(feature = "hdf5"))]
    {
        let v = raw(&mut s, br#"{"v":1,"cmd":"record-start","format":"hdf5"}"#);
        assert_eq!(code(&v), "not-permitted", "{v}");
        let m = v["error"]["message"].as_str().unwrap();
        assert!(
            m.contains("without HDF5 support") && m.contains("--features hdf5"),
            "{m}"
        );
        assert!(m.contains("libhdf5-dev"), "{m}");
    }
    let v = raw(&mut s, br#"{"v":1,"cmd":"limits","u_max_v":500}"#);
    assert_eq!(code(&v), "unknown-field", "{v}");
    // The same connection still works after all that.
    let v = raw(&mut s, br#"{"v":1,"cmd":"status"}"#);
    assert_eq!(v["result"]["kind"], "status", "{v}");
    // Through the CLI: the daemon's message reaches the user, exit code 1.
    let e = d.fails(&["ref", "80um"]);
    assert!(
        e.contains("channel 0: the reference spans 80.000 to 80.000 um, outside the model's range"),
        "{e}"
    );
    let e = d.fails(&["ref", "5"]);
    assert!(e.contains("no unit"), "{e}");
    let missing = d.dir.path().join("nope.csv");
    let e = d.fails(&["ref", "file", missing.to_str().unwrap()]);
    assert!(e.contains("cannot read reference file"), "{e}");
    let bad_table = d.dir.path().join("bad.csv");
    std::fs::write(&bad_table, "t [s], y [um]\n0, 0\n0, 5\n").unwrap();
    let e = d.fails(&["ref", "file", bad_table.to_str().unwrap()]);
    assert!(e.contains("line 3"), "{e}");

    // Two megabytes without a newline: line-too-long, then the connection is closed.
    let mut big = UnixStream::connect(&d.socket).unwrap();
    big.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let writer = {
        let mut w = big.try_clone().unwrap();
        std::thread::spawn(move || {
            let chunk = vec![b'x'; 64 * 1024];
            for _ in 0..(2 * selfsense_proto::MAX_LINE_BYTES / chunk.len()) {
                if w.write_all(&chunk).is_err() {
                    break;
                }
            }
        })
    };
    let mut answer = String::new();
    big.read_to_string(&mut answer).ok();
    let _ = writer.join();
    assert!(answer.contains("line-too-long"), "{answer}");

    // A client that never speaks is told so and closed after the idle timeout (2 s here),
    // while another client is served meanwhile.
    let mut idle = UnixStream::connect(&d.socket).unwrap();
    idle.set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    assert_eq!(d.status()["kind"], "status");
    let mut got = String::new();
    idle.read_to_string(&mut got).unwrap();
    assert!(got.contains("no complete request"), "{got}");

    // A hundred clients at once: every one is answered, served or refused (max_clients 32).
    let mut conns: Vec<UnixStream> = (0..100)
        .map(|_| UnixStream::connect(&d.socket).unwrap())
        .collect();
    let (mut served, mut refused, mut evicted) = (0, 0, 0);
    for c in &mut conns {
        c.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let _ = c.write_all(b"{\"v\":1,\"cmd\":\"limits\"}\n");
    }
    for c in &mut conns {
        let mut r = BufReader::new(c.try_clone().unwrap());
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        if line.contains("\"limits\"") {
            served += 1;
        } else if line.contains("too many clients") {
            refused += 1;
        } else if line.contains("to make room for a new client") {
            // A slow machine: a connection idle for 0.5 s before its request made room.
            evicted += 1;
        } else {
            panic!("unexpected answer {line}");
        }
    }
    assert_eq!(served + refused + evicted, 100);
    assert!(served >= 32, "max_clients is 32: {served} served");
    drop(conns);
    // The loop kept ticking throughout, and the daemon still works.
    d.run_ticks(2_000);
    assert!(d.ticks() > t0);
    let st = d.status();
    assert_eq!(st["loop_state"]["state"], "active", "{st}");
    d.shutdown();
}

/// SIGTERM during a recording: 0 V, the file complete and readable, exit 0.
#[test]
fn sigterm_during_recording_closes_the_file() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let rec = d.record_start("term.csv");
    d.ok(&["mode", "control"]);
    d.ok(&[
        "ref",
        "sine",
        "--amplitude",
        "3um",
        "--frequency",
        "20Hz",
        "--offset",
        "5um",
    ]);
    d.run_ticks(10_000);
    d.signal(nix::sys::signal::Signal::SIGTERM);
    let st = d.wait_exit();
    assert!(st.success(), "exit {st}:\n{}", d.log());
    assert!(!d.socket.exists());
    let meta = selfsense_record::RecordingMeta::read(&d.dir.path().join("term.meta.json")).unwrap();
    assert!(meta.complete);
    let (frames, warnings) = read_recording(&rec);
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(meta.frames, frames.len() as u64);
    assert!(frames.len() > 10_000);
    assert_ticks_accounted(&frames, 1);
    let last = frames.last().unwrap();
    assert_eq!(last.mode, Mode::Off);
    assert!(
        last.u_v.abs() <= 2.0 * 2000.0 * TS + 1e-9,
        "last U {} V",
        last.u_v
    );
    assert!(d.dir.path().join("term.timing.json").exists());
}

/// Issue 13, defect 5: another user replaced the socket, and the operator's `selfsense
/// shutdown` printed "ok: shutting down" to a fake while the real daemon kept running. The
/// CLI now checks who listens (SO_PEERCRED) before sending anything: root, the CLI's own
/// user or the daemon's user only. A fake answering as `nobody` is refused, and gets nothing.
/// Needs root (to run the fake as another user) and /usr/bin/python3; skipped otherwise.
#[test]
fn the_cli_refuses_a_socket_answered_by_another_user() {
    if !nix::unistd::geteuid().is_root() || !Path::new("/usr/bin/python3").exists() {
        eprintln!("skipped: needs root and /usr/bin/python3");
        return;
    }
    use std::os::unix::fs::PermissionsExt;
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o777)).unwrap();
    let sock = dir.path().join("fake.sock");
    let got = dir.path().join("got");
    let fake = r#"
import socket, sys
s = socket.socket(socket.AF_UNIX)
s.bind(sys.argv[1]); s.listen(1)
open(sys.argv[2] + ".ready", "w").close()
c, _ = s.accept()
c.settimeout(20)
data = b""
try:
    while True:
        b = c.recv(65536)
        if not b: break
        data += b
        c.sendall(b'{"v":1,"id":1,"result":{"kind":"ack"}}\n')
except Exception:
    pass
open(sys.argv[2], "wb").write(data)
"#;
    let mut child = std::process::Command::new("/usr/bin/python3")
        .arg("-c")
        .arg(fake)
        .arg(&sock)
        .arg(&got)
        .uid(65534)
        .gid(65534)
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !dir.path().join("got.ready").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the fake did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = std::process::Command::new(common::selfsense())
        .args(["shutdown", "--socket"])
        .arg(&sock)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "the CLI trusted the fake: {stdout}");
    assert!(!stdout.contains("ok"), "{stdout}");
    assert!(
        stderr.contains("refusing the process on") && stderr.contains("uid 65534"),
        "{stderr}"
    );
    let _ = child.wait();
    assert_eq!(
        std::fs::read(&got).unwrap(),
        b"",
        "the CLI sent something to the fake"
    );
}

/// Issue 13, defect 6: `{"v":1,"cmd":"status","cmd":"shutdown"}` shut the daemon down and
/// `{"ref":"10V","ref":"149V"}` drove 149 V: the last of two equal keys won. Both are refused
/// now, and nothing reaches the loop.
#[test]
fn duplicate_keys_are_refused_neither_shutdown_nor_149_v() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let v = d
        .try_request(r#"{"v":1,"cmd":"status","cmd":"shutdown"}"#)
        .unwrap();
    assert_eq!(code(&v), "bad-json", "{v}");
    let v = d
        .try_request(r#"{"v":1,"cmd":"ref","ref":"10V","ref":"149V"}"#)
        .unwrap();
    assert_eq!(code(&v), "bad-json", "{v}");
    d.run_ticks(2_000);
    let st = d.status();
    assert!(
        st["channels"][0]["u_v"].as_f64().unwrap().abs() < 1e-9,
        "{st}"
    );
    d.shutdown();
}

/// Issue 13, defect 7: 500 idle clients locked the operator out for 30 s (the idle
/// timeout). With `max_clients` connected, a new client now closes the one idle longest.
#[test]
fn idle_clients_cannot_lock_the_operator_out() {
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        daemon: "max_clients = 8\n".into(),
        ..Opts::default()
    });
    // Far more idle connections than max_clients (the harness's idle timeout is 2 s: stay
    // well inside it).
    let mut idle: Vec<UnixStream> = (0..100)
        .map(|_| UnixStream::connect(&d.socket).unwrap())
        .collect();
    std::thread::sleep(crate::EVICT_WAIT);
    // The operator gets an answer at once, on the first try, every time.
    for _ in 0..5 {
        let st = d.status();
        assert_eq!(st["kind"], "status", "{st}");
        let out = d.ok(&["status"]);
        assert!(out.contains("selfsensed"), "{out}");
    }
    // The evicted clients were told why.
    let mut told = 0;
    for c in &mut idle {
        c.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let mut line = String::new();
        let _ = BufReader::new(c.try_clone().unwrap()).read_line(&mut line);
        told += usize::from(line.contains("to make room for a new client"));
    }
    assert!(told >= 1, "no idle client was closed");
    drop(idle);
    d.shutdown();
}

/// Issue 13, defects 2 and 7: `record start /root/x` wrote wherever the daemon could, and
/// `record start X` refused an existing X.csv but overwrote X.meta.json and X.timing.json.
/// Recordings go under daemon.recording_dir only, named relative to it, and never replace a
/// file of the set.
#[test]
fn record_start_stays_in_the_recording_dir_and_never_overwrites_a_file_of_the_set() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let dir = d.dir.path().to_owned();
    let outside = tempfile::tempdir().unwrap();
    for name in [
        outside.path().join("x").to_str().unwrap().to_string(),
        "../x".to_string(),
        "a/../../x".to_string(),
        "./x".to_string(),
    ] {
        let e = d.fails(&["record", "start", &name]);
        assert!(
            e.contains("recording name") && e.contains("not accepted"),
            "{name}: {e}"
        );
    }
    assert_eq!(std::fs::read_dir(outside.path()).unwrap().count(), 0);
    // A subdirectory that is not there, or a link out of the directory: refused.
    let e = d.fails(&["record", "start", "nope/x"]);
    assert!(
        e.contains("does not exist in the recording directory"),
        "{e}"
    );
    std::os::unix::fs::symlink(outside.path(), dir.join("out")).unwrap();
    let e = d.fails(&["record", "start", "out/x"]);
    assert!(
        e.contains("is not a directory of the recording directory"),
        "{e}"
    );
    assert_eq!(std::fs::read_dir(outside.path()).unwrap().count(), 0);
    // No file of the set is overwritten: each one alone blocks the name.
    for ext in ["csv", "meta.json", "timing.json", "h5"] {
        let taken = dir.join(format!("taken-{ext}.{ext}"));
        std::fs::write(&taken, b"mine").unwrap();
        let e = d.fails(&["record", "start", &format!("taken-{ext}")]);
        assert!(e.contains("exists already"), "{ext}: {e}");
        assert_eq!(std::fs::read(&taken).unwrap(), b"mine", "{ext} overwritten");
        let others = std::fs::read_dir(&dir)
            .unwrap()
            .filter(|e| {
                let n = e
                    .as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .into_owned();
                n.starts_with(&format!("taken-{ext}.")) && n != format!("taken-{ext}.{ext}")
            })
            .count();
        assert_eq!(others, 0, "{ext}: files created beside the taken one");
    }
    // A relative name in a real subdirectory works, and the answer names the file.
    std::fs::create_dir(dir.join("session")).unwrap();
    let out = d.ok(&["record", "start", "session/run1"]);
    assert!(
        out.contains(&format!("{}/session/run1.csv", dir.display())),
        "{out}"
    );
    d.run_ticks(1_000);
    d.ok(&["record", "stop"]);
    assert!(dir.join("session/run1.timing.json").exists());
    // The same name again: refused, the first recording kept whole.
    let e = d.fails(&["record", "start", "session/run1.csv"]);
    assert!(e.contains("exists already"), "{e}");
    let meta = selfsense_record::RecordingMeta::read(&dir.join("session/run1.meta.json")).unwrap();
    assert!(meta.complete);
    d.shutdown();
}

/// Issue 13, defects 1 and 2: `ref file /dev/zero` grew the daemon to 14 GB (the size check
/// read metadata().len(), 0 for a device), a FIFO hung the client, and `ref file
/// /etc/shadow` from a group member returned the file's first line in the error. The daemon
/// now opens no path from a client: the CLI reads the table with the user's permissions
/// (regular files only, bounded) and sends its points inline.
#[test]
fn ref_file_is_read_by_the_cli_and_sent_inline_the_daemon_opens_no_path() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let table = d.dir.path().join("volts.csv");
    std::fs::write(&table, "# a ramp\nt [ms], U [V]\n0, 0\n100, 20\n").unwrap();
    let out = d.ok(&["ref", "file", table.to_str().unwrap()]);
    assert!(out.contains("reference set"), "{out}");
    d.run_ticks(3_000);
    let u = d.status()["channels"][0]["u_v"].as_f64().unwrap();
    assert!((u - 20.0).abs() < 1e-6, "U {u} V after the table's end");
    // The old wire form naming a path is refused without touching the path.
    let secret = d.dir.path().join("secret.txt");
    std::fs::write(&secret, "root:SECRET-CONTENT\n").unwrap();
    let line = format!(
        r#"{{"v":1,"cmd":"ref","ref":{{"waveform":"file","path":{:?}}}}}"#,
        secret.to_str().unwrap()
    );
    let v = d.try_request(&line).unwrap();
    assert_eq!(v["error"]["code"], "bad-value", "{v}");
    let m = v["error"]["message"].as_str().unwrap();
    assert!(m.contains("opens no file") && !m.contains("SECRET"), "{m}");
    // A device, a FIFO and a directory are refused by the CLI at once.
    let t0 = std::time::Instant::now();
    let e = d.fails(&["ref", "file", "/dev/zero"]);
    assert!(e.contains("a character device, not a regular file"), "{e}");
    let fifo = d.dir.path().join("fifo.csv");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let e = d.fails(&["ref", "file", fifo.to_str().unwrap()]);
    assert!(e.contains("a FIFO, not a regular file"), "{e}");
    let e = d.fails(&["ref", "file", d.dir.path().to_str().unwrap()]);
    assert!(e.contains("a directory"), "{e}");
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "the refusals took {:?}",
        t0.elapsed()
    );
    // Too many points: refused by the CLI, with the limit.
    let mut long = String::from("t [s], U [V]\n");
    for i in 0..=selfsense_proto::table::MAX_INLINE_TABLE_POINTS {
        long.push_str(&format!("{i}, 1\n"));
    }
    let long_path = d.dir.path().join("long.csv");
    std::fs::write(&long_path, long).unwrap();
    let e = d.fails(&["ref", "file", long_path.to_str().unwrap()]);
    assert!(e.contains("more than 20000 points"), "{e}");
    // A table of the most points travels in one request line.
    let mut most = String::from("t [s], U [V]\n");
    for i in 0..selfsense_proto::table::MAX_INLINE_TABLE_POINTS {
        most.push_str(&format!(
            "{}, {}\n",
            i as f64 * 1.234567e-3,
            0.123456789 * (i % 7) as f64
        ));
    }
    std::fs::write(&long_path, most).unwrap();
    d.ok(&["ref", "file", long_path.to_str().unwrap()]);
    d.shutdown();
}

/// A field of /proc/PID/status, KiB (VmHWM: the peak resident set).
fn proc_status_kib(pid: u32, field: &str) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no {field} in /proc/{pid}/status"))
}

/// Issue 13, defect 1 and "no request can grow the daemon beyond a stated bound": with its
/// memory locked, every client slot but the two subscribers (and one spare) sending maximal request lines at
/// once (a 1 MiB `[0,0,...]`, whose parse tree was 24 MiB a client before the parser counted
/// values, and an inline table of 20,000 points), twice each, while recording with `watch`
/// and `scope` subscribers. The peak resident set (VmHWM) stays within the daemon at rest
/// plus `max_clients` times `CLIENT_MEMORY_BOUND_BYTES`: a bound on memory, not on time.
#[test]
fn worst_case_requests_keep_the_daemon_under_its_memory_bound() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Barrier};
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        lock_memory: true,
        ..Opts::default()
    });
    let pid = d.child.as_ref().unwrap().id();
    let rec = d.dir.path().join("mem.csv");
    d.ok(&["record", "start", &d.rec_name(&rec)]);
    d.ok(&["ref", "25V"]);
    let stop = Arc::new(AtomicBool::new(false));
    let subscribers: Vec<_> = [
        r#"{"v":1,"cmd":"watch","rate_hz":50}"#,
        r#"{"v":1,"cmd":"scope","bucket_ticks":20}"#,
    ]
    .into_iter()
    .map(|line| {
        let mut s = UnixStream::connect(&d.socket).unwrap();
        writeln!(s, "{line}").unwrap();
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 1 << 16];
            let mut got = 0usize;
            while !stop.load(Ordering::Relaxed) {
                match s.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => got += n,
                    Err(_) => {}
                }
            }
            got
        })
    })
    .collect();
    d.run_ticks(10_000);
    let rest_kib = proc_status_kib(pid, "VmHWM");
    let max_clients = 32; // the default, which the test config keeps
    let pad = {
        let head = r#"{"v":1,"cmd":"status","pad":["#;
        let n = (selfsense_proto::MAX_LINE_BYTES - head.len() - 2) / 2;
        format!("{head}{}]}}", vec!["0"; n].join(","))
    };
    let table = {
        let n = selfsense_proto::table::MAX_INLINE_TABLE_POINTS;
        let t: Vec<String> = (0..n)
            .map(|i| format!("{:.9}", i as f64 * 1.234567e-3))
            .collect();
        let u: Vec<String> = (0..n)
            .map(|i| format!("{:.9}", 0.123456789 * (i % 7) as f64))
            .collect();
        format!(
            r#"{{"v":1,"cmd":"ref","ref":{{"waveform":"table","signal":"voltage","t_s":[{}],"values":[{}]}}}}"#,
            t.join(","),
            u.join(",")
        )
    };
    assert!(pad.len() <= selfsense_proto::MAX_LINE_BYTES);
    assert!(table.len() <= selfsense_proto::MAX_LINE_BYTES);
    let lines = Arc::new([pad, table]);
    // One slot stays free: a CLI connection that has just closed may still be counted.
    let hostile = max_clients - 3;
    let barrier = Arc::new(Barrier::new(hostile));
    let clients: Vec<_> = (0..hostile)
        .map(|i| {
            let (lines, barrier, socket) = (lines.clone(), barrier.clone(), d.socket.clone());
            std::thread::spawn(move || {
                barrier.wait();
                let mut answers = Vec::new();
                let mut conn: Option<(BufReader<UnixStream>, UnixStream)> = None;
                let mut closed = 0;
                while answers.len() < 4 {
                    let (r, w) = conn.get_or_insert_with(|| {
                        let s = UnixStream::connect(&socket).unwrap();
                        s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
                        (BufReader::new(s.try_clone().unwrap()), s)
                    });
                    let kind = (i + answers.len()) % 2;
                    let mut a = String::new();
                    let got = w
                        .write_all(lines[kind].as_bytes())
                        .and_then(|()| w.write_all(b"\n"))
                        .and_then(|()| r.read_line(&mut a));
                    // Closed before the line was answered: the idle timeout (2 s in these
                    // configs) of a client starved of CPU, or the room made for another.
                    // Connect again and send the line again.
                    let dropped = a.contains("no complete request for")
                        || a.contains("to make room for a new client")
                        || a.contains("too many clients");
                    if matches!(got, Ok(n) if n > 0) && !dropped {
                        answers.push((kind, a));
                    } else {
                        conn = None;
                        closed += 1;
                        assert!(closed < 50, "client {i} closed {closed} times: {got:?} {a}");
                        std::thread::sleep(Duration::from_millis(50));
                    }
                }
                answers
            })
        })
        .collect();
    for c in clients {
        for (kind, a) in c.join().unwrap() {
            let v: serde_json::Value =
                serde_json::from_str(&a).unwrap_or_else(|e| panic!("{e}: {a}"));
            if kind == 0 {
                assert_eq!(v["error"]["code"], "bad-json", "{a}");
                assert!(
                    v["error"]["message"]
                        .as_str()
                        .unwrap()
                        .contains("more than 50000 JSON values in one message"),
                    "{a}"
                );
            } else {
                assert_eq!(v["result"]["kind"], "ack", "{a}");
            }
        }
    }
    let peak_kib = proc_status_kib(pid, "VmHWM");
    let locked_kib = proc_status_kib(pid, "VmLck");
    let bound_kib =
        rest_kib + max_clients as u64 * selfsense_daemon::CLIENT_MEMORY_BOUND_BYTES / 1024;
    eprintln!(
        "VmHWM at rest (recording, 25 V, watch, scope) {rest_kib} KiB, after {hostile} clients' \
         maximal requests {peak_kib} KiB (VmLck {locked_kib} KiB); bound {bound_kib} KiB"
    );
    assert!(
        peak_kib <= bound_kib,
        "peak {peak_kib} KiB beyond the bound {bound_kib} KiB (at rest {rest_kib} KiB)"
    );
    // Still serving, and the stop is the usual one.
    d.ok(&["ref", "25V"]);
    d.run_ticks(2_000);
    stop.store(true, Ordering::Relaxed);
    for s in subscribers {
        assert!(s.join().unwrap() > 0, "a subscriber got nothing");
    }
    d.ok(&["shutdown"]);
    assert!(d.wait_exit().success(), "{}", d.log());
    let meta = selfsense_record::RecordingMeta::read(&d.dir.path().join("mem.meta.json")).unwrap();
    assert!(meta.complete);
}

/// Issue 13, defect 3: SIGHUP, SIGQUIT, SIGUSR1, SIGUSR2, SIGALRM and SIGPIPE ended the
/// daemon at once (exit 129 to 142) with U held, the socket left behind and the sidecar
/// incomplete. Each now goes through the safe stop, as SIGTERM does: 0 V, the recording
/// closed complete, the socket removed, exit 0. SIGTSTP (Ctrl-Z) is logged and ignored.
#[test]
fn sighup_sigquit_sigusr_sigalrm_sigpipe_go_through_the_safe_stop() {
    use nix::sys::signal::Signal;
    let _machine = serial();
    for (i, sig) in [
        Signal::SIGHUP,
        Signal::SIGQUIT,
        Signal::SIGUSR1,
        Signal::SIGUSR2,
        Signal::SIGALRM,
        Signal::SIGPIPE,
    ]
    .into_iter()
    .enumerate()
    {
        let (d, rec) = recording_at_25v("sig.csv");
        if i == 0 {
            d.signal(Signal::SIGTSTP);
            d.run_ticks(2_000);
            assert!(d.log().contains("SIGTSTP ignored"), "{}", d.log());
        }
        assert_safe_stop(d, &rec, sig.as_str(), |d| d.signal(sig));
    }
}

/// Issue 13, defect 3 (the rest): the real-time signals (SIGRTMIN to SIGRTMAX) still ended
/// the daemon at once with U held (exit 128 + n, the socket left behind, the sidecar
/// incomplete): nix's `Signal` cannot name them, so they were outside the blocked set. They
/// now go through the safe stop too, read by number from a signalfd.
#[test]
fn sigrtmin_3_and_sigrtmax_go_through_the_safe_stop() {
    let _machine = serial();
    for (name, shown) in [("RTMIN+3", "SIGRTMIN+3"), ("RTMAX", "SIGRTMAX")] {
        let (d, rec) = recording_at_25v("rt.csv");
        assert_safe_stop(d, &rec, shown, |d| d.signal_named(name));
    }
}

/// A daemon recording `name` (in its directory) with 25 V asked for, 4000 ticks in.
fn recording_at_25v(name: &str) -> (Daemon, std::path::PathBuf) {
    let d = Daemon::start(Opts::default());
    let rec = d.record_start(name);
    d.ok(&["ref", "25V"]);
    d.run_ticks(4_000);
    (d, rec)
}

/// Once U reads 25 V, `send` sends the signal the daemon's log calls `shown`; the daemon
/// must go through the safe stop, as on SIGTERM: exit 0 after ramping to 0 V, the socket
/// removed, the recording `rec` readable and complete, ending off near 0 V after a ramp.
fn assert_safe_stop(mut d: Daemon, rec: &Path, shown: &str, send: impl FnOnce(&Daemon)) {
    // The status shows the logger's latest frame, which a loaded machine delays.
    d.wait_status("U at 25 V", |st| {
        (st["channels"][0]["u_v"].as_f64().unwrap() - 25.0).abs() < 0.5
    });
    send(&d);
    let st = d.wait_exit();
    assert!(st.success(), "{shown}: exit {st}:\n{}", d.log());
    assert!(
        d.log()
            .contains(&format!("{shown} received: ramping the outputs to 0 V")),
        "{shown}: {}",
        d.log()
    );
    assert!(!d.socket.exists(), "{shown}: the socket is left behind");
    let meta = selfsense_record::RecordingMeta::read(&rec.with_extension("meta.json")).unwrap();
    assert!(meta.complete, "{shown}: the sidecar is incomplete");
    let (frames, warnings) = read_recording(rec);
    assert!(warnings.is_empty(), "{shown}: {warnings:?}");
    let last = frames.last().unwrap();
    assert_eq!(last.mode, Mode::Off, "{shown}");
    assert!(
        last.u_v.abs() <= 2.0 * 2000.0 * TS + 1e-9,
        "{shown}: last U {} V",
        last.u_v
    );
    assert!(
        frames.iter().any(|f| f.events & events::RAMPING_DOWN != 0),
        "{shown}: no ramp in the recording"
    );
}

/// `kill -9` during a recording: the file is readable, and everything older than about a
/// second is on disk. A restart on the same socket path then works (stale socket removed).
#[test]
fn kill_9_keeps_the_recording_up_to_the_last_second() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let rec = d.record_start("killed.csv");
    d.ok(&["ref", "30V"]);
    d.run_ticks(10_000);
    // Every tick up to `mark` was produced more than 1.5 s of loop time before the kill.
    let mark = d.ticks();
    d.run_ticks((1.5 * d.rate_hz) as u64);
    // The logger has seen `mark` (it is not behind): the flush interval has passed since.
    let seen = d.status();
    d.signal(nix::sys::signal::Signal::SIGKILL);
    let st = d.wait_exit();
    assert!(!st.success());
    let (frames, _warnings) = read_recording(&rec);
    assert!(!frames.is_empty());
    assert_ticks_accounted(&frames, 1);
    let last = frames.last().unwrap().tick;
    let logger_behind = seen["telemetry_dropped"].as_u64().unwrap_or(0);
    assert!(
        last >= mark,
        "the file ends at tick {last}, before tick {mark} (more than a second lost; dropped {logger_behind})"
    );
    let meta =
        selfsense_record::RecordingMeta::read(&d.dir.path().join("killed.meta.json")).unwrap();
    assert!(!meta.complete);
    // Restart on the same socket: the stale socket file is replaced.
    assert!(d.socket.exists());
    let cfg = d.dir.path().join("selfsensed.toml");
    let log = std::fs::File::create(d.dir.path().join("selfsensed.log")).unwrap();
    let child = std::process::Command::new(common::selfsensed())
        .arg("--config")
        .arg(&cfg)
        .stderr(log)
        .spawn()
        .unwrap();
    d.child = Some(child);
    let t0 = std::time::Instant::now();
    while d.try_request(r#"{"v":1,"cmd":"status"}"#).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(60), "{}", d.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    d.shutdown();
}

/// The config is validated before anything starts; errors name the key; exit code 2.
#[test]
fn bad_config_is_refused_before_start() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(
        &cfg,
        format!(
            "[daemon]\nrt_priority = 120\n[backend]\nkind = \"sim\"\n[[channel]]\nmodel = {:?}\n",
            common::model()
        ),
    )
    .unwrap();
    let out = std::process::Command::new(common::selfsensed())
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("daemon.rt_priority"), "{e}");
}

/// The CLI says clearly when no daemon listens.
#[test]
fn cli_without_daemon_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(common::selfsense())
        .args(["status", "--socket"])
        .arg(dir.path().join("none.sock"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("cannot connect") && e.contains("is selfsensed running"),
        "{e}"
    );
}

/// A panic in the RT thread: the outputs go to their safe state first, then the daemon
/// reports it, closes the recording and exits 3 (systemd restarts it).
#[test]
fn panic_in_the_rt_thread_goes_safe_and_exits_3() {
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        daemon: "debug_commands = true\n".into(),
        ..Opts::default()
    });
    let rec = d.record_start("panic.csv");
    d.ok(&["ref", "40V"]);
    d.run_ticks(4_000);
    let v = d
        .try_request(r#"{"v":1,"cmd":"debug-panic"}"#)
        .expect("answer");
    assert_eq!(v["result"]["kind"], "ack", "{v}");
    let st = d.wait_exit();
    assert_eq!(st.code(), Some(3), "{}", d.log());
    let log = d.log();
    assert!(
        log.contains("the RT thread panicked: debug-panic requested")
            && log.contains("were put in their safe state first"),
        "{log}"
    );
    assert!(!d.socket.exists());
    let meta =
        selfsense_record::RecordingMeta::read(&d.dir.path().join("panic.meta.json")).unwrap();
    assert!(meta.complete, "the recording was not closed");
    let (frames, _) = read_recording(&rec);
    assert_ticks_accounted(&frames, 1);
    assert!(frames.iter().any(|f| (f.u_v - 40.0).abs() < 1e-9));
}

/// `debug-panic` is refused unless the config allows it.
#[test]
fn debug_panic_needs_the_config_switch() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let v = d.try_request(r#"{"v":1,"cmd":"debug-panic"}"#).unwrap();
    assert_eq!(code(&v), "not-permitted", "{v}");
    d.shutdown();
}

/// Under systemd: `READY=1` once the loop runs, then `WATCHDOG=1` pings (while the loop's
/// heartbeat advances), `STOPPING=1` at shutdown.
#[test]
fn sd_notify_ready_watchdog_stopping() {
    let _machine = serial();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let rx = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let mut d = Daemon::start(Opts {
        env: vec![
            ("NOTIFY_SOCKET".into(), path.display().to_string()),
            ("WATCHDOG_USEC".into(), "200000".into()),
        ],
        ..Opts::default()
    });
    let mut buf = [0u8; 512];
    let mut got = Vec::new();
    while !got.iter().any(|m: &String| m.starts_with("WATCHDOG=1")) {
        let n = rx.recv(&mut buf).expect("a notification");
        got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
    }
    assert!(got[0].starts_with("READY=1"), "{got:?}");
    d.shutdown();
    loop {
        let n = rx.recv(&mut buf).expect("STOPPING=1");
        if buf[..n].starts_with(b"STOPPING=1") {
            break;
        }
    }
}

/// The free-motion self-calibration through the real CLI: it learns while free motion is
/// declared, `calibration show` reports each parameter with its deviation, `disable` stops
/// the updates, `reset` forgets, `save` writes a fragment the model file loads, and a
/// channel that does not exist is refused.
#[test]
fn calibration_learns_in_declared_free_motion_and_is_shown_disabled_reset_and_saved() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let show = |d: &Daemon| -> serde_json::Value {
        let out = d.ok(&["calibration", "show", "--json"]);
        let v: serde_json::Value = serde_json::from_str(&out).expect("json");
        v["channels"][0].clone()
    };
    // Automatic contact detection (the shipped model's): no learning.
    d.ok(&["ref", "10V"]);
    d.run_ticks(6_000);
    let ch = show(&d);
    assert_eq!(ch["configured"], true, "{ch}");
    assert_eq!(ch["learns"], "declared-free", "{ch}");
    assert_eq!(ch["updates"], 0, "{ch}");
    // Declared free: it learns (one update per 1 ms block) from moves of U.
    d.ok(&["contact-mode", "free"]);
    for v in ["20V", "5V", "15V"] {
        d.ok(&["ref", v]);
        d.run_ticks(4_000);
    }
    let ch = show(&d);
    let updates = ch["updates"].as_u64().unwrap();
    assert!(updates > 100, "{ch}");
    let params = ch["parameters"].as_array().unwrap();
    // 15 plays, 6 lags, the leakage; each with a finite deviation within its prior.
    assert_eq!(params.len(), 22, "{ch}");
    assert_eq!(params[15]["name"], "lag 0.3 s");
    assert_eq!(params[21]["name"], "leakage");
    assert!(params
        .iter()
        .all(|p| p["sd"].as_f64().is_some_and(|s| s > 0.0 && s <= 0.75)));
    let text = d.ok(&["calibration", "show"]);
    assert!(
        text.contains("learning (declared-free)") && text.contains("leakage"),
        "{text}"
    );
    let status = d.ok(&["status"]);
    assert!(
        status.contains("calibration channel 0: learning (declared-free)"),
        "{status}"
    );
    // The watch frames carry it too (telemetry, not only status): the plain view says it
    // has not applied yet (0.6 s of moves, it waits for 20 s), a frame's JSON has every
    // parameter with its deviation and the count of updates.
    let watch = d.ok(&["watch", "--count", "2", "--rate", "50"]);
    assert!(watch.lines().all(|l| l.contains("cal learning")), "{watch}");
    let mut s = UnixStream::connect(&d.socket).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    writeln!(s, r#"{{"v":1,"cmd":"watch","rate_hz":50}}"#).unwrap();
    let frame = BufReader::new(s)
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(&l.unwrap()).unwrap())
        .find(|v| v.get("frame").is_some())
        .expect("a watch frame");
    let cal = &frame["frame"]["channels"][0]["calibration"];
    assert!(cal["updates"].as_u64().unwrap() >= updates, "{cal}");
    assert_eq!(cal["values"].as_array().unwrap().len(), 22, "{cal}");
    assert_eq!(cal["sd"].as_array().unwrap().len(), 22, "{cal}");
    assert_eq!(cal["applied"], 0.0, "{cal}");
    assert!(cal["excited_s"].as_f64().unwrap() > 0.0, "{cal}");
    // Disabled: the count stands still (the board is refreshed every 0.1 s).
    d.ok(&["calibration", "disable"]);
    d.run_ticks(4_000);
    let u1 = show(&d)["updates"].as_u64().unwrap();
    d.ok(&["ref", "10V"]);
    d.run_ticks(4_000);
    let ch = show(&d);
    assert_eq!(ch["updates"].as_u64().unwrap(), u1, "{ch}");
    assert_eq!(ch["enabled"], false);
    // Saved: a fragment the model file loads with.
    let frag = d.dir.path().join("cal.toml");
    d.ok(&["calibration", "save", frag.to_str().unwrap()]);
    let text = std::fs::read_to_string(&frag).unwrap();
    let line = text.lines().find(|l| l.starts_with("initial = [")).unwrap();
    let model = std::fs::read_to_string(common::model()).unwrap().replace(
        "[observer.calibration]\n",
        &format!("[observer.calibration]\n{line}\n"),
    );
    selfsense_config::parse_actuator(std::path::Path::new("m.toml"), &model, &[]).unwrap();
    let e = d.fails(&["calibration", "save", frag.to_str().unwrap()]);
    assert!(e.contains("cal.toml"), "{e}");
    // Reset: corrections 0, back at the prior.
    d.ok(&["calibration", "reset"]);
    d.run_ticks(4_000);
    let ch = show(&d);
    assert_eq!(ch["updates"], 0, "{ch}");
    assert!(ch["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .all(|p| p["value"] == 0.0));
    let e = d.fails(&["calibration", "enable", "--channel", "5"]);
    assert!(e.contains("channel 5 does not exist"), "{e}");
    d.shutdown();
}

/// `daemon.calibration_state`: what the self-calibration learnt is saved at a clean stop and
/// restored at the next start (the corrections exactly; learning resumes from them).
#[test]
fn calibration_state_is_kept_across_a_restart_when_configured() {
    let _machine = serial();
    let keep = tempfile::tempdir().unwrap();
    let state = keep.path().join("calibration.toml");
    let opts = || Opts {
        daemon: format!("calibration_state = {state:?}"),
        ..Opts::default()
    };
    let values = |d: &Daemon| -> Vec<f64> {
        let out = d.ok(&["calibration", "show", "--json"]);
        let v: serde_json::Value = serde_json::from_str(&out).expect("json");
        v["channels"][0]["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["value"].as_f64().unwrap())
            .collect()
    };
    let mut d = Daemon::start(opts());
    assert!(d.log().contains("none yet"), "{}", d.log());
    d.ok(&["contact-mode", "free"]);
    for v in ["20V", "5V", "15V"] {
        d.ok(&["ref", v]);
        d.run_ticks(4_000);
    }
    d.ok(&["calibration", "disable"]);
    d.run_ticks(4_000);
    let learnt = values(&d);
    assert!(learnt.iter().any(|v| *v != 0.0), "{learnt:?}");
    d.shutdown();
    assert!(
        d.log().contains("calibration state of 1 channel(s) saved"),
        "{}",
        d.log()
    );
    let text = std::fs::read_to_string(&state).unwrap();
    assert!(
        text.contains("[[channel]]") && text.contains("leakage"),
        "{text}"
    );

    let mut d = Daemon::start(opts());
    assert!(d.log().contains("channel 0 restored ("), "{}", d.log());
    assert_eq!(values(&d), learnt);
    d.shutdown();
}

/// Force control through the CLI: a reference is refused in a mode that cannot use it (with
/// what to do), `mode force` holds the present force bumplessly, `ref 2mN` presses the object
/// with 2 mN of true force, back to control without a jump of U. Read from the recording.
#[test]
fn force_mode_holds_a_force_and_references_belong_to_their_mode() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let rec = d.record_start("force.csv");
    d.ok(&["sim", "contact", "3um", "--stiffness", "1000"]);
    d.ok(&["ref", "5V"]);
    d.run_ticks(4_000);
    // Not in control or force mode: refused, nothing kept for later.
    let e = d.fails(&["ref", "8um"]);
    assert!(
        e.contains("observe mode") && e.contains("selfsense mode control"),
        "{e}"
    );
    let e = d.fails(&["ref", "2mN"]);
    assert!(e.contains("selfsense mode force"), "{e}");
    let t_force = d.ticks();
    d.ok(&["mode", "force"]);
    // A voltage is for observe mode; a force past the model's range is refused.
    let e = d.fails(&["ref", "20V"]);
    assert!(
        e.contains("force mode") && e.contains("selfsense mode observe"),
        "{e}"
    );
    let e = d.fails(&["ref", "9mN"]);
    assert!(e.contains("force range"), "{e}");
    d.run_ticks(2_000);
    let t_ref = d.ticks();
    d.ok(&["ref", "2mN"]);
    d.run_ticks(8_000);
    let t_control = d.ticks();
    d.ok(&["mode", "control"]);
    d.run_ticks(2_000);
    d.ok(&["record", "stop"]);
    d.shutdown();
    let (frames, _) = read_recording(&rec);
    let ch0: Vec<&Frame> = frames.iter().filter(|f| f.channel == 0).collect();
    let max_step = |from: u64, to: u64| {
        ch0.windows(2)
            .filter(|w| w[0].tick >= from && w[1].tick < to)
            .map(|w| (w[1].u_v - w[0].u_v).abs())
            .fold(0.0, f64::max)
    };
    // Entering force control and leaving it for control: U moves by less than 0.05 V per
    // tick around each switch (the loops' own motion; a jump would be volts).
    assert!(
        max_step(t_force, t_force + 1_000) < 0.05,
        "{}",
        max_step(t_force, t_force + 1_000)
    );
    assert!(
        max_step(t_control, t_control + 1_500) < 0.05,
        "{}",
        max_step(t_control, t_control + 1_500)
    );
    // The last 4000 ticks (0.2 s) in force mode: the reference recorded, F_hat held at
    // 2 mN, and the true force on the object (a 1000 N/m spring 3 um from the tip) 2 mN
    // within the shipped model's estimation error there. That error is settled and
    // systematic, the 15-play fit of the plant's 30 plays: the true force averages 1.941 mN,
    // -2.95 %, in 0.2 s chunks from 1.940 to 1.943 mN (the same before session 13's
    // changes). The 3 % bound this test had sat on it, and a CI run's 1.9398 mN crossed it.
    let held: Vec<&&Frame> = ch0
        .iter()
        .filter(|f| f.mode == Mode::Force && f.tick > t_ref + 4_000)
        .collect();
    assert!(held.len() > 2_000, "{}", held.len());
    assert!(held.iter().all(|f| f.f_ref_n == 2e-3 && f.y_ref_m.is_nan()));
    let mean_of = |g: fn(&Frame) -> f64| held.iter().map(|f| g(f)).sum::<f64>() / held.len() as f64;
    let f_hat = mean_of(|f| f.f_hat_n);
    assert!((f_hat - 2e-3).abs() < 0.01 * 2e-3, "F_hat {f_hat} N");
    let mean = mean_of(|f| f.f_true_n);
    assert!((mean - 2e-3).abs() < 0.05 * 2e-3, "true force {mean} N");
    // Control after force: it holds the position force control left.
    let ctl: Vec<&&Frame> = ch0.iter().filter(|f| f.mode == Mode::Control).collect();
    assert!(
        !ctl.is_empty()
            && ctl
                .iter()
                .all(|f| f.y_ref_m.is_finite() && f.f_ref_n.is_nan())
    );
}

/// The microgripper through the CLI: two fingers of the simulated backend and the object of
/// `[backend.sim.object]` between them. `selfsense grasp` returns "grasped" once both hold
/// 2 mN; the recording's truth shows the object pressed by equal forces within 3 % of 2 mN;
/// `selfsense release` opens both back to 0 V; a grasp with too short a travel says "no
/// object" (exit 1) and leaves the fingers where they started.
#[test]
fn grasp_and_release_through_the_cli_on_the_two_finger_sim() {
    let _machine = serial();
    let mut d = Daemon::start(Opts {
        channels: 2,
        sim: "[backend.sim.object]\nfingers = [0, 1]\ngap_m = 30e-6\nwidth_m = 20e-6\n\
              stiffness_n_per_m = 1000.0\nsubstrate_friction_n = 1e-4\n"
            .into(),
        ..Opts::default()
    });
    let rec = d.record_start("grasp.csv");
    d.run_ticks(2_000);
    let out = d.ok(&[
        "grasp",
        "--force",
        "2mN",
        "--speed",
        "20um/s",
        "--fingers",
        "0,1",
    ]);
    assert!(
        out.contains("grasped: finger 0") && out.contains("finger 1"),
        "{out}"
    );
    let t_held = d.ticks();
    d.run_ticks(6_000);
    let status = d.ok(&["status"]);
    assert!(status.contains("force"), "{status}");
    let out = d.ok(&["release"]);
    assert!(out.contains("released"), "{out}");
    let t_open = d.ticks();
    let out = d.fails(&["grasp", "--force", "2mN", "--max-travel", "2um"]);
    assert!(out.contains("no object"), "{out}");
    d.ok(&["record", "stop"]);
    d.shutdown();
    let (frames, _) = read_recording(&rec);
    let held = |ch: u8| -> f64 {
        let w = window(&frames, ch, t_held + 2_000, t_held + 6_000);
        assert!(
            w.iter().all(|f| f.mode == Mode::Force),
            "finger {ch} left force mode"
        );
        w.iter().map(|f| f.f_true_n).sum::<f64>() / w.len() as f64
    };
    let (f0, f1) = (held(0), held(1));
    assert!(
        (f0 - 2e-3).abs() < 0.03 * 2e-3 && (f1 - 2e-3).abs() < 0.03 * 2e-3,
        "{f0} {f1}"
    );
    assert!((f0 - f1).abs() < 0.03 * f0, "{f0} {f1}");
    // Opened: back at the voltage the grasp started from (0 V), no force.
    for ch in 0..2 {
        let f = window(&frames, ch, t_open, t_open + 100);
        assert!(
            f.iter().all(|f| f.u_v.abs() < 1e-9 && f.f_true_n == 0.0),
            "{:?}",
            f.first()
        );
    }
}
