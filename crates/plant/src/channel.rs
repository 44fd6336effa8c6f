//! One simulated actuator channel: HV amplifier, cantilever, charge amplifier and the
//! two converters that serve it.

use crate::error::{ExchangeError, PlantError};
use crate::lti::{FirstOrderFoh, FohBlock};
use crate::params::{Contact, ContactSide, PlantParams, Rail};
use crate::rng::Rng;

/// What really happened on one channel at the last exchange's sample instant `t_k`,
/// for the recorder and the tests (a superset of the HAL's [`Truth`](selfsense_hal::Truth)). SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChannelTruth {
    /// Channel index.
    pub channel: u8,
    /// Exchange tick k.
    pub tick: u64,
    /// Time `t_k = k Ts`, seconds.
    pub t_s: f64,
    /// Tip displacement y, metres.
    pub y_m: f64,
    /// Force of the tip on the object along +y, newtons (0 when free).
    pub f_n: f64,
    /// Whether the tip touches the object.
    pub in_contact: bool,
    /// Free displacement y_free (what y would be without the object), metres.
    pub y_free_m: f64,
    /// Quasi-static free displacement (without D_true's dynamics), metres.
    pub y_qs_free_m: f64,
    /// The true hysteresis deviation `d_p U - PI_true(U)`, metres.
    pub hysteresis_m: f64,
    /// The true creep displacement, metres.
    pub creep_m: f64,
    /// Voltage on the piezo U at `t_k`, volts.
    pub u_piezo_v: f64,
    /// Where the HV amplifier heads after this exchange's write, volts.
    pub u_target_v: f64,
    /// The charge q of the model (noise-free), coulombs.
    pub charge_c: f64,
    /// The leakage charge L, coulombs.
    pub leakage_c: f64,
    /// The dielectric-absorption charge Q_DA, coulombs.
    pub q_da_c: f64,
    /// The charge the resets have dumped, coulombs (U_o is short of `-this / C`).
    pub reset_offset_c: f64,
    /// U_o before the rails, with the reset offset, noise-free, volts.
    pub uo_unclipped_v: f64,
    /// U_o after rails and reset, noise-free, volts.
    pub uo_v: f64,
    /// What the ADC returned (noise, quantisation, faults), volts.
    pub uo_sampled_v: f64,
    /// Whether the reset relay was closed over the past interval.
    pub reset_closed: bool,
    /// Whether U_o is at a rail.
    pub uo_at_rail: bool,
}

/// A uniform converter: `2^bits` codes over `[min, max)`, step `(max - min) / 2^bits`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Converter {
    min_v: f64,
    lsb_v: f64,
    max_code: f64,
}

impl Converter {
    pub(crate) fn new(bits: u32, min_v: f64, max_v: f64) -> Self {
        let codes = (1u64 << bits) as f64;
        Self {
            min_v,
            lsb_v: (max_v - min_v) / codes,
            max_code: codes - 1.0,
        }
    }

    /// The code nearest to `v`, clamped to the range (NaN gives the code of 0 V, or of
    /// the range end nearest to it). RT-safe: yes.
    #[inline]
    pub(crate) fn code(&self, v: f64) -> f64 {
        let v = if v.is_nan() { 0.0 } else { v };
        ((v - self.min_v) / self.lsb_v + 0.5)
            .floor()
            .clamp(0.0, self.max_code)
    }

    /// The voltage of `code`.
    #[inline]
    pub(crate) fn volts(&self, code: f64) -> f64 {
        self.min_v + code * self.lsb_v
    }

    /// `v` through the converter.
    #[inline]
    pub(crate) fn quantise(&self, v: f64) -> f64 {
        self.volts(self.code(v))
    }
}

/// Neumaier compensated sum (the leakage integral over minutes).
#[derive(Debug, Clone, Copy, Default)]
struct CompensatedSum {
    sum: f64,
    c: f64,
}

impl CompensatedSum {
    #[inline]
    fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.c += (self.sum - t) + x;
        } else {
            self.c += (x - t) + self.sum;
        }
        self.sum = t;
    }

    #[inline]
    fn value(&self) -> f64 {
        self.sum + self.c
    }
}

/// Bouc-Wen state: `dh/dU = A d_p - (B sgn(dU) + G sgn(h)) h`, piecewise exponential.
#[derive(Debug, Clone, Copy)]
struct BoucWen {
    a_dp: f64,
    b: f64,
    g: f64,
    h_m: f64,
}

impl BoucWen {
    /// Advances h over a monotone voltage change `du`; returns the new h. On each side of
    /// h = 0 the equation is linear, `h = h_inf + (h0 - h_inf) e^{-k du}` with
    /// `k = B sgn(du) + G sgn(h)` and `h_inf = A d_p / k`; h crosses 0 at most once per
    /// monotone segment. RT-safe: yes.
    #[inline]
    fn step(&mut self, du: f64) -> f64 {
        if du == 0.0 {
            return self.h_m;
        }
        let sigma = du.signum();
        let mut h = self.h_m;
        let mut rem = du;
        for _ in 0..2 {
            // At h = 0 the slope is A d_p du: h leaves 0 on the side of du.
            let eta = if h > 0.0 {
                1.0
            } else if h < 0.0 {
                -1.0
            } else {
                sigma
            };
            let k = self.b * sigma + self.g * eta;
            let end = if k == 0.0 {
                h + self.a_dp * rem
            } else {
                let h_inf = self.a_dp / k;
                h_inf + (h - h_inf) * (-k * rem).exp()
            };
            if end * eta >= 0.0 || h == 0.0 {
                h = end;
                break;
            }
            // Crosses 0 inside the step: go to h = 0, continue on the other side.
            let x = if k == 0.0 {
                -h / self.a_dp
            } else {
                let h_inf = self.a_dp / k;
                ((h - h_inf) / -h_inf).ln() / k
            };
            h = 0.0;
            if x.abs() >= rem.abs() {
                break; // crosses at the very end (rounding)
            }
            rem -= x;
        }
        self.h_m = h;
        h
    }
}

/// The derived, validated constants of one channel.
#[derive(Debug, Clone)]
struct Consts {
    h_s: f64,
    substeps: u32,
    d_p: f64,
    s_p: f64,
    c_fb: f64,
    c_ref: f64,
    inv_r_leak: f64,
    beta: f64,
    rail_v: f64,
    charge_noise_c: f64,
    hv_gain: f64,
    hv_nominal_gain: f64,
    hv_limit_v: f64,
    slew_v_per_s: f64,
    hv_tau_s: Option<f64>,
    adc_noise_v: f64,
    /// Linear (r = 0) weight of the true PI: d_p - sum of the play weights.
    lin_weight: f64,
}

/// One channel's state.
#[derive(Debug, Clone)]
pub(crate) struct Channel {
    k: Consts,
    params: PlantParams,
    dac: Converter,
    adc: Converter,
    // HV amplifier
    hv_u_v: f64,
    hv_target_v: f64,
    // Mechanics
    dynamics: FohBlock,
    thresholds: Vec<f64>,
    weights: Vec<f64>,
    plays: Vec<f64>,
    creep: Vec<FirstOrderFoh>,
    bouc_wen: Option<BoucWen>,
    pi_m: f64,
    creep_m: f64,
    y_dyn_m: f64,
    // Charge amplifier
    transfer: FohBlock,
    da: FirstOrderFoh,
    u_eq_v: f64,
    h_ueq_v: f64,
    leak_vs: CompensatedSum,
    reset_closed: bool,
    uo_offset_v: f64,
    // Scene, faults, noise
    contact: Option<Contact>,
    rng: Rng,
    held_sample_v: f64,
    truth: ChannelTruth,
}

/// What a failed build of one channel says; the caller adds the channel to the key.
fn block(key: &str, tf: &crate::TfParams, h: f64) -> Result<FohBlock, PlantError> {
    FohBlock::new(tf, h).map_err(|p| crate::params::invalid(key, &p.describe()))
}

impl Channel {
    pub(crate) fn new(params: &PlantParams, ts_s: f64, index: usize) -> Result<Self, PlantError> {
        params.validate()?;
        let substeps = params.substeps_per_tick;
        let h_s = ts_s / substeps as f64;
        let m = &params.mechanics;
        let q = &params.charge_amp;
        let v = &params.hv_amp;
        let d = &params.daq;
        let k = Consts {
            h_s,
            substeps,
            d_p: m.d_p_m_per_v,
            s_p: m.s_p_m_per_n,
            c_fb: q.c_feedback_f,
            c_ref: q.c_reference_f,
            inv_r_leak: 1.0 / q.r_leak_ohm,
            beta: q.beta_c_per_n,
            rail_v: q.rail_v,
            charge_noise_c: q.charge_noise_c_rms,
            hv_gain: v.gain_v_per_v,
            hv_nominal_gain: v.nominal_gain_v_per_v,
            hv_limit_v: v.output_limit_v,
            slew_v_per_s: v.slew_v_per_s,
            hv_tau_s: v.bandwidth_hz.map(|f| 1.0 / (core::f64::consts::TAU * f)),
            adc_noise_v: d.adc_noise_v_rms,
            lin_weight: m.d_p_m_per_v - params.hysteresis.weights_m_per_v.iter().sum::<f64>(),
        };
        let creep = params
            .creep
            .fractions
            .iter()
            .zip(&params.creep.time_constants_s)
            .map(|(f, tau)| FirstOrderFoh::new(f * m.d_p_m_per_v, *tau, h_s))
            .collect();
        let dac = Converter::new(d.dac_bits, d.dac_min_v, d.dac_max_v);
        let seed = params.seed ^ (index as u64).wrapping_mul(0xd1b5_4a32_d192_ed03);
        let mut ch = Self {
            k,
            dac,
            adc: Converter::new(d.adc_bits, d.adc_min_v, d.adc_max_v),
            hv_u_v: 0.0,
            hv_target_v: 0.0,
            dynamics: block("mechanics.dynamics", &m.dynamics, h_s)?,
            thresholds: params.hysteresis.thresholds_v.clone(),
            weights: params.hysteresis.weights_m_per_v.clone(),
            plays: vec![0.0; params.hysteresis.thresholds_v.len()],
            creep,
            bouc_wen: params.hysteresis.bouc_wen.map(|p| BoucWen {
                a_dp: p.a * m.d_p_m_per_v,
                b: p.b_per_v,
                g: p.g_per_v,
                h_m: 0.0,
            }),
            pi_m: 0.0,
            creep_m: 0.0,
            y_dyn_m: 0.0,
            transfer: block("charge_amp.transfer", &q.transfer, h_s)?,
            da: FirstOrderFoh::new(q.k_da_c_per_v, q.tau_da_s, h_s),
            u_eq_v: 0.0,
            h_ueq_v: 0.0,
            leak_vs: CompensatedSum::default(),
            reset_closed: false,
            uo_offset_v: 0.0,
            contact: params.contact,
            rng: Rng::new(seed),
            held_sample_v: 0.0,
            truth: ChannelTruth::default(),
            params: params.clone(),
        };
        // The DAC sits at the code of 0 V until the first write.
        ch.hv_target_v = ch.hv_output_target(0.0);
        ch.update_truth(0, 0.0);
        Ok(ch)
    }

    pub(crate) fn params(&self) -> &PlantParams {
        &self.params
    }

    /// The tip's compliance, m/N.
    pub(crate) fn s_p(&self) -> f64 {
        self.k.s_p
    }

    /// The contact the tip meets now.
    pub(crate) fn contact(&self) -> Option<Contact> {
        self.contact
    }

    pub(crate) fn truth(&self) -> &ChannelTruth {
        &self.truth
    }

    pub(crate) fn set_contact(&mut self, contact: Option<Contact>) {
        self.contact = contact;
    }

    pub(crate) fn set_faults(&mut self, faults: crate::FaultInjection) {
        self.params.faults = faults;
    }

    /// HV target for wanted piezo voltage `u_v`: through the DAC, the true gain, the
    /// output limit.
    fn hv_output_target(&self, u_v: f64) -> f64 {
        let u_v = if u_v.is_finite() {
            u_v
        } else if u_v.is_nan() {
            0.0
        } else {
            u_v.signum() * f64::MAX
        };
        let dac_v = self.dac.quantise(u_v / self.k.hv_nominal_gain);
        (self.k.hv_gain * dac_v).clamp(-self.k.hv_limit_v, self.k.hv_limit_v)
    }

    /// The HV output after one sub-step of `h` towards the target.
    #[inline]
    fn hv_step(&self, u0: f64, h: f64) -> f64 {
        let target = self.hv_target_v;
        let sr = self.k.slew_v_per_s;
        match self.k.hv_tau_s {
            None => u0 + (target - u0).clamp(-sr * h, sr * h),
            Some(tau) => {
                // du/dt = clamp((target - u) / tau, -sr, sr): slew until the error is
                // sr tau, then the first-order exponential.
                let err = target - u0;
                let knee = sr * tau;
                if err.abs() <= knee {
                    target - err * (-h / tau).exp()
                } else {
                    let t_slew = (err.abs() - knee) / sr;
                    if t_slew >= h {
                        u0 + err.signum() * sr * h
                    } else {
                        target - err.signum() * knee * (-(h - t_slew) / tau).exp()
                    }
                }
            }
        }
    }

    /// The true PI: `lin_weight U + sum w_i p_i(U)`, advancing the plays. Four lanes at a
    /// time, the clamp written as comparisons (`f64::max`/`min` carry NaN rules that keep
    /// the compiler from using packed min/max). RT-safe: yes.
    #[inline]
    fn pi_step(&mut self, u: f64) -> f64 {
        #[inline(always)]
        fn play(p: f64, r: f64, u: f64) -> f64 {
            let lo = u - r;
            let hi = u + r;
            let v = if p < lo { lo } else { p };
            if v > hi {
                hi
            } else {
                v
            }
        }
        let mut acc = [0.0f64; 4];
        let mut plays = self.plays.chunks_exact_mut(4);
        let mut thresholds = self.thresholds.chunks_exact(4);
        let mut weights = self.weights.chunks_exact(4);
        for ((p, r), w) in (&mut plays).zip(&mut thresholds).zip(&mut weights) {
            for l in 0..4 {
                let v = play(p[l], r[l], u);
                p[l] = v;
                acc[l] += w[l] * v;
            }
        }
        let tail = plays
            .into_remainder()
            .iter_mut()
            .zip(thresholds.remainder())
            .zip(weights.remainder());
        for (l, ((p, r), w)) in tail.enumerate() {
            let v = play(*p, *r, u);
            *p = v;
            acc[l] += w * v;
        }
        self.k.lin_weight * u + ((acc[0] + acc[1]) + (acc[2] + acc[3]))
    }

    /// Advances the continuous-time plant over one tick with the held DAC value.
    /// RT-safe: yes.
    pub(crate) fn advance(&mut self) {
        let h = self.k.h_s;
        for _ in 0..self.k.substeps {
            let u0 = self.hv_u_v;
            let u1 = self.hv_step(u0, h);
            self.hv_u_v = u1;
            self.leak_vs.add(0.5 * (u0 + u1) * h);
            // U is monotone within a tick (the target is constant), so evaluating the
            // rate-independent plays at the sub-step ends is exact.
            let pi0 = self.pi_m;
            let mut pi1 = self.pi_step(u1);
            if let Some(bw) = self.bouc_wen.as_mut() {
                pi1 -= bw.step(u1 - u0);
            }
            self.y_dyn_m = self.dynamics.step(pi0, pi1);
            let mut creep = 0.0;
            for c in self.creep.iter_mut() {
                creep += c.step(u0, u1);
            }
            self.pi_m = pi1;
            self.creep_m = creep;
            let ueq0 = self.u_eq_v;
            let ueq1 = (pi1 + creep) / self.k.d_p;
            self.h_ueq_v = self.transfer.step(ueq0, ueq1);
            self.u_eq_v = ueq1;
            self.da.step(u0, u1);
        }
    }

    /// Samples U_o at the current instant (tick `tick`): returns the ADC reading or the
    /// injected read error. Updates the truth. RT-safe: yes.
    pub(crate) fn sample(&mut self, tick: u64, ts_s: f64) -> Result<f64, ExchangeError> {
        let (n_charge, n_adc) = self.rng.normal_pair();
        let uo_clean = self.update_truth(tick, ts_s);
        let f = self.params.faults;
        let mut analog = if self.reset_closed {
            0.0
        } else {
            let noisy = uo_clean - n_charge * self.k.charge_noise_c / self.k.c_fb;
            noisy.clamp(-self.k.rail_v, self.k.rail_v)
        };
        if let Some(rf) = f.uo_at_rail {
            if rf.window.active(tick) {
                analog = match rf.rail {
                    Rail::Positive => self.k.rail_v,
                    Rail::Negative => -self.k.rail_v,
                };
            }
        }
        let mut sigma = self.k.adc_noise_v;
        if let Some(b) = f.noise_burst {
            if b.window.active(tick) {
                sigma = (sigma * sigma + b.rms_v * b.rms_v).sqrt();
            }
        }
        let mut sampled = self.adc.quantise(analog + sigma * n_adc);
        match f.uo_stuck {
            Some(w) if w.active(tick) => sampled = self.held_sample_v,
            _ => self.held_sample_v = sampled,
        }
        self.truth.uo_sampled_v = sampled;
        if let Some(w) = f.adc_read_error {
            if w.active(tick) {
                return Err(ExchangeError::AdcRead {
                    channel: self.truth.channel,
                    tick,
                });
            }
        }
        Ok(sampled)
    }

    /// Computes contact, charge and U_o at the current instant into the truth; applies
    /// the reset relay (re-baselining U_o while it is closed). Returns the noise-free
    /// U_o after rails and reset.
    fn update_truth(&mut self, tick: u64, ts_s: f64) -> f64 {
        let k = &self.k;
        let u = self.hv_u_v;
        let y_free = self.y_dyn_m + self.creep_m;
        let (y, f_n, in_contact) = match self.contact {
            Some(c) => {
                let touching = match c.side {
                    ContactSide::Positive => y_free > c.y_c_m,
                    ContactSide::Negative => y_free < c.y_c_m,
                };
                if touching {
                    let (d, f) = c.penetration((y_free - c.y_c_m).abs(), k.s_p);
                    let sign = (y_free - c.y_c_m).signum();
                    (c.y_c_m + sign * d, sign * f, true)
                } else {
                    (y_free, 0.0, false)
                }
            }
            None => (y_free, 0.0, false),
        };
        let leakage_c = self.leak_vs.value() * k.inv_r_leak;
        let q_da_c = self.da.output();
        let q_disp_c = k.c_ref * self.u_eq_v - k.c_fb * self.h_ueq_v;
        let charge_c = q_disp_c + k.beta * f_n + leakage_c + q_da_c;
        let uo_phys = (k.c_ref * u - charge_c) / k.c_fb;
        if self.reset_closed {
            // The relay dumps the feedback capacitor: U_o = 0 and the charge it held is
            // gone, which is a constant offset once the relay opens again.
            self.uo_offset_v = -uo_phys;
        }
        let unclipped = uo_phys + self.uo_offset_v;
        let uo = if self.reset_closed {
            0.0
        } else {
            unclipped.clamp(-k.rail_v, k.rail_v)
        };
        let t = &mut self.truth;
        t.tick = tick;
        t.t_s = tick as f64 * ts_s;
        t.y_m = y;
        t.f_n = f_n;
        t.in_contact = in_contact;
        t.y_free_m = y_free;
        t.y_qs_free_m = self.pi_m + self.creep_m;
        t.hysteresis_m = k.d_p * u - self.pi_m;
        t.creep_m = self.creep_m;
        t.u_piezo_v = u;
        t.charge_c = charge_c;
        t.leakage_c = leakage_c;
        t.q_da_c = q_da_c;
        t.reset_offset_c = -self.uo_offset_v * k.c_fb;
        t.uo_unclipped_v = unclipped;
        t.uo_v = uo;
        t.reset_closed = self.reset_closed;
        t.uo_at_rail = !self.reset_closed && unclipped.abs() >= k.rail_v;
        uo
    }

    /// Latches the new output (unless a DAC write fault is active) and the relay.
    /// RT-safe: yes.
    pub(crate) fn latch(
        &mut self,
        u_v: f64,
        relay_closed: bool,
        tick: u64,
    ) -> Result<(), ExchangeError> {
        if let Some(w) = self.params.faults.dac_write_error {
            if w.active(tick) {
                return Err(ExchangeError::DacWrite {
                    channel: self.truth.channel,
                    tick,
                });
            }
        }
        self.hv_target_v = self.hv_output_target(u_v);
        self.reset_closed = relay_closed;
        self.truth.u_target_v = self.hv_target_v;
        Ok(())
    }

    pub(crate) fn set_index(&mut self, index: u8) {
        self.truth.channel = index;
    }

    /// Back to rest at t = 0 (state only; parameters, contact and faults kept), with the
    /// noise restarted from the seed.
    pub(crate) fn reset(&mut self, index: usize) {
        self.hv_u_v = 0.0;
        self.hv_target_v = self.hv_output_target(0.0);
        self.dynamics.reset();
        self.plays.iter_mut().for_each(|p| *p = 0.0);
        self.creep.iter_mut().for_each(|c| c.reset());
        if let Some(bw) = self.bouc_wen.as_mut() {
            bw.h_m = 0.0;
        }
        self.pi_m = 0.0;
        self.creep_m = 0.0;
        self.y_dyn_m = 0.0;
        self.transfer.reset();
        self.da.reset();
        self.u_eq_v = 0.0;
        self.h_ueq_v = 0.0;
        self.leak_vs = CompensatedSum::default();
        self.reset_closed = false;
        self.uo_offset_v = 0.0;
        self.held_sample_v = 0.0;
        let seed = self.params.seed ^ (index as u64).wrapping_mul(0xd1b5_4a32_d192_ed03);
        self.rng = Rng::new(seed);
        self.truth = ChannelTruth {
            channel: index as u8,
            ..ChannelTruth::default()
        };
        self.update_truth(0, 0.0);
    }
}
