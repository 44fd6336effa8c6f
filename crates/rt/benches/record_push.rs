//! What the tick pays for its bookkeeping: one timing record plus one telemetry push.
//! Run with `cargo bench -p selfsense-rt --bench record_push`.
// criterion's macros generate undocumented functions.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use selfsense_rt::clock::VirtualClock;
use selfsense_rt::pacer::{Pacer, TickInfo};
use selfsense_rt::ring::{command_mailbox, telemetry_ring};
use selfsense_rt::stats::{histogram, loop_stats};

/// A telemetry frame of realistic size (2 channels of 6 f64 plus header: 112 bytes).
#[derive(Clone, Copy, Default)]
#[allow(dead_code)]
struct Frame {
    tick: u64,
    dropped_before: u64,
    channels: [[f64; 6]; 2],
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("rt");

    let (mut w, _r) = histogram();
    let mut v = 1_000u64;
    g.bench_function("histogram_record", |b| {
        b.iter(|| {
            v = v
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            w.record(black_box(v >> 45));
        })
    });

    let (mut rec, _rd) = loop_stats(50_000);
    let (mut tx, mut rx) = telemetry_ring::<Frame>(4096);
    let mut info = TickInfo {
        lateness_ns: 3_000,
        ..TickInfo::default()
    };
    g.bench_function("record_tick_plus_push_pop", |b| {
        b.iter(|| {
            info.ticks += 1;
            info.lateness_ns = 2_000 + (info.ticks & 1023);
            rec.record_tick(black_box(&info), black_box(11_000));
            let _ = tx.push_stamped(|d| Frame {
                tick: info.ticks,
                dropped_before: d,
                ..Frame::default()
            });
            black_box(rx.pop());
        })
    });

    let (mut full_tx, _full_rx) = telemetry_ring::<Frame>(1);
    let _ = full_tx.push(Frame::default());
    g.bench_function("push_when_full_counts_drop", |b| {
        b.iter(|| black_box(full_tx.push(black_box(Frame::default()))))
    });

    let (_ctx, mut crx) = command_mailbox::<u32>(64);
    g.bench_function("mailbox_drain_empty", |b| {
        b.iter(|| {
            black_box(crx.drain(4, |c| {
                black_box(c);
            }))
        })
    });

    let mut pacer = Pacer::new(VirtualClock::new(0), 50_000).unwrap();
    g.bench_function("pacer_wait_virtual", |b| {
        b.iter(|| black_box(pacer.wait().unwrap()))
    });

    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
