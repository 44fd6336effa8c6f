//! The whole tick allocates nothing: 100 000 ticks of the engine over the simulated plant
//! (plant exchange, observer, controller, output stage, frames), with mode switches, a new
//! reference and a charge-amplifier reset applied through commands in between, free motion
//! declared so that the self-calibration learns (one Kalman update per block), with the
//! shipped calibration and with the opt-in hysteresis correction on. A counting global
//! allocator in its own test binary.

use selfsense_config::load_actuator;
use selfsense_engine::{Command, Engine, EngineOptions, GraspSpec, Table, Waveform};
use selfsense_observer::ContactMode;
use selfsense_plant::{ObjectParams, PlantParams, SimulatedPlant};
use selfsense_telemetry::{events, Mode};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;
use std::path::Path;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// `overrides`: `--set`-style overrides of the shipped model.
fn one_hundred_thousand_engine_ticks_allocate_nothing(
    overrides: &[String],
) -> selfsense_observer::CalibrationState {
    let probe = Region::new(GLOBAL);
    let v = std::hint::black_box(vec![1_u8; 10]);
    assert_eq!(probe.change().allocations, 1, "the counter must count");
    drop(v);

    let cfg = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper-actuator.toml"
    ));
    let plan = load_actuator(cfg, overrides).unwrap();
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
        "{stats:?} with {overrides:?}"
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
    cal.state()
}

/// Two fingers and an object between them: a whole grasp (approach, touch, force control,
/// hold, release) and a force reference, 60 000 ticks, inside the counting region.
fn a_two_finger_grasp_allocates_nothing() {
    let cfg = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper-actuator.toml"
    ));
    let plan = load_actuator(cfg, &[]).unwrap();
    let mut plant = SimulatedPlant::new(
        1.0 / plan.ts_s,
        &[PlantParams::default(), PlantParams::default()],
    )
    .unwrap();
    plant
        .set_object(Some(ObjectParams {
            fingers: [0, 1],
            gap_m: 30e-6,
            width_m: 20e-6,
            center_m: 1e-6,
            stiffness_n_per_m: 1000.0,
            stiffening_m: Some(5e-6),
            substrate_friction_n: 1e-4,
            lift_at_s: Some(1.0),
            weight_n: 1e-4,
            grip_friction: 0.5,
        }))
        .unwrap();
    let fc = plan.force_control.clone().unwrap();
    let mut engine = Engine::new(plant, &[plan.clone(), plan], EngineOptions::default()).unwrap();
    let mut force = Some(Box::new(Waveform::Constant(2.5e-3)));
    let mut garbage = Vec::with_capacity(4);
    let mut phases = 0_u32;
    let region = Region::new(GLOBAL);
    for k in 0..60_000_u32 {
        match k {
            0 => {
                engine.apply(Command::SetMode {
                    channel: None,
                    mode: Mode::Observe,
                });
                engine.apply(Command::Grasp(GraspSpec {
                    fingers: 0b11,
                    force_n: 2e-3,
                    speed_m_per_s: 20e-6,
                    max_travel_m: fc.grasp_max_travel_m,
                    touch_n: fc.grasp_touch_n,
                    settle_s: fc.grasp_settle_s,
                }));
            }
            30_000 => {
                engine.apply(Command::Release { fingers: 0b11 });
            }
            50_000 => {
                engine.apply(Command::SetMode {
                    channel: Some(0),
                    mode: Mode::Force,
                });
                if let Some(g) = engine.apply(Command::SetForceReference {
                    channel: 0,
                    wave: force.take().unwrap(),
                }) {
                    garbage.push(g);
                }
            }
            _ => {}
        }
        for f in engine.tick() {
            phases |= f.events;
        }
    }
    let stats = region.change();
    drop(garbage);
    assert_eq!(
        (stats.allocations, stats.reallocations, stats.deallocations),
        (0, 0, 0),
        "{stats:?}"
    );
    // The grasp really ran through its phases.
    for bit in [
        events::GRASP_APPROACH,
        events::GRASP_HELD,
        events::GRASP_RELEASING,
    ] {
        assert!(phases & bit != 0, "phase {bit:#x} never seen");
    }
    assert_eq!(engine.mode(0), Mode::Force);
}

/// Own test binary without the test runner (`harness = false`): no runner thread allocates
/// while the counter is armed (a loaded machine once showed 4 such allocations).
fn main() {
    let shipped = one_hundred_thousand_engine_ticks_allocate_nothing(&[]);
    assert_eq!(shipped.n_corr, 0, "the correction ships off");
    // The opt-in hysteresis correction (16 plays on a 1.5 V grid, 4 hats): its path ran.
    let on = one_hundred_thousand_engine_ticks_allocate_nothing(&[
        "observer.calibration.correction_step_v=1.5".to_string(),
    ]);
    assert!(on.n_corr > 0 && on.n > shipped.n, "{} {}", on.n_corr, on.n);
    a_two_finger_grasp_allocates_nothing();
    println!("no_alloc: ok");
}
