//! Writer, reader and crash behaviour of selfsense-record.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use selfsense_record::{
    ColumnReader, ColumnSpec, CsvRecorder, ReadError, RecordError, RecorderOptions, RecordingInfo,
    RecordingMeta, RecordingReader, TRUNCATED_WARNING,
};
use selfsense_telemetry::{events, Frame, Mode, COLUMNS};

fn info() -> RecordingInfo {
    RecordingInfo {
        experiment: "round-trip".into(),
        software_version: "test-1".into(),
        sample_rate_hz: 20_000.0,
        channels: vec![0, 1],
        config: "[loop]\nperiod_ns = 50000\n".into(),
    }
}

/// Frames with ordinary and extreme values, NaN and infinities where the reader allows them.
fn frames() -> Vec<Frame> {
    let extremes = [
        0.0,
        -0.0,
        f64::MIN_POSITIVE,
        5e-324,
        -5e-324,
        f64::MAX,
        f64::MIN,
        f64::EPSILON,
        0.1 + 0.2,
        1.0 / 3.0,
        -2.48019e-2,
        6.9e-7,
        1.2858e-3,
        123_456_789.123_456_78,
    ];
    let modes = Mode::ALL;
    let mut v = Vec::new();
    for i in 0..200u64 {
        let x = |k: usize| extremes[(i as usize + k) % extremes.len()];
        v.push(Frame {
            tick: i / 2,
            t_s: (i / 2) as f64 * 5e-5,
            channel: (i % 2) as u8,
            mode: modes[(i % 5) as usize],
            y_ref_m: if i % 3 == 0 { f64::NAN } else { x(1) },
            f_ref_n: if i % 4 == 0 { f64::NAN } else { x(9) },
            u_v: x(2),
            uo_v: x(3),
            y_hat_m: x(4),
            f_hat_n: x(5),
            y_hat_qs_m: x(6),
            y_true_m: match i % 5 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => f64::NEG_INFINITY,
                _ => x(7),
            },
            f_true_n: if i % 7 == 0 { f64::NAN } else { x(8) },
            dropped: if i == 150 { u32::MAX } else { (i % 3) as u32 },
            events: (i as u32).wrapping_mul(2_654_435_761),
        });
    }
    // The largest tick and channel.
    v.push(Frame {
        tick: u64::MAX,
        t_s: 1e300,
        channel: u8::MAX,
        ..Frame::EMPTY
    });
    v
}

fn same_bits(a: f64, b: f64) -> bool {
    (a.is_nan() && b.is_nan()) || a.to_bits() == b.to_bits()
}

fn assert_same(a: &Frame, b: &Frame) {
    assert_eq!((a.tick, a.channel, a.mode), (b.tick, b.channel, b.mode));
    assert_eq!((a.dropped, a.events), (b.dropped, b.events));
    let fa = [
        a.t_s,
        a.y_ref_m,
        a.u_v,
        a.uo_v,
        a.y_hat_m,
        a.f_hat_n,
        a.y_hat_qs_m,
        a.y_true_m,
        a.f_true_n,
    ];
    let fb = [
        b.t_s,
        b.y_ref_m,
        b.u_v,
        b.uo_v,
        b.y_hat_m,
        b.f_hat_n,
        b.y_hat_qs_m,
        b.y_true_m,
        b.f_true_n,
    ];
    for (k, (x, y)) in fa.iter().zip(fb).enumerate() {
        assert!(
            same_bits(*x, y),
            "tick {} float {k}: {x:e} != {y:e}",
            a.tick
        );
    }
}

fn read_all(path: &Path) -> Vec<Frame> {
    RecordingReader::open(path)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn round_trip_is_bit_exact_and_sidecar_has_final_counts() {
    for opts in [RecorderOptions::ATOMIC, RecorderOptions::APPEND] {
        let dir = tempfile::tempdir().unwrap();
        let fs_ = frames();
        let mut rec = CsvRecorder::create(dir.path(), "recording", &info(), opts).unwrap();
        rec.write_frames(&fs_).unwrap();
        let done = rec.finish().unwrap();
        assert_eq!(
            files_in(dir.path()),
            ["recording.csv", "recording.meta.json"]
        );
        let text = fs::read_to_string(&done.csv_path).unwrap();
        assert_eq!(text.lines().next().unwrap(), COLUMNS.join(","));
        assert!(text.ends_with('\n'));
        let back = read_all(&done.csv_path);
        assert_eq!(back.len(), fs_.len());
        for (a, b) in fs_.iter().zip(&back) {
            assert_same(a, b);
        }
        let meta = RecordingMeta::read(&done.meta_path).unwrap();
        assert_eq!(meta, done.meta);
        assert!(meta.complete);
        assert_eq!(meta.frames, fs_.len() as u64);
        assert_eq!(meta.ticks, u64::MAX); // ticks 0 ..= u64::MAX, saturating at u64 range
        let ring: u64 = fs_.iter().map(|f| u64::from(f.dropped)).sum();
        assert_eq!(meta.ring_dropped_frames, ring);
        assert_eq!(meta.dropped_frames, ring);
        assert_eq!(meta.config, info().config);
        assert_eq!(meta.channels, [0, 1]);
        assert_eq!(meta.sample_rate_hz, 20_000.0);
        assert_eq!(meta.columns, COLUMNS);
        assert!(meta.start_time_utc.ends_with('Z') && meta.end_time_utc.is_some());
    }
}

#[test]
fn floats_are_written_compactly() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = CsvRecorder::create(dir.path(), "r", &info(), RecorderOptions::ATOMIC).unwrap();
    rec.write_frame(&Frame {
        tick: 7,
        t_s: 3.5e-4,
        y_hat_m: 5.123e-6,
        u_v: -12.5,
        ..Frame::EMPTY
    })
    .unwrap();
    let done = rec.finish().unwrap();
    let text = fs::read_to_string(done.csv_path).unwrap();
    assert_eq!(
        text.lines().nth(1).unwrap(),
        "7,0.00035,0,off,nan,nan,-12.5,0.0,5.123e-6,0.0,0.0,nan,nan,0,0"
    );
}

#[test]
fn append_mode_refuses_an_existing_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = CsvRecorder::create(dir.path(), "r", &info(), RecorderOptions::APPEND).unwrap();
    rec.finish().unwrap();
    let e = CsvRecorder::create(dir.path(), "r", &info(), RecorderOptions::APPEND).unwrap_err();
    assert!(matches!(e, RecordError::Exists(_)), "{e}");
    // Issue 13, defect 7: an existing X.meta.json alone was overwritten. Now it blocks the
    // name too, and no CSV is created beside it.
    fs::write(dir.path().join("s.meta.json"), b"mine").unwrap();
    let e = CsvRecorder::create(dir.path(), "s", &info(), RecorderOptions::APPEND).unwrap_err();
    assert!(matches!(e, RecordError::Exists(_)), "{e}");
    assert_eq!(fs::read(dir.path().join("s.meta.json")).unwrap(), b"mine");
    assert!(!dir.path().join("s.csv").exists());
    assert!(matches!(
        CsvRecorder::create(dir.path(), "../x", &info(), RecorderOptions::APPEND),
        Err(RecordError::BadName(_))
    ));
}

#[test]
fn a_zero_flush_interval_writes_every_frame_out() {
    let dir = tempfile::tempdir().unwrap();
    let opts = RecorderOptions {
        flush_interval: Duration::ZERO,
        ..RecorderOptions::APPEND
    };
    let mut rec = CsvRecorder::create(dir.path(), "r", &info(), opts).unwrap();
    let path = rec.csv_path().to_owned();
    for (i, f) in frames().iter().take(20).enumerate() {
        rec.write_frame(f).unwrap();
        // Readable by another reader while the recording is open: header + i + 1 rows.
        assert_eq!(read_all(&path).len(), i + 1);
        assert_eq!(rec.status().frames_buffered, 0);
    }
    // With the default 1 s interval and a large buffer, rows wait in memory.
    let mut rec2 = CsvRecorder::create(dir.path(), "r2", &info(), RecorderOptions::APPEND).unwrap();
    rec2.write_frame(&frames()[0]).unwrap();
    assert_eq!(read_all(&dir.path().join("r2.csv")).len(), 0);
    assert_eq!(rec2.status().frames_buffered, 1);
    rec2.finish().unwrap();
    assert_eq!(read_all(&dir.path().join("r2.csv")).len(), 1);
    rec.finish().unwrap();
}

#[test]
fn atomic_mode_leaves_nothing_when_the_run_fails() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec =
        CsvRecorder::create(dir.path(), "recording", &info(), RecorderOptions::ATOMIC).unwrap();
    rec.write_frames(&frames()).unwrap();
    rec.flush().unwrap();
    // Partial files under hidden names only, never the final names.
    assert_eq!(
        files_in(dir.path()),
        [".recording.csv.partial", ".recording.meta.json.partial"]
    );
    drop(rec); // the run failed before finish
    assert!(files_in(dir.path()).is_empty());
    let rec =
        CsvRecorder::create(dir.path(), "recording", &info(), RecorderOptions::ATOMIC).unwrap();
    rec.abort();
    assert!(files_in(dir.path()).is_empty());
}

#[test]
fn dropping_an_append_recorder_keeps_rows_and_marks_sidecar_incomplete() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = CsvRecorder::create(dir.path(), "r", &info(), RecorderOptions::APPEND).unwrap();
    rec.write_frames(&frames()[..10]).unwrap();
    let start = RecordingMeta::read(&dir.path().join("r.meta.json")).unwrap();
    assert!(!start.complete && start.end_time_utc.is_none() && start.frames == 0);
    drop(rec);
    assert_eq!(read_all(&dir.path().join("r.csv")).len(), 10);
    let m = RecordingMeta::read(&dir.path().join("r.meta.json")).unwrap();
    assert!(!m.complete);
    assert_eq!(m.frames, 10);
}

#[test]
fn truncated_last_line_is_skipped_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = CsvRecorder::create(dir.path(), "r", &info(), RecorderOptions::ATOMIC).unwrap();
    let fs_ = frames();
    rec.write_frames(&fs_[..50]).unwrap();
    let done = rec.finish().unwrap();
    let text = fs::read(&done.csv_path).unwrap();
    // Cut in the middle of the last row, as a crash during write(2) would.
    fs::write(&done.csv_path, &text[..text.len() - 9]).unwrap();
    let mut r = RecordingReader::open(&done.csv_path).unwrap();
    let back: Vec<Frame> = r.by_ref().collect::<Result<_, _>>().unwrap();
    assert_eq!(back.len(), 49);
    for (a, b) in fs_.iter().zip(&back) {
        assert_same(a, b);
    }
    // (These frames hold extreme values on purpose: the reader lists them as anomalies too.)
    let cut: Vec<&String> = r
        .warnings()
        .iter()
        .filter(|w| w.contains(TRUNCATED_WARNING))
        .collect();
    assert_eq!(cut.len(), 1, "{:?}", r.warnings());
    assert!(cut[0].contains("line 51"), "{:?}", r.warnings());
    assert_eq!(r.anomalies().cut_lines, 1);
    assert!(
        r.warnings()
            .last()
            .is_some_and(|w| w.contains("ANOMALIES: 1 cut line(s) skipped")),
        "{:?}",
        r.warnings()
    );
    // A complete file has no cut line.
    fs::write(&done.csv_path, &text).unwrap();
    let mut r = RecordingReader::open(&done.csv_path).unwrap();
    assert_eq!(r.by_ref().count(), 50);
    assert!(!r.warnings().iter().any(|w| w.contains(TRUNCATED_WARNING)));
    assert_eq!(r.anomalies().cut_lines, 0);
}

/// Issue 13, defect 8: readers hid problems: a cut last line was skipped with a tracing
/// warning nothing printed, and `summary` accepted a 100-row gap with dropped = 0, a
/// duplicated tick, a stray channel 9 and U = 1e300. Each is now an anomaly: a warning (to
/// stderr through tracing, and in `warnings()`) and a count in `anomalies()`.
#[test]
fn the_reader_reports_cut_lines_gaps_duplicates_unknown_channels_and_non_physical_values() {
    let dir = tempfile::tempdir().unwrap();
    let one = RecordingInfo {
        channels: vec![0],
        ..info()
    };
    let mut rec = CsvRecorder::create(dir.path(), "r", &one, RecorderOptions::APPEND).unwrap();
    let row = |tick: u64| Frame {
        tick,
        t_s: tick as f64 * 5e-5,
        channel: 0,
        mode: Mode::Observe,
        u_v: 10.0,
        ..Frame::EMPTY
    };
    let mut frames: Vec<Frame> = (0..1000).map(row).collect();
    frames.push(row(1100)); // 100 rows gone, dropped 0
    let mut drop_counted = row(1200);
    drop_counted.dropped = 99; // 99 gone and counted: not an anomaly
    frames.push(drop_counted);
    frames.push(row(1201));
    frames.push(row(1201)); // duplicated tick
    let mut stray = row(1202);
    stray.channel = 9; // not in the sidecar
    frames.push(stray);
    frames.push(row(1202));
    let mut wild = row(1203);
    wild.u_v = 1e300; // not physical
    frames.push(wild);
    frames.push(row(1204));
    rec.write_frames(&frames).unwrap();
    let done = rec.finish().unwrap();
    let text = fs::read(&done.csv_path).unwrap();
    fs::write(&done.csv_path, &text[..text.len() - 5]).unwrap(); // cut the last row
    let mut r = RecordingReader::open(&done.csv_path).unwrap();
    let back: Vec<Frame> = r.by_ref().collect::<Result<_, _>>().unwrap();
    assert_eq!(back.len(), frames.len() - 1);
    let a = r.anomalies();
    assert_eq!(a.cut_lines, 1, "{a:?}");
    assert_eq!((a.gaps, a.missing_frames), (1, 100), "{a:?}");
    assert_eq!(a.duplicated_rows, 1, "{a:?}");
    assert_eq!(a.unknown_channel_rows, 1, "{a:?}");
    assert_eq!(a.non_physical_rows, 1, "{a:?}");
    let w = r.warnings().join("\n");
    assert!(w.contains("100 frame(s) missing before tick 1100"), "{w}");
    assert!(w.contains("tick 1201 channel 0 repeats"), "{w}");
    assert!(
        w.contains("channel 9 is not one of the sidecar's channels [0]"),
        "{w}"
    );
    assert!(w.contains("'u_v': 1e300 V is not physical"), "{w}");
    assert!(
        w.contains("ANOMALIES: 1 cut line(s) skipped, 100 frame(s) missing in 1 gap(s)"),
        "{w}"
    );
}

const HEADER: &str =
    "tick,t_s,channel,mode,y_ref_m,f_ref_n,u_v,uo_v,y_hat_m,f_hat_n,y_hat_qs_m,y_true_m,f_true_n,dropped,events";
const ROW: &str = "0,0.0,0,observe,nan,nan,1.0,-0.2,1e-6,0.0,1e-6,nan,nan,0,0";

fn reader_error(text: &str) -> ReadError {
    match RecordingReader::from_reader(text.as_bytes(), "rec.csv") {
        Err(e) => e,
        Ok(r) => r
            .into_iter()
            .find_map(Result::err)
            .expect("expected an error"),
    }
}

#[test]
fn every_recording_error_says_where() {
    let row2 = |a: &str, b: &str| format!("{HEADER}\n{ROW}\n{}\n", ROW.replacen(a, b, 1));
    let cases: Vec<(String, &str)> = vec![
        (String::new(), "rec.csv: no header line"),
        (
            HEADER.replace(",uo_v", "") + "\n",
            "rec.csv: line 1: missing column 'uo_v'",
        ),
        (
            HEADER.replace("u_v", "u") + "\n",
            "missing column 'u_v'; found 'u' without a unit suffix",
        ),
        (
            HEADER.replace("y_hat_m", "y_hat_um") + "\n",
            "missing column 'y_hat_m'; found 'y_hat_um' in other units",
        ),
        (
            HEADER.replace("tick,t_s", "t_s,tick") + "\n",
            "line 1: header column 1 is 't_s', expected 'tick'",
        ),
        (
            format!("{HEADER},extra\n"),
            "line 1: header column 16 is 'extra', expected ''",
        ),
        (
            format!("{HEADER},tick\n"),
            "line 1: column 'tick' appears twice",
        ),
        (
            row2("observe,", "observe,,"),
            "line 3: 16 cells, the header has 15",
        ),
        (row2(",1.0,", ",,"), "line 3, column 'u_v': empty cell"),
        (
            row2(",-0.2,", ",-0.2x,"),
            "line 3, column 'uo_v': cannot read '-0.2x' as a number",
        ),
        (
            row2(",1.0,", ",nan,"),
            "line 3, column 'u_v': 'nan' is not allowed here",
        ),
        (
            row2(",1e-6,0.0,", ",inf,0.0,"),
            "line 3, column 'y_hat_m': 'inf' is not allowed here",
        ),
        (
            row2("observe", "Observe"),
            "line 3, column 'mode': cannot read 'Observe' as a mode",
        ),
        (
            row2("0,0.0,0,", "0,0.0,256,"),
            "line 3, column 'channel': cannot read '256' as an unsigned integer",
        ),
        (
            row2("0,0.0,0,", "-1,0.0,0,"),
            "line 3, column 'tick': cannot read '-1'",
        ),
        (
            format!("{HEADER}\n{}\n{ROW}\n", ROW.replacen("0,0.0", "1,0.5", 1)),
            "line 3, column 'tick': 0 does not come after the previous row's 1",
        ),
        (
            format!("{HEADER}\n{}\n{ROW}\n", ROW.replacen("0,0.0", "0,0.5", 1)),
            "line 3, column 't_s': 0 does not come after the previous row's 0.5",
        ),
        (format!("{HEADER}\n\u{0}\u{ff}\n"), "rec.csv: line 2"),
    ];
    for (text, want) in cases {
        let msg = reader_error(&text).to_string();
        assert!(msg.contains(want), "got {msg:?}, want {want:?}");
    }
    // A recording made before force control (no f_ref_n) still reads, its force
    // reference NaN; the same row in it.
    let v1 = format!(
        "{}\n{}\n",
        HEADER.replace(",f_ref_n", ""),
        ROW.replacen(",nan,nan,", ",nan,", 1)
    );
    let frames: Vec<_> = RecordingReader::from_reader(v1.as_bytes(), "v1.csv")
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(frames.len(), 1);
    assert!(frames[0].f_ref_n.is_nan() && frames[0].u_v == 1.0 && frames[0].uo_v == -0.2);
    // NaN is allowed in the NaN columns (the row above has nan in all of them).
    let ok = format!("{HEADER}\n{ROW}\n");
    let r = RecordingReader::from_reader(ok.as_bytes(), "ok.csv").unwrap();
    assert_eq!(r.count(), 1);
    // ... and in the estimates on a row that records the observer's divergence (NON_FINITE),
    // but not on other rows.
    let diverged = ROW.replace(",1e-6,0.0,1e-6,", ",nan,-inf,nan,");
    let flagged = format!("{},{}", &diverged[..diverged.len() - 2], events::NON_FINITE);
    let text = format!("{HEADER}\n{flagged}\n");
    let back: Vec<Frame> = RecordingReader::from_reader(text.as_bytes(), "f.csv")
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert!(back[0].y_hat_m.is_nan() && back[0].f_hat_n == f64::NEG_INFINITY);
    let msg = reader_error(&format!("{HEADER}\n{diverged}\n")).to_string();
    assert!(
        msg.contains("line 2, column 'y_hat_m': 'nan' is not allowed"),
        "{msg}"
    );
    let binary = [HEADER.as_bytes(), b"\n0,\xff\xfe\n"].concat();
    let e = RecordingReader::from_reader(&binary[..], "b.csv")
        .unwrap()
        .next()
        .unwrap()
        .unwrap_err();
    assert!(matches!(e, ReadError::InvalidUtf8 { line: 2, .. }), "{e}");
    let long = format!("{HEADER}\n{}\n", "1".repeat(100_000));
    let e = reader_error(&long);
    assert!(matches!(e, ReadError::LineTooLong { line: 2, .. }), "{e}");
}

#[test]
fn column_reader_maps_names_and_reports_errors() {
    let specs = || {
        vec![
            ColumnSpec::required("t_s").increasing(),
            ColumnSpec::required("u_v"),
            ColumnSpec::optional("y_ref_m").allow_non_finite(),
            ColumnSpec::optional("f_ext_n"),
        ]
    };
    // Other columns, any order, CRLF, blank trailing line.
    let text = "note,u_v,t_s,y_ref_m\r\nx,1.5,0.0,nan\r\ny,-2,0.001,2e-6\r\n\r\n";
    let mut r = ColumnReader::from_reader(text.as_bytes(), "in.csv", specs()).unwrap();
    assert!(r.has(0) && r.has(2) && !r.has(3));
    let rows: Vec<Vec<f64>> = r.by_ref().collect::<Result<_, _>>().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[1][..3], [0.001, -2.0, 2e-6]);
    assert!(rows[0][2].is_nan() && rows[0][3].is_nan() && rows[1][3].is_nan());

    let err = |text: &str| -> String {
        match ColumnReader::from_reader(text.as_bytes(), "in.csv", specs()) {
            Err(e) => e.to_string(),
            Ok(mut r) => r.find_map(Result::err).unwrap().to_string(),
        }
    };
    let cases = [
        ("t_s,U\n", "in.csv: line 1: missing column 'u_v'"),
        (
            "T_S,u_v\n",
            "missing column 't_s'; found 'T_S': column names are lower case",
        ),
        ("t_ms,u_v\n", "found 't_ms' in other units"),
        (
            "t_s,u_v\n0,1\n0,2\n",
            "line 3, column 't_s': 0 does not come after",
        ),
        ("t_s,u_v\n0,1\n1,\n", "line 3, column 'u_v': empty cell"),
        (
            "t_s,u_v\n0,NaN\n",
            "line 2, column 'u_v': 'NaN' is not allowed",
        ),
        ("t_s,u_v\n0,1,2\n", "line 2: 3 cells, the header has 2"),
        (
            "t_s,u_v\n0,1 V\n",
            "line 2, column 'u_v': cannot read '1 V' as a number",
        ),
    ];
    for (text, want) in cases {
        let msg = err(text);
        assert!(msg.contains(want), "got {msg:?}, want {want:?}");
    }
}

// ---- Crash and disk-full behaviour, in child processes -------------------------------------

const CHILD_ENV: &str = "SELFSENSE_RECORD_CHILD";

fn child(case: &str, dir: &Path, shell_prefix: &str) -> Command {
    let exe = std::env::current_exe().unwrap();
    let mut c = Command::new("sh");
    c.arg("-c")
        .arg(format!(
            "{shell_prefix} exec \"$0\" --exact child_process_entry --include-ignored --nocapture --test-threads=1"
        ))
        .arg(exe)
        .env(CHILD_ENV, case)
        .env("SELFSENSE_RECORD_DIR", dir);
    c
}

/// Not a test of its own: the body of the child processes of the tests below.
#[test]
#[ignore = "run as a child process by the crash and disk-full tests"]
fn child_process_entry() {
    let Ok(case) = std::env::var(CHILD_ENV) else {
        return;
    };
    let dir = PathBuf::from(std::env::var("SELFSENSE_RECORD_DIR").unwrap());
    let fs_ = frames();
    match case.as_str() {
        "crash" => {
            let opts = RecorderOptions {
                flush_interval: Duration::from_secs(3600),
                ..RecorderOptions::APPEND
            };
            let mut rec = CsvRecorder::create(&dir, "recording", &info(), opts).unwrap();
            rec.write_frames(&fs_[..120]).unwrap();
            rec.flush().unwrap();
            rec.write_frames(&fs_[120..]).unwrap(); // buffered, lost by kill -9
            fs::write(dir.join("ready"), b"").unwrap();
            std::thread::sleep(Duration::from_secs(120));
            std::process::exit(3);
        }
        "full-atomic" | "full-append" => {
            let atomic = case == "full-atomic";
            let opts = RecorderOptions {
                buffer_bytes: 1000,
                ..if atomic {
                    RecorderOptions::ATOMIC
                } else {
                    RecorderOptions::APPEND
                }
            };
            let info = RecordingInfo {
                config: String::new(),
                ..info()
            };
            let mut rec = CsvRecorder::create(&dir, "recording", &info, opts).unwrap();
            let mut first_err = None;
            let mut stopped = 0;
            for _ in 0..20 {
                for f in &fs_ {
                    match rec.write_frame(f) {
                        Ok(()) => {}
                        Err(RecordError::Stopped) => stopped += 1,
                        Err(e) => {
                            assert!(first_err.is_none());
                            first_err = Some(e);
                        }
                    }
                }
            }
            let e = first_err.expect("the file size limit must make a write fail");
            assert!(matches!(e, RecordError::Io { op: "write", .. }), "{e}");
            let st = rec.status();
            assert!(st.error.is_some() && stopped > 0);
            assert!(st.writer_dropped_frames >= stopped);
            assert_eq!(
                st.frames_written + st.writer_dropped_frames,
                20 * fs_.len() as u64
            );
            let r = rec.finish();
            assert!(matches!(r, Err(RecordError::Incomplete { .. })), "{r:?}");
            if atomic {
                assert!(files_in(&dir).is_empty(), "{:?}", files_in(&dir));
            } else {
                let m = RecordingMeta::read(&dir.join("recording.meta.json")).unwrap();
                assert!(!m.complete && m.error.is_some());
                assert_eq!(m.writer_dropped_frames, st.writer_dropped_frames);
                // What reached the disk is readable (a cut last line is tolerated).
                let n = RecordingReader::open(&dir.join("recording.csv"))
                    .unwrap()
                    .collect::<Result<Vec<_>, _>>()
                    .unwrap()
                    .len() as u64;
                assert!(n > 0);
                assert_eq!(n, st.frames_written);
            }
            fs::write(dir.join("../child-ok"), case.as_bytes()).unwrap();
        }
        other => panic!("unknown child case {other}"),
    }
}

#[test]
fn kill_9_loses_only_unflushed_rows() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = child("crash", dir.path(), "")
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let ready = dir.path().join("ready");
    let mut waited = 0;
    while !ready.exists() {
        assert!(
            c.try_wait().unwrap().is_none(),
            "child ended early; run with --nocapture"
        );
        std::thread::sleep(Duration::from_millis(20));
        waited += 1;
        assert!(waited < 3000, "child never got ready");
    }
    c.kill().unwrap(); // SIGKILL
    c.wait().unwrap();
    let back = read_all(&dir.path().join("recording.csv"));
    assert_eq!(back.len(), 120);
    for (a, b) in frames().iter().zip(&back) {
        assert_same(a, b);
    }
    let m = RecordingMeta::read(&dir.path().join("recording.meta.json")).unwrap();
    assert!(!m.complete && m.end_time_utc.is_none());
}

fn disk_full(case: &str) {
    // RLIMIT_FSIZE makes write(2) fail with EFBIG past a few KiB (SIGXFSZ ignored), like a
    // full disk.
    let outer = tempfile::tempdir().unwrap();
    let dir = outer.path().join("run");
    fs::create_dir(&dir).unwrap();
    let out = child(case, &dir, "trap '' XFSZ; ulimit -f 16;")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "child failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        fs::read(outer.path().join("child-ok")).unwrap(),
        case.as_bytes()
    );
}

#[test]
fn disk_full_in_atomic_mode_leaves_nothing() {
    disk_full("full-atomic");
}

#[test]
fn disk_full_in_append_mode_stops_counts_drops_and_records_the_error() {
    disk_full("full-append");
}
