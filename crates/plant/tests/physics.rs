//! The simulated plant against physics: every expected number here is computed from
//! the parameters by a closed form (or comes from docs/model.md), not from the plant's code.

use selfsense_hal::{Daq, Error as _, ErrorKind, Inputs, Outputs};
use selfsense_plant::{
    ChannelTruth, Contact, ContactSide, FaultInjection, FaultWindow, NoiseBurst, PlantError,
    PlantParams, Rail, RailFault, SimulatedPlant,
};

const FS: f64 = 20_000.0;

fn plant(params: PlantParams) -> SimulatedPlant {
    SimulatedPlant::new(FS, &[params]).expect("valid parameters")
}

/// Holds `u` on channel 0 for `ticks` exchanges; returns the last truth.
fn hold(p: &mut SimulatedPlant, u: f64, ticks: usize) -> ChannelTruth {
    let mut out = Outputs::default();
    out.u_volts[0] = u;
    let mut inp = Inputs::default();
    for _ in 0..ticks {
        p.exchange(&out, &mut inp).expect("no fault injected");
    }
    *p.channel_truth(0).unwrap()
}

/// The voltage the DAC + HV chain really produces for a wanted `u` (16 bits on
/// +/-10 V, gain 20): an independent re-computation of the quantisation.
fn dac_volts_at_piezo(u: f64) -> f64 {
    let lsb = 20.0 / 65536.0;
    let code = ((u / 20.0 + 10.0) / lsb).round().clamp(0.0, 65535.0);
    20.0 * (-10.0 + code * lsb)
}

/// Product of the constant coefficients of a list of factors.
fn at_zero(factors: &[Vec<f64>]) -> f64 {
    factors.iter().map(|f| f[f.len() - 1]).product()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

// ---------------------------------------------------------------- free, linear

#[test]
fn step_settles_at_d_p_u_times_d_true_at_zero() {
    let params = PlantParams::linear_noiseless();
    let d = &params.mechanics.dynamics;
    let d0 = d.gain * at_zero(&d.num) / at_zero(&d.den);
    // The default truth keeps the paper's D(0) = 0.99929.
    assert!((d0 - 0.99929).abs() < 1e-5);
    let d_p = params.mechanics.d_p_m_per_v;
    let mut p = plant(params);
    let t = hold(&mut p, 20.0, 30_000);
    let u = dac_volts_at_piezo(20.0);
    assert_eq!(t.u_piezo_v, u);
    let expected = d_p * u * d0;
    assert!(rel(t.y_m, expected) < 1e-9, "y {} vs {}", t.y_m, expected);
    assert_eq!(t.f_n, 0.0);
    assert!(!t.in_contact);
}

#[test]
fn uo_settles_at_h_true_at_zero_times_u() {
    let params = PlantParams::linear_noiseless();
    let h = &params.charge_amp.transfer;
    let h0 = h.gain * at_zero(&h.num) / at_zero(&h.den);
    // docs/model.md section 2: H(0) = -0.18965.
    assert!((h0 + 0.18965).abs() < 1e-5, "H(0) = -0.18965");
    let mut p = plant(params);
    let t = hold(&mut p, -30.0, 40_000);
    let u = dac_volts_at_piezo(-30.0);
    assert!(rel(t.uo_v, h0 * u) < 1e-9, "U_o {} vs {}", t.uo_v, h0 * u);
    // Noise off: the ADC reading is within half a step of it.
    assert!((t.uo_sampled_v - t.uo_v).abs() <= 0.5 * 20.0 / 65536.0 + 1e-12);
}

#[test]
fn uo_jumps_by_the_feedthrough_of_h_at_a_step() {
    // Right after a step U_o moves by H(inf) dU = -0.158 dU (the fast pole at 5.5e4
    // rad/s has decayed by e^{-2.75} within the first tick: check the order only).
    let mut p = plant(PlantParams::linear_noiseless());
    let t = hold(&mut p, 10.0, 2);
    let u = dac_volts_at_piezo(10.0);
    assert!(t.uo_v < -0.158 * u * 0.99 && t.uo_v > -0.18965 * u);
}

/// Zero crossings (linear interpolation) of `x` sampled every `ts`.
fn crossings(x: &[f64], ts: f64) -> Vec<f64> {
    let mut out = Vec::new();
    for k in 1..x.len() {
        if (x[k - 1] < 0.0) != (x[k] < 0.0) {
            let frac = x[k - 1] / (x[k - 1] - x[k]);
            out.push((k as f64 - 1.0 + frac) * ts);
        }
    }
    out
}

#[test]
fn step_response_rings_at_the_d_true_poles() {
    let params = PlantParams::linear_noiseless();
    let quad = params.mechanics.dynamics.den[1].clone();
    let (a1, a0) = (quad[1], quad[2]);
    // Poles -a1/2 +/- j sqrt(a0 - a1^2/4).
    let wd_expected = (a0 - a1 * a1 / 4.0).sqrt();
    let zeta_expected = a1 / (2.0 * a0.sqrt());
    let d_p = params.mechanics.d_p_m_per_v;
    let d = params.mechanics.dynamics.clone();
    let d0 = d.gain * at_zero(&d.num) / at_zero(&d.den);
    let mut p = plant(params);
    let mut out = Outputs::default();
    out.u_volts[0] = 10.0;
    let mut inp = Inputs::default();
    let y_ss = d_p * dac_volts_at_piezo(10.0) * d0;
    let mut dev = Vec::new();
    for _ in 0..4000 {
        p.exchange(&out, &mut inp).unwrap();
        dev.push(p.channel_truth(0).unwrap().y_m - y_ss);
    }
    let ts = 1.0 / FS;
    // Skip the first 5 ms (the real pole at -4100 rad/s).
    let c: Vec<f64> = crossings(&dev[100..], ts);
    assert!(c.len() > 100, "{} crossings", c.len());
    let half_period = (c[c.len() - 1] - c[0]) / (c.len() - 1) as f64;
    let wd = core::f64::consts::PI / half_period;
    assert!(rel(wd, wd_expected) < 2e-3, "wd {wd} vs {wd_expected}");
    // The paper's resonance (586.9 Hz) is 1 % away: the test tells them apart.
    assert!(rel(wd, 1.36e7f64.sqrt()) > 5e-3);

    // Damping from the decay of the peaks between the first and last full periods.
    let peak = |from: usize, to: usize| -> f64 {
        dev[from..to].iter().fold(0.0f64, |m, v| m.max(v.abs()))
    };
    let period = (2.0 * core::f64::consts::PI / wd_expected / ts) as usize;
    let (k1, k2) = (200usize, 3600usize);
    let a_1 = peak(k1, k1 + period);
    let a_2 = peak(k2, k2 + period);
    let sigma = (a_1 / a_2).ln() / ((k2 - k1) as f64 * ts);
    let zeta = sigma / a0.sqrt();
    assert!(
        rel(zeta, zeta_expected) < 0.03,
        "zeta {zeta} vs {zeta_expected}"
    );
}

// ---------------------------------------------------------------- hysteresis, creep

#[test]
fn hysteresis_descending_branch_follows_the_masing_rule() {
    // Any Prandtl-Ishlinskii operator obeys Masing's rule: from a turning point M the
    // descending branch is y(M) - 2 y_virgin((M - U) / 2).
    let mut params = PlantParams::linear_noiseless();
    params.hysteresis = selfsense_plant::HysteresisParams::default();
    params.hv_amp.slew_v_per_s = f64::INFINITY;
    let mut p = plant(params.clone());
    // Quasi-static staircase: y_qs_free has no dynamics, so one tick per level works.
    // Levels of 164 DAC codes (1.0009765625 V) are exact through the DAC, so the
    // half-differences (M - U) / 2 are levels too.
    let step = 164.0 * 20.0 * 20.0 / 65536.0;
    let levels: Vec<f64> = (0..=100).map(|i| i as f64 * step).collect();
    assert!(levels.iter().all(|u| dac_volts_at_piezo(*u) == *u));
    let mut virgin = vec![0.0; 101];
    for (i, &u) in levels.iter().enumerate() {
        virgin[i] = hold(&mut p, u, 2).y_qs_free_m;
    }
    let y_m = virgin[100];
    for i in (0..100).rev() {
        let y = hold(&mut p, levels[i], 2).y_qs_free_m;
        if (100 - i) % 2 == 0 {
            let expected = y_m - 2.0 * virgin[(100 - i) / 2];
            assert!((y - expected).abs() < 1e-15, "U = {i}: {y} vs {expected}");
        }
    }
    // The loop is open: at 50 V the descending branch lies above the virgin curve by
    // 2.98 % of d_p * 100 V (numpy, scripts in docs/plant.md).
    let y_down_50 = y_m - 2.0 * virgin[25];
    let width = (y_down_50 - virgin[50]) / (params.mechanics.d_p_m_per_v * 100.0 * step);
    assert!((width - 0.0298).abs() < 5e-4, "loop width {width}");
}

#[test]
fn virgin_curve_starts_with_the_linear_weight() {
    // Below the first threshold (5 V) only the r = 0 play moves: slope d_p - sum w.
    let mut params = PlantParams::linear_noiseless();
    params.hysteresis = selfsense_plant::HysteresisParams::default();
    let sum: f64 = params.hysteresis.weights_m_per_v.iter().sum();
    assert!(rel(sum, 0.125 * 0.690e-6) < 1e-12);
    let d_p = params.mechanics.d_p_m_per_v;
    let mut p = plant(params);
    let t = hold(&mut p, 4.0, 10);
    let u = dac_volts_at_piezo(4.0);
    assert!(rel(t.y_qs_free_m, (d_p - sum) * u) < 1e-12);
    assert!(rel(t.hysteresis_m, sum * u) < 1e-9);
}

/// Response of `1 / (1 + tau s)` at `t >= t_r` to a ramp from 0 to 1 over `[0, t_r]`,
/// then held: `1 - (tau / t_r) (e^{t_r / tau} - 1) e^{-t / tau}`.
fn lag_after_ramp(tau: f64, t_r: f64, t: f64) -> f64 {
    1.0 - (tau / t_r) * (t_r / tau).exp_m1() * (-t / tau).exp()
}

/// Tick rate of the slow tests: the integration is exact, so 100 Hz gives the physics of
/// 20 kHz at 1/200 of the cost.
const SLOW_FS: f64 = 100.0;
/// The HV ramp of a 50 V step in the slow tests: exactly one tick.
const SLOW_RAMP_S: f64 = 1.0 / SLOW_FS;

/// A plant ticking at `SLOW_FS`, one sub-step per tick, with the HV slew set so that a
/// 50 V step is an exact one-tick ramp: the input of the slow blocks is known exactly.
fn slow_plant(mut params: PlantParams) -> SimulatedPlant {
    params.substeps_per_tick = 1;
    params.hv_amp.slew_v_per_s = 50.0 / SLOW_RAMP_S;
    SimulatedPlant::new(SLOW_FS, &[params]).unwrap()
}

/// The truth of a [`slow_plant`] holding [`U50`] from 0 s, one tick after each of `times_s`.
fn held_at_u50(params: PlantParams, times_s: &[f64]) -> Vec<(f64, ChannelTruth)> {
    let mut p = slow_plant(params);
    let mut done = 0usize;
    let mut out = Vec::with_capacity(times_s.len());
    for &t_s in times_s {
        let target = (t_s * SLOW_FS) as usize + 1;
        out.push((t_s, hold(&mut p, U50, target - done)));
        done = target;
    }
    out
}

/// 50 V as the DAC really produces it (exactly representable: 8192 codes above 0 V).
const U50: f64 = 50.0;

#[test]
fn creep_adds_its_fractions_with_their_time_constants() {
    let mut params = PlantParams::linear_noiseless();
    params.creep = selfsense_plant::CreepParams::default();
    let d_p = params.mechanics.d_p_m_per_v;
    let (f, tau) = (
        params.creep.fractions.clone(),
        params.creep.time_constants_s.clone(),
    );
    assert!(rel(f.iter().sum::<f64>(), 0.02) < 1e-12);
    assert_eq!(dac_volts_at_piezo(U50), U50);
    for (t_s, t) in held_at_u50(params, &[1.0, 2.0, 25.0, 60.0]) {
        let expected: f64 = f
            .iter()
            .zip(&tau)
            .map(|(f, tau)| d_p * U50 * f * lag_after_ramp(*tau, SLOW_RAMP_S, t.t_s))
            .sum();
        assert!(
            (t.creep_m - expected).abs() < 1e-9 * expected,
            "t = {t_s}: {} vs {expected}",
            t.creep_m
        );
        assert!((t.y_qs_free_m - (d_p * U50 + expected)).abs() < 1e-12 * d_p * U50);
    }
}

// ---------------------------------------------------------------- contact

#[test]
fn contact_steady_state_follows_the_model_formula() {
    let params = PlantParams::linear_noiseless();
    let s_p = params.mechanics.s_p_m_per_n;
    let beta = params.charge_amp.beta_c_per_n;
    let c = params.charge_amp.c_feedback_f;
    let mut free = plant(params.clone());
    let mut touching = plant(params);
    let (y_c, k) = (5e-6, 1000.0);
    touching.set_contact(0, Some(Contact::new(y_c, k))).unwrap();
    let tf = hold(&mut free, 20.0, 40_000);
    let tc = hold(&mut touching, 20.0, 40_000);
    assert!(tc.in_contact);
    assert_eq!(tc.y_free_m, tf.y_m);
    let y = (tf.y_m + s_p * k * y_c) / (1.0 + s_p * k);
    let f = k * (y - y_c);
    assert!(rel(tc.y_m, y) < 1e-12 && rel(tc.f_n, f) < 1e-12);
    // About 3.8 mN for 13.8 um free against 5 um.
    assert!(f > 3.8e-3 && f < 3.9e-3, "F = {f}");
    // The force's charge beta F appears at U_o as -beta F / C.
    let duo = tc.uo_v - tf.uo_v;
    assert!(
        rel(duo, -beta * f / c) < 1e-9,
        "dU_o {duo} vs {}",
        -beta * f / c
    );
}

#[test]
fn contact_on_the_negative_side_and_a_preloaded_object() {
    let params = PlantParams::linear_noiseless();
    let s_p = params.mechanics.s_p_m_per_n;
    let k = 500.0;

    // Object on the -y side at -2 um, tip driven to about -6.9 um: F < 0.
    let mut p = plant(params.clone());
    let below = Contact {
        y_c_m: -2e-6,
        k_env_n_per_m: k,
        side: ContactSide::Negative,
        stiffening_m: None,
    };
    p.set_contact(0, Some(below)).unwrap();
    let t = hold(&mut p, -10.0, 40_000);
    assert!(t.in_contact && t.f_n < 0.0);
    let y = (t.y_free_m + s_p * k * below.y_c_m) / (1.0 + s_p * k);
    assert!(rel(t.y_m, y) < 1e-12);
    assert!(rel(t.f_n, k * (y - below.y_c_m)) < 1e-12);
    // Driven the other way, the tip leaves it.
    let t = hold(&mut p, 10.0, 40_000);
    assert!(!t.in_contact && t.f_n == 0.0 && t.y_m == t.y_free_m);

    // A sensor on the +y side pushed to -1 um presses the tip at rest: F > 0, y < 0.
    let mut p = plant(params);
    p.set_contact(0, Some(Contact::new(-1e-6, k))).unwrap();
    let t = hold(&mut p, 0.0, 3);
    let y = s_p * k * -1e-6 / (1.0 + s_p * k);
    assert!(t.in_contact && rel(t.y_m, y) < 1e-12);
    assert!(rel(t.f_n, k * (y + 1e-6)) < 1e-12 && t.f_n > 0.0);
}

#[test]
fn a_moving_sensor_is_followed_tick_by_tick() {
    // Fig. 10: the sensor is pushed against the tip while U holds 10 V.
    let params = PlantParams::linear_noiseless();
    let s_p = params.mechanics.s_p_m_per_n;
    let mut p = plant(params);
    hold(&mut p, 10.0, 40_000);
    let k = 300.0;
    let mut out = Outputs::default();
    out.u_volts[0] = 10.0;
    let mut inp = Inputs::default();
    let mut last_f = 0.0;
    for i in 0..2000 {
        let y_c = 10e-6 - 8e-6 * i as f64 / 2000.0;
        p.set_contact(0, Some(Contact::new(y_c, k))).unwrap();
        p.exchange(&out, &mut inp).unwrap();
        let t = p.channel_truth(0).unwrap();
        if t.y_free_m > y_c {
            let y = (t.y_free_m + s_p * k * y_c) / (1.0 + s_p * k);
            assert!(rel(t.f_n, k * (y - y_c)) < 1e-9);
            assert!(t.f_n >= last_f);
            last_f = t.f_n;
        } else {
            assert_eq!(t.f_n, 0.0);
        }
    }
    assert!(last_f > 0.5e-3, "the sensor got into contact: {last_f}");
    // The HAL view gives the same y and F.
    let hal = p.truth(0).unwrap();
    assert_eq!(hal.f_n, p.channel_truth(0).unwrap().f_n);
    assert_eq!(hal.y_m, p.channel_truth(0).unwrap().y_m);
}

#[test]
fn invalid_contacts_and_channels_are_refused() {
    let mut p = plant(PlantParams::linear_noiseless());
    let e = p
        .set_contact(0, Some(Contact::new(f64::NAN, 1.0)))
        .unwrap_err();
    assert!(e.to_string().contains("contact.y_c_m"), "{e}");
    let e = p.set_contact(0, Some(Contact::new(0.0, -1.0))).unwrap_err();
    assert!(e.to_string().contains("contact.k_env_n_per_m"), "{e}");
    assert_eq!(
        p.set_contact(3, None),
        Err(PlantError::NoSuchChannel {
            channel: 3,
            channels: 1
        })
    );
}

// ---------------------------------------------------------------- charge amplifier

#[test]
fn leakage_drifts_u_o_at_u_over_r_fp_c() {
    let mut params = PlantParams::linear_noiseless();
    params.charge_amp.r_leak_ohm = 4.35e11;
    let (r, c) = (params.charge_amp.r_leak_ohm, params.charge_amp.c_feedback_f);
    let mut p = plant(params);
    let u = dac_volts_at_piezo(40.0);
    // Let H's slow poles settle (2 s: e^{-12.9 * 2} ~ 6e-12), then measure the slope
    // over 1 s.
    let t1 = hold(&mut p, 40.0, 40_000);
    let t2 = hold(&mut p, 40.0, 20_000);
    let rate = (t2.uo_v - t1.uo_v) / (t2.t_s - t1.t_s);
    let expected = -u / (r * c);
    assert!(rel(rate, expected) < 1e-6, "rate {rate} vs {expected}");
}

#[test]
fn leakage_over_600_s_at_100_v_is_2_9_v() {
    // docs/model.md section 3: about 2.9 V over 600 s at 100 V. The plant integrates
    // exactly, so a 100 Hz tick gives the physics of 20 kHz at 1/200 of the cost.
    let mut params = PlantParams::linear_noiseless();
    params.charge_amp.r_leak_ohm = 4.35e11;
    params.charge_amp.rail_v = 30.0;
    params.daq.adc_min_v = -30.0;
    params.daq.adc_max_v = 30.0;
    params.substeps_per_tick = 1;
    // 100 V in exactly one 10 ms sub-step: the integral of U is U (t - 5 ms).
    params.hv_amp.slew_v_per_s = 100.0 / SLOW_RAMP_S;
    let mut p = SimulatedPlant::new(SLOW_FS, &[params]).unwrap();
    let u = dac_volts_at_piezo(100.0);
    let t0 = hold(&mut p, 100.0, 301);
    let t = hold(&mut p, 100.0, 60_000);
    let drift = t.uo_v - t0.uo_v;
    let expected = -u * 600.0 / (4.35e11 * 47e-9);
    assert!((expected + 2.934).abs() < 1e-3);
    assert!(
        (drift - expected).abs() < 1e-6,
        "drift {drift} vs {expected}"
    );
    assert!(rel(t.leakage_c, u * (t.t_s - 0.5 * SLOW_RAMP_S) / 4.35e11) < 1e-12);
}

#[test]
fn dielectric_absorption_is_a_first_order_lag_of_tau_da() {
    let mut params = PlantParams::linear_noiseless();
    params.charge_amp.k_da_c_per_v = -6.94e-10;
    params.charge_amp.rail_v = 12.0;
    let (k_da, tau, c) = (-6.94e-10, 60.0, 47e-9);
    let h = &params.charge_amp.transfer;
    let h0 = h.gain * at_zero(&h.num) / at_zero(&h.den);
    for (t_s, t) in held_at_u50(params, &[5.0, 30.0, 60.0, 180.0]) {
        let q_da = k_da * U50 * lag_after_ramp(tau, SLOW_RAMP_S, t.t_s);
        assert!(
            rel(t.q_da_c, q_da) < 1e-9,
            "t = {t_s}: Q_DA {} vs {q_da}",
            t.q_da_c
        );
        // H's slow poles (12.9 rad/s) have settled after 5 s.
        let uo = h0 * U50 - q_da / c;
        assert!(
            (t.uo_v - uo).abs() < 1e-9,
            "t = {t_s}: U_o {} vs {uo}",
            t.uo_v
        );
    }
}

#[test]
fn uo_clips_at_the_rails() {
    let mut params = PlantParams::linear_noiseless();
    params.charge_amp.rail_v = 9.5;
    let mut p = plant(params);
    // 100 V gives H(0) U = -19 V: far beyond the rail.
    let t = hold(&mut p, 100.0, 20_000);
    assert!(t.uo_unclipped_v < -18.9);
    assert_eq!(t.uo_v, -9.5);
    assert!(t.uo_at_rail);
    assert!((t.uo_sampled_v + 9.5).abs() <= 0.5 * 20.0 / 65536.0);
    let t = hold(&mut p, -100.0, 20_000);
    assert_eq!(t.uo_v, 9.5);
}

#[test]
fn reset_zeroes_u_o_and_the_slope_goes_on() {
    let mut params = PlantParams::linear_noiseless();
    params.charge_amp.r_leak_ohm = 4.35e11;
    let mut reference = plant(params.clone());
    let mut p = plant(params);
    let mut out = Outputs::default();
    let mut inp = Inputs::default();
    let mut inp_ref = Inputs::default();
    let mut at_open = None;
    let mut uo_ref_at_open = 0.0;
    for k in 0..60_000u64 {
        // A ramp to 40 V over 0.1 s, then hold; the relay closes at tick 40000 (2 s,
        // H's slow transient gone) for 50 ticks.
        out.u_volts[0] = 40.0 * (k as f64 / 2_000.0).min(1.0);
        out.reset_relays = if (40_000..40_050).contains(&k) { 1 } else { 0 };
        p.exchange(&out, &mut inp).unwrap();
        let mut out_ref = out;
        out_ref.reset_relays = 0;
        reference.exchange(&out_ref, &mut inp_ref).unwrap();
        let t = *p.channel_truth(0).unwrap();
        let r = *reference.channel_truth(0).unwrap();
        if (40_001..=40_050).contains(&k) {
            // The relay latched at tick 40000 acts from the sample of tick 40001.
            assert!(t.reset_closed);
            assert_eq!(t.uo_v, 0.0);
            assert_eq!(inp.uo_volts[0], 0.0);
            uo_ref_at_open = r.uo_v;
            at_open = Some(k);
        } else if let Some(k0) = at_open {
            // After the relay opens U_o is the reference less its value at the last
            // closed sample: a constant charge offset, same slope.
            assert!(!t.reset_closed);
            assert!(
                (t.uo_v - (r.uo_v - uo_ref_at_open)).abs() < 1e-12,
                "tick {k}"
            );
            assert!(k > k0);
        } else {
            assert_eq!(t.uo_v, r.uo_v);
        }
    }
    let t = p.channel_truth(0).unwrap();
    // Leakage only after the ramp: U_o has moved by -U dt / (R_fp C) since the opening.
    let expected = -dac_volts_at_piezo(40.0) * (60_000.0 - 1.0 - 40_050.0) / FS / (4.35e11 * 47e-9);
    assert!(rel(t.uo_v, expected) < 1e-6, "{} vs {expected}", t.uo_v);
    // The physics went on: the charge is the same in both plants.
    assert_eq!(t.charge_c, reference.channel_truth(0).unwrap().charge_c);
}

// ---------------------------------------------------------------- HV amplifier, DAQ

#[test]
fn hv_slew_limits_a_big_step() {
    let mut p = plant(PlantParams::linear_noiseless());
    let mut out = Outputs::default();
    out.u_volts[0] = 150.0;
    let mut inp = Inputs::default();
    let mut seen = Vec::new();
    for _ in 0..5 {
        p.exchange(&out, &mut inp).unwrap();
        seen.push(p.channel_truth(0).unwrap().u_piezo_v);
    }
    // 1e6 V/s: 50 V per 50 us tick.
    assert_eq!(seen, vec![0.0, 50.0, 100.0, 150.0, 150.0]);
}

#[test]
fn hv_output_is_limited_and_its_gain_applies() {
    let mut params = PlantParams::linear_noiseless();
    params.hv_amp.gain_v_per_v = 25.0; // 25 % gain error against the nominal 20
    let mut p = plant(params);
    let t = hold(&mut p, 100.0, 10);
    assert!(rel(t.u_piezo_v, 1.25 * dac_volts_at_piezo(100.0)) < 1e-15);
    let t = hold(&mut p, 190.0, 20);
    assert_eq!(t.u_piezo_v, 200.0);
    let t = hold(&mut p, -1e9, 20);
    assert_eq!(t.u_piezo_v, -200.0);
    // Not a number: 0 V, never a range end.
    let t = hold(&mut p, f64::NAN, 20);
    assert_eq!(t.u_piezo_v, 0.0);
}

#[test]
fn hv_bandwidth_is_a_first_order_lag() {
    let mut params = PlantParams::linear_noiseless();
    params.hv_amp.slew_v_per_s = f64::INFINITY;
    params.hv_amp.bandwidth_hz = Some(5_000.0);
    let mut p = plant(params);
    let u = dac_volts_at_piezo(10.0);
    let tau = 1.0 / (2.0 * core::f64::consts::PI * 5_000.0);
    for k in 1..=4 {
        let t = hold(&mut p, 10.0, if k == 1 { 2 } else { 1 });
        let expected = u * (1.0 - (-(k as f64) / FS / tau).exp());
        assert!(rel(t.u_piezo_v, expected) < 1e-12, "tick {k}");
    }
}

#[test]
fn converters_quantise_in_steps_of_range_over_65536() {
    let lsb = 20.0 / 65536.0;
    let mut p = plant(PlantParams::linear_noiseless());
    let mut levels = Vec::new();
    for i in 0..40 {
        let u = 1.0 + i as f64 * 0.001; // 1 mV steps, finer than 20 * lsb = 6.1 mV
        let t = hold(&mut p, u, 3);
        let dac = t.u_target_v / 20.0;
        let code = (dac + 10.0) / lsb;
        assert!((code - code.round()).abs() < 1e-9, "not on the DAC grid");
        assert!((t.u_target_v - u).abs() <= 10.0 * lsb + 1e-12);
        let adc = (t.uo_sampled_v + 10.0) / lsb;
        assert!((adc - adc.round()).abs() < 1e-9, "not on the ADC grid");
        assert!((t.uo_sampled_v - t.uo_v).abs() <= 0.5 * lsb + 1e-12);
        levels.push(t.u_target_v);
    }
    levels.dedup();
    assert!(levels.len() >= 6);
    for w in levels.windows(2) {
        assert!(
            (w[1] - w[0] - 20.0 * lsb).abs() < 1e-12,
            "DAC step {}",
            w[1] - w[0]
        );
    }
}

#[test]
fn adc_noise_is_one_millivolt_rms() {
    let mut p = plant(PlantParams::default());
    let mut inp = Inputs::default();
    let out = Outputs::default();
    let n = 20_000;
    let (mut s, mut s2) = (0.0, 0.0);
    for _ in 0..n {
        p.exchange(&out, &mut inp).unwrap();
        s += inp.uo_volts[0];
        s2 += inp.uo_volts[0] * inp.uo_volts[0];
    }
    let mean = s / n as f64;
    let rms = (s2 / n as f64 - mean * mean).sqrt();
    // Gaussian 1 mV plus the quantisation's lsb^2 / 12.
    let lsb = 20.0 / 65536.0;
    let expected = (1e-6 + lsb * lsb / 12.0f64).sqrt();
    assert!(rel(rms, expected) < 0.03, "rms {rms} vs {expected}");
    assert!(mean.abs() < 5.0 * expected / (n as f64).sqrt() + lsb);
}

// ---------------------------------------------------------------- determinism

fn record(params: &[PlantParams], ticks: usize) -> Vec<[u64; 2]> {
    let mut p = SimulatedPlant::new(FS, params).unwrap();
    let mut out = Outputs::default();
    let mut inp = Inputs::default();
    let mut rec = Vec::with_capacity(ticks);
    for k in 0..ticks {
        let phase = (k % 400) as f64 / 400.0;
        out.u_volts[0] = 40.0 * (4.0 * (phase - 0.5).abs() - 1.0);
        out.u_volts[1] = -out.u_volts[0];
        p.exchange(&out, &mut inp).unwrap();
        rec.push([inp.uo_volts[0].to_bits(), inp.uo_volts[1].to_bits()]);
    }
    rec
}

#[test]
fn same_seed_same_run_bit_for_bit() {
    let params = vec![PlantParams::default(); 2];
    let a = record(&params, 5000);
    let b = record(&params, 5000);
    assert_eq!(a, b);
    let mut other = params.clone();
    other[0].seed ^= 1;
    let c = record(&other, 5000);
    assert_ne!(
        a.iter().map(|r| r[0]).collect::<Vec<_>>(),
        c.iter().map(|r| r[0]).collect::<Vec<_>>()
    );
    // Channel 1 kept its seed: its samples did not change.
    assert_eq!(
        a.iter().map(|r| r[1]).collect::<Vec<_>>(),
        c.iter().map(|r| r[1]).collect::<Vec<_>>()
    );
}

#[test]
fn reset_restarts_the_same_run() {
    let mut p = plant(PlantParams::default());
    let mut out = Outputs::default();
    let mut inp = Inputs::default();
    let mut first = Vec::new();
    for k in 0..3000 {
        out.u_volts[0] = (k / 100) as f64;
        p.exchange(&out, &mut inp).unwrap();
        first.push(inp.uo_volts[0].to_bits());
    }
    p.reset();
    assert_eq!(p.ticks_done(), 0);
    for (k, v) in first.iter().enumerate() {
        out.u_volts[0] = (k / 100) as f64;
        p.exchange(&out, &mut inp).unwrap();
        assert_eq!(inp.uo_volts[0].to_bits(), *v);
    }
}

#[test]
fn two_channels_are_independent() {
    let mut a = PlantParams::linear_noiseless();
    a.contact = Some(Contact::new(2e-6, 1000.0));
    let b = PlantParams::linear_noiseless();
    let mut p = SimulatedPlant::new(FS, &[a, b.clone()]).unwrap();
    assert_eq!(p.channels(), 2);
    let out = Outputs {
        u_volts: [10.0, -20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        reset_relays: 0b10, // only channel 1's relay
    };
    let mut inp = Inputs::default();
    inp.uo_volts[2] = 7.0;
    for _ in 0..100 {
        p.exchange(&out, &mut inp).unwrap();
    }
    let t0 = *p.channel_truth(0).unwrap();
    let t1 = *p.channel_truth(1).unwrap();
    assert!(t0.in_contact && t0.f_n > 0.0 && !t0.reset_closed);
    assert!(!t1.in_contact && t1.reset_closed && t1.uo_v == 0.0);
    assert!(t1.y_m < 0.0);
    assert_eq!(
        inp.uo_volts[2], 7.0,
        "inputs beyond the channels are untouched"
    );
    // Channel 1 alone, same inputs, same result.
    let mut single = plant(b);
    let mut out1 = Outputs::default();
    out1.u_volts[0] = -20.0;
    out1.reset_relays = 1;
    let mut inp1 = Inputs::default();
    for _ in 0..100 {
        single.exchange(&out1, &mut inp1).unwrap();
    }
    assert_eq!(single.channel_truth(0).unwrap().y_m, t1.y_m);
}

// ---------------------------------------------------------------- faults

#[test]
fn adc_read_errors_once_n_times_and_for_ever() {
    let mut params = PlantParams::linear_noiseless();
    params.faults.adc_read_error = Some(FaultWindow {
        start_tick: 10,
        ticks: Some(2),
        repeat_every_ticks: Some(5),
    });
    let mut p = plant(params);
    let mut out = Outputs::default();
    out.u_volts[0] = 10.0;
    let mut inp = Inputs::default();
    let mut failed = Vec::new();
    for k in 0..22u64 {
        inp.uo_volts[0] = 123.0;
        match p.exchange(&out, &mut inp) {
            Ok(()) => assert_ne!(inp.uo_volts[0], 123.0),
            Err(e) => {
                assert_eq!(e.kind(), ErrorKind::Read);
                assert_eq!(inp.uo_volts[0], 123.0, "input left unchanged");
                failed.push(k);
            }
        }
    }
    assert_eq!(failed, vec![10, 11, 15, 16, 20, 21]);
    // The outputs were still written: the piezo is at 10 V.
    assert!(
        rel(
            p.channel_truth(0).unwrap().u_piezo_v,
            dac_volts_at_piezo(10.0)
        ) < 1e-15
    );

    let faults = FaultInjection {
        adc_read_error: Some(FaultWindow::persistent(3)),
        ..FaultInjection::default()
    };
    p.set_faults(0, faults).unwrap();
    p.reset();
    let results: Vec<bool> = (0..8).map(|_| p.exchange(&out, &mut inp).is_ok()).collect();
    assert_eq!(
        results,
        vec![true, true, true, false, false, false, false, false]
    );
}

#[test]
fn dac_write_error_keeps_the_previous_code() {
    let mut params = PlantParams::linear_noiseless();
    params.faults.dac_write_error = Some(FaultWindow::ticks(5, 1));
    let mut p = plant(params);
    let mut inp = Inputs::default();
    let mut out = Outputs::default();
    for k in 0..10u64 {
        out.u_volts[0] = k as f64;
        let r = p.exchange(&out, &mut inp);
        let t = p.channel_truth(0).unwrap();
        if k == 5 {
            assert_eq!(r.unwrap_err().kind(), ErrorKind::Write);
            assert!(rel(t.u_target_v, dac_volts_at_piezo(4.0)) < 1e-15);
        } else {
            assert!(r.is_ok());
            assert!((t.u_target_v - dac_volts_at_piezo(k as f64)).abs() < 1e-12);
        }
    }
}

#[test]
fn stuck_rail_and_noise_burst_faults() {
    let mut params = PlantParams::linear_noiseless();
    params.faults.uo_stuck = Some(FaultWindow::ticks(100, 50));
    params.faults.uo_at_rail = Some(RailFault {
        window: FaultWindow::ticks(200, 10),
        rail: Rail::Negative,
    });
    params.faults.noise_burst = Some(NoiseBurst {
        window: FaultWindow::ticks(300, 1000),
        rms_v: 0.05,
    });
    let mut p = plant(params);
    let mut out = Outputs::default();
    let mut inp = Inputs::default();
    let mut held = 0.0;
    let (mut s, mut s2, mut n) = (0.0, 0.0, 0.0);
    for k in 0..1300u64 {
        out.u_volts[0] = if k < 300 { 0.1 * k as f64 } else { 30.0 };
        p.exchange(&out, &mut inp).unwrap();
        let t = p.channel_truth(0).unwrap();
        match k {
            99 => held = inp.uo_volts[0],
            100..=149 => assert_eq!(inp.uo_volts[0], held),
            150..=199 => assert!((inp.uo_volts[0] - t.uo_v).abs() < 1e-3),
            200..=209 => assert!((inp.uo_volts[0] + 10.0).abs() <= 20.0 / 65536.0),
            800..=1299 => {
                let e = inp.uo_volts[0] - t.uo_v;
                s += e;
                s2 += e * e;
                n += 1.0;
            }
            _ => {}
        }
    }
    let rms = (s2 / n - (s / n) * (s / n)).sqrt();
    assert!((rms - 0.05).abs() < 0.005, "burst rms {rms}");
}

#[test]
fn fault_windows_are_validated() {
    let mut params = PlantParams::default();
    params.faults.uo_stuck = Some(FaultWindow {
        start_tick: 0,
        ticks: Some(0),
        repeat_every_ticks: None,
    });
    let e = params.validate().unwrap_err().to_string();
    assert!(e.contains("faults.uo_stuck.ticks"), "{e}");
    params.faults.uo_stuck = Some(FaultWindow {
        start_tick: 0,
        ticks: None,
        repeat_every_ticks: Some(10),
    });
    let e = params.validate().unwrap_err().to_string();
    assert!(e.contains("faults.uo_stuck.repeat_every_ticks"), "{e}");
}

// ---------------------------------------------------------------- parameters

#[test]
fn defaults_validate_and_a_partial_plant_table_overrides_only_its_keys() {
    PlantParams::default().validate().unwrap();
    PlantParams::linear_noiseless().validate().unwrap();
    let text = r#"
        seed = 7
        [mechanics]
        s_p_m_per_n = 1.3e-3
        [charge_amp]
        rail_v = 12.0
        [creep]
        fractions = [0.03]
        time_constants_s = [10.0]
        [contact]
        y_c_m = 4e-6
        k_env_n_per_m = 800.0
        [faults.adc_read_error]
        start_tick = 100
        ticks = 3
    "#;
    let p: PlantParams = toml::from_str(text).unwrap();
    p.validate().unwrap();
    let d = PlantParams::default();
    assert_eq!(p.seed, 7);
    assert_eq!(p.mechanics.s_p_m_per_n, 1.3e-3);
    assert_eq!(p.mechanics.d_p_m_per_v, d.mechanics.d_p_m_per_v);
    assert_eq!(p.mechanics.dynamics, d.mechanics.dynamics);
    assert_eq!(p.charge_amp.rail_v, 12.0);
    assert_eq!(p.charge_amp.transfer, d.charge_amp.transfer);
    assert_eq!(p.hysteresis, d.hysteresis);
    assert_eq!(p.creep.fractions, vec![0.03]);
    assert_eq!(p.contact, Some(Contact::new(4e-6, 800.0)));
    assert_eq!(p.faults.adc_read_error, Some(FaultWindow::ticks(100, 3)));
    assert_eq!(p.faults.dac_write_error, None);
    let empty: PlantParams = toml::from_str("").unwrap();
    assert_eq!(empty, d);
    let text = r#"
        [contact]
        y_c_m = -2e-6
        k_env_n_per_m = 100.0
        side = "negative"
        [hv_amp]
        bandwidth_hz = 50e3
        [faults.uo_at_rail]
        rail = "negative"
        window = { start_tick = 5, ticks = 2, repeat_every_ticks = 100 }
        [faults.noise_burst]
        rms_v = 0.01
        window = { start_tick = 0 }
    "#;
    let p: PlantParams = toml::from_str(text).unwrap();
    p.validate().unwrap();
    assert_eq!(p.contact.unwrap().side, ContactSide::Negative);
    assert_eq!(p.hv_amp.bandwidth_hz, Some(50e3));
    let rail = p.faults.uo_at_rail.unwrap();
    assert_eq!(rail.rail, Rail::Negative);
    assert!(rail.window.active(106) && !rail.window.active(107));
    assert_eq!(
        p.faults.noise_burst.unwrap().window,
        FaultWindow::persistent(0)
    );
}

#[test]
fn unknown_keys_are_refused() {
    let e = toml::from_str::<PlantParams>("[mechanics]\nd_p = 1.0\n").unwrap_err();
    assert!(e.to_string().contains("d_p"), "{e}");
    assert!(toml::from_str::<PlantParams>("sead = 1\n").is_err());
}

#[test]
fn invalid_values_name_their_key() {
    let cases: Vec<(&str, &str)> =
        vec![
        ("[mechanics]\nd_p_m_per_v = -1.0", "mechanics.d_p_m_per_v"),
        (
            "[mechanics.dynamics]\ngain = 1.0\nnum = [[1.0]]\nden = [[1.0, -5.0]]",
            "mechanics.dynamics",
        ),
        (
            "[charge_amp.transfer]\ngain = 1.0\nnum = [[1.0, 1.0, 1.0]]\nden = [[1.0, 5.0]]",
            "charge_amp.transfer",
        ),
        (
            "[hysteresis]\nthresholds_v = [1.0, 3.0, 2.0]\nweights_m_per_v = [1e-9, 1e-9, 1e-9]",
            "hysteresis.thresholds_v[2]",
        ),
        (
            "[hysteresis]\nthresholds_v = [1.0]\nweights_m_per_v = [1e-9, 1e-9]",
            "hysteresis.weights_m_per_v",
        ),
        (
            "[hysteresis]\nthresholds_v = [1.0]\nweights_m_per_v = [1e-6]",
            "hysteresis.weights_m_per_v",
        ),
        ("[creep]\nfractions = [0.01]\ntime_constants_s = [0.0]", "creep.time_constants_s[0]"),
        ("[charge_amp]\nc_feedback_f = 0.0", "charge_amp.c_feedback_f"),
        ("[charge_amp]\ntau_da_s = -1.0", "charge_amp.tau_da_s"),
        ("[hv_amp]\nslew_v_per_s = 0.0", "hv_amp.slew_v_per_s"),
        ("[hv_amp]\nbandwidth_hz = -3.0", "hv_amp.bandwidth_hz"),
        ("[daq]\nadc_bits = 0", "daq.adc_bits"),
        ("[daq]\ndac_min_v = 5.0\ndac_max_v = 5.0", "daq.dac_max_v"),
        ("[daq]\nadc_noise_v_rms = -1e-3", "daq.adc_noise_v_rms"),
        ("substeps_per_tick = 0", "substeps_per_tick"),
    ];
    for (text, key) in cases {
        let p: PlantParams = toml::from_str(text).unwrap_or_else(|e| panic!("{text}: {e}"));
        let e = p.validate().expect_err(text).to_string();
        assert!(e.contains(&format!("`{key}`")), "{text}: {e}");
    }
    // With several channels the message says which one.
    let mut bad = PlantParams::default();
    bad.charge_amp.rail_v = f64::NAN;
    let e = SimulatedPlant::new(FS, &[PlantParams::default(), bad]).unwrap_err();
    assert!(
        e.to_string().contains("`channels[1].charge_amp.rail_v`"),
        "{e}"
    );
    assert!(matches!(
        SimulatedPlant::new(FS, &[]),
        Err(PlantError::ChannelCount { given: 0 })
    ));
    assert!(matches!(
        SimulatedPlant::new(0.0, &[PlantParams::default()]),
        Err(PlantError::SampleRate { .. })
    ));
}

#[test]
fn first_exchange_samples_the_plant_at_rest() {
    let mut p = plant(PlantParams::linear_noiseless());
    let mut out = Outputs::default();
    out.u_volts[0] = 100.0;
    let mut inp = Inputs::default();
    p.exchange(&out, &mut inp).unwrap();
    let t = p.channel_truth(0).unwrap();
    assert_eq!(
        (t.tick, t.t_s, t.u_piezo_v, t.y_m, t.uo_v),
        (0, 0.0, 0.0, 0.0, 0.0)
    );
    assert!(rel(t.u_target_v, dac_volts_at_piezo(100.0)) < 1e-15);
    p.exchange(&out, &mut inp).unwrap();
    let t = p.channel_truth(0).unwrap();
    assert_eq!(t.tick, 1);
    assert!(t.u_piezo_v > 0.0 && t.y_m != 0.0);
}

// ---------------------------------------------------------------- golden (scipy)

#[derive(serde::Deserialize)]
struct Golden {
    u_v: f64,
    slew_v_per_s: f64,
    ts_s: f64,
    y_m: Vec<f64>,
    uo_v: Vec<f64>,
}

#[test]
fn step_response_matches_scipy_lsim_tick_by_tick() {
    // scripts/golden_step.py: scipy.signal.lsim of d_p D_true and H_true for the ramp
    // the HV amplifier makes. Independent integration, same continuous-time physics.
    let g: Golden = serde_json::from_str(include_str!("data/step_response.json")).unwrap();
    let params = PlantParams::linear_noiseless();
    assert_eq!(params.hv_amp.slew_v_per_s, g.slew_v_per_s);
    assert_eq!(dac_volts_at_piezo(g.u_v), g.u_v);
    let mut p = SimulatedPlant::new(1.0 / g.ts_s, &[params]).unwrap();
    let mut out = Outputs::default();
    out.u_volts[0] = g.u_v;
    let mut inp = Inputs::default();
    let y_scale = g.y_m.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (k, (y, uo)) in g.y_m.iter().zip(&g.uo_v).enumerate() {
        p.exchange(&out, &mut inp).unwrap();
        let t = p.channel_truth(0).unwrap();
        assert!(
            (t.y_m - y).abs() < 1e-10 * y_scale,
            "tick {k}: y {} vs {y}",
            t.y_m
        );
        assert!(
            (t.uo_v - uo).abs() < 1e-10 * g.u_v,
            "tick {k}: U_o {} vs {uo}",
            t.uo_v
        );
    }
}

// ---------------------------------------------------------------- Bouc-Wen option

fn bouc_wen_plant(slew_v_per_s: f64) -> (SimulatedPlant, f64) {
    let mut params = PlantParams::linear_noiseless();
    params.hysteresis.bouc_wen = Some(selfsense_plant::BoucWenParams {
        a: 0.28,
        b_per_v: 0.012,
        g_per_v: 0.008,
    });
    params.hv_amp.slew_v_per_s = slew_v_per_s;
    let d_p = params.mechanics.d_p_m_per_v;
    (plant(params), d_p)
}

#[test]
fn bouc_wen_follows_its_closed_form_branches() {
    let (a, b, g) = (0.28, 0.012, 0.008);
    let (mut p, d_p) = bouc_wen_plant(1e6);
    // Virgin curve up to M = 100 V (exact through the DAC: 16384 codes).
    let m = 100.0;
    assert_eq!(dac_volts_at_piezo(m), m);
    let t = hold(&mut p, m, 10);
    let h_m = a * d_p * (1.0 - (-(b + g) * m).exp()) / (b + g);
    assert!(
        rel(t.hysteresis_m, h_m) < 1e-12,
        "{} vs {h_m}",
        t.hysteresis_m
    );
    // About 12 % of d_p at 100 V, as the rustdoc says.
    assert!((h_m / (d_p * m) - 0.12).abs() < 0.005);
    // Down to 80 V: while h > 0, dh/ds = -A d_p - (B - G) h with s = M - U.
    let u = dac_volts_at_piezo(80.0);
    let t = hold(&mut p, 80.0, 10);
    let h_inf = -a * d_p / (b - g);
    let h = h_inf + (h_m - h_inf) * (-(b - g) * (m - u)).exp();
    assert!(h > 0.0);
    assert!(rel(t.hysteresis_m, h) < 1e-12, "{} vs {h}", t.hysteresis_m);
    assert!(rel(t.y_qs_free_m, d_p * u - h) < 1e-12);
    // Down to -100 V: h crosses 0, then follows the (B + G) branch towards -A d_p/(B+G).
    let t = hold(&mut p, -100.0, 20);
    let s0 = (((h - h_inf) / -h_inf).ln()) / (b - g); // where h = 0, volts below 80 V
    let rest = u + 100.0 - s0;
    assert!(rest > 0.0);
    let h_end = -a * d_p / (b + g) * (1.0 - (-(b + g) * rest).exp());
    assert!(
        rel(t.hysteresis_m, h_end) < 1e-9,
        "{} vs {h_end}",
        t.hysteresis_m
    );
}

#[test]
fn bouc_wen_is_rate_independent() {
    // The same voltage path at 1e6 V/s and at 2e4 V/s (1 V per tick) ends at the same h.
    let (mut fast, _) = bouc_wen_plant(1e6);
    let (mut slow, _) = bouc_wen_plant(2e4);
    for u in [80.0, 20.0, 60.0, -40.0, 10.0] {
        let a = hold(&mut fast, u, 200);
        let b = hold(&mut slow, u, 200);
        assert!(
            (a.hysteresis_m - b.hysteresis_m).abs() < 1e-12 * a.hysteresis_m.abs().max(1e-9),
            "{u} V: {} vs {}",
            a.hysteresis_m,
            b.hysteresis_m
        );
    }
}

#[test]
fn bouc_wen_parameters_are_validated_and_parsed() {
    let p: PlantParams =
        toml::from_str("[hysteresis.bouc_wen]\na = 0.28\nb_per_v = 0.012\ng_per_v = 0.008\n")
            .unwrap();
    p.validate().unwrap();
    // The plays keep their defaults: the Bouc-Wen term adds to them.
    assert_eq!(p.hysteresis.thresholds_v.len(), 29);
    let p: PlantParams =
        toml::from_str("[hysteresis.bouc_wen]\na = 0.2\nb_per_v = 0.01\ng_per_v = 0.02\n").unwrap();
    let e = p.validate().unwrap_err().to_string();
    assert!(e.contains("`hysteresis.bouc_wen.b_per_v`"), "{e}");
}
