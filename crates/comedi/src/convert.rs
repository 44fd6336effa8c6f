//! Raw codes to volts and back, as comedilib computes them, in arithmetic the tick can afford.
//!
//! A [`Conversion`] is chosen at open for each channel and direction:
//! - [`Conversion::Polynomial`]: a `comedi_polynomial_t` obtained from comedilib's
//!   `comedi_get_softcal_converter` (software-calibrated boards) or
//!   `comedi_get_hardcal_converter`, evaluated exactly as `comedi_to_physical` /
//!   `comedi_from_physical` do;
//! - [`Conversion::Linear`]: the range's straight line, exactly as `comedi_to_phys` /
//!   `comedi_from_phys` do (without their NaN at the rails), the fallback when comedilib
//!   gives no polynomial.
//!
//! Both are a handful of float operations, no calls, no allocation. Codes written to a DAC
//! are always clamped to `[0, maxdata]`, and a NaN becomes the code of 0 V. The tests with
//! the `hardware` feature compare every function here with comedilib's own.

/// comedilib's `COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS`.
pub const MAX_COEFFICIENTS: usize = 4;

/// A conversion polynomial, `comedi_polynomial_t` in Rust:
/// `y = sum_i coefficients[i] * (x - expansion_origin)^i` for `i = 0..=order`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polynomial {
    /// Coefficients, lowest power first.
    pub coefficients: [f64; MAX_COEFFICIENTS],
    /// The point the polynomial is expanded about.
    pub expansion_origin: f64,
    /// The highest power used (at most `MAX_COEFFICIENTS - 1`).
    pub order: u32,
}

impl Polynomial {
    /// Evaluates the polynomial in the same order of operations as comedilib's
    /// `apply_polynomial` (so the results are bit-identical).
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        let mut value = 0.0;
        let mut term = 1.0;
        let n = (self.order as usize).min(MAX_COEFFICIENTS - 1);
        for c in &self.coefficients[..=n] {
            value += c * term;
            term *= x - self.expansion_origin;
        }
        value
    }
}

/// A voltage range of a channel and its converter's full scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearRange {
    /// Volts at code 0.
    pub min: f64,
    /// Volts at code `maxdata`.
    pub max: f64,
    /// The largest code.
    pub maxdata: u32,
}

/// How one channel converts in one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Conversion {
    /// A calibration polynomial from comedilib.
    Polynomial(Polynomial),
    /// The linear range.
    Linear(LinearRange),
}

/// Where a channel's conversion came from, for the probe and the logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationSource {
    /// `comedi_get_softcal_converter` with the board's calibration file.
    Software,
    /// `comedi_get_hardcal_converter` (the board's range, after any hardware calibration).
    Hardware,
    /// comedilib gave no polynomial: the range's straight line.
    LinearRange,
}

impl core::fmt::Display for CalibrationSource {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Software => "software calibration (comedi_get_softcal_converter)",
            Self::Hardware => "hardware calibration (comedi_get_hardcal_converter)",
            Self::LinearRange => "linear range (no calibration)",
        })
    }
}

impl Conversion {
    /// Code to volts (`comedi_to_physical`, or `comedi_to_phys` with
    /// `COMEDI_OOR_NUMBER` behaviour for [`Conversion::Linear`]).
    #[inline]
    pub fn to_volts(&self, code: u32) -> f64 {
        match self {
            Self::Polynomial(p) => p.eval(f64::from(code)),
            Self::Linear(r) => {
                let mut x = f64::from(code);
                x /= f64::from(r.maxdata);
                x *= r.max - r.min;
                x += r.min;
                x
            }
        }
    }

    /// Volts to a code in `[0, maxdata]`: `comedi_from_physical` (round half to even) or
    /// `comedi_from_phys` (round half up), then clamped; NaN gives `nan_code`.
    #[inline]
    pub fn from_volts(&self, volts: f64, maxdata: u32, nan_code: u32) -> u32 {
        let s = match self {
            Self::Polynomial(p) => p.eval(volts).round_ties_even(),
            Self::Linear(r) => {
                ((volts - r.min) / (r.max - r.min) * f64::from(r.maxdata) + 0.5).floor()
            }
        };
        if s.is_nan() {
            nan_code
        } else if s <= 0.0 {
            0
        } else if s >= f64::from(maxdata) {
            maxdata
        } else {
            // In (0, maxdata): exact integer, fits u32.
            s as u32
        }
    }
}

/// The conversions of one actuator channel between card codes and the physics, built at
/// open: U (volts at the piezo) to the AO code, and the AI code to U_o.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelScaling {
    /// AI code to volts at the card.
    pub ai: Conversion,
    /// The AI converter's largest code.
    pub ai_maxdata: u32,
    /// Volts at the card to AO code.
    pub ao: Conversion,
    /// The AO converter's largest code.
    pub ao_maxdata: u32,
    /// Volts at the piezo per volt at the card.
    pub hv_gain_v_per_v: f64,
    /// +1 or -1.
    pub uo_sign: f64,
    /// Card volts at U_o = 0.
    pub uo_offset_v: f64,
    /// `|U|` is clamped to this before conversion, volts at the piezo.
    pub u_max_v: f64,
    /// The AO code of 0 V at the piezo.
    pub zero_code: u32,
}

impl ChannelScaling {
    /// Builds the scaling; `zero_code` is computed here, from the same conversion.
    pub fn new(
        ai: (Conversion, u32),
        ao: (Conversion, u32),
        hv_gain_v_per_v: f64,
        uo_sign: f64,
        uo_offset_v: f64,
        u_max_v: f64,
    ) -> Self {
        let mut s = Self {
            ai: ai.0,
            ai_maxdata: ai.1,
            ao: ao.0,
            ao_maxdata: ao.1,
            hv_gain_v_per_v,
            uo_sign,
            uo_offset_v,
            u_max_v,
            zero_code: 0,
        };
        s.zero_code = ao.0.from_volts(0.0, ao.1, 0);
        s
    }

    /// The AO code for `u_volts` at the piezo: clamped to `+/-u_max_v` first, NaN is 0 V.
    /// RT-safe: yes.
    #[inline]
    pub fn ao_code(&self, u_volts: f64) -> u32 {
        if u_volts.is_nan() {
            return self.zero_code;
        }
        let u = u_volts.clamp(-self.u_max_v, self.u_max_v);
        self.ao
            .from_volts(u / self.hv_gain_v_per_v, self.ao_maxdata, self.zero_code)
    }

    /// U_o in volts for an AI code. RT-safe: yes.
    #[inline]
    pub fn uo_volts(&self, code: u32) -> f64 {
        self.uo_sign * (self.ai.to_volts(code) - self.uo_offset_v)
    }

    /// Whether an AI code is at a rail of the converter (0 or maxdata).
    #[inline]
    pub fn ai_saturated(&self, code: u32) -> bool {
        code == 0 || code >= self.ai_maxdata
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BIPOLAR_10: LinearRange = LinearRange {
        min: -10.0,
        max: 10.0,
        maxdata: 65535,
    };

    #[test]
    fn polynomial_is_taylor_form_about_its_origin() {
        // 1 + 2 (x - 100) + 3 (x - 100)^2 + 4 (x - 100)^3 at x = 101 and 99.
        let p = Polynomial {
            coefficients: [1.0, 2.0, 3.0, 4.0],
            expansion_origin: 100.0,
            order: 3,
        };
        assert_eq!(p.eval(101.0), 10.0);
        assert_eq!(p.eval(99.0), -2.0);
        // Coefficients above `order` are ignored.
        let q = Polynomial { order: 1, ..p };
        assert_eq!(q.eval(101.0), 3.0);
    }

    #[test]
    fn linear_range_ends_and_middle() {
        let c = Conversion::Linear(BIPOLAR_10);
        assert_eq!(c.to_volts(0), -10.0);
        assert_eq!(c.to_volts(65535), 10.0);
        // 16-bit bipolar has no code for 0 V: the nearest are half an LSB either side.
        let lsb = 20.0 / 65535.0;
        assert!((c.to_volts(32768) - lsb / 2.0).abs() < 1e-12);
        assert_eq!(c.from_volts(0.0, 65535, 1), 32768);
        assert_eq!(c.from_volts(-10.0, 65535, 1), 0);
        assert_eq!(c.from_volts(10.0, 65535, 1), 65535);
    }

    #[test]
    fn dac_codes_never_leave_the_range() {
        let lin = Conversion::Linear(BIPOLAR_10);
        let poly = Conversion::Polynomial(Polynomial {
            coefficients: [32767.5, 65535.0 / 20.0, 0.0, 0.0],
            expansion_origin: 0.0,
            order: 1,
        });
        for c in [lin, poly] {
            for v in [-1e300, -11.0, -10.0001, 10.0001, 11.0, 1e300, f64::INFINITY] {
                let code = c.from_volts(v, 65535, 7);
                assert!(code == 0 || code == 65535, "{v} V -> {code}");
            }
            assert_eq!(c.from_volts(f64::NEG_INFINITY, 65535, 7), 0);
            assert_eq!(c.from_volts(f64::NAN, 65535, 7), 7);
        }
    }

    #[test]
    fn scaling_applies_gain_clamp_sign_and_offset() {
        let lin = (Conversion::Linear(BIPOLAR_10), 65535);
        let s = ChannelScaling::new(lin, lin, 20.0, -1.0, 0.5, 150.0);
        assert_eq!(s.zero_code, 32768);
        // 100 V at the piezo is 5 V at the card: (15 / 20) * 65535 = 49151.25 -> 49151.
        assert_eq!(s.ao_code(100.0), 49151);
        // Beyond u_max the clamp holds at 150 V = 7.5 V: (17.5 / 20) * 65535 = 57343.125.
        assert_eq!(s.ao_code(1000.0), 57343);
        assert_eq!(s.ao_code(-1000.0), s.ao_code(-150.0));
        assert_eq!(s.ao_code(f64::NAN), 32768);
        // AI: card volts at code 0 are -10 V; U_o = -(-10 - 0.5) = 10.5 V.
        assert_eq!(s.uo_volts(0), 10.5);
        assert!(s.ai_saturated(0) && s.ai_saturated(65535) && !s.ai_saturated(1));
    }

    #[test]
    fn negative_hv_gain_inverts() {
        let lin = (Conversion::Linear(BIPOLAR_10), 65535);
        let s = ChannelScaling::new(lin, lin, -20.0, 1.0, 0.0, 150.0);
        let up = ChannelScaling::new(lin, lin, 20.0, 1.0, 0.0, 150.0);
        assert_eq!(s.ao_code(100.0), up.ao_code(-100.0));
    }
}
