//! The live scope's stream (issue 15): the real `selfsensed` on the simulated plant, a
//! `scope` subscriber on its socket, and the recording of the same ticks to compare with.
//! No timing is asserted: waits count loop ticks and batches.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::time::Duration;

use common::{read_recording, serial, Daemon, Opts};
use selfsense_proto::scope::ScopeBatch;
use selfsense_proto::{Payload, ServerMessage};
use selfsense_telemetry::{Frame, Mode};

/// A two-channel daemon recording `name` (in its directory).
fn two_channels_recording(name: &str) -> (Daemon, std::path::PathBuf) {
    let d = Daemon::start(Opts {
        channels: 2,
        ..Opts::default()
    });
    let rec = d.record_start(name);
    (d, rec)
}

fn subscribe(d: &Daemon, bucket_ticks: u32) -> (UnixStream, BufReader<UnixStream>) {
    let mut s = UnixStream::connect(&d.socket).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    writeln!(
        s,
        r#"{{"v":1,"cmd":"scope","bucket_ticks":{bucket_ticks}}}"#
    )
    .unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    match ServerMessage::decode(line.trim_end().as_bytes()).expect("an answer") {
        ServerMessage::Response {
            outcome:
                Ok(Payload::Scoping {
                    bucket_ticks: b,
                    sample_rate_hz,
                    channels,
                }),
            ..
        } => {
            assert_eq!((b, sample_rate_hz, channels), (bucket_ticks, 20_000.0, 2));
        }
        other => panic!("scope answered {other:?}"),
    }
    (s, r)
}

fn next_batch(r: &mut BufReader<UnixStream>) -> ScopeBatch {
    let mut line = String::new();
    assert!(r.read_line(&mut line).unwrap() > 0, "the stream ended");
    match ServerMessage::decode(line.trim_end().as_bytes()).expect("a message") {
        ServerMessage::Scope(b) => *b,
        other => panic!("expected a scope batch, got {other:?}"),
    }
}

fn extrema(frames: &[&Frame], get: impl Fn(&Frame) -> f64) -> (f64, f64) {
    let vals: Vec<f64> = frames
        .iter()
        .map(|f| get(f))
        .filter(|v| !v.is_nan())
        .collect();
    let lo = vals.iter().copied().fold(f64::NAN, f64::min);
    let hi = vals.iter().copied().fold(f64::NAN, f64::max);
    (lo, hi)
}

/// Each bucket holds exactly the minimum and maximum of every tick the recording has for it:
/// a 10 V step's 581 Hz ringing (two channels at 20 kHz) and a control step, bucket by bucket.
#[test]
fn scope_buckets_hold_every_ticks_extrema_as_the_recording_has_them() {
    let _g = serial();
    let (d, rec) = two_channels_recording("scope.csv");
    let (_s, mut r) = subscribe(&d, 20);
    // A reader of its own, so that the stream is read while the commands run.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut batches = Vec::new();
            while !stop.load(std::sync::atomic::Ordering::Acquire) {
                batches.push(next_batch(&mut r));
            }
            batches
        })
    };
    d.ok(&["mode", "observe"]);
    d.ok(&["ref", "10V"]);
    d.run_ticks(2_000);
    d.ok(&["mode", "control"]);
    d.ok(&["ref", "step", "4um"]);
    d.run_ticks(2_000);
    d.ok(&["record", "stop"]);
    stop.store(true, std::sync::atomic::Ordering::Release);
    let batches = reader.join().expect("the reader");
    let (frames, _) = read_recording(&rec);
    let status = d.status();
    assert_eq!(status["telemetry_dropped"], 0, "{status}");

    let first_rec = frames.first().expect("a recording").tick;
    let end_rec = frames.last().expect("a recording").tick + 1;
    let mut compared = 0;
    let mut ringing = 0.0f64;
    let mut control = 0;
    for b in &batches {
        assert_eq!(b.bucket_ticks, 20);
        assert_eq!(b.first_tick % 20, 0);
        assert_eq!(b.frames_dropped, 0);
        assert_eq!(b.channels.len(), 2);
        for (ch, c) in b.channels.iter().enumerate() {
            assert_eq!(usize::from(c.channel), ch);
            assert!(c.is_consistent(b.buckets as usize));
            for i in 0..b.buckets as usize {
                let t0 = b.first_tick + i as u64 * 20;
                let window: Vec<&Frame> = frames
                    .iter()
                    .filter(|f| usize::from(f.channel) == ch && f.tick >= t0 && f.tick < t0 + 20)
                    .collect();
                // Only buckets the recording covers from end to end. Within them a window
                // may hold fewer than 20 frames: the periods an overrun skipped have no tick
                // (a loaded machine skips some right after a command, where the step rings),
                // and the bucket holds the extrema of the ticks there were.
                if t0 < first_rec || t0 + 20 > end_rec || window.is_empty() {
                    continue;
                }
                let check = |name: &str, m: &selfsense_proto::scope::MinMax, want: (f64, f64)| {
                    let got = (m.min[i], m.max[i]);
                    let same = |a: f64, b: f64| a == b || (a.is_nan() && b.is_nan());
                    assert!(
                        same(got.0, want.0) && same(got.1, want.1),
                        "channel {ch} bucket at tick {t0}: {name} {got:?} != recording {want:?}"
                    );
                };
                check("y_hat", &c.y_hat_m, extrema(&window, |f| f.y_hat_m));
                check("F_hat", &c.f_hat_n, extrema(&window, |f| f.f_hat_n));
                check("U", &c.u_v, extrema(&window, |f| f.u_v));
                check("y_true", &c.y_true_m, extrema(&window, |f| f.y_true_m));
                check("F_true", &c.f_true_n, extrema(&window, |f| f.f_true_n));
                check(
                    "y_ref",
                    &c.y_ref_m,
                    extrema(&window, |f| {
                        if f.mode == Mode::Control {
                            f.y_ref_m
                        } else {
                            f64::NAN
                        }
                    }),
                );
                check(
                    "F_ref",
                    &c.f_ref_n,
                    extrema(&window, |f| {
                        if f.mode == Mode::Force {
                            f.f_ref_n
                        } else {
                            f64::NAN
                        }
                    }),
                );
                let last = window.last().unwrap();
                assert_eq!(c.mode[i], last.mode);
                assert_eq!(c.events[i], window.iter().fold(0, |e, f| e | f.events));
                if c.mode[i] == Mode::Observe {
                    ringing = ringing.max(c.y_hat_m.max[i] - c.y_hat_m.min[i]);
                } else if c.mode[i] == Mode::Control {
                    control += 1;
                }
                compared += 1;
            }
        }
    }
    let lost: u64 = batches.iter().map(|b| b.batches_dropped).sum();
    assert!(compared > 0, "no bucket compared");
    // A reader that kept up (a loaded machine can make this test's own reader lag and lose
    // batches, counted) saw the step's ringing, within one 1 ms bucket y_hat spanning more
    // than 0.5 um, and the control step.
    if lost == 0 {
        assert!(compared >= 300, "only {compared} buckets compared");
        assert!(ringing > 0.5e-6, "largest y_hat span in a bucket {ringing}");
        assert!(control > 0, "no bucket in control");
    } else {
        eprintln!("the reader lost {lost} batches: {compared} buckets compared");
    }

    // Stop, then bad input: each its error, the connection usable.
    let mut s = UnixStream::connect(&d.socket).unwrap();
    let mut rr = BufReader::new(s.try_clone().unwrap());
    for (line, code, text) in [
        (
            r#"{"v":1,"cmd":"scope","bucket_ticks":5}"#,
            "bad-value",
            "10 to 20000",
        ),
        (
            r#"{"v":1,"cmd":"scope","bucket_ticks":20001}"#,
            "bad-value",
            "out of range",
        ),
        (
            r#"{"v":1,"cmd":"scope","bucket_ticks":-1}"#,
            "bad-field",
            "bucket_ticks",
        ),
        (
            r#"{"v":1,"cmd":"scope","bucket_ticks":"1ms"}"#,
            "bad-field",
            "integer",
        ),
        (r#"{"v":1,"cmd":"scope"}"#, "missing-field", "bucket_ticks"),
        (
            r#"{"v":1,"cmd":"scope","bucket_ticks":20,"rate_hz":5}"#,
            "unknown-field",
            "rate_hz",
        ),
    ] {
        writeln!(s, "{line}").unwrap();
        let mut a = String::new();
        rr.read_line(&mut a).unwrap();
        let v: serde_json::Value = serde_json::from_str(&a).unwrap();
        assert_eq!(v["error"]["code"], code, "{line}: {v}");
        assert!(
            v["error"]["message"].as_str().unwrap().contains(text),
            "{line}: {v}"
        );
    }
    writeln!(s, r#"{{"v":1,"cmd":"scope","bucket_ticks":0}}"#).unwrap();
    let mut a = String::new();
    rr.read_line(&mut a).unwrap();
    assert!(a.contains(r#""kind":"scoping","bucket_ticks":0"#), "{a}");
}

/// A subscriber that does not read loses its own batches (counted); the loop's telemetry
/// loses nothing and the recording has every tick.
#[test]
fn a_scope_that_does_not_read_never_costs_the_telemetry_a_frame() {
    let _g = serial();
    let (d, rec) = two_channels_recording("slow.csv");
    let (_s, mut r) = subscribe(&d, 10);
    // 2 s of loop time with nobody reading: the socket's buffer fills, then the queue.
    d.run_ticks(40_000);
    let mut dropped = None;
    for _ in 0..200 {
        let mut line = String::new();
        if r.read_line(&mut line).unwrap_or(0) == 0 {
            break; // cut off by the daemon's write timeout
        }
        if let Ok(ServerMessage::Scope(b)) = ServerMessage::decode(line.trim_end().as_bytes()) {
            if b.batches_dropped > 0 {
                dropped = Some(b.batches_dropped);
                break;
            }
        }
    }
    d.ok(&["record", "stop"]);
    let (frames, _) = read_recording(&rec);
    common::assert_ticks_accounted(&frames, 2);
    assert_eq!(frames.iter().map(|f| u64::from(f.dropped)).sum::<u64>(), 0);
    assert_eq!(d.status()["telemetry_dropped"], 0);
    // The daemon counted the batches it dropped for this reader, or cut it off (its 2 s
    // write timeout); either way the loop's frames all went through.
    eprintln!("batches dropped for the slow reader: {dropped:?}");
}

/// The CLI's scope refuses what it cannot serve safely, before it listens.
#[test]
fn scope_cli_refuses_other_addresses_and_bad_buckets() {
    let _g = serial();
    let d = Daemon::start(Opts::default());
    let e = d.fails(&["scope", "--listen", "0.0.0.0:8765"]);
    assert!(e.contains("loopback"), "{e}");
    let e = d.fails(&["scope", "--listen", "127.0.0.1:0", "--bucket", "100us"]);
    assert!(e.contains("2 ticks") && e.contains("10 to 20000"), "{e}");
    let e = d.fails(&["scope", "--listen", "127.0.0.1:0", "--bucket", "5"]);
    assert!(e.contains("--bucket"), "{e}");
}
