//! Small blocks: first-order sections with anti-windup, compensated sums, low-pass.

/// A first-order section `(b0 + b1 z^-1) / (1 + a1 z^-1)` whose output can be clamped so
/// that its state never winds up beyond the clamp (the state is computed from the clamped
/// output). The pole is stored as its distance from z = 1, `leak = 1 + a1`, so that a
/// near-integrator (the controller's pole at -0.001 rad/s is `leak` = 5e-8 at 20 kHz) keeps
/// its full relative precision: `s = b1 x + y - leak y`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstOrderSection {
    /// Numerator coefficients b0, b1.
    pub b: [f64; 2],
    /// `1 + a1`: 0 for an integrator, 1 for a pure FIR section.
    pub leak: f64,
    s: f64,
}

impl FirstOrderSection {
    /// A section from its coefficients, at rest.
    pub fn new(b: [f64; 2], a1: f64) -> Self {
        Self::with_leak(b, 1.0 + a1)
    }

    /// A section from its numerator and `leak = 1 + a1`, at rest.
    pub const fn with_leak(b: [f64; 2], leak: f64) -> Self {
        Self { b, leak, s: 0.0 }
    }

    /// The Tustin discretisation (prewarp constant `c`, 2/Ts for plain Tustin) of
    /// `k / (s + p)`.
    pub fn tustin_lag(k: f64, p: f64, c: f64) -> Self {
        // k/(s+p), s = c (1 - z^-1)/(1 + z^-1): k (1 + z^-1) / ((c + p) - (c - p) z^-1),
        // so a1 = -(c - p)/(c + p) and leak = 1 + a1 = 2p / (c + p), computed directly.
        let d = c + p;
        Self::with_leak([k / d, k / d], 2.0 * p / d)
    }

    /// One sample, unclamped. RT-safe: yes.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.s;
        self.s = self.b[1] * x + (y - self.leak * y);
        y
    }

    /// One sample with the output clamped to `[lo, hi]`; the state follows the clamped
    /// output, so the section does not wind up. Returns the clamped output. RT-safe: yes.
    #[inline]
    pub fn step_clamped(&mut self, x: f64, lo: f64, hi: f64) -> f64 {
        let y = (self.b[0] * x + self.s).clamp(lo, hi);
        self.s = self.b[1] * x + (y - self.leak * y);
        y
    }

    /// The output for a zero input this tick.
    pub fn peek(&self) -> f64 {
        self.s
    }

    /// Sets the state so that, with a zero input from now on, the next output is `y`
    /// (bumpless start).
    pub fn preset_output(&mut self, y: f64) {
        self.s = y;
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.s = 0.0;
    }

    /// The gain at z = 1.
    pub fn dc_gain(&self) -> f64 {
        (self.b[0] + self.b[1]) / self.leak
    }

    /// True when the pole `1 - leak` is strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        self.leak > 0.0 && self.leak < 2.0
    }
}

/// Neumaier's compensated summation: a long-run sum (the leakage integral over hours at
/// 20 kHz) without the drift of naive f64 accumulation. RT-safe: yes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CompensatedSum {
    sum: f64,
    comp: f64,
}

impl CompensatedSum {
    /// Zero.
    pub const fn new() -> Self {
        Self {
            sum: 0.0,
            comp: 0.0,
        }
    }

    /// Adds `x`.
    #[inline]
    pub fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.comp += (self.sum - t) + x;
        } else {
            self.comp += (x - t) + self.sum;
        }
        self.sum = t;
    }

    /// The sum so far.
    #[inline]
    pub fn value(&self) -> f64 {
        self.sum + self.comp
    }

    /// Back to zero.
    pub fn reset(&mut self) {
        *self = Self::new();
    }
}

/// A first-order low-pass `w / (s + w)` discretised by zero-order hold. RT-safe: yes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstOrderLowpass {
    p: f64,
    y: f64,
}

impl FirstOrderLowpass {
    /// A low-pass with corner `corner_hz` at sample period `ts_s`.
    pub fn new(corner_hz: f64, ts_s: f64) -> Self {
        Self {
            p: (-2.0 * core::f64::consts::PI * corner_hz * ts_s).exp(),
            y: 0.0,
        }
    }

    /// A first-order lag with time constant `tau_s` and unit gain.
    pub fn with_time_constant(tau_s: f64, ts_s: f64) -> Self {
        Self {
            p: (-ts_s / tau_s).exp(),
            y: 0.0,
        }
    }

    /// One sample. The output at sample k reflects the input held over the past interval.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        self.y = self.p * self.y + (1.0 - self.p) * x;
        self.y
    }

    /// The current output.
    pub fn value(&self) -> f64 {
        self.y
    }

    /// Sets the output (and state).
    pub fn set(&mut self, y: f64) {
        self.y = y;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compensated_sum_is_exact_where_naive_drifts() {
        // 72 million samples of 0.1 (an hour at 20 kHz): the exact sum is 7.2e6.
        let mut c = CompensatedSum::new();
        let mut naive = 0.0_f64;
        let n = 72_000_000_u64 / 100; // keep the test fast: 720k samples
        for _ in 0..n {
            c.add(0.1);
            naive += 0.1;
        }
        let exact = n as f64 * 0.1;
        assert!((c.value() - exact).abs() <= 1e-9, "{}", c.value() - exact);
        assert!((naive - exact).abs() > 1e-7, "naive should drift");
    }

    #[test]
    fn clamped_integrator_does_not_wind_up() {
        let ts = 1e-3;
        let mut i = FirstOrderSection::tustin_lag(1.0, 0.0, 2.0 / ts);
        for _ in 0..10_000 {
            i.step_clamped(100.0, -1.0, 1.0);
        }
        // Reverse: the output leaves the clamp within two samples (Tustin averages the
        // last two inputs), not after unwinding the ~1000 units an unclamped state holds.
        i.step_clamped(-100.0, -1.0, 1.0);
        let y = i.step_clamped(-100.0, -1.0, 1.0);
        assert!((y - 0.9).abs() < 1e-12, "{y}");
    }

    #[test]
    fn tustin_lag_dc_gain() {
        let f = FirstOrderSection::tustin_lag(3.0, 0.5, 2000.0);
        assert!((f.dc_gain() - 6.0).abs() < 1e-12);
    }
}
