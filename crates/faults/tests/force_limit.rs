//! The force limit of the engine (`[limits] force_limit_mn`, safety row R21).
//!
//! Scenario: control at y_ref = 10 um, the tip pressing a 1000 N/m object whose surface is
//! at 4 um (the actuator's own stiffness is 1/s_p = 778 N/m). Without a limit, control
//! reaches 10 um against the object: F = 1000 * 6e-6 = 6 mN. With a 1 mN limit the force
//! stays near 1 mN, the frames carry FORCE_LIMIT, and U holds (or backs off) while it acts.
use selfsense_engine::{EngineOptions, ForceLimit, ForceLimitAction, Waveform};
use selfsense_faults::{paper_plan, run, sim_in_control};
use selfsense_plant::{Contact, PlantParams};
use selfsense_telemetry::{events, Frame, Mode};

fn pressing(limit: Option<ForceLimit>) -> Vec<Frame> {
    pressing_to(limit, Waveform::Constant(10e-6), 10_000)
}

fn pressing_to(limit: Option<ForceLimit>, reference: Waveform, ticks: usize) -> Vec<Frame> {
    let params = PlantParams {
        contact: Some(Contact::new(4e-6, 1000.0)),
        ..PlantParams::default()
    };
    // The shipped model's own 5 mN limit raised out of the way: the limit under test is the
    // engine option's (or none).
    let plan = paper_plan(&[
        "observer.contact.mode=\"auto\"",
        "limits.force_limit_mn=100.0",
    ]);
    let mut e = sim_in_control(
        plan,
        params,
        EngineOptions {
            force_limit: limit,
            ..EngineOptions::default()
        },
        reference,
    );
    run(&mut e, ticks)
}

fn peak_force(f: &[Frame]) -> f64 {
    f.iter().map(|x| x.f_true_n.abs()).fold(0.0, f64::max)
}

#[test]
fn without_a_limit_control_presses_to_the_reference() {
    let f = pressing(None);
    // ~6 mN (7 mN with the observer's contact error): far past the 1 mN limit below.
    let last = f[f.len() - 1];
    assert!(last.f_true_n > 4e-3, "{}", last.f_true_n);
    assert!(!f.iter().any(|x| x.events & events::FORCE_LIMIT != 0));
}

#[test]
fn hold_keeps_the_force_near_the_limit_and_reports_it() {
    let f = pressing(Some(ForceLimit {
        max_abs_n: 1e-3,
        release_fraction: 0.9,
        action: ForceLimitAction::Hold,
    }));
    let on = |x: &Frame| x.events & events::FORCE_LIMIT != 0;
    assert!(f.iter().any(on));
    // Held: over three ticks in a row under the limit, U does not move (a frame's u_v is
    // the voltage of the tick before).
    let mut held = 0;
    for w in f.windows(3) {
        if on(&w[0]) && on(&w[1]) && on(&w[2]) {
            assert_eq!(w[2].u_v, w[1].u_v);
            held += 1;
        }
    }
    assert!(held > 100, "{held}");
    let peak = peak_force(&f[2000..]);
    assert!(peak < 1.5e-3, "peak {peak}");
    assert!(f.iter().all(|x| x.mode == Mode::Control));
}

#[test]
fn back_off_relieves_the_force() {
    let f = pressing(Some(ForceLimit {
        max_abs_n: 1e-3,
        release_fraction: 0.5,
        action: ForceLimitAction::BackOff { v_per_s: 200.0 },
    }));
    assert!(f.iter().any(|x| x.events & events::FORCE_LIMIT != 0));
    let peak = peak_force(&f[2000..]);
    assert!(peak < 1.5e-3, "peak {peak}");
}

/// A limited loop can still retreat: the reference falls from 10 um (6 mN wanted, limited to
/// 1 mN) to 4.5 um (0.5 mN on the object), and the tip follows it although F_hat is above
/// the release threshold (0.9 mN) until the tip has moved. Holding alone kept U where the
/// limit caught it: the force stayed at the limit for good.
#[test]
fn a_limited_loop_retreats_to_a_reference_that_needs_less_force() {
    let reference =
        Waveform::Steps(selfsense_engine::Table::new(vec![(0.0, 10e-6), (0.5, 4.5e-6)]).unwrap());
    let f = pressing_to(
        Some(ForceLimit {
            max_abs_n: 1e-3,
            release_fraction: 0.9,
            action: ForceLimitAction::Hold,
        }),
        reference,
        30_000,
    );
    let on = |x: &Frame| x.events & events::FORCE_LIMIT != 0;
    // Limited before the step (the first 0.5 s = 10 000 ticks) ...
    assert!(f[5_000..10_000].iter().any(on));
    let before = f[9_000..10_000].iter().map(|x| x.f_true_n).sum::<f64>() / 1000.0;
    assert!(before > 0.8e-3, "pressed at the limit: {before}");
    // ... and at the new reference's force 0.5 s after the step (1000 N/m x 0.5 um).
    let after = &f[25_000..];
    let force = after.iter().map(|x| x.f_true_n).sum::<f64>() / after.len() as f64;
    assert!((force - 0.5e-3).abs() < 0.15e-3, "retreated to {force}");
    let y = after.iter().map(|x| x.y_true_m).sum::<f64>() / after.len() as f64;
    assert!((y - 4.5e-6).abs() < 0.15e-6, "tip at {y}");
    assert!(!after.iter().any(on));
}

/// The limit as the model file sets it (`[limits] force_limit_mn`), with the engine's
/// default options: the same protection, released at 80 % of the limit.
#[test]
fn the_model_files_force_limit_protects_with_default_options() {
    let text = include_str!("../../../config/paper-actuator.toml")
        .replace("force_limit_mn = 5.0", "force_limit_mn = 1.0")
        // The force mode's references stay within the limit (the loader refuses more).
        .replace("f_ref_max_mn = 4.0", "f_ref_max_mn = 0.8");
    let plan = selfsense_config::parse_actuator(
        std::path::Path::new("force.toml"),
        &text,
        &["observer.contact.mode=\"auto\"".into()],
    )
    .unwrap();
    assert!(plan.force_limit.is_some());
    let params = PlantParams {
        contact: Some(Contact::new(4e-6, 1000.0)),
        ..PlantParams::default()
    };
    let mut e = sim_in_control(
        plan,
        params,
        EngineOptions::default(),
        Waveform::Constant(10e-6),
    );
    let f = run(&mut e, 10_000);
    assert!(f.iter().any(|x| x.events & events::FORCE_LIMIT != 0));
    let peak = peak_force(&f[2000..]);
    assert!(peak < 1.5e-3, "peak {peak}");
}
