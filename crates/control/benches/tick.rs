//! One controller tick plus the output stage, for each controller kind.

use criterion::{black_box, criterion_main, Criterion};
use selfsense_control::{
    build_controller, paper_k, ControllerSpec, Discretisation, OutputLimits, OutputStage,
    PAPER_K_METHOD,
};

fn paper_spec() -> ControllerSpec {
    ControllerSpec::Hinf {
        tf_v_per_m: paper_k(),
        method: PAPER_K_METHOD,
    }
}

fn bench(c: &mut Criterion) {
    let ts = 50e-6;
    let specs = [
        ("hinf", paper_spec()),
        (
            "pid",
            ControllerSpec::Pid {
                kp_v_per_m: 1e5,
                ki_v_per_m_s: 1e8,
                kd_v_s_per_m: 10.0,
                derivative_filter_hz: 2000.0,
            },
        ),
        (
            "state-space-2",
            ControllerSpec::StateSpace {
                a: vec![vec![0.0, 1.0], vec![-9e6, -300.0]],
                b: vec![0.0, 1.0],
                c: vec![9e12, 0.0],
                d: 1e5,
                method: Discretisation::Zoh,
            },
        ),
    ];
    for (name, spec) in specs {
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
