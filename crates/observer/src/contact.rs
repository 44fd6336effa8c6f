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
/// off_threshold_n` held as long. [`ContactMode::Free`] and [`ContactMode::Contact`] declare
/// the state. The estimator starts in the initial mode's state with `c` already there
/// (0 for auto and free, 1 for contact). The weight moves by `1 / round(blend_s / Ts)`
/// per tick, so it is exactly 0 or 1 at the ends. Construction allocates nothing;
/// every method is RT-safe.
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
        let debounce = non_negative("contact.debounce_s", p.debounce_s)?;
        let hz = positive("contact.detect_lowpass_hz", p.detect_lowpass_hz)?;
        if hz >= 0.5 / ts {
            return Err(ObserverError::InvalidParameter {
                name: "contact.detect_lowpass_hz",
                value: hz,
                reason: "must be below the Nyquist frequency",
            });
        }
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
        let mut me = Self {
            params: *p,
            mode: p.mode,
            lowpass: FirstOrderLowpass::new(hz, ts),
            debounce_ticks: ticks("contact.debounce_s", debounce)?.max(1),
            count: 0,
            detected: false,
            blend_ticks: ticks("contact.blend_s", blend)?,
            blend_pos: 0,
        };
        me.reset();
        Ok(me)
    }

    /// One tick with the static force `F_s`, N: returns `(c, in_contact)`. RT-safe: yes.
    #[inline]
    pub fn step(&mut self, f_s_n: f64) -> (f64, bool) {
        let lp = self.lowpass.step(f_s_n).abs();
        if self.detected {
            if lp < self.params.off_threshold_n {
                self.count += 1;
            } else {
                self.count = 0;
            }
        } else if lp > self.params.on_threshold_n {
            self.count += 1;
        } else {
            self.count = 0;
        }
        if self.count >= self.debounce_ticks {
            self.detected = !self.detected;
            self.count = 0;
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
        self.count = 0;
    }

    /// Back to the initial mode and its state, low-pass at rest.
    pub fn reset(&mut self) {
        self.mode = self.params.mode;
        self.lowpass.set(0.0);
        self.count = 0;
        self.detected = false;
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
        let on: Vec<bool> = (0..400).map(|_| c.step(1e-3).1).collect();
        let first = on.iter().position(|b| *b).unwrap();
        assert_eq!(first, cross + 99);
        // The weight starts ramping on that tick.
        assert!((c.weight() - (400 - first) as f64 / 400.0).abs() < 1e-12);
        // A dip shorter than the debounce does not switch off.
        for _ in 0..50 {
            c.step(0.0);
        }
        let back = (0..50_000).map(|_| c.step(0.0).1).position(|b| !b).unwrap();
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
                assert!(!c.step(1e-3).1);
            }
            for _ in 0..10 {
                assert!(!c.step(0.0).1);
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
        assert_eq!(c.step(1.0), (0.0, false));
        c.set_mode(ContactMode::Contact);
        assert_eq!(c.step(0.0), (1.0, true));
    }

    #[test]
    fn rejects_inverted_thresholds() {
        let mut q = params(ContactMode::Auto);
        q.off_threshold_n = 1e-3;
        let e = ContactEstimator::new(&q, TS).unwrap_err();
        assert!(e.to_string().contains("contact.off_threshold_n"), "{e}");
    }
}
