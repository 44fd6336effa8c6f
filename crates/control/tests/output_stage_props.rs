//! Properties of the output stage: whatever it is fed (NaN, infinities, huge values, mode
//! changes), what it writes is finite, within +/-u_max, and changes by at most one slew
//! step per tick. The same holds with a controller fed arbitrary errors in front of it.

use proptest::prelude::*;
use selfsense_control::{
    ContinuousTf, Controller, Discretisation, HinfController, OutputLimits, OutputStage,
    PidController, PidParams, StateSpaceController,
};

/// One input of the sequence.
#[derive(Debug, Clone, Copy)]
enum Op {
    Want(f64),
    RampToZero,
    Resume,
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -300.0..300.0_f64,
        2 => -1e6..1e6_f64,
        1 => prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
        1 => prop_oneof![Just(f64::MAX), Just(f64::MIN), Just(1e300), Just(-1e300)],
        1 => prop_oneof![Just(0.0), Just(-0.0), Just(f64::MIN_POSITIVE), Just(5e-324)],
        1 => any::<f64>(),
    ]
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        30 => value().prop_map(Op::Want),
        1 => Just(Op::RampToZero),
        2 => Just(Op::Resume),
    ]
}

fn limits() -> impl Strategy<Value = (OutputLimits, f64)> {
    (1.0..1000.0_f64, 1e2..1e7_f64, 1.0..1e6_f64, 1e-6..1e-2_f64).prop_map(|(u, s, r, ts)| {
        (
            OutputLimits {
                u_max_v: u,
                slew_v_per_s: s,
                ramp_down_v_per_s: r,
            },
            ts,
        )
    })
}

/// The invariants of one tick, `prev -> out`.
fn check(stage: &OutputStage, l: &OutputLimits, prev: f64, out: f64) -> Result<(), TestCaseError> {
    prop_assert!(out.is_finite(), "non-finite output {out}");
    prop_assert!(out.abs() <= l.u_max_v, "|{out}| > {}", l.u_max_v);
    let step = stage.slew_step_v();
    prop_assert!(
        (out - prev).abs() <= step * (1.0 + 1e-12) + 1e-12 * l.u_max_v,
        "moved {} > {step}",
        (out - prev).abs()
    );
    prop_assert_eq!(stage.last_v(), out);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn output_is_finite_bounded_and_slew_limited(
        (l, ts) in limits(),
        ops in prop::collection::vec(op(), 1..300),
    ) {
        let mut s = OutputStage::new(&l, ts).unwrap();
        let mut prev = 0.0;
        let mut saw_non_finite = false;
        for o in ops {
            match o {
                Op::RampToZero => s.ramp_to_zero(),
                Op::Resume => s.resume(),
                Op::Want(w) => {
                    let was_ramping = s.is_ramping();
                    let out = s.apply(w);
                    check(&s, &l, prev, out)?;
                    saw_non_finite |= !w.is_finite();
                    if !w.is_finite() || was_ramping {
                        // Ramping: toward 0, never away from it.
                        prop_assert!(out.abs() <= prev.abs());
                        prop_assert!(s.is_ramping());
                    } else if w.abs() <= l.u_max_v && (w - prev).abs() <= s.slew_step_v() {
                        // Within every limit: passed through unchanged.
                        prop_assert_eq!(out, w);
                    }
                    prev = out;
                }
            }
        }
        prop_assert_eq!(s.events().non_finite_input, saw_non_finite);
    }

    #[test]
    fn controllers_behind_the_stage_stay_safe(
        errors in prop::collection::vec(
            prop_oneof![
                8 => -1e-4..1e-4_f64,
                1 => -1.0..1.0_f64,
                1 => value(),
            ],
            1..300,
        ),
        which in 0..3_usize,
    ) {
        let ts = 50e-6;
        let mut k: Box<dyn Controller> = match which {
            0 => Box::new(HinfController::new(
                &ContinuousTf::new(
                    163.0e6,
                    vec![vec![1.0, 8e4], vec![1.0, 3876.0], vec![1.0, 54.0, 1.36e7]],
                    vec![vec![1.0, 5e4], vec![1.0, 4137.0], vec![1.0, 0.001], vec![1.0, 519.0, 1.4e7]],
                ).unwrap(),
                Discretisation::TustinPrewarp { prewarp_rad_s: 3688.0 },
                ts,
            ).unwrap()),
            1 => Box::new(PidController::new(&PidParams {
                kp_v_per_m: 1e5, ki_v_per_m_s: 1e8, kd_v_s_per_m: 10.0, derivative_filter_hz: 2000.0,
            }, ts).unwrap()),
            _ => Box::new(StateSpaceController::new(
                &[vec![0.0, 1.0], vec![-9e6, -300.0]], &[0.0, 1.0], &[9e12, 0.0], 1e5,
                Discretisation::Zoh, ts,
            ).unwrap()),
        };
        let l = OutputLimits::paper_defaults();
        let mut s = OutputStage::new(&l, ts).unwrap();
        let limits = s.limits();
        let mut applied = 0.0;
        for e in errors {
            let wanted = k.step(e, applied, &limits);
            // A controller returns NaN only for a non-finite error or an overflow.
            prop_assert!(wanted.is_finite() || !e.is_finite() || e.abs() > 1e200, "{e} -> {wanted}");
            let out = s.apply(wanted);
            check(&s, &l, applied, out)?;
            applied = out;
        }
    }
}
