//! What the control crate's tests and benchmark share: one controller of each kind.

use selfsense_control::{ControllerSpec, Discretisation};

/// The paper's H-infinity K, a PID, and a second-order state-space controller, each with
/// its name: the set the allocation test and the tick benchmark run.
pub fn one_of_each() -> Vec<(&'static str, ControllerSpec)> {
    vec![
        ("hinf", ControllerSpec::paper_defaults()),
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
    ]
}
