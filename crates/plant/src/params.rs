//! The truth parameters of one simulated channel, as the experiment file's `[plant]`
//! table gives them.

use serde::{Deserialize, Serialize};

use crate::error::PlantError;
use crate::lti::{self, TfParams};

/// True mechanics of the cantilever: `y_free = D_true(s) [PI_true(U)] + creep_true(U)`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct MechanicsParams {
    /// Piezoelectric coefficient d_p,true, m/V. Default 0.690e-6 (the paper's, Eq. 31).
    pub d_p_m_per_v: f64,
    /// Compliance s_p,true, m/N. Default 1.2858e-3 (the paper's 1.2858 um/mN).
    pub s_p_m_per_n: f64,
    /// Normalised dynamics D_true(s) (dimensionless). Default: the paper's D (Eq. 31) with
    /// the resonance 1 % lower (581.1 Hz instead of 586.9 Hz), the damping 0.0081
    /// instead of 0.0074 and the real pole at 4100 rad/s instead of 3976, the zeros
    /// unchanged and the gain set so that D_true(0) = D(0) = 0.99929.
    pub dynamics: TfParams,
}

/// The paper's resonance moved 1 % down: wn = 0.99 * sqrt(1.36e7) rad/s.
const D_TRUE_WN: f64 = 0.99 * 3_687.817_782_917_155;
/// Damping ratio of the true resonance (the paper's is 0.00737).
const D_TRUE_ZETA: f64 = 0.0081;
/// True real pole, rad/s (the paper's is 3976).
const D_TRUE_POLE: f64 = 4100.0;
/// D(0) of the paper's rounded coefficients.
const D_PAPER_DC: f64 = 5.752e-3 * 3.06e4 * 3.07e8 / (3976.0 * 1.36e7);

fn default_dynamics() -> TfParams {
    let a1 = 2.0 * D_TRUE_ZETA * D_TRUE_WN;
    let a0 = D_TRUE_WN * D_TRUE_WN;
    TfParams {
        gain: D_PAPER_DC * D_TRUE_POLE * a0 / (3.06e4 * 3.07e8),
        num: vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
        den: vec![vec![1.0, D_TRUE_POLE], vec![1.0, a1, a0]],
    }
}

impl Default for MechanicsParams {
    fn default() -> Self {
        Self {
            d_p_m_per_v: 0.690e-6,
            s_p_m_per_n: 1.2858e-3,
            dynamics: default_dynamics(),
        }
    }
}

/// True hysteresis, a Prandtl-Ishlinskii deviation in displacement units:
/// `hysteresis_true(U) = sum_i w_i (U - p_i(U))`, where `p_i` is the play operator of
/// threshold `r_i` (the paper's Eq. 28, docs/model.md section 3, `p_i(-1) = 0`). The
/// actuator's quasi-static free displacement is then `d_p U - hysteresis_true(U)`, a PI
/// whose linear (r = 0) weight is `d_p - sum w_i`. Empty lists: no hysteresis. An optional
/// Bouc-Wen term adds to it (a loop shape no play operator reproduces exactly).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct HysteresisParams {
    /// Play thresholds r_i, volts, strictly increasing and positive.
    pub thresholds_v: Vec<f64>,
    /// Play weights w_i, m/V, non-negative, one per threshold; their sum must stay below
    /// d_p (the linear weight stays positive).
    pub weights_m_per_v: Vec<f64>,
    /// A Bouc-Wen hysteresis added to the plays' deviation; absent by default.
    pub bouc_wen: Option<BoucWenParams>,
}

/// The Bouc-Wen hysteresis of piezo cantilevers (Rakotondrabe, IEEE T-ASE 2011):
/// `dh/dt = A d_p dU/dt - B |dU/dt| h - G dU/dt |h|`, subtracted from the displacement
/// (`hysteresis_true` gains `+ h`). Rate-independent; solved in closed form on each
/// monotone sub-step. On the virgin curve `h = A d_p (1 - e^{-(B+G) U}) / (B + G)`.
/// For example `a = 0.28, b_per_v = 0.012, g_per_v = 0.008` gives about 12 % of d_p at
/// 100 V.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BoucWenParams {
    /// A, dimensionless, non-negative.
    pub a: f64,
    /// B, 1/V; bounded loops need B > |G|.
    pub b_per_v: f64,
    /// G (gamma), 1/V.
    pub g_per_v: f64,
}

/// Number of non-linear plays of the default truth (30 plays with the linear one).
const HYST_PLAYS: usize = 29;
/// Spacing of the default truth's thresholds, volts.
const HYST_STEP_V: f64 = 5.0;
/// Non-linear share of d_p in the default truth (the observer's config has 0.120).
const HYST_SHARE: f64 = 0.125;

impl Default for HysteresisParams {
    /// 29 plays at 5, 10, ..., 145 V whose weights fall linearly from 1.25 to 0.75 times
    /// their mean, summing to 12.5 % of d_p = 0.690 um/V. The observer's config has 14
    /// equal plays at 10, ..., 140 V summing to 12.0 %: on 0-50/100/140 V sweeps with
    /// minor loops it is off by 0.29/0.40/0.36 % of d_p U_max at worst, while a 15-play
    /// least-squares refit on the same thresholds gets within 0.05 % (good, not perfect).
    fn default() -> Self {
        let d_p = MechanicsParams::default().d_p_m_per_v;
        let mean = HYST_SHARE * d_p / HYST_PLAYS as f64;
        let thresholds_v: Vec<f64> = (1..=HYST_PLAYS).map(|i| HYST_STEP_V * i as f64).collect();
        let span = thresholds_v[HYST_PLAYS - 1] - thresholds_v[0];
        let weights_m_per_v = thresholds_v
            .iter()
            .map(|r| mean * (1.25 - 0.5 * (r - thresholds_v[0]) / span))
            .collect();
        Self {
            thresholds_v,
            weights_m_per_v,
            bouc_wen: None,
        }
    }
}

impl HysteresisParams {
    /// No hysteresis (empty play lists).
    pub fn none() -> Self {
        Self {
            thresholds_v: Vec::new(),
            weights_m_per_v: Vec::new(),
            bouc_wen: None,
        }
    }
}

/// True creep, linear in U: `creep_true(s) = d_p sum_j f_j / (1 + tau_j s)`. A step of U
/// adds `d_p U sum_j f_j (1 - e^{-t/tau_j})` to the free displacement. Empty lists: none.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct CreepParams {
    /// Fractions f_j of d_p U reached at steady state by each term (dimensionless).
    pub fractions: Vec<f64>,
    /// Time constants tau_j, seconds, positive, one per fraction.
    pub time_constants_s: Vec<f64>,
}

impl Default for CreepParams {
    /// 0.8 % with tau = 2 s plus 1.2 % with tau = 25 s: 2 % of the displacement in all,
    /// the paper's "seconds to tens of seconds" drift of Fig. 10. The observer's config
    /// has no actuator creep, so the whole 2 % is model error in contact.
    fn default() -> Self {
        Self {
            fractions: vec![0.008, 0.012],
            time_constants_s: vec![2.0, 25.0],
        }
    }
}

impl CreepParams {
    /// No creep.
    pub fn none() -> Self {
        Self {
            fractions: Vec::new(),
            time_constants_s: Vec::new(),
        }
    }
}

/// The charge amplifier and the piezo's electrical side:
/// `C_r U - C U_o = (C_r - C H_true(s)) U_eq + beta F + L + Q_DA + noise`, with
/// `U_eq = y_qs_free / d_p`, `L = (1/R_fp) integral U dt`, `Q_DA = k_DA / (1 + tau_DA s) U`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChargeAmpParams {
    /// Feedback capacitor C, farads. Default 47 nF.
    pub c_feedback_f: f64,
    /// Reference capacitor C_r, farads. Default 8.2 nF.
    pub c_reference_f: f64,
    /// H_true(s) = U_o / U in the linear free case. Default: the paper's H (Eq. 32).
    pub transfer: TfParams,
    /// Leakage resistance R_fp, ohms (may be `inf`: no leakage). Default 4.35e11.
    pub r_leak_ohm: f64,
    /// Force-charge coefficient beta_true, C/N. Default 1.03e-6 (1.03 nC/mN).
    pub beta_c_per_n: f64,
    /// Dielectric absorption gain k_DA, C/V. Default -6.94e-10.
    pub k_da_c_per_v: f64,
    /// Dielectric absorption time constant tau_DA, seconds. Default 60.
    pub tau_da_s: f64,
    /// Op-amp rails: U_o saturates at +/- this, volts. Default 10.
    pub rail_v: f64,
    /// White charge noise added to the charge at each sample, coulombs rms. Default 0.
    pub charge_noise_c_rms: f64,
}

impl Default for ChargeAmpParams {
    fn default() -> Self {
        Self {
            c_feedback_f: 47e-9,
            c_reference_f: 8.2e-9,
            transfer: TfParams {
                gain: -0.158,
                num: vec![vec![1.0, 5.9e4], vec![1.0, 236.0], vec![1.0, 13.7]],
                den: vec![vec![1.0, 5.5e4], vec![1.0, 224.0], vec![1.0, 12.9]],
            },
            r_leak_ohm: 4.35e11,
            beta_c_per_n: 1.03e-6,
            k_da_c_per_v: -6.94e-10,
            tau_da_s: 60.0,
            rail_v: 10.0,
            charge_noise_c_rms: 0.0,
        }
    }
}

/// The high-voltage amplifier between the DAC and the piezo.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct HvAmpParams {
    /// True gain, V at the piezo per V at the DAC. Default 20.
    pub gain_v_per_v: f64,
    /// The gain the DAQ side divides by to turn the wanted piezo voltage into DAC volts
    /// (what a backend's calibration believes). Default 20; set it apart from
    /// `gain_v_per_v` to model a gain error.
    pub nominal_gain_v_per_v: f64,
    /// Output limit: |U| never exceeds this, volts. Default 200 (KH7602M: +/-200 V).
    pub output_limit_v: f64,
    /// Slew rate, V/s (may be `inf`). Default 1e6: a 200 V step takes 200 us, a
    /// current of about 16 mA into the piezo and C_r (about 8 nF each).
    pub slew_v_per_s: f64,
    /// Small-signal bandwidth of a first-order response, Hz; absent: instantaneous
    /// apart from the slew. Default absent.
    pub bandwidth_hz: Option<f64>,
}

impl Default for HvAmpParams {
    fn default() -> Self {
        Self {
            gain_v_per_v: 20.0,
            nominal_gain_v_per_v: 20.0,
            output_limit_v: 200.0,
            slew_v_per_s: 1.0e6,
            bandwidth_hz: None,
        }
    }
}

/// Converters of the data-acquisition card.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaqParams {
    /// DAC resolution, bits (1 to 24). Default 16.
    pub dac_bits: u32,
    /// DAC range low end, volts. Default -10.
    pub dac_min_v: f64,
    /// DAC range high end, volts. Default 10.
    pub dac_max_v: f64,
    /// ADC resolution, bits (1 to 24). Default 16.
    pub adc_bits: u32,
    /// ADC range low end, volts. Default -10.
    pub adc_min_v: f64,
    /// ADC range high end, volts. Default 10.
    pub adc_max_v: f64,
    /// Gaussian input noise of the ADC, volts rms. Default 1e-3.
    pub adc_noise_v_rms: f64,
}

impl Default for DaqParams {
    fn default() -> Self {
        Self {
            dac_bits: 16,
            dac_min_v: -10.0,
            dac_max_v: 10.0,
            adc_bits: 16,
            adc_min_v: -10.0,
            adc_max_v: 10.0,
            adc_noise_v_rms: 1e-3,
        }
    }
}

/// Which side of the tip an object is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContactSide {
    /// On the +y side: touched when `y_free > y_c`.
    #[default]
    Positive,
    /// On the -y side: touched when `y_free < y_c`.
    Negative,
}

/// An object (or a force sensor's probe) at the tip.
///
/// Sign convention: y is positive in the direction a positive U bends the tip. F is
/// the force the tip applies to the object, counted positive along +y: pressing an
/// object on the positive side gives F > 0, on the negative side F < 0. In contact
/// `y = (y_free + s_p k_env y_c) / (1 + s_p k_env)` and `F = k_env (y - y_c)` on either
/// side (so `y = y_free - s_p F`); out of contact F = 0 and y = y_free. A negative `y_c`
/// on the positive side is an object pushed past the rest position: the tip is
/// deflected towards -y and pressed (F > 0) at U = 0.
///
/// With `stiffening_m = d_s` the object stiffens as it is pressed (a soft object, a
/// Hertz-like contact): `|F| = k_env d (1 + d / d_s)` for a penetration `d = |y - y_c|`, so
/// its tangent stiffness is `k_env (1 + 2 d / d_s)`; then `d` solves
/// `(s_p k_env / d_s) d^2 + (1 + s_p k_env) d = |y_free - y_c|` (closed form).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    /// Position of the object's surface, metres.
    pub y_c_m: f64,
    /// Stiffness of the object, N/m (0: touches without resisting).
    pub k_env_n_per_m: f64,
    /// Side of the tip the object is on. Default positive.
    #[serde(default)]
    pub side: ContactSide,
    /// Penetration at which the stiffness has doubled, m: a stiffening contact law
    /// (absent: linear).
    #[serde(default)]
    pub stiffening_m: Option<f64>,
}

impl Contact {
    /// An object on the positive side at `y_c_m` with stiffness `k_env_n_per_m`.
    pub fn new(y_c_m: f64, k_env_n_per_m: f64) -> Self {
        Self {
            y_c_m,
            k_env_n_per_m,
            side: ContactSide::Positive,
            stiffening_m: None,
        }
    }

    /// The penetration `d >= 0` and the force magnitude `|F|` for a free tip `gap = |y_free -
    /// y_c|` past the surface, with the tip's compliance `s_p` (m/N). RT-safe: yes.
    pub fn penetration(&self, gap: f64, s_p: f64) -> (f64, f64) {
        let k = self.k_env_n_per_m;
        let d = match self.stiffening_m {
            Some(ds) if ds > 0.0 && k > 0.0 => {
                // a d^2 + b d - gap = 0, a > 0: the positive root, without cancellation.
                let a = s_p * k / ds;
                let b = 1.0 + s_p * k;
                2.0 * gap / (b + (b * b + 4.0 * a * gap).sqrt())
            }
            _ => gap / (1.0 + s_p * k),
        };
        let f = match self.stiffening_m {
            Some(ds) if ds > 0.0 => k * d * (1.0 + d / ds),
            _ => k * d,
        };
        (d, f)
    }

    /// The contact's tangent stiffness seen through the tip, `dF/dy_c` in magnitude, at
    /// penetration `d`: `k_t / (1 + s_p k_t)` with `k_t` the object's own. RT-safe: yes.
    pub fn effective_stiffness(&self, d: f64, s_p: f64) -> f64 {
        let kt = match self.stiffening_m {
            Some(ds) if ds > 0.0 => self.k_env_n_per_m * (1.0 + 2.0 * d / ds),
            _ => self.k_env_n_per_m,
        };
        kt / (1.0 + s_p * kt)
    }

    /// Checks that the contact can be simulated; `key` prefixes the message.
    /// Allocates only to report an error.
    pub fn validate(&self, key: &str) -> Result<(), PlantError> {
        if !self.y_c_m.is_finite() {
            finite(&format!("{key}.y_c_m"), self.y_c_m)?;
        }
        if !(self.k_env_n_per_m.is_finite() && self.k_env_n_per_m >= 0.0) {
            non_negative(&format!("{key}.k_env_n_per_m"), self.k_env_n_per_m)?;
        }
        if let Some(ds) = self.stiffening_m {
            positive(&format!("{key}.stiffening_m"), ds)?;
        }
        Ok(())
    }
}

/// Which rail a stuck-at-rail fault pins U_o to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rail {
    /// +rail_v.
    #[default]
    Positive,
    /// -rail_v.
    Negative,
}

/// When a fault is active, in exchange ticks (the first exchange is tick 0): from
/// `start_tick` for `ticks` ticks (absent: for ever), repeated every
/// `repeat_every_ticks` ticks if given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FaultWindow {
    /// First tick of the fault.
    pub start_tick: u64,
    /// Length, ticks (at least 1); absent: persistent.
    #[serde(default)]
    pub ticks: Option<u64>,
    /// Period of repetition, ticks (at least `ticks`); absent: once.
    #[serde(default)]
    pub repeat_every_ticks: Option<u64>,
}

impl FaultWindow {
    /// Active for `n` consecutive ticks from `start_tick`.
    pub fn ticks(start_tick: u64, n: u64) -> Self {
        Self {
            start_tick,
            ticks: Some(n),
            repeat_every_ticks: None,
        }
    }

    /// Active from `start_tick` on, for ever.
    pub fn persistent(start_tick: u64) -> Self {
        Self {
            start_tick,
            ticks: None,
            repeat_every_ticks: None,
        }
    }

    /// Is the fault active at `tick`? RT-safe: yes.
    #[inline]
    pub fn active(&self, tick: u64) -> bool {
        if tick < self.start_tick {
            return false;
        }
        let mut since = tick - self.start_tick;
        if let Some(period) = self.repeat_every_ticks {
            if period > 0 {
                since %= period;
            }
        }
        match self.ticks {
            Some(n) => since < n,
            None => true,
        }
    }

    /// What is wrong with the window, if anything: (field, reason). No allocation.
    fn check(&self) -> Result<(), (&'static str, &'static str)> {
        if self.ticks == Some(0) {
            return Err(("ticks", "must be at least 1"));
        }
        match (self.repeat_every_ticks, self.ticks) {
            (Some(_), None) => Err((
                "repeat_every_ticks",
                "a persistent fault cannot repeat: give `ticks`",
            )),
            (Some(period), Some(n)) if period < n => {
                Err(("repeat_every_ticks", "must be at least `ticks`"))
            }
            _ => Ok(()),
        }
    }
}

/// U_o pinned at one rail while the window is active.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RailFault {
    /// When.
    pub window: FaultWindow,
    /// Which rail. Default positive.
    #[serde(default)]
    pub rail: Rail,
}

/// Extra Gaussian noise on the sampled U_o while the window is active.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseBurst {
    /// When.
    pub window: FaultWindow,
    /// Added noise, volts rms (combined in quadrature with the ADC noise).
    pub rms_v: f64,
}

/// Faults to inject, all off by default. The physics always goes on; a fault only
/// changes what the DAQ reports or writes.
///
/// - `adc_read_error`: [`crate::SimulatedPlant`]'s `exchange` returns an error of kind
///   `Read` and leaves that channel's input unchanged; the outputs are still written.
/// - `dac_write_error`: the new outputs of that channel are not written (the DAC holds
///   its previous code) and `exchange` returns an error of kind `Write`.
/// - `uo_stuck`: the sampled U_o stays at its value of the tick before the window.
/// - `uo_at_rail`: the amplifier output sits at a rail (sampled as such).
/// - `noise_burst`: extra ADC noise.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultInjection {
    /// ADC read errors.
    pub adc_read_error: Option<FaultWindow>,
    /// DAC write errors.
    pub dac_write_error: Option<FaultWindow>,
    /// Sampled U_o frozen.
    pub uo_stuck: Option<FaultWindow>,
    /// U_o at a rail.
    pub uo_at_rail: Option<RailFault>,
    /// Noise burst on U_o.
    pub noise_burst: Option<NoiseBurst>,
}

impl FaultInjection {
    /// Checks every window; `key` prefixes the message (`faults` in a `[plant]` table).
    /// Allocates only to report an error.
    pub fn validate(&self, key: &str) -> Result<(), PlantError> {
        let windows = [
            ("adc_read_error", self.adc_read_error),
            ("dac_write_error", self.dac_write_error),
            ("uo_stuck", self.uo_stuck),
            ("uo_at_rail.window", self.uo_at_rail.map(|f| f.window)),
            ("noise_burst.window", self.noise_burst.map(|f| f.window)),
        ];
        for (name, window) in windows {
            if let Some(Err((field, reason))) = window.map(|w| w.check()) {
                return Err(invalid(&format!("{key}.{name}.{field}"), reason));
            }
        }
        if let Some(b) = &self.noise_burst {
            if !(b.rms_v.is_finite() && b.rms_v >= 0.0) {
                non_negative(&format!("{key}.noise_burst.rms_v"), b.rms_v)?;
            }
        }
        Ok(())
    }
}

/// Every truth parameter of one simulated channel: the bench the observer is tested
/// against. Deserialised from the experiment file's `[plant]` table; any key left out
/// keeps its default, an unknown key is an error.
///
/// # Defaults and why
/// The paper's actuator (docs/model.md section 2) wherever it gives a value, so that a
/// plant built from defaults is the bench the shipped `config/paper-actuator.toml`
/// describes, except where the truth must differ from the observer's model for the
/// tests to prove anything (docs/model.md section 6):
///
/// - `mechanics.dynamics`: resonance 581.1 Hz (1 % below the paper's 586.9 Hz),
///   damping 0.0081 (0.0074), real pole 4100 rad/s (3976), D_true(0) = D(0).
/// - `hysteresis`: 29 + 1 plays every 5 V with tapered weights, 12.5 % of d_p in the
///   non-linear plays (the config: 14 + 1 equal plays every 10 V, 12.0 %); the config's
///   PI is 0.3-0.4 % of d_p U_max off this truth, a refit 0.05 % (see
///   [`HysteresisParams::default`]).
/// - `creep`: 0.8 % at 2 s plus 1.2 % at 25 s (the config has none).
/// - d_p, s_p, H, C, C_r, R_fp, beta, k_DA, tau_DA: the paper's values. A static
///   mismatch there is a calibration error the identification removes; override them to
///   test it.
/// - HV amplifier: gain 20, +/-200 V (KH7602M), slew 1e6 V/s, no bandwidth limit.
/// - DAQ: 16-bit converters on +/-10 V, 1 mV rms ADC noise.
/// - Rails at +/-10 V (docs/model.md section 2): with H(0) = -0.18965, U_o reaches them at
///   |U| = 52.7 V in steady free motion.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantParams {
    /// Seed of the channel's noise; each channel mixes in its index, so two channels
    /// with the same seed still get independent noise. Default 0x5e1f_5e45.
    pub seed: u64,
    /// Integration sub-steps per tick (1 to 64). Default 4 (12.5 us at 20 kHz).
    pub substeps_per_tick: u32,
    /// Mechanics.
    pub mechanics: MechanicsParams,
    /// True hysteresis.
    pub hysteresis: HysteresisParams,
    /// True creep.
    pub creep: CreepParams,
    /// Charge amplifier and electrical side of the piezo.
    pub charge_amp: ChargeAmpParams,
    /// HV amplifier.
    pub hv_amp: HvAmpParams,
    /// Converters.
    pub daq: DaqParams,
    /// Object at the tip at start; absent: free.
    pub contact: Option<Contact>,
    /// Faults to inject; all off by default.
    pub faults: FaultInjection,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            seed: 0x5e1f_5e45,
            substeps_per_tick: 4,
            mechanics: MechanicsParams::default(),
            hysteresis: HysteresisParams::default(),
            creep: CreepParams::default(),
            charge_amp: ChargeAmpParams::default(),
            hv_amp: HvAmpParams::default(),
            daq: DaqParams::default(),
            contact: None,
            faults: FaultInjection::default(),
        }
    }
}

impl PlantParams {
    /// A linear, noiseless plant: the defaults without hysteresis, creep, leakage,
    /// dielectric absorption or noise. The reference case of the physics tests.
    pub fn linear_noiseless() -> Self {
        let mut p = Self {
            hysteresis: HysteresisParams::none(),
            creep: CreepParams::none(),
            ..Self::default()
        };
        p.charge_amp.r_leak_ohm = f64::INFINITY;
        p.charge_amp.k_da_c_per_v = 0.0;
        p.daq.adc_noise_v_rms = 0.0;
        p
    }

    /// Checks every parameter; the error names the key path (relative to the `[plant]`
    /// table) and says what is wrong.
    pub fn validate(&self) -> Result<(), PlantError> {
        if !(1..=64).contains(&self.substeps_per_tick) {
            return Err(invalid("substeps_per_tick", "must be 1 to 64"));
        }
        let m = &self.mechanics;
        positive("mechanics.d_p_m_per_v", m.d_p_m_per_v)?;
        positive("mechanics.s_p_m_per_n", m.s_p_m_per_n)?;
        tf_ok("mechanics.dynamics", &m.dynamics)?;

        let h = &self.hysteresis;
        if h.thresholds_v.len() != h.weights_m_per_v.len() {
            return Err(invalid(
                "hysteresis.weights_m_per_v",
                &format!(
                    "{} weights for {} thresholds",
                    h.weights_m_per_v.len(),
                    h.thresholds_v.len()
                ),
            ));
        }
        let mut last = 0.0;
        for (i, r) in h.thresholds_v.iter().enumerate() {
            let key = format!("hysteresis.thresholds_v[{i}]");
            positive(&key, *r)?;
            if *r <= last {
                return Err(invalid(&key, "thresholds must increase strictly"));
            }
            last = *r;
        }
        for (i, w) in h.weights_m_per_v.iter().enumerate() {
            non_negative(&format!("hysteresis.weights_m_per_v[{i}]"), *w)?;
        }
        let sum: f64 = h.weights_m_per_v.iter().sum();
        if sum >= m.d_p_m_per_v {
            return Err(invalid(
                "hysteresis.weights_m_per_v",
                &format!(
                    "the weights sum to {sum:e} m/V, not below d_p = {:e} m/V",
                    m.d_p_m_per_v
                ),
            ));
        }

        if let Some(bw) = &h.bouc_wen {
            non_negative("hysteresis.bouc_wen.a", bw.a)?;
            finite("hysteresis.bouc_wen.g_per_v", bw.g_per_v)?;
            finite("hysteresis.bouc_wen.b_per_v", bw.b_per_v)?;
            if bw.b_per_v <= bw.g_per_v.abs() {
                return Err(invalid(
                    "hysteresis.bouc_wen.b_per_v",
                    "must be above |g_per_v| (bounded loops)",
                ));
            }
        }

        let c = &self.creep;
        if c.fractions.len() != c.time_constants_s.len() {
            return Err(invalid(
                "creep.time_constants_s",
                &format!(
                    "{} time constants for {} fractions",
                    c.time_constants_s.len(),
                    c.fractions.len()
                ),
            ));
        }
        for (i, f) in c.fractions.iter().enumerate() {
            finite(&format!("creep.fractions[{i}]"), *f)?;
        }
        for (i, t) in c.time_constants_s.iter().enumerate() {
            positive(&format!("creep.time_constants_s[{i}]"), *t)?;
        }

        let q = &self.charge_amp;
        positive("charge_amp.c_feedback_f", q.c_feedback_f)?;
        non_negative("charge_amp.c_reference_f", q.c_reference_f)?;
        tf_ok("charge_amp.transfer", &q.transfer)?;
        if q.r_leak_ohm.is_nan() || q.r_leak_ohm <= 0.0 {
            return Err(invalid(
                "charge_amp.r_leak_ohm",
                "must be positive (inf: no leakage)",
            ));
        }
        finite("charge_amp.beta_c_per_n", q.beta_c_per_n)?;
        finite("charge_amp.k_da_c_per_v", q.k_da_c_per_v)?;
        positive("charge_amp.tau_da_s", q.tau_da_s)?;
        positive("charge_amp.rail_v", q.rail_v)?;
        non_negative("charge_amp.charge_noise_c_rms", q.charge_noise_c_rms)?;

        let v = &self.hv_amp;
        positive("hv_amp.gain_v_per_v", v.gain_v_per_v)?;
        positive("hv_amp.nominal_gain_v_per_v", v.nominal_gain_v_per_v)?;
        positive("hv_amp.output_limit_v", v.output_limit_v)?;
        if v.slew_v_per_s.is_nan() || v.slew_v_per_s <= 0.0 {
            return Err(invalid(
                "hv_amp.slew_v_per_s",
                "must be positive (inf: no limit)",
            ));
        }
        if let Some(bw) = v.bandwidth_hz {
            positive("hv_amp.bandwidth_hz", bw)?;
        }

        let d = &self.daq;
        for (key, bits) in [("daq.dac_bits", d.dac_bits), ("daq.adc_bits", d.adc_bits)] {
            if !(1..=24).contains(&bits) {
                return Err(invalid(key, "must be 1 to 24"));
            }
        }
        finite("daq.dac_min_v", d.dac_min_v)?;
        finite("daq.dac_max_v", d.dac_max_v)?;
        if d.dac_max_v <= d.dac_min_v {
            return Err(invalid("daq.dac_max_v", "must be above daq.dac_min_v"));
        }
        finite("daq.adc_min_v", d.adc_min_v)?;
        finite("daq.adc_max_v", d.adc_max_v)?;
        if d.adc_max_v <= d.adc_min_v {
            return Err(invalid("daq.adc_max_v", "must be above daq.adc_min_v"));
        }
        non_negative("daq.adc_noise_v_rms", d.adc_noise_v_rms)?;

        if let Some(contact) = &self.contact {
            contact.validate("contact")?;
        }
        self.faults.validate("faults")
    }
}

pub(crate) fn invalid(key: &str, reason: &str) -> PlantError {
    PlantError::Invalid {
        key: key.to_owned(),
        reason: reason.to_owned(),
    }
}

pub(crate) fn finite(key: &str, v: f64) -> Result<(), PlantError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(key, &format!("must be finite, is {v}")))
    }
}

pub(crate) fn positive(key: &str, v: f64) -> Result<(), PlantError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            &format!("must be positive and finite, is {v}"),
        ))
    }
}

pub(crate) fn non_negative(key: &str, v: f64) -> Result<(), PlantError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            key,
            &format!("must be non-negative and finite, is {v}"),
        ))
    }
}

fn tf_ok(key: &str, tf: &TfParams) -> Result<(), PlantError> {
    lti::rational(tf)
        .map(|_| ())
        .map_err(|p| invalid(key, &p.describe()))
}
