//! The observer's parameters, in SI, as plain Rust (the config crate maps the TOML onto them).

use selfsense_dsp::{ContinuousTf, Discretisation};

/// A continuous transfer function and how it is discretised.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterSpec {
    /// The continuous transfer function.
    pub tf: ContinuousTf,
    /// Zero-order hold, Tustin or prewarped Tustin.
    pub method: Discretisation,
}

/// Which form of the complete estimate (docs/model.md section 3, observer-spec.md step 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForceCorrection {
    /// `y_hat = Delta * (y_s_free - c (beta/alpha) F_s) - c s_p F_s`: the force's own charge
    /// is taken out of the displacement channel.
    Corrected,
    /// The paper's literal form, `y_hat = Delta * y_s_free - c s_p F_s`: biased by about
    /// `Delta(0) beta / alpha` = 0.04 um per mN under load. Kept for comparison.
    Paper,
}

/// What the charge amplifier's slow dynamics `C (H(s) - H(0))` act on in the force channel's
/// creep charge `Q_cr` (observer-spec.md step 6; docs/observer-spec.md explains the choice).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChargeAmpInput {
    /// The literal form of docs/model.md section 3: on the voltage, `C (H(s) - H(0)) U`.
    /// Exact only while the free charge is linear in U; after a fast step of a hysteretic
    /// actuator F_s carries `C (H(s) - H(0)) (U_eq - U) / beta` while H's slow poles settle
    /// (0.24 mN at 0.1-0.2 s after a 20 V step of the paper actuator).
    Voltage,
    /// On the model's quasi-static equivalent voltage `U_eq = (Gamma(U) + creep(U)) / (alpha
    /// d_p)`, the input the charge amplifier really filters (docs/model.md section 6: the
    /// charge is `(C_r - C H(s)) U_eq + ...`). Equal to [`Voltage`](Self::Voltage) for a linear
    /// actuator without creep. The default.
    QuasiStatic,
}

/// How the dynamics observer Delta is realised (both are the same discrete filter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DynamicsForm {
    /// The inverse multiplicative loop of Fig. 5, its algebraic loop solved each tick.
    Loop,
    /// The equivalent rational filter `d_p Dd(z) / (G3 - (C/alpha) Hd(z))` in sections.
    Rational,
}

/// Free motion, contact, or automatic detection from `F_s`.
pub use selfsense_telemetry::ContactMode;

/// Contact detection and blending.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParams {
    /// The initial mode.
    pub mode: ContactMode,
    /// Auto mode turns contact on when `|F_s_lp|` exceeds this, N.
    pub on_threshold_n: f64,
    /// Auto mode turns contact off when `|F_s_lp|` falls below this, N (at most `on`).
    pub off_threshold_n: f64,
    /// How long a condition must hold before the state changes, s.
    pub debounce_s: f64,
    /// Corner of the first-order low-pass on `F_s` used for detection only, Hz.
    pub detect_lowpass_hz: f64,
    /// Time the contact weight takes to ramp between 0 and 1, s (0: a step).
    pub blend_s: f64,
    /// Corner of a first-order low-pass on the force term `s_p F_s` of `y_hat` in contact,
    /// Hz (None: unfiltered). Trades the ADC noise that `s_p F_s` carries into `y_hat`
    /// (rms falls as the square root of the corner) against the lag of the force term.
    pub force_filter_hz: Option<f64>,
    /// A second, fast detector on the fast part of `F_s` (None: off); see
    /// [`FastContactParams`].
    pub fast: Option<FastContactParams>,
}

/// The fast contact detector: it watches `F_s` low-passed at `lowpass_hz` minus a slow
/// baseline (a first-order lag of that signal with time constant `baseline_tau_s`,
/// followed in free motion only and frozen from the first tick over the threshold), so
/// that a slowly varying free-charge model error (creep, hysteresis at high voltage) does
/// not look like a touch while a real touch, a fast change of `F_s`, does. It turns the
/// contact on after `|F_fast - baseline| > on_threshold_n` held for `debounce_s` (the
/// weight then ramps over the contact's `blend_s`), unless the voltage moves fast (the slew
/// gate). It runs beside the absolute detector: either turns contact on. A contact it turned on ends when `|F_s_lp - baseline|` (the absolute
/// detector's low-pass, the frozen baseline) stays below the off threshold for the
/// debounce.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FastContactParams {
    /// Corner of the first-order low-pass on `F_s` of the fast detector, Hz.
    pub lowpass_hz: f64,
    /// Time constant of the baseline, s.
    pub baseline_tau_s: f64,
    /// On threshold on `|F_fast - baseline|`, N.
    pub on_threshold_n: f64,
    /// How long the condition must hold, s.
    pub debounce_s: f64,
    /// The detector is disarmed (its baseline follows the signal) while `|dU/dt|`,
    /// low-passed at `lowpass_hz`, exceeds this, V/s: during a fast move the model's error
    /// in `F_s` changes as fast as a touch would.
    pub slew_gate_v_per_s: f64,
    /// ... and for this long after, s.
    pub holdoff_s: f64,
}

impl FastContactParams {
    /// The shipped setting (`[observer.contact.fast]` of config/paper-actuator.toml): a 300
    /// Hz low-pass, a 100 ms baseline, 0.08 mN for 0.5 ms, disarmed above 200 V/s and for 30
    /// ms after (docs/self-calibration.md, "Contact onset and noise").
    pub fn shipped() -> Self {
        Self {
            lowpass_hz: 300.0,
            baseline_tau_s: 0.1,
            on_threshold_n: 0.08e-3,
            debounce_s: 0.5e-3,
            slew_gate_v_per_s: 200.0,
            holdoff_s: 30e-3,
        }
    }
}

/// Everything the complete observer needs, in SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct ObserverParams {
    /// Tick period, s.
    pub ts_s: f64,
    /// Piezoelectric coefficient d_p, m/V.
    pub d_p_m_per_v: f64,
    /// Piezoelectric compliance s_p, m/N.
    pub s_p_m_per_n: f64,
    /// Displacement-charge coefficient alpha = (C_r - C H(0)) / d_p, C/m.
    pub alpha_c_per_m: f64,
    /// Force-charge coefficient beta, C/N.
    pub beta_c_per_n: f64,
    /// Normalised mechanical dynamics D(s) (D(0) close to 1).
    pub dynamics: FilterSpec,
    /// Feedback capacitor C of the charge amplifier, F.
    pub c_feedback_f: f64,
    /// Reference capacitor C_r, F.
    pub c_reference_f: f64,
    /// Leakage resistance R_fp of the piezo, ohm.
    pub r_leak_ohm: f64,
    /// Dielectric absorption gain k_DA, C/V.
    pub k_da_c_per_v: f64,
    /// Dielectric absorption time constant tau_DA, s.
    pub tau_da_s: f64,
    /// Charge-amplifier output rails: samples with `|U_o| >= rail_v` carry no information, V.
    pub rail_v: f64,
    /// H(s) = U_o / U of the charge amplifier (dimensionless).
    pub charge_amp: FilterSpec,
    /// Thresholds of the Prandtl-Ishlinskii plays (strictly increasing, first 0), V.
    pub hysteresis_thresholds_v: Vec<f64>,
    /// Weights of the plays, C/V (the r = 0 play carries the linear part).
    pub hysteresis_weights_c_per_v: Vec<f64>,
    /// Actuator creep beyond dielectric absorption and H's slow dynamics, C/V (None: none).
    pub creep: Option<FilterSpec>,
    /// Corrected or paper form of the estimate.
    pub force_correction: ForceCorrection,
    /// What `C (H(s) - H(0))` filters in the force channel.
    pub charge_amp_input: ChargeAmpInput,
    /// Loop or rational realisation of Delta.
    pub dynamics_form: DynamicsForm,
    /// Contact detection and blending.
    pub contact: ContactParams,
    /// How long the observer keeps bridging after the reset relay opens, s.
    pub reset_settle_s: f64,
    /// After the bridge, how long the new charge baseline is averaged over, s (0: one
    /// sample). The estimate stays the model's (bridging) meanwhile: the force held and the
    /// baseline's noise 1 / sqrt(n) of one sample's, so that F_hat does not jump by the ADC
    /// noise of one sample (0.05 mN rms at 1 mV) at every reset.
    pub reset_average_s: f64,
    /// How the force is held while bridging: F_s low-passed with this time constant, s (0:
    /// the last sample).
    pub reset_hold_tau_s: f64,
    /// Free-motion self-calibration of the free-charge model (None: none, no cost).
    pub calibration: Option<crate::CalibrationParams>,
}

impl ObserverParams {
    /// The values of `config/paper-actuator.toml` (the paper's actuator with the corrections
    /// of docs/model.md), at tick period `ts_s`.
    pub fn paper_defaults(ts_s: f64) -> Self {
        let mut weights = vec![1.466855e-10; 15];
        weights[0] = 1.505971e-8;
        Self {
            ts_s,
            d_p_m_per_v: 0.690e-6,
            s_p_m_per_n: 1.2858e-3,
            alpha_c_per_m: 2.48019e-2,
            beta_c_per_n: 1.03e-6,
            dynamics: FilterSpec {
                tf: ContinuousTf {
                    gain: 5.752e-3,
                    num: vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
                    den: vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
                },
                method: Discretisation::TustinPrewarp {
                    prewarp_rad_s: 3688.0,
                },
            },
            c_feedback_f: 47e-9,
            c_reference_f: 8.2e-9,
            r_leak_ohm: 4.35e11,
            k_da_c_per_v: -6.94e-10,
            tau_da_s: 60.0,
            rail_v: 10.0,
            charge_amp: FilterSpec {
                tf: ContinuousTf {
                    gain: -0.158,
                    num: vec![vec![1.0, 5.9e4], vec![1.0, 236.0], vec![1.0, 13.7]],
                    den: vec![vec![1.0, 5.5e4], vec![1.0, 224.0], vec![1.0, 12.9]],
                },
                method: Discretisation::Tustin,
            },
            hysteresis_thresholds_v: (0..15).map(|i| 10.0 * i as f64).collect(),
            hysteresis_weights_c_per_v: weights,
            creep: None,
            force_correction: ForceCorrection::Corrected,
            charge_amp_input: ChargeAmpInput::QuasiStatic,
            dynamics_form: DynamicsForm::Loop,
            contact: ContactParams {
                mode: ContactMode::Auto,
                on_threshold_n: 0.2e-3,
                off_threshold_n: 0.1e-3,
                debounce_s: 5e-3,
                detect_lowpass_hz: 50.0,
                blend_s: 20e-3,
                force_filter_hz: None,
                fast: None,
            },
            reset_settle_s: 1e-3,
            reset_average_s: 5e-3,
            reset_hold_tau_s: 5e-3,
            calibration: None,
        }
    }

    /// The smallest `|dU_o / dU|` the model allows while U moves monotonically (free
    /// motion), dimensionless; 0 when the model allows U_o to stand still while U moves.
    /// The engine's stuck-U_o check derives its threshold on U from it.
    ///
    /// From the static observer (docs/model.md section 3) in free motion,
    /// `C U_o = C_r U - Gamma(U) - Q_DA - Q_cr - L` with
    /// `Q_cr = k_DA/(1 + tau_DA s) U - C (H(s) - H(0)) U + F_tfcr(s) U`, so a monotone move
    /// dU gives `C dU_o = (C_r - w - k_DA(f) - F_tfcr(f)) dU + C (H(f) - H(0)) dU`, where
    /// `w` is the slope of Gamma: between its smallest and largest prefix sum of the play
    /// weights in threshold order (right after a reversal only the r = 0 play moves; a long
    /// move moves them all), and `f` the frequency content, between DC and the high-frequency
    /// limit. The bound is the smallest |value| of the four corners; 0 when they differ in
    /// sign. The leakage L is a slow drift, not a gain. In contact the force's charge
    /// `beta dF` adds to `w dU` with the same sign: the gain only grows. For the paper's
    /// actuator: 0.112 (right after a reversal, fast: `(C_r - w_0)/C + H(inf) - H(0)`).
    pub fn min_uo_gain(&self) -> f64 {
        let mut sum = 0.0;
        let (mut w_min, mut w_max) = (f64::INFINITY, f64::NEG_INFINITY);
        if self
            .hysteresis_thresholds_v
            .first()
            .is_some_and(|r| *r > 0.0)
        {
            // No r = 0 play: right after a reversal Gamma does not move at all.
            (w_min, w_max) = (0.0, 0.0);
        }
        for w in &self.hysteresis_weights_c_per_v {
            sum += w;
            w_min = w_min.min(sum);
            w_max = w_max.max(sum);
        }
        if !w_min.is_finite() {
            (w_min, w_max) = (0.0, 0.0);
        }
        let h0 = self.charge_amp.tf.dc_gain();
        let (creep_dc, creep_hf) = match &self.creep {
            Some(c) => (c.tf.dc_gain(), c.tf.hf_gain()),
            None => (0.0, 0.0),
        };
        // (Q_DA + creep at that end, H at that end), C/V and dimensionless.
        let ends = [
            (self.k_da_c_per_v + creep_dc, h0),
            (creep_hf, self.charge_amp.tf.hf_gain()),
        ];
        let c = self.c_feedback_f;
        let mut lo = f64::INFINITY;
        let mut signs = [false; 2];
        for w in [w_min, w_max] {
            for (q, h) in ends {
                let g = (self.c_reference_f - w - q) / c + h - h0;
                if !g.is_finite() || g == 0.0 {
                    return 0.0;
                }
                signs[usize::from(g > 0.0)] = true;
                lo = lo.min(g.abs());
            }
        }
        if signs[0] && signs[1] {
            0.0
        } else {
            lo
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_defaults_weights_sum_to_alpha_dp() {
        // config/paper-actuator.toml: the weights sum to alpha * d_p = 1.71133e-8 C/V.
        let p = ObserverParams::paper_defaults(50e-6);
        let sum: f64 = p.hysteresis_weights_c_per_v.iter().sum();
        let adp = p.alpha_c_per_m * p.d_p_m_per_v;
        assert!((sum - adp).abs() < 1e-6 * adp, "{sum} vs {adp}");
        assert_eq!(p.hysteresis_thresholds_v.len(), 15);
        assert_eq!(p.hysteresis_thresholds_v[14], 140.0);
    }

    #[test]
    fn min_uo_gain_is_the_slope_after_a_reversal_at_high_frequency() {
        // Hand-computed from the paper defaults: w_0 = 1.505971e-8 C/V, no creep,
        // H(inf) - H(0) = -0.158 + 0.18965 (gain -0.158, zeros 5.9e4, 236, 13.7 over poles
        // 5.5e4, 224, 12.9). Corners: (8.2e-9 - w - q)/47e-9 + h - H(0) with w in
        // {w_0, 1.71133e-8}, (q, h) in {(k_DA, H(0)), (0, H(inf))}.
        let p = ObserverParams::paper_defaults(50e-6);
        let h0: f64 = -0.158 * (5.9e4 * 236.0 * 13.7) / (5.5e4 * 224.0 * 12.9);
        let fast_after_reversal: f64 = (8.2e-9 - 1.505971e-8) / 47e-9 + (-0.158 - h0);
        assert!(
            (fast_after_reversal + 0.1143).abs() < 1e-3,
            "{fast_after_reversal}"
        );
        let g = p.min_uo_gain();
        assert!((g - fast_after_reversal.abs()).abs() < 1e-9, "{g}");
        // A reference capacitor inside the range of Gamma's slopes: U_o may stand still.
        let mut q = p.clone();
        q.c_reference_f = 1.6e-8;
        assert_eq!(q.min_uo_gain(), 0.0);
    }
}
