//! The play (backlash) operator and the Prandtl-Ishlinskii operator (Eq. 28-29).

use crate::DspError;

/// The play operator with threshold `r` (Eq. 28):
/// `y(t) = max(u(t) - r, min(u(t) + r, y(t - Ts)))`. RT-safe: yes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlayOperator {
    r: f64,
    y: f64,
}

impl PlayOperator {
    /// A play with threshold `r >= 0` and initial output `y0`.
    pub fn new(r: f64, y0: f64) -> Self {
        Self { r, y: y0 }
    }

    /// One sample.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        self.y = (u - self.r).max((u + self.r).min(self.y));
        self.y
    }

    /// The current output.
    pub fn output(&self) -> f64 {
        self.y
    }

    /// The threshold.
    pub fn threshold(&self) -> f64 {
        self.r
    }

    /// Sets the output (the memory of the play).
    pub fn set_output(&mut self, y: f64) {
        self.y = y;
    }
}

/// The Prandtl-Ishlinskii operator, a weighted sum of plays (Eq. 29). Weights may carry any
/// unit (C/V in the observer, m/V in the plant). RT-safe: yes (after construction).
#[derive(Debug, Clone, PartialEq)]
pub struct PrandtlIshlinskii {
    plays: Vec<PlayOperator>,
    weights: Vec<f64>,
}

impl PrandtlIshlinskii {
    /// From thresholds (non-negative, strictly increasing) and one weight each, every play
    /// starting at output 0.
    pub fn new(thresholds: &[f64], weights: &[f64]) -> Result<Self, DspError> {
        if thresholds.len() != weights.len() {
            return Err(DspError::HysteresisShape {
                thresholds: thresholds.len(),
                weights: weights.len(),
            });
        }
        if thresholds.is_empty() {
            return Err(DspError::HysteresisEmpty);
        }
        for (i, r) in thresholds.iter().enumerate() {
            if !r.is_finite() || *r < 0.0 {
                return Err(DspError::BadThreshold {
                    index: i,
                    value: *r,
                });
            }
            if i > 0 && *r <= thresholds[i - 1] {
                return Err(DspError::ThresholdsNotIncreasing { index: i });
            }
        }
        if weights.iter().any(|w| !w.is_finite()) {
            return Err(DspError::NotFinite("hysteresis weight"));
        }
        Ok(Self {
            plays: thresholds
                .iter()
                .map(|r| PlayOperator::new(*r, 0.0))
                .collect(),
            weights: weights.to_vec(),
        })
    }

    /// One sample: `sum_i w_i play_i(u)`.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        let mut acc = 0.0;
        for (p, w) in self.plays.iter_mut().zip(&self.weights) {
            acc += w * p.step(u);
        }
        acc
    }

    /// The current output, without a new input.
    pub fn output(&self) -> f64 {
        self.plays
            .iter()
            .zip(&self.weights)
            .map(|(p, w)| w * p.output())
            .sum()
    }

    /// Every play back to output 0.
    pub fn reset(&mut self) {
        for p in &mut self.plays {
            p.set_output(0.0);
        }
    }

    /// Each play's output now, in threshold order (the regressors of a weight correction).
    pub fn play_outputs(&self) -> impl Iterator<Item = f64> + '_ {
        self.plays.iter().map(|p| p.output())
    }

    /// The thresholds.
    pub fn thresholds(&self) -> impl Iterator<Item = f64> + '_ {
        self.plays.iter().map(|p| p.threshold())
    }

    /// The weights.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// The slope of the initial loading curve once every play has yielded: the sum of the
    /// weights.
    pub fn saturation_slope(&self) -> f64 {
        self.weights.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn play_follows_its_definition() {
        let mut p = PlayOperator::new(1.0, 0.0);
        assert_eq!(p.step(0.5), 0.0); // inside the band
        assert_eq!(p.step(3.0), 2.0); // pushed up: u - r
        assert_eq!(p.step(2.5), 2.0); // reversal: stays
        assert_eq!(p.step(0.0), 1.0); // pushed down: u + r
    }

    #[test]
    fn pi_major_loop_width() {
        // Two plays, r = 0 (linear, weight 1) and r = 1 (weight 0.5). Up to 3 then back to
        // -3: at u = 0 on the way down the r = 1 play sits at +1 (u + r): output 0.5.
        let mut h = PrandtlIshlinskii::new(&[0.0, 1.0], &[1.0, 0.5]).unwrap();
        for k in 0..=30 {
            h.step(k as f64 * 0.1);
        }
        let mut at_zero = f64::NAN;
        for k in (-30..30).rev() {
            let u = k as f64 * 0.1;
            let y = h.step(u);
            if k == 0 {
                at_zero = y;
            }
        }
        assert!((at_zero - 0.5).abs() < 1e-12, "{at_zero}");
    }

    #[test]
    fn rejects_bad_shapes() {
        assert!(PrandtlIshlinskii::new(&[0.0, 1.0], &[1.0]).is_err());
        assert!(PrandtlIshlinskii::new(&[1.0, 0.5], &[1.0, 1.0]).is_err());
        assert!(PrandtlIshlinskii::new(&[-1.0], &[1.0]).is_err());
    }
}
