//! What the charge amplifier's slow dynamics act on in the force channel (observer-spec.md
//! step 6). The charge is made by the plant equation of docs/model.md section 6,
//! `C_r U - C U_o = (C_r - C H(s)) U_eq`, with `U_eq = Gamma(U) / (alpha d_p)` from a
//! hysteretic Prandtl-Ishlinskii operator, no force, no leakage and no absorption: the true
//! force is 0 on every tick.
//!
//! - `QuasiStatic` filters `U_eq` through `C (H(s) - H(0))`, as the plant does: F_s is 0 to
//!   round-off whatever U does.
//! - `Voltage` (the literal form of docs/model.md section 3) filters U: F_s is exactly the
//!   predicted bias `-C (H(s) - H(0)) (U_eq - U) / beta`, which decays with H's slow poles
//!   after a step.

use selfsense_dsp::{discretise, PrandtlIshlinskii, SosFilter};
use selfsense_observer::{ChargeAmpInput, ObserverParams, StaticObserver};

const TS: f64 = 50e-6;

/// A strongly hysteretic operator (the plays above r = 0 carry a third of the slope), no
/// leakage or absorption, and alpha consistent with H(0) to round-off.
fn params(input: ChargeAmpInput) -> ObserverParams {
    let mut p = ObserverParams::paper_defaults(TS);
    p.charge_amp_input = input;
    p.r_leak_ohm = 1e300;
    p.k_da_c_per_v = 0.0;
    let h0 = p.charge_amp.tf.dc_gain();
    let alpha_dp = p.c_reference_f - p.c_feedback_f * h0;
    p.alpha_c_per_m = alpha_dp / p.d_p_m_per_v;
    p.hysteresis_thresholds_v = (0..8).map(|i| 5.0 * i as f64).collect();
    let mut w = vec![alpha_dp / 3.0 / 7.0; 8];
    w[0] = alpha_dp * 2.0 / 3.0;
    p.hysteresis_weights_c_per_v = w;
    p
}

/// U: 0, a 20 V step at 10 ms, a ramp up to 35 V, back down to 5 V, a hold.
fn voltage(k: usize) -> f64 {
    let t = k as f64 * TS;
    match t {
        t if t < 0.01 => 0.0,
        t if t < 0.15 => 20.0,
        t if t < 0.25 => 20.0 + 150.0 * (t - 0.15),
        t if t < 0.35 => 35.0 - 300.0 * (t - 0.25),
        _ => 5.0,
    }
}

struct Run {
    /// F_s per tick, N.
    f_s: Vec<f64>,
    /// The predicted Voltage-form bias `-C (H(s) - H(0)) (U_eq - U) / beta` per tick, N.
    predicted: Vec<f64>,
}

fn run(input: ChargeAmpInput) -> Run {
    let p = params(input);
    let mut obs = StaticObserver::new(&p).unwrap();
    let hd = discretise(&p.charge_amp.tf, p.charge_amp.method, TS).unwrap();
    let mut h_plant = SosFilter::from_zpk(&hd).unwrap();
    let mut h_bias = SosFilter::from_zpk(&hd).unwrap();
    let mut gamma =
        PrandtlIshlinskii::new(&p.hysteresis_thresholds_v, &p.hysteresis_weights_c_per_v).unwrap();
    let h0 = p.charge_amp.tf.dc_gain();
    let alpha_dp = p.alpha_c_per_m * p.d_p_m_per_v;
    let (c, c_r) = (p.c_feedback_f, p.c_reference_f);
    let (mut f_s, mut predicted) = (Vec::new(), Vec::new());
    for k in 0..8_000 {
        let u = voltage(k);
        let u_eq = gamma.step(u) / alpha_dp;
        // The plant: C U_o = C_r U - (C_r - C H(s)) U_eq.
        let uo = (c_r * u - c_r * u_eq + c * h_plant.step(u_eq)) / c;
        f_s.push(obs.step(u, uo).f_s_n);
        let d = u_eq - u;
        predicted.push(-c * (h_bias.step(d) - h0 * d) / p.beta_c_per_n);
    }
    Run { f_s, predicted }
}

#[test]
fn quasi_static_input_leaves_no_force_bias_after_steps_and_ramps() {
    let r = run(ChargeAmpInput::QuasiStatic);
    let worst = r.f_s.iter().fold(0.0_f64, |m, f| m.max(f.abs()));
    assert!(worst < 1e-12, "largest |F_s| {worst:e} N with no force");
}

#[test]
fn voltage_input_carries_the_predicted_slow_bias() {
    let r = run(ChargeAmpInput::Voltage);
    let peak = r.predicted.iter().fold(0.0_f64, |m, f| m.max(f.abs()));
    // The bias is real and large: H's slow poles (12.9, 224 rad/s) on U_eq - U.
    assert!(peak > 50e-6, "predicted bias peak only {peak:e} N");
    for (k, (f, want)) in r.f_s.iter().zip(&r.predicted).enumerate() {
        assert!(
            (f - want).abs() < 1e-9 + 1e-9 * want.abs(),
            "tick {k}: F_s {f:e} N, predicted {want:e} N"
        );
    }
    // 0.1 s after the 20 V step it is still there (H's 12.9 rad/s pole: 78 ms).
    let k = 200 + 2_000;
    assert!(r.predicted[k].abs() > 10e-6, "{:e}", r.predicted[k]);
}
