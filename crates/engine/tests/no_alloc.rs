//! The whole tick allocates nothing: 100 000 ticks of the engine over the simulated plant
//! (plant exchange, observer, controller, output stage, frames), with mode switches, a new
//! reference and a charge-amplifier reset applied through commands in between, free motion
//! declared so that the self-calibration learns (one Kalman update per block). A counting
//! global allocator in its own test binary.

use selfsense_config::load_actuator;
use selfsense_engine::{Command, Engine, EngineOptions, Table, Waveform};
use selfsense_observer::ContactMode;
use selfsense_plant::{PlantParams, SimulatedPlant};
use selfsense_telemetry::Mode;
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;
use std::path::Path;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

fn one_hundred_thousand_engine_ticks_allocate_nothing() {
    let probe = Region::new(GLOBAL);
    let v = std::hint::black_box(vec![1_u8; 10]);
    assert_eq!(probe.change().allocations, 1, "the counter must count");
    drop(v);

    let cfg = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper-actuator.toml"
    ));
    let plan = load_actuator(cfg, &[]).unwrap();
    let plant = SimulatedPlant::new(1.0 / plan.ts_s, &[PlantParams::default()]).unwrap();
    let mut engine = Engine::new(plant, &[plan], EngineOptions::default()).unwrap();
    // Prepared off the "RT" region, as the daemon does.
    let steps = Box::new(Waveform::Steps(
        Table::new(vec![(0.0, 0.0), (0.5, 5e-6), (1.5, 10e-6)]).unwrap(),
    ));
    let volts = Box::new(Waveform::Constant(20.0));
    let mut steps = Some(steps);
    let mut volts = Some(volts);
    let mut garbage = Vec::with_capacity(4);
    let mut acc = 0.0;
    let mut y_before_observe = f64::NAN;
    let region = Region::new(GLOBAL);
    for k in 0..100_000_u32 {
        match k {
            0 => {
                engine.apply(Command::SetMode {
                    channel: None,
                    mode: Mode::Observe,
                });
                engine.apply(Command::SetContactMode {
                    channel: None,
                    mode: ContactMode::Free,
                });
                if let Some(g) = engine.apply(Command::SetVoltage {
                    channel: 0,
                    wave: volts.take().unwrap(),
                }) {
                    garbage.push(g);
                }
            }
            20_000 => {
                engine.apply(Command::SetMode {
                    channel: None,
                    mode: Mode::Control,
                });
                if let Some(g) = engine.apply(Command::SetReference {
                    channel: 0,
                    wave: steps.take().unwrap(),
                }) {
                    garbage.push(g);
                }
            }
            60_000 => {
                engine.apply(Command::ResetChargeAmp { channel: None });
            }
            80_000 => {
                engine.apply(Command::SetMode {
                    channel: None,
                    mode: Mode::Observe,
                });
            }
            95_000 => {
                engine.apply(Command::SetMode {
                    channel: None,
                    mode: Mode::Off,
                });
            }
            _ => {}
        }
        for f in engine.tick() {
            acc += f.y_hat_m + f.f_hat_n + f.u_v;
            if k == 79_999 {
                y_before_observe = f.y_hat_m;
            }
        }
    }
    let stats = region.change();
    drop(garbage);
    assert!(acc.is_finite());
    assert_eq!(
        (stats.allocations, stats.reallocations, stats.deallocations),
        (0, 0, 0),
        "{stats:?}"
    );
    // It really controlled: the reference's last level, 10 um, was held.
    assert!(
        (y_before_observe - 10e-6).abs() < 0.1e-6,
        "{y_before_observe}"
    );
    assert_eq!(engine.mode(0), Mode::Off);
    // The calibration learnt on the way (the update path ran inside the region).
    let cal = engine.observer(0).and_then(|o| o.calibration()).unwrap();
    assert!(cal.state().updates > 1000, "{}", cal.state().updates);
}

/// Own test binary without the test runner (`harness = false`): no runner thread allocates
/// while the counter is armed (a loaded machine once showed 4 such allocations).
fn main() {
    one_hundred_thousand_engine_ticks_allocate_nothing();
    println!("no_alloc: ok");
}
