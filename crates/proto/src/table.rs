//! Reference tables: the file format `selfsense ref file PATH` reads (on the client, with the
//! user's permissions), and the table the request carries inline (`ref {"waveform": "table"}`,
//! [`crate::request::Waveform::Table`]): the daemon opens no file for a client.
//!
//! The format is comma-separated text: `#` starts a comment, the first other line is a header
//! naming both columns with their unit in brackets, then one `time, value` pair per line.
//! Times increase strictly from 0 or later. Between points the value is interpolated
//! linearly; before the first point it is the first value, after the last the last value.
//!
//! ```text
//! # a 5 um staircase
//! t [ms], y [um]
//! 0, 0
//! 100, 5
//! 200, 5
//! 300, 10
//! ```
//!
//! ```
//! use selfsense_proto::table::WaveformTable;
//! use selfsense_proto::request::Signal;
//! let t = WaveformTable::parse("t [s], U [V]\n0, 0\n1, 10\n", 1000).unwrap();
//! assert_eq!(t.signal, Signal::Voltage);
//! assert_eq!(t.value_at(0.25), 2.5);
//! ```

use crate::units::{clip, decimal_value, parse_unit, split_number, Dimension, Signal};

/// The largest table accepted by default (points).
pub const MAX_TABLE_POINTS: usize = 1_000_000;

/// The most points a request's inline table may carry: 20 000 time-value pairs fit in a
/// request line ([`crate::MAX_LINE_BYTES`]) at up to 24 characters a number.
pub const MAX_INLINE_TABLE_POINTS: usize = 20_000;

/// The largest table file `selfsense ref file` reads, bytes.
pub const MAX_TABLE_FILE_BYTES: u64 = 4 << 20;

/// Why a table file was refused. Line numbers count from 1.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    /// No header line.
    #[error("the file is empty: it needs a header such as 't [s], y [um]' and at least one point")]
    Empty,
    /// The header does not name two columns with units.
    #[error("line {line}: header '{text}' must name two columns with units, e.g. 't [s], y [um]'")]
    BadHeader {
        /// Line number.
        line: usize,
        /// The header.
        text: String,
    },
    /// A unit in the header is unknown or of the wrong dimension.
    #[error("line {line}: column {column} has unit '{unit}': {allowed}")]
    BadUnit {
        /// Line number.
        line: usize,
        /// 1 or 2.
        column: usize,
        /// The unit found.
        unit: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// A data line is not two numbers.
    #[error("line {line}: '{text}' is not two numbers 'time, value'")]
    BadLine {
        /// Line number.
        line: usize,
        /// The line.
        text: String,
    },
    /// Time not after the previous one, or negative.
    #[error("line {line}: time {t_s} s {why}")]
    BadTime {
        /// Line number.
        line: usize,
        /// The time, s.
        t_s: f64,
        /// "is not after the previous time 0.2 s", "is negative".
        why: String,
    },
    /// No data line.
    #[error("the file has a header but no points")]
    NoPoints,
    /// Too many points.
    #[error("the file has more than {max} points")]
    TooLong {
        /// The limit.
        max: usize,
    },
}

/// A (time, value) table in SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct WaveformTable {
    /// What the values set.
    pub signal: Signal,
    /// Times, s, strictly increasing, >= 0.
    pub times_s: Vec<f64>,
    /// Values, SI unit of `signal`.
    pub values: Vec<f64>,
}

fn number(cell: &str) -> Option<(&str, i64)> {
    let (m, e, rest) = split_number(cell.trim())?;
    rest.is_empty().then_some((m, e))
}

fn header_unit(cell: &str) -> Option<&str> {
    let cell = cell.trim();
    let open = cell.find('[')?;
    let inner = cell[open + 1..].strip_suffix(']')?;
    Some(inner.trim())
}

impl WaveformTable {
    /// Parse the text of a table file, at most `max_points` points.
    pub fn parse(text: &str, max_points: usize) -> Result<WaveformTable, TableError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("").trim()))
            .filter(|(_, l)| !l.is_empty());
        let (hline, header) = lines.next().ok_or(TableError::Empty)?;
        let bad_header = || TableError::BadHeader {
            line: hline,
            text: clip(header),
        };
        let (c1, c2) = header.split_once(',').ok_or_else(bad_header)?;
        let (u1, u2) = (
            header_unit(c1).ok_or_else(bad_header)?,
            header_unit(c2).ok_or_else(bad_header)?,
        );
        let time_exp = match parse_unit(u1) {
            Some((e, Dimension::Time)) => e,
            _ => {
                return Err(TableError::BadUnit {
                    line: hline,
                    column: 1,
                    unit: clip(u1),
                    allowed: "the first column is time: use s, ms or us",
                })
            }
        };
        let (value_exp, signal) = parse_unit(u2)
            .and_then(|(e, d)| Some((e, Signal::from_dimension(d)?)))
            .ok_or_else(|| TableError::BadUnit {
                line: hline,
                column: 2,
                unit: clip(u2),
                allowed:
                    "the second column is a displacement, voltage or force: use e.g. um, V or mN",
            })?;
        let mut times_s = Vec::new();
        let mut values = Vec::new();
        for (line, l) in lines {
            if times_s.len() >= max_points {
                return Err(TableError::TooLong { max: max_points });
            }
            let bad = || TableError::BadLine {
                line,
                text: clip(l),
            };
            let (a, b) = l.split_once(',').ok_or_else(bad)?;
            let ((ma, ea), (mb, eb)) = (number(a).ok_or_else(bad)?, number(b).ok_or_else(bad)?);
            let t = decimal_value(ma, ea.saturating_add(time_exp));
            let v = decimal_value(mb, eb.saturating_add(value_exp));
            if !t.is_finite() || !v.is_finite() {
                return Err(bad());
            }
            if t < 0.0 {
                return Err(TableError::BadTime {
                    line,
                    t_s: t,
                    why: "is negative: times start at 0 or later".into(),
                });
            }
            if let Some(&prev) = times_s.last() {
                if t <= prev {
                    return Err(TableError::BadTime {
                        line,
                        t_s: t,
                        why: format!("is not after the previous time {prev} s"),
                    });
                }
            }
            times_s.push(t);
            values.push(v);
        }
        if times_s.is_empty() {
            return Err(TableError::NoPoints);
        }
        Ok(WaveformTable {
            signal,
            times_s,
            values,
        })
    }

    /// The value at time `t_s` (linear interpolation, held at both ends).
    /// RT-safe: yes (no allocation; O(log n) binary search).
    pub fn value_at(&self, t_s: f64) -> f64 {
        let n = self.times_s.len();
        if n == 0 {
            return 0.0;
        }
        if t_s <= self.times_s[0] || t_s.is_nan() {
            return self.values[0];
        }
        if t_s >= self.times_s[n - 1] {
            return self.values[n - 1];
        }
        // First index with time > t_s; 1 <= i <= n-1 here.
        let i = self.times_s.partition_point(|&x| x <= t_s);
        let (t0, t1) = (self.times_s[i - 1], self.times_s[i]);
        let (v0, v1) = (self.values[i - 1], self.values[i]);
        v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)
    }

    /// The time of the last point, s.
    pub fn duration_s(&self) -> f64 {
        self.times_s.last().copied().unwrap_or(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staircase_in_engineering_units() {
        let t = WaveformTable::parse(
            "# comment\n t [ms], y [um]  # units\n0, 0\n100, 5\n200, 5\n300, 10\n",
            10,
        )
        .unwrap();
        assert_eq!(t.signal, Signal::Displacement);
        assert_eq!(t.times_s, vec![0.0, 0.1, 0.2, 0.3]);
        assert_eq!(t.values, vec![0.0, 5e-6, 5e-6, 1e-5]);
        assert_eq!(t.value_at(-1.0), 0.0);
        assert_eq!(t.value_at(0.05), 2.5e-6);
        assert_eq!(t.value_at(0.15), 5e-6);
        assert!((t.value_at(0.25) - 7.5e-6).abs() < 1e-18);
        assert_eq!(t.value_at(7.0), 1e-5);
        assert_eq!(t.duration_s(), 0.3);
    }

    #[test]
    fn errors_name_the_line() {
        let e = WaveformTable::parse("t [s], y [um]\n0, 0\n0, 1\n", 10).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 3: time 0 s is not after the previous time 0 s"
        );
        let e = WaveformTable::parse("t [s], y [Hz]\n0, 0\n", 10).unwrap_err();
        assert!(matches!(e, TableError::BadUnit { column: 2, .. }));
        let e = WaveformTable::parse("t [um], y [um]\n0, 0\n", 10).unwrap_err();
        assert!(matches!(e, TableError::BadUnit { column: 1, .. }));
        let e = WaveformTable::parse("t, y\n0, 0\n", 10).unwrap_err();
        assert!(matches!(e, TableError::BadHeader { line: 1, .. }));
        let e = WaveformTable::parse("t [s], y [V]\n0, x\n", 10).unwrap_err();
        assert!(matches!(e, TableError::BadLine { line: 2, .. }));
        let e = WaveformTable::parse("t [s], y [V]\n-1, 0\n", 10).unwrap_err();
        assert!(matches!(e, TableError::BadTime { line: 2, .. }));
        assert_eq!(
            WaveformTable::parse("t [s], y [V]\n", 10).unwrap_err(),
            TableError::NoPoints
        );
        assert_eq!(
            WaveformTable::parse("# x\n", 10).unwrap_err(),
            TableError::Empty
        );
        let e = WaveformTable::parse("t [s], y [V]\n0,0\n1,1\n2,2\n", 2).unwrap_err();
        assert_eq!(e, TableError::TooLong { max: 2 });
    }
}
