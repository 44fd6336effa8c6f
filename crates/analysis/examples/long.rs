//! Measures writing, reading, summarising and plotting a long recording:
//! `cargo run --release -p selfsense-analysis --example long -- SECONDS DIR`.
use std::time::Instant;

use selfsense_analysis::{plot_recording, summarize_recording, MetricsSpec, StepWindow};
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo, RecordingReader};
use selfsense_telemetry::{Frame, Mode};

fn main() {
    let mut a = std::env::args().skip(1);
    let secs: f64 = a.next().and_then(|s| s.parse().ok()).unwrap_or(60.0);
    let dir = std::path::PathBuf::from(a.next().unwrap_or_else(|| "/tmp/long".into()));
    std::fs::create_dir_all(&dir).unwrap();
    let info = RecordingInfo {
        experiment: format!("{secs} s at 20 kHz"),
        software_version: "example".into(),
        sample_rate_hz: 20_000.0,
        channels: vec![0],
        config: String::new(),
    };
    let n = (secs * 20_000.0) as u64;
    let t = Instant::now();
    let mut rec = CsvRecorder::create(&dir, "recording", &info, RecorderOptions::ATOMIC).unwrap();
    for k in 0..n {
        let ts = k as f64 * 5e-5;
        let r = if ((ts / 10.0) as u64) & 1 == 0 {
            0.0
        } else {
            5e-6
        };
        let y = r + 1e-7 * (ts * 37.0).sin();
        rec.write_frame(&Frame {
            tick: k,
            t_s: ts,
            channel: 0,
            mode: Mode::Control,
            y_ref_m: r,
            f_ref_n: f64::NAN,
            u_v: y * 7e6,
            uo_v: -y * 1.3e6,
            y_hat_m: y + 1e-8 * ((k % 97) as f64 / 97.0),
            f_hat_n: 1e-5 * (ts * 3.0).sin(),
            y_hat_qs_m: 0.99 * y,
            y_true_m: y,
            f_true_n: 1e-5 * (ts * 3.0).sin(),
            dropped: 0,
            events: 0,
        })
        .unwrap();
    }
    let csv = rec.finish().unwrap().csv_path;
    let w = t.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&csv).unwrap().len();
    println!(
        "write: {n} rows, {bytes} bytes, {w:.1} s ({:.2} Mrows/s)",
        n as f64 / w / 1e6
    );
    let t = Instant::now();
    let m = RecordingReader::open(&csv).unwrap().count();
    let r = t.elapsed().as_secs_f64();
    println!(
        "read: {m} rows, {r:.1} s ({:.2} Mrows/s)",
        m as f64 / r / 1e6
    );
    let t = Instant::now();
    let spec = MetricsSpec {
        steps: vec![StepWindow {
            t_start_s: 10.0,
            t_end_s: 20.0 - 1e-4,
            from_m: 0.0,
            to_m: 5e-6,
            steady_s: None,
        }],
        error_windows: vec![],
    };
    let s = summarize_recording(&csv, spec, 0.0).unwrap();
    println!(
        "summary: {:.1} s, ticks {}",
        t.elapsed().as_secs_f64(),
        s.ticks
    );
    let t = Instant::now();
    let files = plot_recording(&csv, &dir).unwrap();
    println!(
        "plot: {} files, {:.1} s",
        files.len(),
        t.elapsed().as_secs_f64()
    );
}
