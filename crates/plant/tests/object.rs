//! The object between two fingers against statics computed here from the parameters: equal
//! and opposite forces when held, the stiction play when pushed from one side, the
//! stiffening law's penetration by bisection, and the drop of a lifted object whose grip is
//! too weak.

use selfsense_hal::{Daq, Inputs, Outputs};
use selfsense_plant::{ObjectParams, PlantParams, SimulatedPlant, DROP_AFTER_S};

const FS: f64 = 20_000.0;

fn gripper(object: ObjectParams) -> SimulatedPlant {
    let p = PlantParams::default();
    let mut plant = SimulatedPlant::new(FS, &[p.clone(), p]).unwrap();
    plant.set_object(Some(object)).unwrap();
    plant
}

fn object() -> ObjectParams {
    ObjectParams {
        fingers: [0, 1],
        gap_m: 30e-6,
        width_m: 20e-6,
        center_m: 0.0,
        stiffness_n_per_m: 1000.0,
        stiffening_m: None,
        substrate_friction_n: 0.2e-3,
        lift_at_s: None,
        weight_n: 0.0,
        grip_friction: 0.5,
    }
}

/// [`object`] weighing `weight_n`, lifted at 1 s.
fn lifted_at_1_s(weight_n: f64) -> ObjectParams {
    ObjectParams {
        lift_at_s: Some(1.0),
        weight_n,
        ..object()
    }
}

/// Holds `u0`, `u1` for `ticks` exchanges.
fn hold(p: &mut SimulatedPlant, u0: f64, u1: f64, ticks: usize) {
    let mut out = Outputs::default();
    out.u_volts[0] = u0;
    out.u_volts[1] = u1;
    let mut inp = Inputs::default();
    for _ in 0..ticks {
        p.exchange(&out, &mut inp).unwrap();
    }
}

fn s_p() -> f64 {
    PlantParams::default().mechanics.s_p_m_per_n
}

#[test]
fn a_centred_object_squeezed_evenly_takes_equal_and_opposite_forces_and_stays() {
    let mut p = gripper(object());
    // The faces are 5 um from each tip; 100 V bends a tip far past that.
    hold(&mut p, 100.0, 100.0, 40_000);
    let o = *p.object_truth().unwrap();
    let (t0, t1) = (*p.channel_truth(0).unwrap(), *p.channel_truth(1).unwrap());
    assert!(t0.in_contact && t1.in_contact);
    assert!(o.force_0_n > 1e-3, "{o:?}");
    assert!(
        (o.force_0_n - o.force_1_n).abs() < 1e-9 * o.force_0_n,
        "{o:?}"
    );
    assert!(o.center_m.abs() < 1e-12, "{o:?}");
    // Statics: F = k (y_free - y_c) / (1 + s_p k), y_c = gap/2 - width/2.
    let k = 1000.0;
    let y_c = 15e-6 - 10e-6;
    let f = k * (t0.y_free_m - y_c) / (1.0 + s_p() * k);
    assert!((o.force_0_n - f).abs() < 1e-9 * f, "{} vs {f}", o.force_0_n);
    assert!((t0.f_n - f).abs() < 1e-9 * f);
}

#[test]
fn pushed_from_one_side_it_slides_until_the_imbalance_is_the_friction() {
    let mut p = gripper(object());
    // Squeezed evenly first (stiction: the path matters), then finger 0 pushes harder, slowly
    // (a step would ring the tip and shake the object back inside the friction band): the
    // object slides with the net force at the friction.
    hold(&mut p, 60.0, 60.0, 20_000);
    assert!(p.object_truth().unwrap().center_m.abs() < 1e-12);
    for k in 0..20_000 {
        hold(&mut p, 60.0 + 40.0 * k as f64 / 20_000.0, 60.0, 1);
    }
    hold(&mut p, 100.0, 60.0, 2_000);
    let o = *p.object_truth().unwrap();
    assert!(o.center_m > 1e-7, "pushed toward +x: {o:?}");
    let imbalance = o.force_0_n - o.force_1_n;
    assert!((imbalance - 0.2e-3).abs() < 1e-3 * 0.2e-3, "{imbalance}");
    // The faces moved together: the object's width is kept.
    let (t0, t1) = (*p.channel_truth(0).unwrap(), *p.channel_truth(1).unwrap());
    let left = -15e-6 + t0.y_m;
    let right = 15e-6 - t1.y_m;
    let width = right - left;
    // Each face is pressed in by F/k.
    let pressed = o.force_0_n / 1000.0 + o.force_1_n / 1000.0;
    assert!((width + pressed - 20e-6).abs() < 1e-12, "{width} {pressed}");
}

#[test]
fn a_stiffening_object_follows_its_law() {
    let ds = 2e-6;
    let mut p = gripper(ObjectParams {
        stiffening_m: Some(ds),
        ..object()
    });
    hold(&mut p, 100.0, 100.0, 40_000);
    let o = *p.object_truth().unwrap();
    let t0 = *p.channel_truth(0).unwrap();
    // Solve y_free - y_c = d + s_p k d (1 + d/ds) for d by bisection.
    let (k, gap) = (1000.0, t0.y_free_m - 5e-6);
    let g = |d: f64| d + s_p() * k * d * (1.0 + d / ds) - gap;
    let (mut lo, mut hi) = (0.0, gap);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let f = k * lo * (1.0 + lo / ds);
    assert!((o.force_0_n - f).abs() < 1e-9 * f, "{} vs {f}", o.force_0_n);
    // Stiffer than the linear law at the same free deflection.
    let linear = k * gap / (1.0 + s_p() * k);
    assert!(f > linear);
}

#[test]
fn a_lifted_object_is_held_by_a_firm_grip_and_dropped_by_a_weak_one() {
    // Held: 0.5 * (F0 + F1) against 1 mN of weight.
    let mut p = gripper(lifted_at_1_s(1e-3));
    hold(&mut p, 100.0, 100.0, 30_000);
    let o = *p.object_truth().unwrap();
    assert!(o.lifted && o.held && !o.dropped, "{o:?}");
    // Dropped: at 60 V the grip 0.5 (F0 + F1) is below a 50 mN weight.
    let mut p = gripper(lifted_at_1_s(50e-3));
    hold(&mut p, 60.0, 60.0, 20_002);
    let o = *p.object_truth().unwrap();
    assert!(o.lifted && !o.dropped, "not yet: {o:?}");
    let grip = 0.5 * (o.force_0_n + o.force_1_n);
    assert!(grip > 1e-3 && grip < 50e-3, "{grip}");
    hold(&mut p, 60.0, 60.0, (DROP_AFTER_S * FS) as usize + 1);
    let o = *p.object_truth().unwrap();
    assert!(o.dropped && !o.held, "{o:?}");
    // Gone: no force on either finger.
    hold(&mut p, 60.0, 60.0, 10);
    assert!(!p.channel_truth(0).unwrap().in_contact);
    assert_eq!(p.channel_truth(1).unwrap().f_n, 0.0);
}

#[test]
fn bad_objects_are_refused_by_name() {
    let p = PlantParams::default();
    let mut plant = SimulatedPlant::new(FS, &[p.clone(), p]).unwrap();
    let e = plant
        .set_object(Some(ObjectParams {
            width_m: 40e-6,
            ..object()
        }))
        .unwrap_err();
    assert!(e.to_string().contains("object.width_m"), "{e}");
    let e = plant
        .set_object(Some(ObjectParams {
            fingers: [0, 2],
            ..object()
        }))
        .unwrap_err();
    assert!(e.to_string().contains("object.fingers"), "{e}");
}
