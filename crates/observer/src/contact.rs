//! Free motion or contact: detection, declared modes, and the blend weight
//! (docs/model.md section 3, docs/observer-spec.md step 8).

use selfsense_dsp::FirstOrderLowpass;

use crate::filters::{non_negative, positive};
use crate::{ContactMode, ContactParams, ObserverError};

/// Decides whether the tip is in contact and ramps the contact weight `c` in [0, 1]
/// linearly over `blend_s` whenever that state changes, so that `y_hat` never jumps.
///
/// In [`ContactMode::Auto`] the state follows `|F_s|` low-passed at `detect_lowpass_hz`
/// (first-order, zero-order hold, for detection only): it turns on after `|F_s_lp| >
/// on_threshold_n` held for `debounce_s` (consecutive ticks), off after `|F_s_lp| <
/// off_threshold_n` held as long. With a fast detector
/// ([`FastContactParams`](crate::FastContactParams)) contact also turns on after `|F_fast -
/// baseline| > fast.on_threshold_n` held for `fast.debounce_s` while the voltage's slew has
/// stayed under the gate for the hold-off; such a contact turns off after `|F_s_lp -
/// baseline| < off_threshold_n` held for `debounce_s`, the baseline frozen since the
/// detector armed, or after `|F_s_lp| < off_threshold_n / 2` held as long (whichever comes
/// first: the baseline froze the free-motion error of the touch's moment, which a long
/// contact outlasts). [`ContactMode::Free`] and [`ContactMode::Contact`] declare the state. The
/// estimator starts in the initial mode's state with `c` already there (0 for auto and
/// free, 1 for contact). The weight moves by `1 / round(blend_s / Ts)` per tick, so it is
/// exactly 0 or 1 at the ends. Construction allocates nothing; every method is RT-safe.
#[derive(Debug, Clone)]
pub struct ContactEstimator {
    params: ContactParams,
    mode: ContactMode,
    lowpass: FirstOrderLowpass,
    debounce_ticks: u32,
    count: u32,
    detected: bool,
    blend_ticks: u32,
    /// Position of the ramp, 0..=blend_ticks.
    blend_pos: u32,
    /// The fast detector, if configured.
    fast: Option<FastDetector>,
    /// The contact now detected was turned on by the fast detector.
    by_fast: bool,
}

/// The fast detector's state.
#[derive(Debug, Clone)]
struct FastDetector {
    lowpass: FirstOrderLowpass,
    baseline: f64,
    /// Baseline coefficient per tick, 1 - exp(-Ts / tau).
    baseline_a: f64,
    on_threshold_n: f64,
    debounce_ticks: u32,
    count: u32,
    /// |dU/dt| low-passed at the detector's corner, V/s, and the voltage of the last tick.
    slew: FirstOrderLowpass,
    last_u: f64,
    ts: f64,
    slew_gate: f64,
    /// Ticks the slew must stay under the gate before the detector may arm, and the ticks
    /// it has.
    holdoff_ticks: u32,
    quiet: u32,
}

impl ContactEstimator {
    /// From the contact parameters at tick period `ts_s`.
    pub fn new(p: &ContactParams, ts_s: f64) -> Result<Self, ObserverError> {
        let ts = positive("ts_s", ts_s)?;
        let on = non_negative("contact.on_threshold_n", p.on_threshold_n)?;
        let off = non_negative("contact.off_threshold_n", p.off_threshold_n)?;
        if off > on {
            return Err(ObserverError::InvalidParameter {
                name: "contact.off_threshold_n",
                value: off,
                reason: "must not exceed contact.on_threshold_n",
            });
        }
        let below_nyquist = |name, hz: f64| -> Result<f64, ObserverError> {
            let hz = positive(name, hz)?;
            if hz >= 0.5 / ts {
                return Err(ObserverError::InvalidParameter {
                    name,
                    value: hz,
                    reason: "must be below the Nyquist frequency",
                });
            }
            Ok(hz)
        };
        let debounce = non_negative("contact.debounce_s", p.debounce_s)?;
        let hz = below_nyquist("contact.detect_lowpass_hz", p.detect_lowpass_hz)?;
        let blend = non_negative("contact.blend_s", p.blend_s)?;
        let ticks = |name, t: f64| -> Result<u32, ObserverError> {
            let n = (t / ts).round();
            if n > f64::from(u32::MAX / 2) {
                return Err(ObserverError::InvalidParameter {
                    name,
                    value: t,
                    reason: "is too many ticks",
                });
            }
            Ok(n as u32)
        };
        let fast = match &p.fast {
            None => None,
            Some(f) => {
                let fhz = below_nyquist("contact.fast.lowpass_hz", f.lowpass_hz)?;
                let tau = positive("contact.fast.baseline_tau_s", f.baseline_tau_s)?;
                let fon = positive("contact.fast.on_threshold_n", f.on_threshold_n)?;
                let fdeb = non_negative("contact.fast.debounce_s", f.debounce_s)?;
                let gate = positive("contact.fast.slew_gate_v_per_s", f.slew_gate_v_per_s)?;
                let hold = non_negative("contact.fast.holdoff_s", f.holdoff_s)?;
                Some(FastDetector {
                    lowpass: FirstOrderLowpass::new(fhz, ts),
                    baseline: 0.0,
                    baseline_a: 1.0 - (-ts / tau).exp(),
                    on_threshold_n: fon,
                    debounce_ticks: ticks("contact.fast.debounce_s", fdeb)?.max(1),
                    count: 0,
                    slew: FirstOrderLowpass::new(fhz, ts),
                    last_u: 0.0,
                    ts,
                    slew_gate: gate,
                    holdoff_ticks: ticks("contact.fast.holdoff_s", hold)?,
                    quiet: 0,
                })
            }
        };
        let mut me = Self {
            params: *p,
            mode: p.mode,
            lowpass: FirstOrderLowpass::new(hz, ts),
            debounce_ticks: ticks("contact.debounce_s", debounce)?.max(1),
            count: 0,
            detected: false,
            blend_ticks: ticks("contact.blend_s", blend)?,
            blend_pos: 0,
            fast,
            by_fast: false,
        };
        me.reset();
        Ok(me)
    }

    /// One tick with the static force `F_s`, N, and the voltage on the piezo `u_v`, V (the
    /// fast detector's slew gate): returns `(c, in_contact)`. RT-safe: yes.
    #[inline]
    pub fn step(&mut self, f_s_n: f64, u_v: f64) -> (f64, bool) {
        let lp_signed = self.lowpass.step(f_s_n);
        let lp = lp_signed.abs();
        if let Some(fd) = &mut self.fast {
            let x = fd.lowpass.step(f_s_n);
            let du = if u_v.is_finite() {
                u_v - fd.last_u
            } else {
                0.0
            };
            if u_v.is_finite() {
                fd.last_u = u_v;
            }
            let slew = fd.slew.step(du.abs() / fd.ts);
            if slew > fd.slew_gate {
                fd.quiet = 0;
            } else if fd.quiet < fd.holdoff_ticks {
                fd.quiet += 1;
            }
            if self.detected {
                // Frozen in contact.
            } else if fd.quiet < fd.holdoff_ticks {
                // The voltage moves fast, or did moments ago: the model's error changes as
                // fast as a touch would, the baseline follows it and the detector waits.
                fd.count = 0;
                fd.baseline = x;
            } else if (x - fd.baseline).abs() > fd.on_threshold_n {
                // Armed: the baseline stays where the touch found it.
                fd.count += 1;
            } else {
                fd.count = 0;
                fd.baseline += fd.baseline_a * (x - fd.baseline);
            }
        }
        if self.detected {
            // A contact the fast detector turned on ends on its frozen baseline, or on half
            // the absolute threshold: over a long contact the free-motion error the baseline
            // froze can move by more than the off threshold (creep, hysteresis, a
            // calibration fading in), and a force that is gone by either measure is gone.
            // Half: a grasp's touch holds F_hat at about the off threshold (0.1 mN), which
            // must not flicker the state.
            let gone = match &self.fast {
                Some(fd) if self.by_fast => {
                    (lp_signed - fd.baseline).abs() < self.params.off_threshold_n
                        || lp < 0.5 * self.params.off_threshold_n
                }
                _ => lp < self.params.off_threshold_n,
            };
            if gone {
                self.count += 1;
            } else {
                self.count = 0;
            }
            if self.count >= self.debounce_ticks {
                self.detected = false;
                self.by_fast = false;
                self.count = 0;
                if let Some(fd) = &mut self.fast {
                    // The baseline restarts from what the force channel shows now.
                    fd.baseline = fd.lowpass.value();
                    fd.count = 0;
                }
            }
        } else {
            if lp > self.params.on_threshold_n {
                self.count += 1;
            } else {
                self.count = 0;
            }
            if self.count >= self.debounce_ticks {
                self.detected = true;
                self.count = 0;
            } else if let Some(fd) = &mut self.fast {
                if fd.count >= fd.debounce_ticks {
                    self.detected = true;
                    self.by_fast = true;
                    self.count = 0;
                    fd.count = 0;
                }
            }
        }
        let target = self.target();
        if self.blend_ticks == 0 {
            self.blend_pos = u32::from(target);
            return (f64::from(self.blend_pos), target);
        }
        if target {
            self.blend_pos = (self.blend_pos + 1).min(self.blend_ticks);
        } else {
            self.blend_pos = self.blend_pos.saturating_sub(1);
        }
        (self.weight(), target)
    }

    /// The state the estimator is heading to: detected (auto) or declared.
    #[inline]
    pub fn target(&self) -> bool {
        match self.mode {
            ContactMode::Auto => self.detected,
            ContactMode::Free => false,
            ContactMode::Contact => true,
        }
    }

    /// The contact weight `c` now.
    #[inline]
    pub fn weight(&self) -> f64 {
        if self.blend_ticks == 0 {
            f64::from(self.blend_pos)
        } else {
            f64::from(self.blend_pos) / f64::from(self.blend_ticks)
        }
    }

    /// `|F_s|` low-passed for detection, N (as of the last step).
    #[inline]
    pub fn lowpassed_abs_n(&self) -> f64 {
        self.lowpass.value().abs()
    }

    /// The on threshold, N.
    pub fn on_threshold_n(&self) -> f64 {
        self.params.on_threshold_n
    }

    /// The mode.
    pub fn mode(&self) -> ContactMode {
        self.mode
    }

    /// Changes the mode; `c` ramps from where it is (no jump). Switching to auto starts
    /// detection from the current state. RT-safe: yes.
    pub fn set_mode(&mut self, m: ContactMode) {
        let state = self.target();
        self.mode = m;
        self.detected = state;
        self.by_fast = false;
        self.count = 0;
        if let Some(fd) = &mut self.fast {
            fd.count = 0;
            if !state {
                fd.baseline = fd.lowpass.value();
            }
        }
    }

    /// Back to the initial mode and its state, low-passes and baseline at rest.
    pub fn reset(&mut self) {
        self.mode = self.params.mode;
        self.lowpass.set(0.0);
        self.count = 0;
        self.detected = false;
        self.by_fast = false;
        if let Some(fd) = &mut self.fast {
            fd.lowpass.set(0.0);
            fd.baseline = 0.0;
            fd.count = 0;
            fd.slew.set(0.0);
            fd.last_u = 0.0;
            fd.quiet = fd.holdoff_ticks;
        }
        self.blend_pos = if self.mode == ContactMode::Contact {
            self.blend_ticks.max(1)
        } else {
            0
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 50e-6;

    /// The paper model's contact parameters, in `mode`.
    fn params(mode: ContactMode) -> ContactParams {
        ContactParams {
            mode,
            ..crate::ObserverParams::paper_defaults(TS).contact
        }
    }

    #[test]
    fn switches_after_the_low_pass_crossing_plus_the_debounce() {
        let mut c = ContactEstimator::new(&params(ContactMode::Auto), TS).unwrap();
        // A 1 mN step: the ZOH low-pass 1 - p^(k+1) crosses 0.2 mN at tick
        // ceil(ln 0.8 / ln p) - 1, p = exp(-2 pi 50 Ts); then 100 ticks of debounce.
        let p = (-2.0 * std::f64::consts::PI * 50.0 * TS).exp();
        let cross = (0.8_f64.ln() / p.ln()).ceil() as usize - 1;
        let on: Vec<bool> = (0..400).map(|_| c.step(1e-3, 0.0).1).collect();
        let first = on.iter().position(|b| *b).unwrap();
        assert_eq!(first, cross + 99);
        // The weight starts ramping on that tick.
        assert!((c.weight() - (400 - first) as f64 / 400.0).abs() < 1e-12);
        // A dip shorter than the debounce does not switch off.
        for _ in 0..50 {
            c.step(0.0, 0.0);
        }
        let back = (0..50_000)
            .map(|_| c.step(0.0, 0.0).1)
            .position(|b| !b)
            .unwrap();
        // Off: the low-pass, at about 1 mN, falls below 0.1 mN (ln 10 / (2 pi 50) = 7.3 ms)
        // then 100 ticks more. It had already spent 50 ticks falling.
        let fall = (0.1_f64.ln() / p.ln()).ceil() as usize;
        assert!(
            (fall + 99 - 50 - 2..=fall + 99 - 50 + 2).contains(&back),
            "{back} vs {fall}"
        );
    }

    #[test]
    fn noise_bursts_shorter_than_the_debounce_are_ignored() {
        let mut q = params(ContactMode::Auto);
        q.detect_lowpass_hz = 9000.0; // nearly no filtering: the debounce alone decides
        let mut c = ContactEstimator::new(&q, TS).unwrap();
        for _ in 0..20 {
            for _ in 0..90 {
                assert!(!c.step(1e-3, 0.0).1);
            }
            for _ in 0..10 {
                assert!(!c.step(0.0, 0.0).1);
            }
        }
        assert_eq!(c.weight(), 0.0);
    }

    #[test]
    fn declared_contact_starts_at_full_weight_and_blend_zero_steps() {
        let c = ContactEstimator::new(&params(ContactMode::Contact), TS).unwrap();
        assert_eq!(c.weight(), 1.0);
        let mut q = params(ContactMode::Free);
        q.blend_s = 0.0;
        let mut c = ContactEstimator::new(&q, TS).unwrap();
        assert_eq!(c.step(1.0, 0.0), (0.0, false));
        c.set_mode(ContactMode::Contact);
        assert_eq!(c.step(0.0, 0.0), (1.0, true));
    }

    /// The shipped fast detector (config/paper-actuator.toml) on the paper's contact.
    fn with_fast() -> ContactParams {
        ContactParams {
            fast: Some(crate::FastContactParams::shipped()),
            ..params(ContactMode::Auto)
        }
    }

    /// Ticks until the state turns on, if it does within `n`.
    fn first_on(
        c: &mut ContactEstimator,
        n: usize,
        f: impl Fn(usize) -> (f64, f64),
    ) -> Option<usize> {
        (0..n).position(|k| {
            let (f_s, u) = f(k);
            c.step(f_s, u).1
        })
    }

    #[test]
    fn the_fast_detector_flags_a_touch_on_a_biased_channel_within_a_few_ms() {
        // 0.15 mN of model error (under the absolute threshold) that came slowly, then a
        // touch: the force rising at 20 mN/s. The fast detector sees 0.08 mN above its baseline after
        // about 4 ms plus its low-pass lag and debounce; the absolute one needs the 0.2 mN
        // (2.5 ms) through its 50 Hz low-pass plus 5 ms of debounce.
        let touch = |k: usize| {
            let bias = 0.15e-3 * (k as f64 * TS / 0.5).min(1.0);
            let t = (k as f64 - 20_000.0).max(0.0) * TS;
            (bias + 20e-3 * t, 3.0)
        };
        let mut fast = ContactEstimator::new(&with_fast(), TS).unwrap();
        let k = first_on(&mut fast, 40_000, touch).unwrap() - 20_000;
        let ms = k as f64 * TS * 1e3;
        assert!((4.0..5.5).contains(&ms), "{ms} ms");
        let mut abs = ContactEstimator::new(&params(ContactMode::Auto), TS).unwrap();
        let k = first_on(&mut abs, 40_000, touch).unwrap() - 20_000;
        assert!(k as f64 * TS * 1e3 > 8.0);
        // The weight ramps over blend_s from the flag, no step.
        let mut last = fast.weight();
        for k in 0..400 {
            let c = fast.step(touch(20_200 + k).0, 3.0).0;
            assert!(c - last <= 1.0 / 400.0 + 1e-12 && c >= last);
            last = c;
        }
    }

    #[test]
    fn slow_model_error_does_not_trigger_the_fast_detector_and_a_contact_ends_on_its_baseline() {
        // F_s drifting at 0.1 mN/s (creep-like) from 0 to 0.15 mN: its baseline follows (10 ms
        // of lag at 100 ms), the absolute threshold is not reached either.
        let mut c = ContactEstimator::new(&with_fast(), TS).unwrap();
        let drift = |k: usize| ((k as f64 * TS * 0.1e-3).min(0.15e-3), 10.0);
        assert_eq!(first_on(&mut c, 40_000, drift), None);
        // A touch of 0.5 mN on top, then the object leaves: F_s back to the 0.15 mN of model
        // error, which the absolute detector would call contact for ever (off at 0.1 mN);
        // the contact turned on by the fast detector ends on the frozen baseline.
        assert!(first_on(&mut c, 400, |_| (0.65e-3, 10.0)).is_some());
        let off = (0..4000).position(|_| !c.step(0.15e-3, 10.0).1);
        assert!(off.is_some());
        assert!((0..4000).all(|_| !c.step(0.15e-3, 10.0).1));
    }

    #[test]
    fn a_fast_contact_ends_on_the_absolute_threshold_when_its_baseline_went_stale() {
        // The touch finds -0.08 mN of free-motion error (the baseline freezes there); over
        // the contact that error drifts to +0.03 mN, so once the object is gone F_s sits
        // 0.11 mN from the baseline, above the off threshold for ever. Below half the
        // absolute off threshold (0.05 mN), the contact ends after the low-pass and the
        // debounce.
        let mut c = ContactEstimator::new(&with_fast(), TS).unwrap();
        assert_eq!(first_on(&mut c, 20_000, |_| (-0.08e-3, 10.0)), None);
        assert!(first_on(&mut c, 400, |_| (4e-3, 10.0)).is_some());
        assert!((0..20_000).all(|_| c.step(4e-3, 10.0).1));
        // A grasp's touch holds F_hat at the off threshold: still contact.
        assert!((0..20_000).all(|_| c.step(0.1e-3, 10.0).1));
        let off = (0..4000).position(|_| !c.step(0.03e-3, 10.0).1);
        // From 0.1 mN towards 0.03 mN through the 50 Hz low-pass, under 0.05 mN after
        // ln(0.07 / 0.02) / (2 pi 50 Hz) = 4.0 ms, then 5 ms of debounce.
        let ms = off.expect("the contact ended") as f64 * TS * 1e3;
        assert!((8.5..9.5).contains(&ms), "{ms} ms");
        // And it stays ended: the baseline restarts from the force channel.
        assert!((0..4000).all(|_| !c.step(0.03e-3, 10.0).1));
    }

    #[test]
    fn the_fast_detector_waits_while_the_voltage_moves_fast() {
        // A 0.15 mN bump of model error that follows a 30 V step of U in 5 ms (6000 V/s):
        // what Fig. 14's steps show at high voltage. Gated: no contact; the same bump with
        // U at rest is a touch.
        let bump = |k: usize, moving: bool| {
            let t = k as f64 * TS;
            let u = if moving {
                30.0 * ((t - 0.5) / 5e-3).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let f = if (0.5..0.52).contains(&t) {
                0.15e-3
            } else {
                0.0
            };
            (f, u)
        };
        let mut c = ContactEstimator::new(&with_fast(), TS).unwrap();
        assert_eq!(first_on(&mut c, 20_000, |k| bump(k, true)), None);
        let mut c = ContactEstimator::new(&with_fast(), TS).unwrap();
        assert!(first_on(&mut c, 20_000, |k| bump(k, false)).is_some());
    }

    #[test]
    fn rejects_inverted_thresholds() {
        let mut q = params(ContactMode::Auto);
        q.off_threshold_n = 1e-3;
        let e = ContactEstimator::new(&q, TS).unwrap_err();
        assert!(e.to_string().contains("contact.off_threshold_n"), "{e}");
    }
}
