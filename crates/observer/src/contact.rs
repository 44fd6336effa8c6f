//! Free motion or contact: detection, declared modes, and the blend weight
//! (MODEL.md section 3, observer-spec.md step 8).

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
