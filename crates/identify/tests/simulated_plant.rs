//! Identification on the simulated plant, whose truth is known (crates/plant defaults:
//! D_true with the resonance 1 % below the paper's, damping 0.0081, real pole 4100 rad/s;
//! a 30-play PI truth; creep 0.8 % at 2 s + 1.2 % at 25 s; d_p, s_p, H, beta the paper's),
//! then the observer built from the identified values on a shortened Fig. 15.
//!
//! The slow experiments (sweep, creep, force) run the plant at 2 kHz, the step at 10 kHz and
//! Fig. 15 at 5 kHz to keep the test fast in a debug build (at 10 kHz D's zeros and H's fast
//! pole and zero lie beyond half the Nyquist frequency and keep the base model's values). The
//! identify-*.toml experiments are the same scenarios at the real 20 kHz.

mod common;

use std::path::PathBuf;

use selfsense_experiment::Experiment;
use selfsense_identify::{identify, Identified, Options, Recordings, Signals};
use selfsense_observer::ObserverParams;
use selfsense_telemetry::Frame;

use common::{assert_default_creep, rel};

fn experiment(toml: &str) -> Experiment {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../experiments/test.toml");
    Experiment::parse(&path, toml).unwrap()
}

fn record(name: &str, rate_hz: f64, body: &str) -> Signals {
    let toml = format!(
        "name = \"{name}\"\nmodel = \"../config/paper-actuator.toml\"\nmodel_overrides = [\"sample_rate_hz={rate_hz}\"]\n{body}"
    );
    Signals::from_frames(name, &experiment(&toml).frames().unwrap()).unwrap()
}

const STEP: &str = r#"
duration_s = 1.65
seed = 101
[[mode]]
at_s = 0.0
mode = "observe"
[voltage_v]
kind = "steps"
points = [[0.0, 0.0], [0.05, 20.0], [0.45, 5.0], [0.85, 30.0], [1.25, 0.0]]
"#;

const SWEEP: &str = r#"
duration_s = 16.1
seed = 102
[[mode]]
at_s = 0.0
mode = "observe"
[voltage_v]
kind = "linear"
points = [[0.0, 0.0], [1.0, 0.0], [3.0, 140.0], [4.8571, 10.0], [6.4286, 120.0], [7.7143, 30.0], [8.7143, 100.0], [9.4286, 50.0], [9.8571, 80.0], [10.1429, 60.0], [10.2857, 70.0], [11.2857, 0.0], [11.8571, 40.0], [12.3571, 5.0], [12.7143, 30.0], [13.0, 10.0], [13.1429, 20.0], [13.2571, 12.0], [13.3143, 16.0], [13.5429, 0.0], [13.9714, -30.0], [14.7571, 25.0], [15.1143, 0.0], [16.1, 0.0]]
"#;

// Shorter than identify-creep.toml (60 s instead of 120 s at 40 V, 20 s at 0 V).
const CREEP: &str = r#"
duration_s = 81.0
seed = 103
[[mode]]
at_s = 0.0
mode = "observe"
[voltage_v]
kind = "steps"
points = [[0.0, 0.0], [1.0, 40.0], [61.0, 0.0]]
"#;

const FORCE: &str = r#"
duration_s = 24.0
seed = 104
[[mode]]
at_s = 0.0
mode = "observe"
[voltage_v]
kind = "steps"
points = [[0.0, 0.0]]
[contact]
k_env_n_per_m = 1000.0
position_um = { kind = "linear", points = [[0.0, 20.0], [1.0, 20.0], [2.0, 0.0], [3.0, 0.0], [3.5, -1.0], [6.0, -1.0], [6.5, -2.0], [9.0, -2.0], [9.5, -3.0], [12.0, -3.0], [12.5, -4.0], [15.0, -4.0], [15.5, -5.0], [18.0, -5.0], [19.0, 0.0], [21.0, 0.0], [22.0, 20.0]] }
"#;

/// Fig. 15 compressed: the same reference shape twice as fast, up to 5 s into the hold at
/// 10 um (in contact with the 1000 N/m sensor at 8 um from about 5 s on).
const FIG15: &str = r#"
name = "fig15-short"
model = "../config/paper-actuator.toml"
model_overrides = ["sample_rate_hz=5000"]
duration_s = 11.0
seed = 15
[[mode]]
at_s = 0.0
mode = "control"
[reference_um]
kind = "linear"
points = [[0.0, 0.0], [1.0, 0.0], [4.0, 6.0], [6.0, 10.0], [11.0, 10.0]]
[contact]
k_env_n_per_m = 1000.0
position_um = { kind = "steps", points = [[0.0, 8.0]] }
"#;

/// Mean y_hat - y and F_hat - F, and the mean F, over 8-11 s of the shortened Fig. 15 run
/// with the observer `obs`.
fn fig15(obs: &ObserverParams) -> (f64, f64, f64) {
    let mut exp = experiment(FIG15);
    let ts = exp.plan.ts_s;
    exp.plan.observer = ObserverParams {
        ts_s: ts,
        ..obs.clone()
    };
    let fr = exp.frames().unwrap();
    let w: Vec<&Frame> = fr.iter().filter(|f| f.t_s >= 8.0).collect();
    let n = w.len() as f64;
    let ey = w.iter().map(|f| f.y_hat_m - f.y_true_m).sum::<f64>() / n;
    let ef = w.iter().map(|f| f.f_hat_n - f.f_true_n).sum::<f64>() / n;
    let f = w.iter().map(|f| f.f_true_n).sum::<f64>() / n;
    (ey, ef, f)
}

#[test]
fn identified_parameters_match_the_plant_truth_and_the_observer_meets_the_paper() {
    let t0 = std::time::Instant::now();
    let base = experiment(&format!(
        "name = \"b\"\nmodel = \"../config/paper-actuator.toml\"\n{STEP}"
    ))
    .plan
    .observer;
    let rec = Recordings {
        hold: None,
        step: Some(record("step", 10000.0, STEP)),
        sweep: Some(record("sweep", 2000.0, SWEEP)),
        creep: Some(record("creep", 2000.0, CREEP)),
        force: Some(record("force", 2000.0, FORCE)),
    };
    eprintln!("simulated in {:.1} s", t0.elapsed().as_secs_f64());
    let id: Identified = identify(&base, &rec, &Options::default()).unwrap();
    eprintln!("identified in {:.1} s", t0.elapsed().as_secs_f64());
    eprintln!("{}", id.report());

    // Truth (crates/plant/src/params.rs defaults).
    let d_p = 0.690e-6;
    let alpha = base.alpha_c_per_m;
    let wn_true = 0.99 * 1.36e7_f64.sqrt();

    // Creep: 0.8 % at 2 s and 1.2 % at 25 s of alpha d_p.
    let c = id.creep.as_ref().unwrap();
    assert_default_creep(c, alpha * d_p);

    // Hysteresis: 15 non-negative weights reproducing the sweep's charge to a few nm.
    let h = id.hysteresis.as_ref().unwrap();
    assert_eq!(h.weights_c_per_v.len(), 15);
    assert!(h.weights_c_per_v.iter().all(|w| *w >= 0.0));
    assert!(
        h.quality.rms / alpha < 8e-9,
        "{} m rms",
        h.quality.rms / alpha
    );

    // Step: alpha, d_p within 1 %, resonance and D's real pole, H's slow poles and zeros.
    let st = id.step.as_ref().unwrap();
    assert!(rel(st.alpha_c_per_m.unwrap(), alpha) < 0.002);
    assert!(
        rel(st.d_p_m_per_v.unwrap(), d_p) < 0.01,
        "d_p {:?}",
        st.d_p_m_per_v
    );
    // The steps' secant is far from d_p: the reason d_p comes from the charge.
    assert!(st.secant_m_per_v.unwrap() < 0.95 * d_p);
    let d = st.d.as_ref().unwrap();
    let (wn, zeta) = d.model.poles_pairs[0];
    assert!(
        rel(wn, wn_true) < 0.001,
        "resonance {} Hz",
        wn / std::f64::consts::TAU
    );
    assert!(rel(zeta, 0.0081) < 0.05, "damping {zeta}");
    // D's real pole trades off with its zeros, held at 10 kHz (at 20 kHz: 4100.1 rad/s).
    assert!(
        rel(d.model.poles_real[0], 4100.0) < 0.08,
        "{:?}",
        d.model.poles_real
    );
    let hp = &st.n.model.poles_real;
    assert!(
        rel(hp[0], 12.9) < 0.03 && rel(hp[1], 224.0) < 0.03,
        "H poles {hp:?}"
    );
    assert!(
        rel(st.h.dc_gain(), -0.18965) < 0.02,
        "H(0) {}",
        st.h.dc_gain()
    );

    // Force series: s_p within 2 % (here much better: the sensors are ideal), beta.
    let f = id.force.as_ref().unwrap();
    assert!(rel(f.s_p_m_per_n.unwrap(), 1.2858e-3) < 0.02);
    assert!(rel(f.beta_c_per_n, 1.03e-6) < 0.01);

    // The TOML fragment loads as config sections.
    let text = id.to_toml();
    let tree: toml::Table = toml::from_str(&text).unwrap();
    assert!(tree.contains_key("hysteresis") && tree.contains_key("creep"));

    // The observer with the identified hysteresis and creep meets the paper's accuracy in
    // contact (about 200 nm over the load, force within 6 %); the hand-made PI without creep
    // (the former config) misses it by far.
    let identified = id.apply(&base, false);
    let (ey, ef, fm) = fig15(&identified);
    eprintln!(
        "fig15 identified: y_hat - y {:.1} nm, F_hat - F {:.1} uN of {:.3} mN",
        ey * 1e9,
        ef * 1e6,
        fm * 1e3
    );
    assert!(fm > 1.0e-3, "in contact: {fm} N");
    assert!(ey.abs() < 200e-9, "y_hat error {ey}");
    assert!(ef.abs() < 0.06 * fm, "F_hat error {ef} of {fm}");
    let mut old = base.clone();
    let paper = ObserverParams::paper_defaults(base.ts_s);
    old.hysteresis_thresholds_v = paper.hysteresis_thresholds_v;
    old.hysteresis_weights_c_per_v = paper.hysteresis_weights_c_per_v;
    old.creep = None;
    let (ey_old, ef_old, fm_old) = fig15(&old);
    eprintln!(
        "fig15 hand-made PI: y_hat - y {:.1} nm, F_hat - F {:.1} uN of {:.3} mN",
        ey_old * 1e9,
        ef_old * 1e6,
        fm_old * 1e3
    );
    assert!(ey_old.abs() > 5.0 * ey.abs().max(20e-9));
}
