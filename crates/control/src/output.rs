//! The output stage: the one place every voltage passes before the DAC.

use crate::error::{positive, sample_period, ControlError};
use crate::VoltageLimits;

/// The limits of the output stage, from the config's `[limits]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputLimits {
    /// Hard limit of |U| at the piezo, V.
    pub u_max_v: f64,
    /// Slew limit of U, V/s.
    pub slew_v_per_s: f64,
    /// Rate of the ramp to 0 on stop or fault, V/s.
    pub ramp_down_v_per_s: f64,
}

impl OutputLimits {
    /// The values of `config/paper-actuator.toml`: 150 V, 2e5 V/s, 2000 V/s.
    pub const fn paper_defaults() -> Self {
        Self {
            u_max_v: 150.0,
            slew_v_per_s: 2.0e5,
            ramp_down_v_per_s: 2000.0,
        }
    }
}

/// What the output stage had to do, sticky until [`OutputStage::clear_events`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OutputEvents {
    /// A wanted voltage was beyond +/-u_max.
    pub clamped: bool,
    /// A wanted voltage was further than one slew step from the last output.
    pub slew_limited: bool,
    /// A wanted voltage was NaN or infinite: the stage latched into its ramp to 0.
    pub non_finite_input: bool,
}

impl OutputEvents {
    /// True when any flag is set.
    pub fn any(&self) -> bool {
        self.clamped || self.slew_limited || self.non_finite_input
    }
}

/// THE one place every output voltage goes through before the DAC.
///
/// Each [`apply`](OutputStage::apply), in this order:
/// 1. a NaN or infinite wanted voltage sets `non_finite_input` and latches the stage into
///    its ramp to 0 (a non-finite value is never passed on);
/// 2. in ramp mode ([`ramp_to_zero`](OutputStage::ramp_to_zero), or latched by step 1) the
///    wanted voltage is ignored and the output moves toward 0 by at most
///    `min(ramp_down, slew) * Ts` per tick;
/// 3. otherwise the wanted voltage is clamped to +/-u_max, then the output moves toward it
///    by at most `slew * Ts` per tick (reaching it exactly when it is within one step).
///
/// So whatever the inputs: the output is finite, |output| <= u_max, and it changes by at
/// most one slew step per tick. It starts at 0 V. [`resume`](OutputStage::resume) leaves
/// ramp mode (the engine decides when a fault is handled).
#[derive(Debug, Clone)]
pub struct OutputStage {
    u_max_v: f64,
    slew_step_v: f64,
    ramp_step_v: f64,
    last_v: f64,
    ramping: bool,
    events: OutputEvents,
}

impl OutputStage {
    /// A stage at 0 V for sample period `ts_s`. Fails when a limit or the period is not
    /// positive and finite. RT-safe: yes (no allocation), but call it before the loop.
    pub fn new(l: &OutputLimits, ts_s: f64) -> Result<Self, ControlError> {
        let ts_s = sample_period(ts_s)?;
        let u_max_v = positive("u_max_v", l.u_max_v)?;
        let slew = positive("slew_v_per_s", l.slew_v_per_s)?;
        let ramp = positive("ramp_down_v_per_s", l.ramp_down_v_per_s)?;
        let slew_step_v = positive("slew_v_per_s * ts", slew * ts_s)?;
        let ramp_step_v = positive("ramp_down_v_per_s * ts", ramp * ts_s)?.min(slew_step_v);
        Ok(Self {
            u_max_v,
            slew_step_v,
            ramp_step_v,
            last_v: 0.0,
            ramping: false,
            events: OutputEvents::default(),
        })
    }

    /// One tick (RT-safe: yes): returns the voltage to write.
    #[inline]
    pub fn apply(&mut self, wanted_v: f64) -> f64 {
        if !wanted_v.is_finite() {
            self.events.non_finite_input = true;
            self.ramping = true;
        }
        let (target, step) = if self.ramping {
            (0.0, self.ramp_step_v)
        } else {
            let t = wanted_v.clamp(-self.u_max_v, self.u_max_v);
            if t != wanted_v {
                self.events.clamped = true;
            }
            (t, self.slew_step_v)
        };
        let delta = target - self.last_v;
        let out = if delta.abs() <= step {
            target
        } else {
            if !self.ramping {
                self.events.slew_limited = true;
            }
            self.last_v + step.copysign(delta)
        };
        // The last output is within the clamp, so this only guards against rounding.
        self.last_v = out.clamp(-self.u_max_v, self.u_max_v);
        self.last_v
    }

    /// From now on [`apply`](OutputStage::apply) ignores its input and ramps to 0 at the
    /// ramp-down rate (RT-safe: yes).
    pub fn ramp_to_zero(&mut self) {
        self.ramping = true;
    }

    /// Leaves ramp mode (after [`ramp_to_zero`](OutputStage::ramp_to_zero) or a non-finite
    /// input): `apply` follows its input again, slew limited from the current output. The
    /// event flags stay until [`clear_events`](OutputStage::clear_events). RT-safe: yes.
    pub fn resume(&mut self) {
        self.ramping = false;
    }

    /// True while ramping to 0 (requested or latched by a non-finite input).
    pub fn is_ramping(&self) -> bool {
        self.ramping
    }

    /// True when the last output is exactly 0 V.
    pub fn is_at_zero(&self) -> bool {
        self.last_v == 0.0
    }

    /// The last voltage returned (0 before the first tick).
    pub fn last_v(&self) -> f64 {
        self.last_v
    }

    /// The sticky event flags.
    pub fn events(&self) -> OutputEvents {
        self.events
    }

    /// Clears the event flags (RT-safe: yes).
    pub fn clear_events(&mut self) {
        self.events = OutputEvents::default();
    }

    /// The clamp, `[-u_max, u_max]`, for the controllers.
    pub fn limits(&self) -> VoltageLimits {
        VoltageLimits::symmetric(self.u_max_v)
    }

    /// The largest change per tick, V.
    pub fn slew_step_v(&self) -> f64 {
        self.slew_step_v
    }

    /// The change per tick while ramping to 0, V.
    pub fn ramp_step_v(&self) -> f64 {
        self.ramp_step_v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stage() -> OutputStage {
        OutputStage::new(&OutputLimits::paper_defaults(), 50e-6).unwrap()
    }

    #[test]
    fn slew_then_clamp() {
        let mut s = stage();
        // 2e5 V/s * 50 us = 10 V per tick.
        assert_eq!(s.slew_step_v(), 10.0);
        assert_eq!(s.apply(25.0), 10.0);
        assert_eq!(s.apply(25.0), 20.0);
        assert_eq!(s.apply(25.0), 25.0);
        assert!(s.events().slew_limited && !s.events().clamped);
        for _ in 0..20 {
            s.apply(1e9);
        }
        assert_eq!(s.last_v(), 150.0);
        assert!(s.events().clamped);
        s.clear_events();
        assert!(!s.events().any());
        assert_eq!(s.apply(149.0), 149.0);
        assert!(!s.events().any());
    }

    #[test]
    fn ramp_down_and_resume() {
        let mut s = stage();
        for _ in 0..4 {
            s.apply(40.0);
        }
        s.ramp_to_zero();
        // 2000 V/s * 50 us = 0.1 V per tick: 40 V take 400 ticks.
        let mut n = 0;
        while !s.is_at_zero() {
            let v = s.apply(150.0);
            assert!((0.0..40.0).contains(&v));
            n += 1;
            assert!(n <= 400);
        }
        assert_eq!(n, 400);
        s.resume();
        assert_eq!(s.apply(5.0), 5.0);
    }

    #[test]
    fn non_finite_latches_a_ramp() {
        let mut s = stage();
        for _ in 0..3 {
            s.apply(30.0);
        }
        assert_eq!(s.apply(f64::NAN), 29.9);
        assert!(s.events().non_finite_input && s.is_ramping());
        // Finite inputs afterwards are ignored until resume().
        assert!((s.apply(100.0) - 29.8).abs() < 1e-12);
        assert!((s.apply(f64::NEG_INFINITY) - 29.7).abs() < 1e-12);
    }

    #[test]
    fn bad_limits_are_refused() {
        let l = OutputLimits::paper_defaults();
        for bad in [
            OutputLimits { u_max_v: 0.0, ..l },
            OutputLimits {
                slew_v_per_s: f64::NAN,
                ..l
            },
            OutputLimits {
                ramp_down_v_per_s: -1.0,
                ..l
            },
        ] {
            assert!(matches!(
                OutputStage::new(&bad, 50e-6),
                Err(ControlError::BadParameter { .. })
            ));
        }
        assert!(OutputStage::new(&l, f64::INFINITY).is_err());
    }
}
