//! Cost of one `exchange` of the simulated plant (one tick, default parameters).

use criterion::{black_box, criterion_main, Criterion};
use selfsense_hal::{Daq, Inputs, Outputs};
use selfsense_plant::{PlantParams, SimulatedPlant};

fn run(c: &mut Criterion, name: &str, params: Vec<PlantParams>) {
    let channels = params.len();
    let mut plant = SimulatedPlant::new(20_000.0, &params).expect("valid parameters");
    let mut inputs = Inputs::default();
    let mut outputs = Outputs::default();
    let mut k = 0u64;
    c.bench_function(name, |b| {
        b.iter(|| {
            // A 50 Hz triangle of +/-100 V keeps the plays and the slew busy.
            k += 1;
            let phase = (k % 400) as f64 / 400.0;
            let u = 100.0 * (4.0 * (phase - 0.5).abs() - 1.0);
            for ch in 0..channels {
                outputs.u_volts[ch] = u;
            }
            let r = plant.exchange(black_box(&outputs), &mut inputs);
            black_box((r, inputs.uo_volts[0]))
        })
    });
}

fn exchange(c: &mut Criterion) {
    run(c, "exchange_1ch_default", vec![PlantParams::default()]);
    run(c, "exchange_2ch_default", vec![PlantParams::default(); 2]);
    // Without the 29 plays and the creep terms: what the hysteresis truth costs.
    run(
        c,
        "exchange_1ch_linear",
        vec![PlantParams::linear_noiseless()],
    );
    let one = PlantParams {
        substeps_per_tick: 1,
        ..PlantParams::default()
    };
    run(c, "exchange_1ch_default_1_substep", vec![one]);
}

// The macro generates an undocumented function.
#[allow(missing_docs)]
mod group {
    criterion::criterion_group!(benches, super::exchange);
}
use group::benches;
criterion_main!(benches);
