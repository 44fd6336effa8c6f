//! One controller tick plus the output stage, for each controller kind.

use criterion::{black_box, criterion_main, Criterion};
use selfsense_control::{build_controller, OutputLimits, OutputStage};

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let ts = 50e-6;
    for (name, spec) in common::one_of_each() {
        let mut k = build_controller(&spec, ts).expect("controller");
        let mut stage = OutputStage::new(&OutputLimits::paper_defaults(), ts).expect("stage");
        let limits = stage.limits();
        let mut applied = 0.0;
        let mut i = 0_u32;
        c.bench_function(&format!("{name} tick + output stage"), |b| {
            b.iter(|| {
                i = i.wrapping_add(1);
                // A slowly alternating error so the output stays in range.
                let e = if i & 0x4000 == 0 { 1e-6 } else { -1e-6 };
                let wanted = k.step(black_box(e), applied, &limits);
                applied = stage.apply(wanted);
                black_box(applied)
            })
        });
    }
}

/// The benchmark group.
fn benches() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
}

criterion_main!(benches);
