//! 100,000 ticks of each controller and the output stage allocate nothing.
//!
//! Own test binary (`harness = false`) so that no test-runner thread allocates while the
//! counter is armed.

mod common;

use std::alloc::System;
use std::sync::atomic::{AtomicUsize, Ordering};

use selfsense_control::{build_controller, Controller, OutputLimits, OutputStage};
use stats_alloc::{StatsAlloc, INSTRUMENTED_SYSTEM};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Allocator calls since start (allocations, frees and reallocations).
fn total() -> usize {
    let s = GLOBAL.stats();
    s.allocations + s.deallocations + s.reallocations
}

static BASE: AtomicUsize = AtomicUsize::new(0);
static COUNT: AtomicUsize = AtomicUsize::new(0);

/// Starts counting.
fn arm() {
    BASE.store(total(), Ordering::SeqCst);
}

/// Stops counting: COUNT holds the calls since `arm`.
fn disarm() {
    COUNT.store(total() - BASE.load(Ordering::SeqCst), Ordering::SeqCst);
}

fn main() {
    // The counter works: a Vec allocated while armed is seen.
    arm();
    let v = std::hint::black_box(vec![1_u8; 16]);
    disarm();
    drop(v);
    assert!(
        COUNT.load(Ordering::SeqCst) >= 1,
        "the counting allocator is not in use"
    );

    let ts = 50e-6;
    let mut all = 0;
    for (_, spec) in common::one_of_each() {
        let mut k: Box<dyn Controller> = build_controller(&spec, ts).expect("controller");
        let mut stage = OutputStage::new(&OutputLimits::paper_defaults(), ts).expect("stage");
        let limits = stage.limits();
        let mut applied = 0.0;
        arm();
        for i in 0..100_000_u32 {
            // Steps, saturation, a NaN, a bumpless restart and a ramp-down on the way.
            let e = match i {
                0..=19_999 => 1e-6,
                20_000..=39_999 => 500e-6,
                40_000 => f64::NAN,
                _ => -2e-6,
            };
            if i == 50_000 {
                stage.resume();
                k.bumpless_start(stage.last_v());
            }
            if i == 90_000 {
                stage.ramp_to_zero();
            }
            let wanted = k.step(e, applied, &limits);
            applied = stage.apply(wanted);
        }
        disarm();
        let n = COUNT.load(Ordering::SeqCst);
        println!(
            "{}: {n} allocations in 100000 ticks (last output {applied} V)",
            k.name()
        );
        assert!(stage.events().non_finite_input && applied.is_finite());
        all += n;
    }
    assert_eq!(all, 0, "the tick allocated");
    println!("no_alloc: ok");
}
