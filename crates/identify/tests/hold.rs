//! The hold fit (leakage resistance R_fp, dielectric absorption k_DA / tau_DA) on the
//! simulated plant with known truth: the shipped `experiments/identify-hold.toml` with the
//! plant's leakage, absorption and creep changed; the truth is the plant parameters each
//! test sets. At 2 kHz (the lowest rate the model's prewarped D allows): the plant
//! integrates exactly, so the slow physics is the 20 kHz one; the ADC noise per sample is
//! the same, so the fit sees 10 times fewer samples.
//!
//! Tolerances: R_fp and k_DA within 1 %, tau_DA within 2 %. Measured here: at most 0.15 %,
//! 0.15 % and 0.27 % (the DAC's quantisation, docs/identification.md).

mod common;

use std::path::PathBuf;

use selfsense_experiment::Experiment;
use selfsense_identify::{
    identify, HoldFit, Identified, IdentifyError, Options, Recordings, Signals,
};
use selfsense_observer::ObserverParams;

use common::{assert_default_creep, rel};

/// The paper's values (config/paper-actuator.toml and the plant's defaults).
const R_FP: f64 = 4.35e11;
const K_DA: f64 = -6.94e-10;
const TAU_DA: f64 = 60.0;

fn shipped(name: &str) -> (PathBuf, String) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../../experiments/{name}"));
    let text = std::fs::read_to_string(&path).unwrap();
    (path, text)
}

/// The shipped hold experiment at `rate_hz` with `plant` (a `[plant...]` TOML fragment), one
/// plant sub-step per tick (the blocks are integrated exactly; only the 40 us of a step's
/// slew is seen as a straight line over the tick: far below a pC here, and 2.6 times faster).
fn hold_experiment(plant: &str, rate_hz: f64) -> Experiment {
    let (path, text) = shipped("identify-hold.toml");
    // The calibration is off: it changes y_hat, not the open-loop record, and costs time.
    let text = text.replacen(
        "model_overrides = [",
        &format!("model_overrides = [\"sample_rate_hz={rate_hz}\", \"observer.calibration.enabled=false\", "),
        1,
    );
    Experiment::parse(
        &path,
        &format!("{text}\n[plant]\nsubsteps_per_tick = 1\n{plant}\n"),
    )
    .unwrap()
}

fn base() -> ObserverParams {
    hold_experiment("", 2000.0).plan.observer
}

fn hold_record(plant: &str) -> Signals {
    let t0 = std::time::Instant::now();
    let s =
        Signals::from_frames("hold", &hold_experiment(plant, 2000.0).frames().unwrap()).unwrap();
    eprintln!("simulated in {:.1} s", t0.elapsed().as_secs_f64());
    s
}

/// The paper plant's record, simulated once for the tests that use it.
fn paper_record() -> Signals {
    static REC: std::sync::OnceLock<Signals> = std::sync::OnceLock::new();
    REC.get_or_init(|| hold_record("")).clone()
}

fn identify_hold(s: Signals) -> Identified {
    let rec = Recordings {
        hold: Some(s),
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    let id = identify(&base(), &rec, &Options::default()).unwrap();
    eprintln!("identified in {:.1} s", t0.elapsed().as_secs_f64());
    eprintln!("{}", id.report());
    id
}

fn fit(s: Signals) -> HoldFit {
    identify_hold(s).hold.unwrap()
}

/// Asserts R_fp within 1 %, k_DA within 1 % and tau_DA within 2 % of the truth.
fn check(h: &HoldFit, r: f64, k: f64, tau: f64) {
    let rf = h.r_leak_ohm.expect("leakage identified");
    eprintln!(
        "R_fp {:+.3} %, k_DA {:+.3} %, tau_DA {:+.3} %",
        100.0 * (rf / r - 1.0),
        100.0 * (h.k_da_c_per_v.value / k - 1.0),
        100.0 * (h.tau_da_s.value / tau - 1.0)
    );
    assert!(rel(rf, r) < 0.01, "R_fp {rf:e}, truth {r:e}");
    assert!(h.da_detected);
    assert!(
        rel(h.k_da_c_per_v.value, k) < 0.01,
        "k_DA {:e}, truth {k:e}",
        h.k_da_c_per_v.value
    );
    assert!(
        rel(h.tau_da_s.value, tau) < 0.02,
        "tau_DA {}, truth {tau}",
        h.tau_da_s.value
    );
}

/// Also: the `[charge_amp]` section written is a complete replacement of the model file's
/// (every key but the transfer function), and the config accepts its values.
#[test]
fn the_paper_plant() {
    let id = identify_hold(paper_record());
    let h = id.hold.clone().unwrap();
    check(&h, R_FP, K_DA, TAU_DA);
    let text = id.to_toml();
    let tree: toml::Table = toml::from_str(&text).unwrap();
    let section = tree["charge_amp"].as_table().unwrap();
    let model_path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-actuator.toml");
    let model: toml::Table =
        toml::from_str(&std::fs::read_to_string(&model_path).unwrap()).unwrap();
    let mut keys: Vec<&String> = model["charge_amp"]
        .as_table()
        .unwrap()
        .keys()
        .filter(|k| *k != "transfer")
        .collect();
    let mut written: Vec<&String> = section.keys().collect();
    keys.sort();
    written.sort();
    assert_eq!(keys, written);
    let overrides: Vec<String> = section
        .iter()
        .map(|(k, v)| format!("charge_amp.{k}={v}"))
        .collect();
    let plan = selfsense_config::load_actuator(&model_path, &overrides).unwrap();
    let o = plan.observer;
    assert!(rel(o.r_leak_ohm, h.r_leak_ohm.unwrap()) < 1e-5);
    assert!(rel(o.k_da_c_per_v, h.k_da_c_per_v.value) < 1e-5);
    assert!(rel(o.tau_da_s, h.tau_da_s.value) < 1e-5);
    let applied = id.apply(&base(), false);
    assert_eq!(applied.r_leak_ohm, h.r_leak_ohm.unwrap());
    assert_eq!(applied.tau_da_s, h.tau_da_s.value);
    // The charge residual is the ADC noise and the DAC's quantisation (the recorded U is
    // the command; the piezo gets the nearest code, C_r x up to 3 mV).
    assert!(h.quality.rms < 30e-12, "{} C rms", h.quality.rms);
    assert_eq!(h.resets, 0);
    assert_eq!(h.holds, 5);
}

/// Also the complete identification: the creep fit of the same plant (a 60 s step, the
/// plant's creep 0.8 % at 2 s + 1.2 % at 25 s) with the hold's leakage and absorption is
/// right; with the base model's it takes the absorption's error for creep.
#[test]
fn leakage_20_pct_low_and_absorption_30_pct_slower() {
    let plant = "[plant.charge_amp]\nr_leak_ohm = 3.48e11\ntau_da_s = 78.0";
    let hold = hold_record(plant);
    let h = fit(hold.clone());
    check(&h, 0.8 * R_FP, K_DA, 1.3 * TAU_DA);

    let (path, _) = shipped("identify-creep.toml");
    let creep_exp = format!(
        "name = \"creep\"\nmodel = \"../config/paper-actuator.toml\"\n\
         model_overrides = [\"sample_rate_hz=2000\", \"observer.calibration.enabled=false\"]\n\
         duration_s = 81.0\nseed = 103\n[[mode]]\nat_s = 0.0\nmode = \"observe\"\n\
         [voltage_v]\nkind = \"steps\"\npoints = [[0.0, 0.0], [1.0, 40.0], [61.0, 0.0]]\n{plant}\n"
    );
    let creep = Signals::from_frames(
        "creep",
        &Experiment::parse(&path, &creep_exp)
            .unwrap()
            .frames()
            .unwrap(),
    )
    .unwrap();
    let alpha_dp = base().alpha_c_per_m * 0.690e-6;
    let run = |hold: Option<Signals>| {
        let rec = Recordings {
            hold,
            creep: Some(creep.clone()),
            ..Default::default()
        };
        let id = identify(&base(), &rec, &Options::default()).unwrap();
        let c = id.creep.unwrap();
        eprintln!(
            "creep: {:?} s, {:?} % of alpha d_p",
            c.time_constants_s,
            c.gains_c_per_v
                .iter()
                .map(|g| 100.0 * g / alpha_dp)
                .collect::<Vec<_>>()
        );
        c
    };
    let with = run(Some(hold));
    assert_default_creep(&with, alpha_dp);
    let without = run(None);
    assert!(
        rel(without.gains_c_per_v[1], 0.012 * alpha_dp) > 0.2,
        "the base model's absorption error should go into the creep: {:?}",
        without.gains_c_per_v
    );
}

#[test]
fn leakage_30_pct_high_absorption_30_pct_faster_and_half_stronger() {
    let h = fit(hold_record(
        "[plant.charge_amp]\nr_leak_ohm = 5.655e11\ntau_da_s = 42.0\nk_da_c_per_v = -1.041e-9",
    ));
    check(&h, 1.3 * R_FP, 1.5 * K_DA, 0.7 * TAU_DA);
}

/// A creep with the absorption's own time constant, 3 % of the displacement (its charge,
/// 20.5 nC at 40 V, is 1.5 times the absorption's and of the opposite sign): the
/// displacement sensor sees it, so it is not taken for absorption.
#[test]
fn creep_at_the_absorptions_time_constant_is_not_taken_for_absorption() {
    let h = fit(hold_record(
        "[plant.charge_amp]\nk_da_c_per_v = -3.47e-10\n[plant.creep]\nfractions = [0.03]\ntime_constants_s = [60.0]",
    ));
    check(&h, R_FP, 0.5 * K_DA, TAU_DA);
}

/// No absorption at all, a 4 % creep over 5 and 60 s: k_DA within 0.5 % of the paper's
/// |k_DA| of zero.
#[test]
fn creep_without_absorption_gives_no_absorption() {
    let h = fit(hold_record(
        "[plant.charge_amp]\nr_leak_ohm = 3.48e11\nk_da_c_per_v = 0.0\n[plant.creep]\nfractions = [0.01, 0.03]\ntime_constants_s = [5.0, 60.0]",
    ));
    assert!(
        h.k_da_c_per_v.value.abs() < 0.005 * K_DA.abs(),
        "k_DA {:e}",
        h.k_da_c_per_v.value
    );
    let rf = h.r_leak_ohm.unwrap();
    assert!(rel(rf, 0.8 * R_FP) < 0.01, "R_fp {rf:e}");
}

/// A constant current into the charge amplifier's input (2 pA: over the 602 s, 1.2 nC, 9 %
/// of the leakage's charge), added to the record as the U_o it makes (-I_0 t / C), and a
/// displacement sensor drifting -50 nm over the record (its charge equivalent alpha y, -1.2
/// nC): both are charges growing with t whatever U does. The I_0 term takes them (it moves
/// by `I_0 - alpha dy/dt` from the unchanged record's), and R_fp, k_DA, tau_DA stay.
#[test]
fn a_constant_input_current_and_a_sensor_drift_are_not_taken_for_leakage() {
    let h0 = fit(paper_record());
    let mut s = paper_record();
    let i0 = 2e-12;
    let drift = -50e-9 / 602.0;
    let c = base().c_feedback_f;
    for (k, (uo, y)) in s.uo_v.iter_mut().zip(s.y_m.iter_mut()).enumerate() {
        let t = k as f64 * s.ts_s;
        *uo -= i0 * t / c;
        *y += drift * t;
    }
    let h = fit(s);
    check(&h, R_FP, K_DA, TAU_DA);
    let moved = h.drift_current_a.value - h0.drift_current_a.value;
    let expected = i0 - base().alpha_c_per_m * drift;
    assert!(
        rel(moved, expected) < 0.02,
        "I_0 moved by {moved:e}, expected {expected:e}"
    );
    assert!(rel(h.leak_conductance_s.value, h0.leak_conductance_s.value) < 1e-3);
    assert!(rel(h.k_da_c_per_v.value, h0.k_da_c_per_v.value) < 1e-3);
    assert!(rel(h.tau_da_s.value, h0.tau_da_s.value) < 1e-3);
}

#[test]
fn a_hold_without_displacement_is_refused() {
    let mut s = paper_record();
    s.y_m.iter_mut().for_each(|y| *y = f64::NAN);
    let rec = Recordings {
        hold: Some(s),
        ..Default::default()
    };
    match identify(&base(), &rec, &Options::default()) {
        Err(IdentifyError::Data { message, .. }) => {
            assert!(message.contains("displacement"), "{message}")
        }
        other => panic!("{other:?}"),
    }
}
