//! The complete observer: static observer, contact estimator, dynamics observer, and the
//! charge-amplifier reset bridge (observer-spec.md steps 1-11).

use selfsense_dsp::FirstOrderLowpass;

use crate::filters::{non_negative, positive};
use crate::{
    ContactEstimator, ContactMode, DynamicsObserver, ForceCorrection, LearnWhen, ObserverError,
    ObserverParams, SelfCalibration, StaticEstimate, StaticObserver,
};

/// What the observer reports each tick. `Copy`, for telemetry frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimate {
    /// The complete displacement estimate `y_hat`, m.
    pub y_hat_m: f64,
    /// The force estimate `F_hat = F_s`, N (shown free or in contact).
    pub f_hat_n: f64,
    /// The quasi-static estimate of Eq. 4 (`y_s_free`), m.
    pub y_hat_qs_m: f64,
    /// The static observer's free displacement, m.
    pub y_s_free_m: f64,
    /// The static observer's force, N.
    pub f_s_n: f64,
    /// The contact weight `c` in [0, 1] used this tick.
    pub contact_weight: f64,
    /// The contact state (detected or declared) the weight is heading to.
    pub in_contact: bool,
    /// True when this tick's charge came from the model (reset relay, settling, rail).
    pub bridging: bool,
    /// True when `|U_o| >= rail_v` (or `U_o` is not finite) this tick.
    pub uo_at_rail: bool,
}

/// What a tick's telemetry frame holds besides the estimate: the loop's side of the row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameIo {
    /// Tick index.
    pub tick: u64,
    /// Loop time, s.
    pub t_s: f64,
    /// Channel index.
    pub channel: u8,
    /// The channel's mode.
    pub mode: selfsense_telemetry::Mode,
    /// Displacement reference, m (NaN outside control).
    pub y_ref_m: f64,
    /// Force reference, N (NaN outside force control).
    pub f_ref_n: f64,
    /// Voltage held over the interval that ended at the sample, V.
    pub u_v: f64,
    /// Charge-amplifier output, V.
    pub uo_v: f64,
    /// True displacement, m (NaN on the bench).
    pub y_true_m: f64,
    /// True force, N (NaN on the bench).
    pub f_true_n: f64,
    /// The loop's event bits (the observer's own are added by [`Estimate::frame`]).
    pub events: u32,
}

impl Estimate {
    /// The event bits the observer decides: contact, bridging, U_o at the rail.
    pub fn events(&self) -> u32 {
        use selfsense_telemetry::events;
        let mut ev = 0;
        if self.in_contact {
            ev |= events::CONTACT;
        }
        if self.bridging {
            ev |= events::BRIDGING;
        }
        if self.uo_at_rail {
            ev |= events::UO_AT_RAIL;
        }
        ev
    }

    /// The frame of one tick: the loop's side `io` and this estimate with its events. The
    /// one frame assembly of the engine (daemon, simulate) and of the replay.
    pub fn frame(&self, io: FrameIo) -> selfsense_telemetry::Frame {
        selfsense_telemetry::Frame {
            tick: io.tick,
            t_s: io.t_s,
            channel: io.channel,
            mode: io.mode,
            y_ref_m: io.y_ref_m,
            f_ref_n: io.f_ref_n,
            u_v: io.u_v,
            uo_v: io.uo_v,
            y_hat_m: self.y_hat_m,
            f_hat_n: self.f_hat_n,
            y_hat_qs_m: self.y_hat_qs_m,
            y_true_m: io.y_true_m,
            f_true_n: io.f_true_n,
            dropped: 0,
            events: io.events | self.events(),
        }
    }
}

/// The complete observer of docs/model.md section 3, one [`step`](Self::step) per tick.
///
/// Per tick: the [`StaticObserver`] turns the charge into `y_s_free` and `F_s`; the
/// [`ContactEstimator`] gives the contact weight `c`; the [`DynamicsObserver`] filters
/// `x = y_s_free - c (beta/alpha) F_s` (corrected) or `x = y_s_free` (paper); then
/// `y_hat = Delta x - c s_p F_s`.
///
/// While the reset relay is closed, for `reset_settle_s` after it opens, and on samples at
/// the rails, `U_o` carries no information: the observer bridges with the model's charge
/// (the force held at F_s low-passed over `reset_hold_tau_s` before the bridge), then
/// re-baselines the charge so that it continues from the bridged value: `y_hat` and `F_hat`
/// do not jump. The new baseline is the mean of `model - measured` over `reset_average_s`
/// after the bridge (still bridging meanwhile), so that neither the held force nor the
/// baseline carries one sample's ADC noise.
///
/// Construction allocates; [`step`](Self::step), [`set_contact_mode`](Self::set_contact_mode)
/// and [`reset`](Self::reset) are RT-safe (no allocation, no lock, no system call).
#[derive(Debug, Clone)]
pub struct CompleteObserver {
    statics: StaticObserver,
    dynamics: DynamicsObserver,
    contact: ContactEstimator,
    correction: ForceCorrection,
    beta_over_alpha: f64,
    s_p: f64,
    /// The low-pass on the force term of y_hat in contact (None: unfiltered).
    force_filter: Option<FirstOrderLowpass>,
    rail_v: f64,
    settle_ticks: u32,
    settle_left: u32,
    /// Ticks of the averaged re-baseline, and how many are left.
    average_ticks: u32,
    average_left: u32,
    /// The low-pass coefficient per tick of the held force.
    hold_a: f64,
    was_bridging: bool,
    /// Bridged on the tick before (the re-baselined tick is not learnt from either).
    was_bridging_before: bool,
    last_fs: f64,
    last_static: StaticEstimate,
    last_x: f64,
}

/// The duration `value` (s, the parameter `name`) in whole ticks of `ts`: finite, >= 0 and
/// at most `u32::MAX / 2` ticks.
fn duration_ticks(name: &'static str, value: f64, ts: f64) -> Result<u32, ObserverError> {
    let value = non_negative(name, value)?;
    let ticks = (value / ts).round();
    if ticks > f64::from(u32::MAX / 2) {
        return Err(ObserverError::InvalidParameter {
            name,
            value,
            reason: "is too many ticks",
        });
    }
    Ok(ticks as u32)
}

impl CompleteObserver {
    /// Builds the observer; validates every parameter (finiteness, signs) and the stability
    /// of every discretised filter, Delta included. The error names the parameter.
    pub fn new(p: &ObserverParams) -> Result<Self, ObserverError> {
        let ts = positive("ts_s", p.ts_s)?;
        let s_p = non_negative("s_p_m_per_n", p.s_p_m_per_n)?;
        let rail_v = positive("rail_v", p.rail_v)?;
        let settle_ticks = duration_ticks("reset_settle_s", p.reset_settle_s, ts)?;
        let average_ticks = duration_ticks("reset_average_s", p.reset_average_s, ts)?;
        let hold_tau = non_negative("reset_hold_tau_s", p.reset_hold_tau_s)?;
        let statics = StaticObserver::new(p)?;
        let dynamics = DynamicsObserver::new(p)?;
        let contact = ContactEstimator::new(&p.contact, ts)?;
        let force_filter = match p.contact.force_filter_hz {
            Some(hz) if hz.is_finite() && hz > 0.0 && hz < 0.5 / ts => {
                Some(FirstOrderLowpass::new(hz, ts))
            }
            Some(hz) => {
                return Err(ObserverError::InvalidParameter {
                    name: "contact.force_filter_hz",
                    value: hz,
                    reason: "must be positive and below the Nyquist frequency",
                })
            }
            None => None,
        };
        Ok(Self {
            statics,
            dynamics,
            contact,
            correction: p.force_correction,
            beta_over_alpha: p.beta_c_per_n / p.alpha_c_per_m,
            s_p,
            force_filter,
            rail_v,
            settle_ticks,
            settle_left: 0,
            average_ticks,
            average_left: 0,
            hold_a: if hold_tau > 0.0 {
                1.0 - (-ts / hold_tau).exp()
            } else {
                1.0
            },
            was_bridging: false,
            was_bridging_before: false,
            last_fs: 0.0,
            last_static: StaticEstimate::default(),
            last_x: 0.0,
        })
    }

    /// One tick (RT-safe: yes). `u_v`: the voltage held on the piezo over the interval that
    /// ended at this sample; `uo_v`: the sampled charge-amplifier output; `resetting`: the
    /// reset relay is closed.
    #[inline]
    pub fn step(&mut self, u_v: f64, uo_v: f64, resetting: bool) -> Estimate {
        let uo_at_rail = uo_v.is_nan() || uo_v.abs() >= self.rail_v;
        let bridging = if resetting {
            self.settle_left = self.settle_ticks;
            true
        } else if self.settle_left > 0 {
            self.settle_left -= 1;
            true
        } else {
            uo_at_rail
        };
        // The averaged re-baseline ended on this tick: the next one measures.
        let mut rebaselined = false;
        let (s, bridging) = if bridging {
            self.average_left = self.average_ticks;
            (self.statics.step_bridged(u_v, self.last_fs), true)
        } else if self.average_left > 0 {
            // The averaged re-baseline: still the model's estimate.
            let first = self.average_left == self.average_ticks;
            let s = self
                .statics
                .step_rebaselining(u_v, uo_v, self.last_fs, first);
            self.average_left -= 1;
            if self.average_left == 0 {
                self.statics.finish_rebaseline();
                rebaselined = true;
            }
            (s, true)
        } else if self.was_bridging {
            (
                self.statics.step_rebaselined(u_v, uo_v, self.last_fs),
                false,
            )
        } else {
            (self.statics.step(u_v, uo_v), false)
        };
        if !bridging {
            // The force a bridge holds: F_s low-passed (one sample's noise would be held).
            self.last_fs += self.hold_a * (s.f_s_n - self.last_fs);
        }
        self.was_bridging = bridging && !rebaselined;
        self.last_static = s;

        let (c, in_contact) = self.contact.step(s.f_s_n, u_v);
        // Free motion, trusted sample: the force channel's residual is the free-charge
        // model's error, which the calibration (if any) learns from: in declared free motion
        // or, if configured, while automatic detection sees no contact and the force the
        // model sees stays below half the contact threshold.
        let free = match (self.statics.learn_when(), self.contact.mode()) {
            (Some(_), ContactMode::Free) => true,
            (Some(LearnWhen::AutoFree), ContactMode::Auto) => {
                c == 0.0
                    && !in_contact
                    && self.contact.lowpassed_abs_n() < 0.5 * self.contact.on_threshold_n()
            }
            _ => false,
        };
        self.statics
            .learn(free && !bridging && !self.was_bridging_before);
        self.was_bridging_before = bridging;
        let x = match self.correction {
            ForceCorrection::Corrected => s.y_s_free_m - c * self.beta_over_alpha * s.f_s_n,
            ForceCorrection::Paper => s.y_s_free_m,
        };
        self.last_x = x;
        let yd = self.dynamics.step(x);
        // The force term: the noise of F_s (C x ADC noise / beta) reaches y_hat through it
        // in contact; the x term's F_s cancels the charge noise of y_s_free exactly.
        let f_y = match &mut self.force_filter {
            Some(lp) => lp.step(s.f_s_n),
            None => s.f_s_n,
        };
        Estimate {
            y_hat_m: yd - c * self.s_p * f_y,
            f_hat_n: s.f_s_n,
            y_hat_qs_m: s.y_s_free_m,
            y_s_free_m: s.y_s_free_m,
            f_s_n: s.f_s_n,
            contact_weight: c,
            in_contact,
            bridging,
            uo_at_rail,
        }
    }

    /// Declares free motion or contact, or returns to automatic detection; the weight
    /// ramps from where it is. RT-safe: yes.
    pub fn set_contact_mode(&mut self, m: ContactMode) {
        self.contact.set_mode(m);
    }

    /// The contact mode.
    pub fn contact_mode(&self) -> ContactMode {
        self.contact.mode()
    }

    /// Back to rest: every filter, play, sum, offset and the contact state as constructed.
    /// RT-safe: yes.
    pub fn reset(&mut self) {
        self.statics.reset();
        self.dynamics.reset();
        self.contact.reset();
        if let Some(lp) = &mut self.force_filter {
            lp.set(0.0);
        }
        self.settle_left = 0;
        self.average_left = 0;
        self.was_bridging = false;
        self.was_bridging_before = false;
        self.last_fs = 0.0;
        self.last_static = StaticEstimate::default();
        self.last_x = 0.0;
    }

    /// True when every internal state is finite. A non-finite `u_v` (which the output stage
    /// never lets through) would poison the filters until [`reset`](Self::reset); the engine
    /// can check this off the tick. RT-safe: yes.
    pub fn is_finite(&self) -> bool {
        self.statics.is_finite() && self.dynamics.is_finite() && self.last_x.is_finite()
    }

    /// The static observer's intermediate values of the last tick (charges, leakage).
    pub fn last_static(&self) -> &StaticEstimate {
        &self.last_static
    }

    /// The dynamics observer's input `x` of the last tick (observer-spec.md step 9), m.
    pub fn last_dynamics_input_m(&self) -> f64 {
        self.last_x
    }

    /// The static observer (for its offset and leakage).
    pub fn static_observer(&self) -> &StaticObserver {
        &self.statics
    }

    /// The free-motion self-calibration, if configured.
    pub fn calibration(&self) -> Option<&SelfCalibration> {
        self.statics.calibration()
    }

    /// The free-motion self-calibration, if configured (enable, reset, load). RT-safe
    /// methods only on the tick.
    pub fn calibration_mut(&mut self) -> Option<&mut SelfCalibration> {
        self.statics.calibration_mut()
    }

    /// The dynamics observer (for its discrete Delta).
    pub fn dynamics_observer(&self) -> &DynamicsObserver {
        &self.dynamics
    }
}
