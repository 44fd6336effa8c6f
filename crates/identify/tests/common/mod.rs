//! What the identification tests share: the relative error and the simulated plant's
//! creep as the fits must find it.

use selfsense_identify::CreepFit;

/// `|a - b| / |b|`.
pub fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// Asserts that `c` is the simulated plant's default creep: 0.8 % of `alpha_dp` (C/V) at 2 s
/// and 1.2 % at 25 s, time constants within 3 % and 5 %, gains within 3 %.
pub fn assert_default_creep(c: &CreepFit, alpha_dp: f64) {
    assert!(
        rel(c.time_constants_s[0], 2.0) < 0.03,
        "{:?}",
        c.time_constants_s
    );
    assert!(
        rel(c.time_constants_s[1], 25.0) < 0.05,
        "{:?}",
        c.time_constants_s
    );
    assert!(
        rel(c.gains_c_per_v[0], 0.008 * alpha_dp) < 0.03,
        "{:?}",
        c.gains_c_per_v
    );
    assert!(
        rel(c.gains_c_per_v[1], 0.012 * alpha_dp) < 0.03,
        "{:?}",
        c.gains_c_per_v
    );
}
