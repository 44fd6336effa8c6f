//! Every filter that loading accepts is stable (issue 7), through the real loader:
//! `parse_actuator` on the shipped model with a random `[creep]` section or a random
//! controller denominator. Stable ones load; any unstable one is refused with an
//! `Invalid` error that names the section.

use std::path::Path;

use proptest::prelude::*;
use selfsense_config::{parse_actuator, ConfigError, FileError};

const PAPER: &str = include_str!("../../../config/paper-actuator.toml");

fn factor(stable: bool) -> impl Strategy<Value = Vec<f64>> {
    let (lo, hi) = if stable { (0.05, 1.0) } else { (-0.9, -0.005) };
    prop_oneof![
        (1.0..2e4_f64).prop_map(move |p| vec![1.0, if stable { p } else { -p }]),
        (lo..hi, 10.0..2e4_f64).prop_map(|(zeta, w)| vec![1.0, 2.0 * zeta * w, w * w]),
    ]
}

fn method() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("discretisation = \"zoh\"".to_string()),
        Just("discretisation = \"tustin\"".to_string()),
        (100.0..2e4_f64)
            .prop_map(|w| format!("discretisation = \"tustin-prewarp\"\nprewarp_rad_s = {w:?}")),
    ]
}

fn factors(f: &[Vec<f64>]) -> toml::Value {
    toml::Value::Array(
        f.iter()
            .map(|c| toml::Value::Array(c.iter().map(|x| toml::Value::Float(*x)).collect()))
            .collect(),
    )
}

/// The shipped model with its `[creep]` section (if any) replaced by this one.
fn with_creep(den: &[Vec<f64>], gain: f64, method: &str) -> String {
    let mut tree: toml::Table = toml::from_str(PAPER).unwrap();
    let mut creep: toml::Table = toml::from_str(method).unwrap();
    creep.insert("gain".into(), toml::Value::Float(gain));
    creep.insert("num".into(), toml::Value::Array(vec![]));
    creep.insert("den".into(), factors(den));
    tree.insert("creep".into(), toml::Value::Table(creep));
    toml::to_string(&tree).unwrap()
}

/// The shipped model with the controller's factor `i` of its denominator replaced.
fn with_controller_factor(i: usize, f: Vec<f64>) -> String {
    let mut tree: toml::Table = toml::from_str(PAPER).unwrap();
    let Some(toml::Value::Table(k)) = tree.get_mut("controller") else {
        panic!("no [controller]");
    };
    let Some(toml::Value::Array(den)) = k.get_mut("den") else {
        panic!("no controller.den");
    };
    let at = i % den.len();
    den[at] = factors(&[f]).as_array().unwrap()[0].clone();
    toml::to_string(&tree).unwrap()
}

fn invalid_key(e: &ConfigError) -> Option<&str> {
    match e {
        ConfigError::File(FileError::Invalid { key, .. }) => Some(key),
        _ => None,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    #[test]
    fn a_stable_creep_section_loads(
        den in prop::collection::vec(factor(true), 1..4),
        gain in -1e-9..1e-9_f64,
        m in method(),
    ) {
        let text = with_creep(&den, gain, &m);
        let plan = parse_actuator(Path::new("creep.toml"), &text, &[]);
        prop_assert!(plan.is_ok(), "{:?}", plan.err());
    }

    #[test]
    fn an_unstable_creep_section_is_refused(
        good in prop::collection::vec(factor(true), 0..3),
        bad in factor(false),
        gain in prop_oneof![-1e-9..-1e-15_f64, 1e-15..1e-9_f64],
        m in method(),
    ) {
        let mut den = good;
        den.push(bad);
        let e = parse_actuator(Path::new("creep.toml"), &with_creep(&den, gain, &m), &[])
            .unwrap_err();
        prop_assert_eq!(invalid_key(&e), Some("observer model"), "{}", e);
        prop_assert!(e.to_string().contains("unstable"), "{}", e);
    }

    #[test]
    fn an_unstable_controller_is_refused(bad in factor(false), at in 0..8_usize) {
        let text = with_controller_factor(at, bad);
        let e = parse_actuator(Path::new("k.toml"), &text, &[]).unwrap_err();
        prop_assert_eq!(invalid_key(&e), Some("controller"), "{}", e);
    }
}
