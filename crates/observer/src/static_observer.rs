//! The static observer (observer-spec.md steps 1-7) and the quasi-static observer of
//! Section II (Eq. 4).

use selfsense_dsp::{CompensatedSum, ContinuousTf, Discretisation, PrandtlIshlinskii, SosFilter};

use crate::filters::{build, build_tf, finite, non_zero, positive};
use crate::{ChargeAmpInput, ObserverError, ObserverParams, SelfCalibration};

/// The charge side shared by both observers: measured charge, leakage, dielectric
/// absorption.
#[derive(Debug, Clone)]
struct ChargeChannel {
    c_r: f64,
    c: f64,
    /// `Ts / R_fp`.
    leak_gain: f64,
    leakage: CompensatedSum,
    da: SosFilter,
    q_off: f64,
    /// The re-baseline's running sum of `q_model - q_measured`, C, and its count.
    rebase_sum_c: f64,
    rebase_n: u32,
}

impl ChargeChannel {
    fn new(p: &ObserverParams) -> Result<Self, ObserverError> {
        let ts = positive("ts_s", p.ts_s)?;
        let c_r = finite("c_reference_f", p.c_reference_f)?;
        let c = positive("c_feedback_f", p.c_feedback_f)?;
        let r = positive("r_leak_ohm", p.r_leak_ohm)?;
        let k_da = finite("k_da_c_per_v", p.k_da_c_per_v)?;
        let tau = positive("tau_da_s", p.tau_da_s)?;
        let da_tf = ContinuousTf::new(k_da, Vec::new(), vec![vec![tau, 1.0]]).map_err(|e| {
            ObserverError::Filter {
                name: "dielectric_absorption",
                source: e,
            }
        })?;
        let (_, da) = build_tf("dielectric_absorption", &da_tf, Discretisation::Zoh, ts)?;
        Ok(Self {
            c_r,
            c,
            leak_gain: ts / r,
            leakage: CompensatedSum::new(),
            da,
            q_off: 0.0,
            rebase_sum_c: 0.0,
            rebase_n: 0,
        })
    }

    /// Steps 2-3: advances leakage and absorption with `u`, returns `(L, Q_DA)`.
    #[inline]
    fn advance(&mut self, u: f64) -> (f64, f64) {
        self.leakage.add(u);
        (self.leak_gain * self.leakage.value(), self.da.step(u))
    }

    /// Step 1 without the offset.
    #[inline]
    fn raw_charge(&self, u: f64, uo: f64) -> f64 {
        self.c_r * u - self.c * uo
    }

    fn reset(&mut self) {
        self.leakage.reset();
        self.da.reset();
        self.q_off = 0.0;
        self.rebase_sum_c = 0.0;
        self.rebase_n = 0;
    }
}

/// The quasi-static observer of Section II, Eq. 4:
/// `y_s = ((C_r U - C U_o) - Q_DA - L) / alpha`, the displacement without the mechanical
/// dynamics and without the force. Users compare the complete observer against it (Fig. 9);
/// [`CompleteObserver`](crate::CompleteObserver) also reports it as `y_hat_qs_m`.
/// Construction allocates; [`step`](Self::step) is RT-safe.
#[derive(Debug, Clone)]
pub struct QuasiStaticObserver {
    charge: ChargeChannel,
    alpha: f64,
}

impl QuasiStaticObserver {
    /// From the observer parameters (uses the charge amplifier, leakage, absorption and
    /// alpha only).
    pub fn new(p: &ObserverParams) -> Result<Self, ObserverError> {
        Ok(Self {
            charge: ChargeChannel::new(p)?,
            alpha: non_zero("alpha_c_per_m", p.alpha_c_per_m)?,
        })
    }

    /// One tick: `u_v` held over the past interval, `uo_v` sampled now; returns `y_s`, m.
    /// RT-safe: yes.
    #[inline]
    pub fn step(&mut self, u_v: f64, uo_v: f64) -> f64 {
        let (l, qda) = self.charge.advance(u_v);
        let q = self.charge.raw_charge(u_v, uo_v) + self.charge.q_off;
        (q - qda - l) / self.alpha
    }

    /// The leakage charge `L = (Ts / R_fp) sum U` so far, C.
    pub fn leakage_c(&self) -> f64 {
        self.charge.leak_gain * self.charge.leakage.value()
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.charge.reset();
    }
}

/// Everything the static observer computes in one tick (observer-spec.md steps 1-7).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StaticEstimate {
    /// The charge used this tick, measured (with the re-baseline offset) or modelled, C.
    pub q_c: f64,
    /// Leakage `L`, C.
    pub leakage_c: f64,
    /// Dielectric absorption `Q_DA`, C.
    pub q_da_c: f64,
    /// Creep charge `Q_cr = Q_DA - C (Hd(U) - H(0) U) + CR(U)`, C.
    pub q_cr_c: f64,
    /// Hysteresis charge `Gamma(U)`, C.
    pub q_hys_c: f64,
    /// Free displacement `y_s_free = (q - Q_DA - L) / alpha`, m.
    pub y_s_free_m: f64,
    /// Static force `F_s = (q - Q_cr - Q_hys - L) / beta`, N.
    pub f_s_n: f64,
}

/// The static displacement and force observer (observer-spec.md steps 1-7).
///
/// One measured charge carries the free displacement and the force: `y_s_free` takes the
/// free part from the measurement, `F_s` takes it from the model (Prandtl-Ishlinskii plus
/// creep). Construction allocates; every `step*` method is RT-safe.
#[derive(Debug, Clone)]
pub struct StaticObserver {
    charge: ChargeChannel,
    inv_alpha: f64,
    beta: f64,
    inv_beta: f64,
    /// C, the feedback capacitor (for `C (Hd - H(0))`).
    c: f64,
    h0: f64,
    hd: SosFilter,
    creep: Option<SosFilter>,
    hysteresis: PrandtlIshlinskii,
    /// `1 / (alpha d_p)`: free charge to `U_eq`, V/C; 0 to filter `U` itself.
    inv_alpha_dp: f64,
    /// The free-motion self-calibration (None: none).
    calibration: Option<SelfCalibration>,
    /// The last tick's residual before the correction, `q - Q_cr - Gamma - L`, C.
    last_residual_c: f64,
}

/// The model parts of one tick.
#[derive(Debug, Clone, Copy)]
struct Parts {
    l: f64,
    qda: f64,
    qcr: f64,
    g: f64,
    /// The calibration's correction of the free charge, C (0 without one), and its leakage
    /// part.
    delta: f64,
    delta_leak: f64,
}

impl StaticObserver {
    /// From the observer parameters. Validates every value it uses and the stability of
    /// `Hd`, the absorption and the creep after discretisation.
    pub fn new(p: &ObserverParams) -> Result<Self, ObserverError> {
        let charge = ChargeChannel::new(p)?;
        let alpha = non_zero("alpha_c_per_m", p.alpha_c_per_m)?;
        let beta = non_zero("beta_c_per_n", p.beta_c_per_n)?;
        let (_, hd) = build("charge_amp", &p.charge_amp, p.ts_s)?;
        let h0 = finite("charge_amp (H(0))", p.charge_amp.tf.dc_gain())?;
        let creep = match &p.creep {
            Some(spec) if spec.tf.gain != 0.0 => Some(build("creep", spec, p.ts_s)?.1),
            _ => None,
        };
        let hysteresis =
            PrandtlIshlinskii::new(&p.hysteresis_thresholds_v, &p.hysteresis_weights_c_per_v)
                .map_err(ObserverError::Hysteresis)?;
        let calibration = match &p.calibration {
            Some(cp) => Some(SelfCalibration::new(
                cp,
                p.hysteresis_weights_c_per_v.len(),
                alpha * p.d_p_m_per_v,
                p.ts_s,
            )?),
            None => None,
        };
        Ok(Self {
            c: charge.c,
            charge,
            inv_alpha: 1.0 / alpha,
            beta,
            inv_beta: 1.0 / beta,
            h0,
            hd,
            creep,
            hysteresis,
            inv_alpha_dp: match p.charge_amp_input {
                ChargeAmpInput::Voltage => 0.0,
                ChargeAmpInput::QuasiStatic => {
                    1.0 / (alpha * non_zero("d_p_m_per_v", p.d_p_m_per_v)?)
                }
            },
            calibration,
            last_residual_c: 0.0,
        })
    }

    /// Steps 2, 3, 5, 6: the model parts, advanced with `u`.
    #[inline]
    fn advance(&mut self, u: f64) -> Parts {
        let (l, qda) = self.charge.advance(u);
        let g = self.hysteresis.step(u);
        let cr = match &mut self.creep {
            Some(f) => f.step(u),
            None => 0.0,
        };
        // What H's slow dynamics act on: U_eq from the free-charge model, or U itself.
        let x = if self.inv_alpha_dp != 0.0 {
            (g + cr) * self.inv_alpha_dp
        } else {
            u
        };
        let hd = self.hd.step(x);
        let qcr = qda - self.c * (hd - self.h0 * x) + cr;
        let (delta, delta_leak) = match &mut self.calibration {
            Some(c) => c.regress(&self.hysteresis, u, l),
            None => (0.0, 0.0),
        };
        Parts {
            l,
            qda,
            qcr,
            g,
            delta,
            delta_leak,
        }
    }

    /// Steps 4 and 7 from the charge `q`.
    /// The calibration's correction is part of the model: the leakage part in `L`, the rest
    /// in `Q_cr` (creep and absorption) and `Gamma` (the plays), reported in `q_cr_c`.
    #[inline]
    fn finish(&mut self, q: f64, m: Parts) -> StaticEstimate {
        let l = m.l + m.delta_leak;
        let qcr = m.qcr + (m.delta - m.delta_leak);
        self.last_residual_c = q - m.qcr - m.g - m.l;
        StaticEstimate {
            q_c: q,
            leakage_c: l,
            q_da_c: m.qda,
            q_cr_c: qcr,
            q_hys_c: m.g,
            y_s_free_m: (q - m.qda - l) * self.inv_alpha,
            f_s_n: (q - qcr - m.g - l) * self.inv_beta,
        }
    }

    /// The model's charge for a held force: `Gamma + Q_cr + L + beta F_hold` (with the
    /// calibration's correction).
    #[inline]
    fn model_charge(&self, m: Parts, f_hold_n: f64) -> f64 {
        m.g + m.qcr + m.l + m.delta + self.beta * f_hold_n
    }

    /// Lets the calibration learn from this tick's residual when `free` (the tip free, the
    /// sample trusted). No-op without a calibration. RT-safe: yes.
    #[inline]
    pub fn learn(&mut self, free: bool) {
        if let Some(c) = &mut self.calibration {
            c.learn(self.last_residual_c, free);
        }
    }

    /// When the calibration learns (None without one).
    pub fn learn_when(&self) -> Option<crate::LearnWhen> {
        self.calibration.as_ref().map(|c| c.learn_when())
    }

    /// The calibration, if configured.
    pub fn calibration(&self) -> Option<&SelfCalibration> {
        self.calibration.as_ref()
    }

    /// The calibration, if configured, to enable, reset or load it. RT-safe methods only on
    /// the tick.
    pub fn calibration_mut(&mut self) -> Option<&mut SelfCalibration> {
        self.calibration.as_mut()
    }

    /// One tick from the measurement: `u_v` held over the past interval, `uo_v` sampled now.
    /// RT-safe: yes.
    #[inline]
    pub fn step(&mut self, u_v: f64, uo_v: f64) -> StaticEstimate {
        let m = self.advance(u_v);
        let q = self.charge.raw_charge(u_v, uo_v) + self.charge.q_off;
        self.finish(q, m)
    }

    /// One tick while `U_o` carries no information (reset relay, settling, rail): the
    /// charge is the model's, with the force held at `f_hold_n`. RT-safe: yes.
    #[inline]
    pub fn step_bridged(&mut self, u_v: f64, f_hold_n: f64) -> StaticEstimate {
        let m = self.advance(u_v);
        let q = self.model_charge(m, f_hold_n);
        self.finish(q, m)
    }

    /// The first tick after a bridge: sets the charge offset so that this tick's measured
    /// charge equals the model's (with the force held at `f_hold_n`), then proceeds as
    /// [`step`](Self::step). `q` continues from the bridged sequence, so neither `y_s_free`
    /// nor `F_s` jumps. RT-safe: yes.
    #[inline]
    pub fn step_rebaselined(&mut self, u_v: f64, uo_v: f64, f_hold_n: f64) -> StaticEstimate {
        let m = self.advance(u_v);
        let q_model = self.model_charge(m, f_hold_n);
        self.charge.q_off = q_model - self.charge.raw_charge(u_v, uo_v);
        self.finish(q_model, m)
    }

    /// A tick of an averaged re-baseline (after a bridge): the estimate is the model's, as
    /// in [`step_bridged`](Self::step_bridged), and `model - measured` is added to the
    /// re-baseline's average (`first`: the first tick of it, which starts the average);
    /// [`finish_rebaseline`](Self::finish_rebaseline) sets `q_off` to the mean. Averaged
    /// over n samples, the ADC noise of the new baseline is 1 / sqrt(n) of a single
    /// sample's. RT-safe: yes.
    #[inline]
    pub fn step_rebaselining(
        &mut self,
        u_v: f64,
        uo_v: f64,
        f_hold_n: f64,
        first: bool,
    ) -> StaticEstimate {
        let m = self.advance(u_v);
        let q_model = self.model_charge(m, f_hold_n);
        if first {
            self.charge.rebase_sum_c = 0.0;
            self.charge.rebase_n = 0;
        }
        self.charge.rebase_sum_c += q_model - self.charge.raw_charge(u_v, uo_v);
        self.charge.rebase_n += 1;
        self.finish(q_model, m)
    }

    /// Ends an averaged re-baseline: `q_off` becomes the mean of `model - measured` over its
    /// ticks (no-op if none). RT-safe: yes.
    pub fn finish_rebaseline(&mut self) {
        if self.charge.rebase_n > 0 {
            self.charge.q_off = self.charge.rebase_sum_c / f64::from(self.charge.rebase_n);
            self.charge.rebase_n = 0;
            self.charge.rebase_sum_c = 0.0;
        }
    }

    /// The charge offset `q_off` added to the measurement since the last re-baseline, C.
    pub fn charge_offset_c(&self) -> f64 {
        self.charge.q_off
    }

    /// The leakage charge `L = (Ts / R_fp) sum U` so far, C.
    pub fn leakage_c(&self) -> f64 {
        self.charge.leak_gain * self.charge.leakage.value()
    }

    /// True when every internal state is finite.
    pub fn is_finite(&self) -> bool {
        self.charge.da.is_finite()
            && self.charge.leakage.value().is_finite()
            && self.charge.q_off.is_finite()
            && self.hd.is_finite()
            && match &self.creep {
                Some(f) => f.is_finite(),
                None => true,
            }
            && self.hysteresis.output().is_finite()
            && self.calibration.as_ref().is_none_or(|c| c.is_finite())
    }

    /// Back to rest: every filter, play, sum and the charge offset to 0.
    pub fn reset(&mut self) {
        self.charge.reset();
        self.hd.reset();
        if let Some(f) = &mut self.creep {
            f.reset();
        }
        self.hysteresis.reset();
        if let Some(c) = &mut self.calibration {
            c.reset_signals();
        }
        self.last_residual_c = 0.0;
    }
}
