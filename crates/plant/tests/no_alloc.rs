//! `exchange` must not allocate: a counting global allocator watches 100k ticks of a
//! busy two-channel plant (hysteresis, creep, contact moving, resets, every fault).
//!
//! This file is its own test binary with a single test, so no other test thread can
//! allocate while it counts. The counting allocator is `stats_alloc`'s (no `unsafe` here).

use std::alloc::System;

use selfsense_hal::{Daq, Inputs, Outputs};
use selfsense_plant::{
    BoucWenParams, Contact, FaultWindow, NoiseBurst, ObjectParams, PlantParams, Rail, RailFault,
    SimulatedPlant,
};

use stats_alloc::{StatsAlloc, INSTRUMENTED_SYSTEM};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Allocations and reallocations since start.
fn allocations() -> usize {
    let s = GLOBAL.stats();
    s.allocations + s.reallocations
}

fn exchange_does_not_allocate() {
    let mut a = PlantParams::default();
    a.faults.adc_read_error = Some(FaultWindow {
        start_tick: 1000,
        ticks: Some(3),
        repeat_every_ticks: Some(10_000),
    });
    a.faults.dac_write_error = Some(FaultWindow::ticks(5000, 2));
    a.faults.uo_stuck = Some(FaultWindow::ticks(7000, 100));
    a.faults.uo_at_rail = Some(RailFault {
        window: FaultWindow::ticks(9000, 100),
        rail: Rail::Positive,
    });
    a.faults.noise_burst = Some(NoiseBurst {
        window: FaultWindow::ticks(11_000, 1000),
        rms_v: 0.01,
    });
    a.charge_amp.charge_noise_c_rms = 1e-12;
    a.hv_amp.bandwidth_hz = Some(20_000.0);
    let mut b = PlantParams::default();
    b.hysteresis.bouc_wen = Some(BoucWenParams {
        a: 0.28,
        b_per_v: 0.012,
        g_per_v: 0.008,
    });
    let mut plant = SimulatedPlant::new(20_000.0, &[a, b]).expect("valid parameters");
    let mut out = Outputs::default();
    let mut inp = Inputs::default();
    let mut errors = 0u32;
    let mut sum = 0.0;

    let before = allocations();
    for k in 0..100_000u64 {
        let phase = (k % 2000) as f64 / 2000.0;
        let u = 120.0 * (4.0 * (phase - 0.5).abs() - 1.0);
        out.u_volts[0] = u;
        out.u_volts[1] = -u;
        out.reset_relays = if k % 20_000 < 20 { 0b11 } else { 0 };
        if k % 100 == 0 {
            let y_c = 20e-6 - 30e-6 * (k as f64 / 100_000.0);
            plant
                .set_contact(0, Some(Contact::new(y_c, 500.0)))
                .expect("valid contact");
        }
        if k == 60_000 {
            let mut faults = plant.params(1).expect("channel 1").faults;
            faults.noise_burst = Some(NoiseBurst {
                window: FaultWindow::ticks(60_000, 500),
                rms_v: 0.02,
            });
            plant.set_faults(1, faults).expect("valid faults");
        }
        if plant.exchange(&out, &mut inp).is_err() {
            errors += 1;
        }
        let t = plant.channel_truth(0).expect("channel 0");
        sum += inp.uo_volts[0] + t.f_n + plant.truth(1).expect("channel 1").y_m;
    }
    let after = allocations();

    assert_eq!(
        after - before,
        0,
        "exchange allocated {} times",
        after - before
    );
    // The faults did fire (30 read errors, 2 write errors), and the run did something.
    assert_eq!(errors, 32);
    assert!(sum.is_finite() && sum != 0.0);
}

/// Two fingers on a stiffening object that slides, is lifted and dropped: no allocation.
fn gripper_does_not_allocate() {
    let p = PlantParams::default();
    let mut plant = SimulatedPlant::new(20_000.0, &[p.clone(), p]).expect("valid parameters");
    plant
        .set_object(Some(ObjectParams {
            fingers: [0, 1],
            gap_m: 30e-6,
            width_m: 20e-6,
            center_m: 1e-6,
            stiffness_n_per_m: 1500.0,
            stiffening_m: Some(3e-6),
            substrate_friction_n: 1e-4,
            lift_at_s: Some(2.0),
            weight_n: 0.02,
            grip_friction: 0.5,
        }))
        .expect("valid object");
    let mut out = Outputs::default();
    let mut inp = Inputs::default();
    let mut sum = 0.0;
    let before = allocations();
    for k in 0..100_000u64 {
        let t = k as f64 / 20_000.0;
        out.u_volts[0] = 100.0 * (t / 2.0).min(1.0);
        out.u_volts[1] = 80.0 * (t / 2.0).min(1.0) * (1.0 - (t - 3.0).max(0.0));
        plant.exchange(&out, &mut inp).expect("no fault");
        sum += plant.object_truth().expect("object").force_0_n;
    }
    let after = allocations();
    assert_eq!(
        after - before,
        0,
        "exchange allocated {} times",
        after - before
    );
    let o = plant.object_truth().expect("object");
    assert!(o.dropped && sum > 0.0, "the run did something: {o:?}");
}

/// Own test binary without the test runner (`harness = false`): no runner thread allocates
/// while the counter is armed (a loaded machine once showed 4 such allocations).
fn main() {
    exchange_does_not_allocate();
    gripper_does_not_allocate();
    println!("no_alloc: ok");
}
