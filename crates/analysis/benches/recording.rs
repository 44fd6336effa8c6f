//! Throughput of the recorder, the reader and the metrics, in frames per second.
//!
//! The daemon needs 20 kHz per channel; the offline runner wants an hour (72 million frames)
//! in minutes. `cargo bench -p selfsense-analysis`.
// criterion's macros generate undocumented functions.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use selfsense_analysis::{Metrics, MetricsSpec, StepWindow, Window};
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo, RecordingReader};
use selfsense_telemetry::{Frame, Mode};

const N: u64 = 100_000;

fn frames() -> Vec<Frame> {
    (0..N)
        .map(|k| {
            let t = k as f64 * 5e-5;
            let y = 5e-6 * (1.0 - (-t / 0.01).exp());
            Frame {
                tick: k,
                t_s: t,
                channel: 0,
                mode: Mode::Control,
                y_ref_m: 5e-6,
                f_ref_n: f64::NAN,
                u_v: 7.246_376_811_594_203 * y / 1e-6,
                uo_v: -0.189_65 * 7.246_376_811_594_203 * y / 1e-6,
                y_hat_m: y * (1.0 + 1e-4 * (k as f64).sin()),
                f_hat_n: 1e-6 * (k as f64 * 0.37).cos(),
                y_hat_qs_m: 0.99 * y,
                y_true_m: y,
                f_true_n: 0.0,
                dropped: 0,
                events: 0,
            }
        })
        .collect()
}

fn info() -> RecordingInfo {
    RecordingInfo {
        experiment: "bench".into(),
        software_version: "bench".into(),
        sample_rate_hz: 20_000.0,
        channels: vec![0],
        config: String::new(),
    }
}

fn bench(c: &mut Criterion) {
    let fs = frames();
    let dir = tempfile::tempdir().unwrap();
    let mut g = c.benchmark_group("record");
    g.throughput(Throughput::Elements(N));
    g.sample_size(10);
    g.bench_function("write_frame", |b| {
        b.iter(|| {
            let mut rec =
                CsvRecorder::create(dir.path(), "w", &info(), RecorderOptions::ATOMIC).unwrap();
            for f in &fs {
                rec.write_frame(black_box(f)).unwrap();
            }
            rec.finish().unwrap()
        })
    });
    let mut rec = CsvRecorder::create(dir.path(), "r", &info(), RecorderOptions::ATOMIC).unwrap();
    rec.write_frames(&fs).unwrap();
    let csv = rec.finish().unwrap().csv_path;
    eprintln!(
        "{} bytes per row",
        std::fs::metadata(&csv).unwrap().len() / N
    );
    g.bench_function("read_frame", |b| {
        b.iter(|| {
            let mut n = 0.0;
            for f in RecordingReader::open(&csv).unwrap() {
                n += black_box(f.unwrap()).y_hat_m;
            }
            n
        })
    });
    let spec = MetricsSpec {
        steps: vec![StepWindow {
            t_start_s: 0.0,
            t_end_s: 5.0,
            from_m: 0.0,
            to_m: 5e-6,
            steady_s: None,
        }],
        error_windows: vec![Window {
            name: "all".into(),
            t_start_s: 0.0,
            t_end_s: 5.0,
        }],
    };
    g.bench_function("metrics_push", |b| {
        b.iter(|| {
            let mut m = Metrics::new(spec.clone()).unwrap();
            for f in &fs {
                m.push(black_box(f));
            }
            m.finish(0.0)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
