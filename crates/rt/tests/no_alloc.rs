//! The tick path allocates nothing: pacer bookkeeping, timing records, telemetry push and
//! pop (including the drop path), mailbox drain, and the whole `run_loop`, over 100 000
//! ticks on the virtual clock. A counting global allocator (the safe `stats_alloc` wrapper
//! of the system allocator) sees every allocation in this process, so any allocation by the
//! code under test, on any thread, fails the test. This binary holds one test so that no
//! other test allocates meanwhile.

use std::alloc::System;

use selfsense_rt::clock::VirtualClock;
use selfsense_rt::pacer::{Pacer, TickInfo};
use selfsense_rt::ring::{command_mailbox, telemetry_ring};
use selfsense_rt::runner::{run_loop, FnTask, LoopControl, LoopExit, TickControl};
use selfsense_rt::stats::{histogram, loop_stats};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[derive(Clone, Copy, Default)]
struct Frame {
    tick: u64,
    dropped_before: u64,
    y: [f64; 4],
}

const N: u64 = 100_000;

fn tick_path_allocates_nothing_over_100k_iterations() {
    // Everything is built before measuring.
    let mut pacer = Pacer::new(VirtualClock::new(0), 50_000).unwrap();
    let (mut rec, reader) = loop_stats(50_000);
    let (mut hist_w, hist_r) = histogram();
    let (mut tx, mut rx) = telemetry_ring::<Frame>(64);
    let (mut cmd_tx, mut cmd_rx) = command_mailbox::<u32>(64);
    let mut popped = 0u64;
    let mut max_dropped = 0u64;
    let mut last_tick = 0u64;

    // 1. The pieces, called by hand.
    let region = Region::new(GLOBAL);
    for i in 0..N {
        let info = pacer.wait().unwrap();
        // Simulate compute time; every 1000th tick overruns by 2.5 periods.
        let compute = if i % 1000 == 999 { 125_000 } else { 9_000 };
        pacer.clock_mut().advance_ns(compute);
        rec.record_tick(&info, compute);
        hist_w.record(info.lateness_ns + i);
        // The consumer pops only every third tick: the ring fills and drops.
        let d = tx.dropped_since_last_push();
        let _ = tx.push(Frame {
            tick: info.index,
            dropped_before: d,
            y: [0.0; 4],
        });
        let _ = tx.push_stamped(|d| Frame {
            tick: info.index,
            dropped_before: d,
            y: [1.0; 4],
        });
        if i % 3 == 0 {
            if let Some(f) = rx.pop() {
                assert!(f.tick >= last_tick, "frames out of order");
                last_tick = f.tick;
                std::hint::black_box(f.y);
                popped += 1;
                max_dropped = max_dropped.max(f.dropped_before);
            }
        }
        let _ = cmd_tx.send(i as u32);
        cmd_rx.drain(2, |c| {
            std::hint::black_box(c);
        });
    }
    let pieces = region.change();

    // 2. The whole loop on the virtual clock, with a task that uses the ring and mailbox.
    let control = LoopControl::new();
    let mut task = FnTask::new(
        (&mut tx, &mut cmd_rx, 0u64),
        |(tx, cmd_rx, n), info: &TickInfo| {
            *n += 1;
            while cmd_rx.try_recv().is_some() {}
            let _ = tx.push_stamped(|d| Frame {
                tick: info.index,
                dropped_before: d,
                y: [info.time_s(); 4],
            });
            if *n == N {
                TickControl::Stop
            } else {
                TickControl::Continue
            }
        },
        |_| {},
    );
    let region = Region::new(GLOBAL);
    let exit = run_loop(&mut pacer, &mut task, &mut rec, &control);
    let whole = region.change();

    assert_eq!(exit, LoopExit::Stopped);
    assert_eq!(
        (
            pieces.allocations,
            pieces.reallocations,
            pieces.deallocations
        ),
        (0, 0, 0),
        "tick pieces allocated: {pieces:?}"
    );
    assert_eq!(
        (whole.allocations, whole.reallocations, whole.deallocations),
        (0, 0, 0),
        "run_loop allocated: {whole:?}"
    );

    // The work was real: the ring dropped, the pacer skipped, the stats counted.
    let snap = reader.snapshot();
    assert_eq!(snap.ticks, 2 * N);
    assert_eq!(snap.overruns, N / 1000);
    assert_eq!(snap.skipped_periods, 2 * (N / 1000));
    assert!(popped > 0 && max_dropped > 0);
    assert!(rx.total_dropped() > 0);
    assert_eq!(hist_r.summary().count, N);
}

/// Own test binary without the test runner (`harness = false`): no runner thread allocates
/// while the counter is armed (a loaded machine once showed 4 such allocations).
fn main() {
    tick_path_allocates_nothing_over_100k_iterations();
    println!("no_alloc: ok");
}
