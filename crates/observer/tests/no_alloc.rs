//! The tick does not allocate: a counting global allocator around 100 000 ticks of the
//! complete observer (its own test binary, so no other test allocates meanwhile).

use selfsense_observer::{
    CompleteObserver, ContactMode, DynamicsForm, FastContactParams, ObserverParams,
};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

fn one_hundred_thousand_ticks_allocate_nothing() {
    // The counter sees allocations (so the zero below means something).
    let probe = Region::new(GLOBAL);
    let v = std::hint::black_box(vec![1_u8; 10]);
    assert_eq!(probe.change().allocations, 1);
    drop(v);
    for form in [DynamicsForm::Loop, DynamicsForm::Rational] {
        let mut p = ObserverParams::paper_defaults(50e-6);
        p.dynamics_form = form;
        // The fast contact detector of the shipped model too.
        p.contact.fast = Some(FastContactParams::shipped());
        let mut obs = CompleteObserver::new(&p).unwrap();
        let mut acc = 0.0;
        let region = Region::new(GLOBAL);
        for k in 0..100_000_u32 {
            // A triangle of +/-100 V (the plays yield), U_o from the static gain, a reset
            // every 20 000 ticks, a rail sample, and mode switches.
            let phase = f64::from(k % 400) / 400.0;
            let u = 100.0 * (4.0 * (phase - 0.5).abs() - 1.0);
            let uo = if k == 50_000 { 11.0 } else { -0.19 * u };
            let resetting = k % 20_000 < 20;
            match k {
                30_000 => obs.set_contact_mode(ContactMode::Contact),
                60_000 => obs.set_contact_mode(ContactMode::Free),
                90_000 => obs.reset(),
                _ => {}
            }
            let e = obs.step(u, uo, resetting);
            acc += e.y_hat_m + e.f_hat_n;
        }
        let stats = region.change();
        assert!(acc.is_finite());
        assert_eq!(stats.allocations, 0, "{form:?}: {stats:?}");
        assert_eq!(stats.reallocations, 0, "{form:?}: {stats:?}");
        assert_eq!(stats.deallocations, 0, "{form:?}: {stats:?}");
    }
}

/// Own test binary without the test runner (`harness = false`): no runner thread allocates
/// while the counter is armed (a loaded machine once showed 4 such allocations).
fn main() {
    one_hundred_thousand_ticks_allocate_nothing();
    println!("no_alloc: ok");
}
