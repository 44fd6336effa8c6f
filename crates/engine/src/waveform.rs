//! Reference and voltage waveforms, evaluated allocation-free inside the tick.

/// A signal of time: a displacement reference (m) or an open-loop voltage (V).
///
/// Built off the real-time thread (it may own a table); [`Waveform::eval`] is RT-safe: no
/// allocation, amortised O(1) for increasing times (a cursor walks the table).
#[derive(Debug, Clone, PartialEq)]
pub enum Waveform {
    /// A constant.
    Constant(f64),
    /// Piecewise constant: the value of the last point at or before t (the first point's
    /// value before it).
    Steps(Table),
    /// Piecewise linear between points, held constant outside them.
    Linear(Table),
    /// `offset + amplitude sin(2 pi f t + phase)`, for `cycles` periods (then `offset`).
    Sine {
        /// Amplitude.
        amplitude: f64,
        /// Frequency, Hz.
        frequency_hz: f64,
        /// Offset.
        offset: f64,
        /// Phase, radians.
        phase_rad: f64,
        /// Number of periods, or forever.
        cycles: Option<f64>,
    },
}

/// Time-ordered `(t_s, value)` points with a read cursor.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    points: Vec<(f64, f64)>,
    cursor: usize,
}

/// Why a waveform could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WaveformError {
    /// No points.
    #[error("a table waveform needs at least one point")]
    Empty,
    /// Times must not decrease.
    #[error("point {index}: time {t} s comes before the previous point's time")]
    NotMonotonic {
        /// Which point.
        index: usize,
        /// Its time.
        t: f64,
    },
    /// NaN or infinity.
    #[error("point {index}: time and value must be finite")]
    NotFinite {
        /// Which point.
        index: usize,
    },
    /// A sine with a bad parameter.
    #[error("sine: {0}")]
    BadSine(&'static str),
    /// A displacement reference outside the model's range.
    #[error(
        "spans {:.3} to {:.3} um, outside the model's range {:.3} to {:.3} um \
         (limits.y_ref_min_um / y_ref_max_um)",
        lo * 1e6, hi * 1e6, min * 1e6, max * 1e6
    )]
    ReferenceOutOfRange {
        /// Lowest value of the waveform, m.
        lo: f64,
        /// Highest value, m.
        hi: f64,
        /// The model's lowest reference, m.
        min: f64,
        /// The model's highest reference, m.
        max: f64,
    },
    /// A force reference beyond the model's force range.
    #[error(
        "spans {:.3} to {:.3} mN, outside the model's force range {:.3} to {:.3} mN \
         ([force_control] f_ref_max_mn, at most limits.force_limit_mn)",
        lo * 1e3, hi * 1e3, -max * 1e3, max * 1e3
    )]
    ForceOutOfRange {
        /// Lowest value of the waveform, N.
        lo: f64,
        /// Highest value, N.
        hi: f64,
        /// The model's largest |F_ref|, N.
        max: f64,
    },
    /// A voltage beyond the model's hard limit.
    #[error("reaches {peak:.3} V, beyond the model's limit +/-{limit} V (limits.u_max_v)")]
    VoltageOutOfRange {
        /// The largest |U| of the waveform, V.
        peak: f64,
        /// The model's hard limit, V.
        limit: f64,
    },
}

impl Table {
    /// Checks that times are finite and non-decreasing.
    pub fn new(points: Vec<(f64, f64)>) -> Result<Self, WaveformError> {
        if points.is_empty() {
            return Err(WaveformError::Empty);
        }
        for (i, (t, v)) in points.iter().enumerate() {
            if !t.is_finite() || !v.is_finite() {
                return Err(WaveformError::NotFinite { index: i });
            }
            if i > 0 && *t < points[i - 1].0 {
                return Err(WaveformError::NotMonotonic { index: i, t: *t });
            }
        }
        Ok(Self { points, cursor: 0 })
    }

    /// The points.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// Moves the cursor to the last point at or before `t`; returns its index, or None
    /// before the first point.
    fn seek(&mut self, t: f64) -> Option<usize> {
        let p = &self.points;
        if t < p[self.cursor].0 {
            self.cursor = 0;
        }
        if t < p[0].0 {
            return None;
        }
        while self.cursor + 1 < p.len() && p[self.cursor + 1].0 <= t {
            self.cursor += 1;
        }
        Some(self.cursor)
    }
}

impl Waveform {
    /// A checked sine.
    pub fn sine(
        amplitude: f64,
        frequency_hz: f64,
        offset: f64,
        cycles: Option<f64>,
    ) -> Result<Self, WaveformError> {
        if !(amplitude.is_finite() && offset.is_finite()) {
            return Err(WaveformError::BadSine(
                "amplitude and offset must be finite",
            ));
        }
        if !(frequency_hz.is_finite() && frequency_hz > 0.0) {
            return Err(WaveformError::BadSine("frequency must be positive"));
        }
        if let Some(c) = cycles {
            if !(c.is_finite() && c > 0.0) {
                return Err(WaveformError::BadSine("cycles must be positive"));
            }
        }
        Ok(Waveform::Sine {
            amplitude,
            frequency_hz,
            offset,
            phase_rad: 0.0,
            cycles,
        })
    }

    /// The value at time `t` (seconds since the waveform started). RT-safe: yes.
    pub fn eval(&mut self, t: f64) -> f64 {
        match self {
            Waveform::Constant(v) => *v,
            Waveform::Steps(tab) => match tab.seek(t) {
                Some(i) => tab.points[i].1,
                None => tab.points[0].1,
            },
            Waveform::Linear(tab) => match tab.seek(t) {
                None => tab.points[0].1,
                Some(i) if i + 1 == tab.points.len() => tab.points[i].1,
                Some(i) => {
                    let (t0, v0) = tab.points[i];
                    let (t1, v1) = tab.points[i + 1];
                    if t1 <= t0 {
                        v1
                    } else {
                        v0 + (v1 - v0) * (t - t0) / (t1 - t0)
                    }
                }
            },
            Waveform::Sine {
                amplitude,
                frequency_hz,
                offset,
                phase_rad,
                cycles,
            } => {
                if t < 0.0 || cycles.is_some_and(|c| t * *frequency_hz > c) {
                    *offset
                } else {
                    *offset
                        + *amplitude
                            * (2.0 * core::f64::consts::PI * *frequency_hz * t + *phase_rad).sin()
                }
            }
        }
    }

    /// As a displacement reference: within the model's `[min_m, max_m]`. The one range check
    /// of the daemon's `ref` and of an experiment's `reference_um`.
    pub fn check_reference(&self, min_m: f64, max_m: f64) -> Result<(), WaveformError> {
        let (lo, hi) = self.bounds();
        if lo < min_m || hi > max_m {
            return Err(WaveformError::ReferenceOutOfRange {
                lo,
                hi,
                min: min_m,
                max: max_m,
            });
        }
        Ok(())
    }

    /// As a force reference (N): within `+/-max_n`, the model's force range.
    pub fn check_force(&self, max_n: f64) -> Result<(), WaveformError> {
        let (lo, hi) = self.bounds();
        if lo < -max_n || hi > max_n {
            return Err(WaveformError::ForceOutOfRange { lo, hi, max: max_n });
        }
        Ok(())
    }

    /// As an open-loop voltage: within the model's hard limit `+/-u_max_v`.
    pub fn check_voltage(&self, u_max_v: f64) -> Result<(), WaveformError> {
        let (lo, hi) = self.bounds();
        let peak = lo.abs().max(hi.abs());
        if peak > u_max_v {
            return Err(WaveformError::VoltageOutOfRange {
                peak,
                limit: u_max_v,
            });
        }
        Ok(())
    }

    /// The largest and smallest values the waveform takes (for range checks off-RT).
    pub fn bounds(&self) -> (f64, f64) {
        match self {
            Waveform::Constant(v) => (*v, *v),
            Waveform::Steps(t) | Waveform::Linear(t) => t
                .points
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (_, v)| {
                    (lo.min(*v), hi.max(*v))
                }),
            Waveform::Sine {
                amplitude, offset, ..
            } => (*offset - amplitude.abs(), *offset + amplitude.abs()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_and_ramps() {
        let mut s = Waveform::Steps(Table::new(vec![(0.0, 0.0), (0.1, 5.0), (0.2, -1.0)]).unwrap());
        assert_eq!(s.eval(0.05), 0.0);
        assert_eq!(s.eval(0.1), 5.0);
        assert_eq!(s.eval(0.3), -1.0);
        let mut r = Waveform::Linear(Table::new(vec![(1.0, 0.0), (2.0, 10.0)]).unwrap());
        assert_eq!(r.eval(0.0), 0.0);
        assert!((r.eval(1.25) - 2.5).abs() < 1e-12);
        assert_eq!(r.eval(5.0), 10.0);
        // Going back in time works too (the cursor rewinds).
        assert!((r.eval(1.5) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn bad_tables_are_refused() {
        assert_eq!(Table::new(vec![]), Err(WaveformError::Empty));
        assert!(Table::new(vec![(1.0, 0.0), (0.5, 1.0)]).is_err());
        assert!(Table::new(vec![(f64::NAN, 0.0)]).is_err());
    }

    #[test]
    fn sine_stops_after_its_cycles() {
        let mut s = Waveform::sine(2.0, 10.0, 1.0, Some(2.0)).unwrap();
        assert!((s.eval(0.025) - 3.0).abs() < 1e-12);
        assert_eq!(s.eval(0.25), 1.0);
        assert_eq!(s.bounds(), (-1.0, 3.0));
    }
}
