//! One tick of the complete observer.
use criterion::{black_box, criterion_main, Criterion};
use selfsense_observer::{
    CalibrationParams, CompleteObserver, ContactMode, DynamicsForm, FastContactParams,
    ObserverParams,
};

fn tick(c: &mut Criterion) {
    for (name, form, calibrated, hats) in [
        ("loop", DynamicsForm::Loop, false, false),
        ("rational", DynamicsForm::Rational, false, false),
        // The shipped self-calibration (15 plays, 6 lags, leakage) learning in declared free
        // motion: the per-tick regressors and one Kalman update per 20 ticks, averaged.
        ("loop_calibrating", DynamicsForm::Loop, true, false),
        // With the opt-in hysteresis correction (16 grid plays, 4 hats: 26 parameters).
        (
            "loop_calibrating_hysteresis",
            DynamicsForm::Loop,
            true,
            true,
        ),
    ] {
        let mut p = ObserverParams::paper_defaults(50e-6);
        p.dynamics_form = form;
        // The shipped fast contact detector runs every tick (in automatic detection).
        p.contact.fast = Some(FastContactParams::shipped());
        if calibrated {
            let mut cal = CalibrationParams::defaults(true);
            if hats {
                cal.correction_step_v = 1.5;
                cal.correction_max_v = 24.0;
                cal.correction_basis = 4;
                cal.correction_bound = 0.01;
            }
            p.calibration = Some(cal);
            p.contact.mode = ContactMode::Free;
        }
        let mut obs = CompleteObserver::new(&p).expect("paper defaults are valid");
        let mut k = 0_u64;
        c.bench_function(&format!("observer_tick_{name}"), |b| {
            b.iter(|| {
                k += 1;
                // A 50 Hz triangle of +/-100 V keeps the plays busy.
                let phase = (k % 400) as f64 / 400.0;
                let u = 100.0 * (4.0 * (phase - 0.5).abs() - 1.0);
                let uo = -0.19 * u;
                black_box(obs.step(black_box(u), black_box(uo), false))
            })
        });
    }
}

#[allow(missing_docs)] // criterion_group! defines an undocumented public function
mod group {
    criterion::criterion_group!(benches, super::tick);
}
use group::benches;
criterion_main!(benches);
