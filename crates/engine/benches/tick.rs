//! One engine tick on the simulated plant (plant exchange + complete observer + H-infinity
//! controller + output stage + frame), in control mode, and the same without the plant's
//! share (observer + controller + stage fed recorded samples).
#![allow(missing_docs)] // criterion_group! generates undocumented items

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use selfsense_config::load_actuator;
use selfsense_control::{build_controller, OutputStage};
use selfsense_engine::{Command, Engine, EngineOptions, Waveform};
use selfsense_observer::CompleteObserver;
use selfsense_plant::{PlantParams, SimulatedPlant};
use selfsense_telemetry::Mode;

fn bench(c: &mut Criterion) {
    let cfg = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper-actuator.toml"
    ));
    let plan = load_actuator(cfg, &[]).unwrap();
    let plant = SimulatedPlant::new(1.0 / plan.ts_s, &[PlantParams::default()]).unwrap();
    let mut engine =
        Engine::new(plant, std::slice::from_ref(&plan), EngineOptions::default()).unwrap();
    engine.apply(Command::SetMode {
        channel: None,
        mode: Mode::Control,
    });
    engine.apply(Command::SetReference {
        channel: 0,
        wave: Box::new(Waveform::Constant(5e-6)),
    });
    c.bench_function("engine tick: plant + observer + controller + stage", |b| {
        b.iter(|| black_box(engine.tick()[0].y_hat_m))
    });

    let mut obs = CompleteObserver::new(&plan.observer).unwrap();
    let mut ctl = build_controller(&plan.controller, plan.ts_s).unwrap();
    let mut stage = OutputStage::new(&plan.output, plan.ts_s).unwrap();
    let limits = stage.limits();
    let mut u = 0.0;
    let mut k = 0_u32;
    c.bench_function("observer + controller + stage (no plant)", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let uo = -0.19 * u + 1e-3 * f64::from(k % 7);
            let e = obs.step(u, black_box(uo), false);
            let w = ctl.step(5e-6 - e.y_hat_m, stage.last_v(), &limits);
            u = stage.apply(w);
            black_box(u)
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
