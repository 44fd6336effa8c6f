//! Physical values as a user types them: `"5um"`, `"5 µm"`, `"5e-6 m"`, `"10 V"`, `"200 uN"`,
//! `"100 ms"`, `"2 Hz"`, `"10 um/s"`, converted to SI with the dimension the field expects.
//!
//! A value is a decimal number, optional spaces, then a unit. Units are `m`, `N`, `V`, `s`,
//! `Hz`, and the rates `m/s`, `N/s`, `V/s` (the denominator may be any time unit: `um/ms`),
//! each with an optional SI prefix `p n u µ μ m k M G`. Units are case-sensitive (`mN` is a
//! millinewton, `MN` a meganewton). The conversion is correctly rounded: `"5um"` and
//! `"5e-6 m"` give the same `f64`.
//!
//! ```
//! use selfsense_proto::units::{parse_expect, Dimension};
//! assert_eq!(parse_expect("reference", "5um", Dimension::Length).unwrap(), 5e-6);
//! assert_eq!(parse_expect("reference", "-2.5 µm", Dimension::Length).unwrap(), -2.5e-6);
//! let err = parse_expect("reference", "5", Dimension::Length).unwrap_err();
//! assert_eq!(err.to_string(), "reference '5' has no unit: write e.g. 5um");
//! ```

use core::fmt;

/// What a value measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dimension {
    /// Displacement, metres.
    Length,
    /// Force, newtons.
    Force,
    /// Voltage, volts.
    Voltage,
    /// Time, seconds.
    Time,
    /// Frequency, hertz.
    Frequency,
    /// Displacement per time, m/s.
    LengthRate,
    /// Force per time, N/s.
    ForceRate,
    /// Voltage per time, V/s.
    VoltageRate,
}

impl Dimension {
    /// The noun used in messages: "a displacement", "a voltage", ...
    pub fn noun(self) -> &'static str {
        match self {
            Dimension::Length => "a displacement",
            Dimension::Force => "a force",
            Dimension::Voltage => "a voltage",
            Dimension::Time => "a time",
            Dimension::Frequency => "a frequency",
            Dimension::LengthRate => "a displacement rate",
            Dimension::ForceRate => "a force rate",
            Dimension::VoltageRate => "a voltage rate",
        }
    }

    /// The SI unit, as written on the wire: `m`, `N`, `V`, `s`, `Hz`, `m/s`, `N/s`, `V/s`.
    pub fn si_unit(self) -> &'static str {
        match self {
            Dimension::Length => "m",
            Dimension::Force => "N",
            Dimension::Voltage => "V",
            Dimension::Time => "s",
            Dimension::Frequency => "Hz",
            Dimension::LengthRate => "m/s",
            Dimension::ForceRate => "N/s",
            Dimension::VoltageRate => "V/s",
        }
    }

    /// The unit used in examples of error messages (what a user would typically write).
    pub fn example_unit(self) -> &'static str {
        match self {
            Dimension::Length => "um",
            Dimension::Force => "mN",
            Dimension::Voltage => "V",
            Dimension::Time => "ms",
            Dimension::Frequency => "Hz",
            Dimension::LengthRate => "um/s",
            Dimension::ForceRate => "mN/s",
            Dimension::VoltageRate => "V/s",
        }
    }

    /// A complete example value: `5um`, `1.5mN`, `10V`, ...
    pub fn example(self) -> &'static str {
        match self {
            Dimension::Length => "5um",
            Dimension::Force => "1.5mN",
            Dimension::Voltage => "10V",
            Dimension::Time => "100ms",
            Dimension::Frequency => "2Hz",
            Dimension::LengthRate => "10um/s",
            Dimension::ForceRate => "1mN/s",
            Dimension::VoltageRate => "100V/s",
        }
    }

    /// The rate (per second) of a level dimension, if it has one.
    pub fn rate(self) -> Option<Dimension> {
        match self {
            Dimension::Length => Some(Dimension::LengthRate),
            Dimension::Force => Some(Dimension::ForceRate),
            Dimension::Voltage => Some(Dimension::VoltageRate),
            _ => None,
        }
    }
}

impl fmt::Display for Dimension {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.noun())
    }
}

/// A value in SI units with its dimension.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantity {
    /// The value in the SI unit of [`Quantity::dimension`].
    pub value: f64,
    /// What the value measures.
    pub dimension: Dimension,
}

impl Quantity {
    /// A quantity from an SI value.
    pub fn new(value: f64, dimension: Dimension) -> Self {
        Self { value, dimension }
    }
}

impl fmt::Display for Quantity {
    /// The canonical wire form, `5e-6 m`: shortest exact decimal, SI unit. Parsing it back
    /// gives the same `f64`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:e} {}", self.value, self.dimension.si_unit())
    }
}

/// Why a value could not be read. Each message names the field, quotes what was written
/// and says what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UnitError {
    /// Nothing was written.
    #[error("{field} is empty: write e.g. {example}")]
    Empty {
        /// The field, as named in the message.
        field: String,
        /// An example of a valid value.
        example: &'static str,
    },
    /// The text does not start with a decimal number.
    #[error("{field} '{text}' does not start with a number: write e.g. {example}")]
    NoNumber {
        /// The field.
        field: String,
        /// What was written (cut to 64 characters).
        text: String,
        /// An example of a valid value.
        example: &'static str,
    },
    /// A number without a unit.
    #[error("{field} '{text}' has no unit: write e.g. {text}{unit}")]
    MissingUnit {
        /// The field.
        field: String,
        /// What was written.
        text: String,
        /// The unit suggested.
        unit: &'static str,
    },
    /// A unit that is not known.
    #[error(
        "{field} '{text}' has an unknown unit '{unit}': use m, N, V, s, Hz or m/s, N/s, V/s, \
         with an optional prefix p, n, u (or µ), m, k, M, G{hint}"
    )]
    UnknownUnit {
        /// The field.
        field: String,
        /// What was written.
        text: String,
        /// The unit part that was not understood.
        unit: String,
        /// `" (did you mean 'um'?)"` or empty.
        hint: String,
    },
    /// A value of the wrong dimension.
    #[error("{field} '{text}' is {found}, expected {expected}")]
    WrongDimension {
        /// The field.
        field: String,
        /// What was written.
        text: String,
        /// What the value measures.
        found: Dimension,
        /// What was expected, with an example: "a displacement (e.g. 5um)".
        expected: String,
    },
    /// The number overflows or is not finite.
    #[error("{field} '{text}' is not a finite number")]
    NotFinite {
        /// The field.
        field: String,
        /// What was written.
        text: String,
    },
}

/// Cut text for an error message to at most 64 characters.
pub(crate) fn clip(text: &str) -> String {
    const MAX: usize = 64;
    if text.chars().count() <= MAX {
        text.to_string()
    } else {
        let mut s: String = text.chars().take(MAX).collect();
        s.push_str("...");
        s
    }
}

/// The decimal number at the start of `s`: (mantissa text, decimal exponent, rest).
/// The mantissa keeps its sign and digits; the exponent is the `e` part (0 if none).
pub(crate) fn split_number(s: &str) -> Option<(&str, i64, &str)> {
    let b = s.as_bytes();
    let mut i = 0;
    if i < b.len() && (b[i] == b'+' || b[i] == b'-') {
        i += 1;
    }
    let mut digits = 0;
    while i < b.len() && b[i].is_ascii_digit() {
        i += 1;
        digits += 1;
    }
    if i < b.len() && b[i] == b'.' {
        i += 1;
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
            digits += 1;
        }
    }
    if digits == 0 {
        return None;
    }
    let mantissa_end = i;
    let mut exponent: i64 = 0;
    if i < b.len() && (b[i] == b'e' || b[i] == b'E') {
        let mut j = i + 1;
        let negative = j < b.len() && b[j] == b'-';
        if j < b.len() && (b[j] == b'+' || b[j] == b'-') {
            j += 1;
        }
        if j < b.len() && b[j].is_ascii_digit() {
            let mut e: i64 = 0;
            while j < b.len() && b[j].is_ascii_digit() {
                // Saturate: anything beyond 10^±100000 is 0 or infinite anyway.
                e = (e * 10 + i64::from(b[j] - b'0')).min(100_000);
                j += 1;
            }
            exponent = if negative { -e } else { e };
            i = j;
        }
    }
    Some((&s[..mantissa_end], exponent, &s[i..]))
}

/// `mantissa * 10^exponent`, correctly rounded (the decimal is parsed once, not multiplied).
pub(crate) fn decimal_value(mantissa: &str, exponent: i64) -> f64 {
    // Always succeeds: `mantissa` is [+-]?digits[.digits] and the exponent an integer.
    format!("{mantissa}e{exponent}")
        .parse::<f64>()
        .unwrap_or(f64::NAN)
}

fn prefix_exponent(p: &str) -> Option<i64> {
    Some(match p {
        "" => 0,
        "p" => -12,
        "n" => -9,
        "u" | "µ" | "μ" => -6,
        "m" => -3,
        "k" => 3,
        "M" => 6,
        "G" => 9,
        _ => return None,
    })
}

/// A unit without `/`: (decimal exponent of the prefix, dimension).
fn simple_unit(u: &str) -> Option<(i64, Dimension)> {
    const BASES: [(&str, Dimension); 5] = [
        ("Hz", Dimension::Frequency),
        ("m", Dimension::Length),
        ("N", Dimension::Force),
        ("V", Dimension::Voltage),
        ("s", Dimension::Time),
    ];
    for (base, dim) in BASES {
        if let Some(prefix) = u.strip_suffix(base) {
            if let Some(e) = prefix_exponent(prefix) {
                return Some((e, dim));
            }
        }
    }
    None
}

/// Parse a unit such as `um`, `mN`, `ms`, `um/s`: (decimal exponent to SI, dimension).
pub fn parse_unit(unit: &str) -> Option<(i64, Dimension)> {
    let unit = unit.trim();
    match unit.split_once('/') {
        None => simple_unit(unit),
        Some((num, den)) => {
            let (en, dn) = simple_unit(num.trim())?;
            let (ed, dd) = simple_unit(den.trim())?;
            if dd != Dimension::Time {
                return None;
            }
            Some((en - ed, dn.rate()?))
        }
    }
}

fn unit_hint(unit: &str) -> String {
    let lower = unit.to_lowercase();
    let candidates = [
        "um", "mm", "nm", "m", "mN", "uN", "N", "V", "mV", "kV", "s", "ms", "us", "Hz", "kHz",
        "um/s", "V/s", "mN/s",
    ];
    for c in candidates {
        if c.to_lowercase() == lower {
            return format!(" (did you mean '{c}'?)");
        }
    }
    String::new()
}

/// Parse `text` into a value of any known dimension. `field` names the value in errors.
pub fn parse_quantity(field: &str, text: &str) -> Result<Quantity, UnitError> {
    parse_inner(field, text, None)
}

/// Parse `text` and require `expected`; return the SI value.
pub fn parse_expect(field: &str, text: &str, expected: Dimension) -> Result<f64, UnitError> {
    parse_one_of(field, text, &[expected]).map(|q| q.value)
}

/// Parse `text` and require one of `allowed` (the first one is used in examples).
pub fn parse_one_of(field: &str, text: &str, allowed: &[Dimension]) -> Result<Quantity, UnitError> {
    let q = parse_inner(field, text, allowed.first().copied())?;
    if allowed.is_empty() || allowed.contains(&q.dimension) {
        Ok(q)
    } else {
        Err(UnitError::WrongDimension {
            field: field.to_string(),
            text: clip(text.trim()),
            found: q.dimension,
            expected: expected_list(allowed),
        })
    }
}

/// "a displacement (e.g. 5um) or a voltage (e.g. 10V)".
pub(crate) fn expected_list(allowed: &[Dimension]) -> String {
    let parts: Vec<String> = allowed
        .iter()
        .map(|d| format!("{} (e.g. {})", d.noun(), d.example()))
        .collect();
    match parts.len() {
        0 => String::from("a value with a unit"),
        1 => parts[0].clone(),
        n => format!("{} or {}", parts[..n - 1].join(", "), parts[n - 1]),
    }
}

fn parse_inner(field: &str, text: &str, hint: Option<Dimension>) -> Result<Quantity, UnitError> {
    let example_dim = hint.unwrap_or(Dimension::Length);
    let t = text.trim();
    if t.is_empty() {
        return Err(UnitError::Empty {
            field: field.to_string(),
            example: example_dim.example(),
        });
    }
    let Some((mantissa, exponent, rest)) = split_number(t) else {
        return Err(UnitError::NoNumber {
            field: field.to_string(),
            text: clip(t),
            example: example_dim.example(),
        });
    };
    let unit = rest.trim();
    if unit.is_empty() {
        return Err(UnitError::MissingUnit {
            field: field.to_string(),
            text: clip(t),
            unit: example_dim.example_unit(),
        });
    }
    let Some((unit_exp, dimension)) = parse_unit(unit) else {
        return Err(UnitError::UnknownUnit {
            field: field.to_string(),
            text: clip(t),
            unit: clip(unit),
            hint: unit_hint(unit),
        });
    };
    let value = decimal_value(mantissa, exponent.saturating_add(unit_exp));
    if !value.is_finite() {
        return Err(UnitError::NotFinite {
            field: field.to_string(),
            text: clip(t),
        });
    }
    Ok(Quantity { value, dimension })
}

/// What a reference sets: the dimension of its levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Signal {
    /// Displacement reference y_r, m (control mode).
    Displacement,
    /// Piezo voltage U, V (open loop, observe mode).
    Voltage,
    /// Force, N.
    Force,
}

impl Signal {
    /// The dimension of this signal's levels.
    pub fn dimension(self) -> Dimension {
        match self {
            Signal::Displacement => Dimension::Length,
            Signal::Voltage => Dimension::Voltage,
            Signal::Force => Dimension::Force,
        }
    }

    /// The signal whose levels have dimension `d`.
    pub fn from_dimension(d: Dimension) -> Option<Signal> {
        match d {
            Dimension::Length => Some(Signal::Displacement),
            Dimension::Voltage => Some(Signal::Voltage),
            Dimension::Force => Some(Signal::Force),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn si(text: &str) -> (f64, Dimension) {
        let q = parse_quantity("x", text).unwrap();
        (q.value, q.dimension)
    }

    #[test]
    fn the_forms_users_type() {
        assert_eq!(si("5um"), (5e-6, Dimension::Length));
        assert_eq!(si("5 µm"), (5e-6, Dimension::Length));
        assert_eq!(si("5 μm"), (5e-6, Dimension::Length));
        assert_eq!(si("5e-6 m"), (5e-6, Dimension::Length));
        assert_eq!(si("-2.5 um"), (-2.5e-6, Dimension::Length));
        assert_eq!(si("10 V"), (10.0, Dimension::Voltage));
        assert_eq!(si("1.5 mN"), (1.5e-3, Dimension::Force));
        assert_eq!(si("200 uN"), (200e-6, Dimension::Force));
        assert_eq!(si("100 ms"), (0.1, Dimension::Time));
        assert_eq!(si("2 Hz"), (2.0, Dimension::Frequency));
        assert_eq!(si("1.5kHz"), (1500.0, Dimension::Frequency));
        assert_eq!(si("3 mHz"), (3e-3, Dimension::Frequency));
        assert_eq!(si("10 um/s"), (1e-5, Dimension::LengthRate));
        assert_eq!(si("1 um/ms"), (1e-3, Dimension::LengthRate));
        assert_eq!(si("200 V/s"), (200.0, Dimension::VoltageRate));
        assert_eq!(si("+.5mm"), (5e-4, Dimension::Length));
        assert_eq!(si("  7E+2 nm  "), (7e-7, Dimension::Length));
        assert_eq!(si("1 mm"), (1e-3, Dimension::Length));
        assert_eq!(si("1 MN"), (1e6, Dimension::Force));
    }

    #[test]
    fn prefix_and_exponent_round_identically() {
        // 0.1 um written three ways: the same f64, the correctly rounded 1e-7.
        assert_eq!(si("0.1um").0, 1e-7);
        assert_eq!(si("100nm").0, 1e-7);
        assert_eq!(si("1e-7 m").0, 1e-7);
        assert_eq!(si("3um").0, 3e-6);
    }

    #[test]
    fn missing_unit_says_what_to_write() {
        let e = parse_expect("reference", "5", Dimension::Length).unwrap_err();
        assert_eq!(e.to_string(), "reference '5' has no unit: write e.g. 5um");
        let e = parse_expect("ref.at", "-2.5", Dimension::Time).unwrap_err();
        assert_eq!(
            e.to_string(),
            "ref.at '-2.5' has no unit: write e.g. -2.5ms"
        );
    }

    #[test]
    fn wrong_dimension_names_both() {
        let e = parse_expect("reference", "10 V", Dimension::Length).unwrap_err();
        assert_eq!(
            e.to_string(),
            "reference '10 V' is a voltage, expected a displacement (e.g. 5um)"
        );
        let e = parse_one_of(
            "ref.to",
            "3 s",
            &[Dimension::Length, Dimension::Voltage, Dimension::Force],
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "ref.to '3 s' is a time, expected a displacement (e.g. 5um), a voltage (e.g. 10V) \
             or a force (e.g. 1.5mN)"
        );
    }

    #[test]
    fn unknown_units_and_garbage() {
        let e = parse_quantity("reference", "5 UM").unwrap_err();
        assert!(matches!(e, UnitError::UnknownUnit { ref unit, .. } if unit == "UM"));
        assert!(e.to_string().contains("did you mean 'um'?"), "{e}");
        let kind = |e: UnitError| match e {
            UnitError::Empty { .. } => "empty",
            UnitError::NoNumber { .. } => "no number",
            UnitError::NotFinite { .. } => "not finite",
            UnitError::UnknownUnit { .. } => "unknown unit",
            other => panic!("unexpected {other:?}"),
        };
        for (text, want) in [
            ("um", "no number"),
            ("", "empty"),
            ("inf m", "no number"),
            ("1e400 m", "not finite"),
            ("5 m/V", "unknown unit"),
            ("5 Hz/s", "unknown unit"),
            ("5 xm", "unknown unit"),
        ] {
            assert_eq!(
                kind(parse_quantity("r", text).unwrap_err()),
                want,
                "{text:?}"
            );
        }
        // A huge exponent saturates instead of overflowing.
        assert_eq!(si("1e-999999999999999999999 m").0, 0.0);
    }

    #[test]
    fn canonical_form_round_trips() {
        for v in [5e-6, -2.5e-6, 0.1, 1e-300, 123456.789, 0.0] {
            for d in [
                Dimension::Length,
                Dimension::VoltageRate,
                Dimension::Frequency,
            ] {
                let q = Quantity::new(v, d);
                let back = parse_quantity("x", &q.to_string()).unwrap();
                assert_eq!(back, q, "{q}");
            }
        }
    }
}
