//! The runaway guard against a plant that drifted from the model (docs/safety.md, R22):
//! creep 8 % at 12 s where the model has 2 %, the tip pressing a 1500 N/m object at 4 um to
//! a reference of 8 um, contact detected automatically, no self-calibration (nothing was
//! declared free). Without the protections the loop runs away (y_hat falls while U rises, the
//! true force passes 10 mN); with the shipped `[limits]` the force limit holds, the guard
//! faults with a named reason, and the true force stays within the limit + 10 %.

use selfsense_engine::{EngineOptions, FaultReason, Table, Waveform};
use selfsense_faults::{paper_plan, sim_in_control};
use selfsense_plant::{Contact, CreepParams, PlantParams};
use selfsense_telemetry::events;

/// Runs 25 s; returns (max true force, the engine's fault reason, ticks with RUNAWAY_GUARD,
/// ticks with FORCE_LIMIT).
fn press(extra: &[&str]) -> (f64, Option<FaultReason>, usize, usize) {
    let mut overrides = vec!["observer.contact.mode=\"auto\""];
    overrides.extend_from_slice(extra);
    let params = PlantParams {
        creep: CreepParams {
            fractions: vec![0.08],
            time_constants_s: vec![12.0],
        },
        contact: Some(Contact::new(4e-6, 1500.0)),
        ..PlantParams::default()
    };
    let ramp = Table::new(vec![(0.0, 0.0), (1.0, 8e-6)]).unwrap();
    let mut e = sim_in_control(
        paper_plan(&overrides),
        params,
        EngineOptions::default(),
        Waveform::Linear(ramp),
    );
    let (mut f_max, mut guard, mut limit) = (0.0_f64, 0, 0);
    for _ in 0..500_000 {
        for f in e.tick() {
            f_max = f_max.max(f.f_true_n.abs());
            guard += usize::from(f.events & events::RUNAWAY_GUARD != 0);
            limit += usize::from(f.events & events::FORCE_LIMIT != 0);
        }
    }
    (f_max, e.fault_reason(), guard, limit)
}

#[test]
fn without_the_protections_the_drifted_plant_runs_away() {
    let (f_max, reason, guard, limit) =
        press(&["limits.force_limit_mn=1000.0", "limits.runaway_guard=false"]);
    assert!(f_max > 10e-3, "{f_max}");
    assert_eq!((reason, guard, limit), (None, 0, 0));
}

#[test]
fn with_the_shipped_limits_the_guard_faults_before_the_object_is_crushed() {
    let (f_max, reason, guard, limit) = press(&[]);
    // The shipped model: force_limit_mn = 5, guard on.
    assert!(f_max < 5.5e-3, "{f_max}");
    assert!(limit > 0, "the force limit held first");
    assert!(
        matches!(reason, Some(FaultReason::Runaway { channel: 0, .. })),
        "{reason:?}"
    );
    assert_eq!(guard, 1, "the guard's event is on the tick it trips");
}
