//! A first-order section with anti-windup against the clamp and against what the output
//! stage really applied.

use selfsense_dsp::FirstOrderSection;

/// A (near-)integrator `b0 + b1 z^-1 / (1 - (1 - leak) z^-1)` whose output is the voltage:
///
/// - its state follows its output clamped to the voltage range
///   ([`FirstOrderSection::step_clamped`]), so it never winds up beyond the clamp; what it
///   returns is the unclamped wish (the output stage is the one place that clamps, and
///   flags it);
/// - when the output stage let through something else than the last output (slew limit,
///   ramp-down, non-finite latch), the state is re-based as if the output had been the
///   applied voltage: the section does not integrate beyond what really reached the piezo
///   in the direction of the saturation (back-calculation with infinite tracking gain).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TrackingIntegrator {
    sec: FirstOrderSection,
    /// This section's input at the last tick.
    x_prev: f64,
    /// This section's output at the last tick.
    y_prev: f64,
}

impl TrackingIntegrator {
    pub(crate) fn new(sec: FirstOrderSection) -> Self {
        Self {
            sec,
            x_prev: 0.0,
            y_prev: 0.0,
        }
    }

    pub(crate) fn section(&self) -> &FirstOrderSection {
        &self.sec
    }

    /// Re-bases the state as if the last output had been `y` (the last input is kept).
    #[inline]
    fn rebase(&mut self, y: f64) {
        let s = self.sec.b[1] * self.x_prev + (y - self.sec.leak * y);
        self.sec.preset_output(s);
        self.y_prev = y;
    }

    /// One tick: `applied_v` is what the output stage applied for the last output (NaN:
    /// no information, no re-base). Returns the unclamped output; the state follows the
    /// output clamped to `[lo, hi]`. `lo <= hi` must hold (see
    /// [`VoltageLimits::ordered`](crate::VoltageLimits::ordered)).
    #[inline]
    pub(crate) fn step(&mut self, x: f64, applied_v: f64, lo: f64, hi: f64) -> f64 {
        if applied_v.is_finite() && applied_v != self.y_prev {
            self.rebase(applied_v.clamp(lo, hi));
        }
        let wish = self.sec.b[0] * x + self.sec.peek();
        let y = self.sec.step_clamped(x, lo, hi);
        self.x_prev = x;
        self.y_prev = y;
        wish
    }

    /// The next output, with a zero input from now on, is `y`; the last input counts as 0.
    pub(crate) fn preset(&mut self, y: f64) {
        self.sec.preset_output(y);
        self.x_prev = 0.0;
        self.y_prev = y;
    }

    pub(crate) fn reset(&mut self) {
        self.preset(0.0);
    }

    pub(crate) fn is_finite(&self) -> bool {
        self.sec.peek().is_finite() && self.y_prev.is_finite() && self.x_prev.is_finite()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_the_applied_voltage_when_the_stage_limits() {
        // A Tustin integrator at 1 kHz, fed 100/s: +0.1 per tick unclamped.
        let mut i = TrackingIntegrator::new(FirstOrderSection::tustin_lag(1.0, 0.0, 2000.0));
        let mut applied = 0.0;
        for _ in 0..50 {
            let y = i.step(100.0, applied, -10.0, 10.0);
            // The stage lets through at most 0.01 per tick.
            applied = y.min(applied + 0.01);
        }
        // The state never got more than one tick's increment (0.1) above what was applied.
        let y = i.step(100.0, applied, -10.0, 10.0);
        assert!((y - (applied + 0.1)).abs() < 1e-12, "{y} vs {applied}");
        // Reversing the input reverses the output at once (Tustin: the average of the last
        // two inputs, 100 and -100, is 0; then -0.1 per tick).
        let applied = y.min(applied + 0.01);
        let y1 = i.step(-100.0, applied, -10.0, 10.0);
        assert!((y1 - applied).abs() < 1e-12);
        let y2 = i.step(-100.0, y1, -10.0, 10.0);
        assert!((y2 - (y1 - 0.1)).abs() < 1e-12);
    }

    #[test]
    fn preset_holds_with_zero_input() {
        let mut i = TrackingIntegrator::new(FirstOrderSection::tustin_lag(1.0, 0.0, 2000.0));
        i.preset(40.0);
        for _ in 0..10 {
            assert_eq!(i.step(0.0, 40.0, -150.0, 150.0), 40.0);
        }
    }
}
