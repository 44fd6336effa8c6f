//! Cascades of second-order sections in transposed direct form II.

use crate::{Complex, DiscreteZpk, DspError};

/// One second-order section, `(b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`, in
/// transposed direct form II.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Biquad {
    /// Numerator coefficients.
    pub b: [f64; 3],
    /// Denominator coefficients a1, a2 (a0 = 1).
    pub a: [f64; 2],
    s1: f64,
    s2: f64,
}

impl Biquad {
    /// A section from its coefficients, at rest.
    pub const fn new(b: [f64; 3], a: [f64; 2]) -> Self {
        Self {
            b,
            a,
            s1: 0.0,
            s2: 0.0,
        }
    }

    /// One sample through the section. RT-safe: yes.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.s1;
        self.s1 = self.b[1] * x - self.a[0] * y + self.s2;
        self.s2 = self.b[2] * x - self.a[1] * y;
        y
    }

    /// The gain at z = 1.
    pub fn dc_gain(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1])
    }

    /// True when both poles are strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        let (a1, a2) = (self.a[0], self.a[1]);
        a2.abs() < 1.0 && a1.abs() < 1.0 + a2
    }

    fn set_steady_state(&mut self, x: f64) -> f64 {
        let y = self.dc_gain() * x;
        self.s2 = self.b[2] * x - self.a[1] * y;
        self.s1 = self.b[1] * x - self.a[0] * y + self.s2;
        y
    }
}

/// A cascade of [`Biquad`]s after an input gain. Construction allocates; every other
/// method is RT-safe (no allocation, bounded work).
#[derive(Debug, Clone, PartialEq)]
pub struct SosFilter {
    gain: f64,
    sections: Vec<Biquad>,
}

impl SosFilter {
    /// A pure gain.
    pub fn gain_only(gain: f64) -> Self {
        Self {
            gain,
            sections: Vec::new(),
        }
    }

    /// From explicit sections.
    pub fn from_sections(gain: f64, sections: Vec<Biquad>) -> Self {
        Self { gain, sections }
    }

    /// Pairs the poles and zeros of `zpk` into sections:
    /// - complex pole pairs stay together; real poles are sorted by their distance from z = 1
    ///   and paired closest with farthest, so that no section holds two poles near 1 (its
    ///   `1 + a1 + a2 = (1 - p1)(1 - p2)` would lose digits);
    /// - each complex zero pair goes to the free two-pole group with the nearest pole, then
    ///   each real zero (those nearest 1 first) to the group with room and the nearest pole,
    ///   so that near-cancelling poles and zeros share a section.
    ///
    /// It always succeeds when there are no more zeros than poles.
    pub fn from_zpk(zpk: &DiscreteZpk) -> Result<Self, DspError> {
        let non_causal = || DspError::NonCausal {
            zeros: zpk.zeros.len(),
            poles: zpk.poles.len(),
        };
        if zpk.zeros.len() > zpk.poles.len() {
            return Err(non_causal());
        }
        if !zpk.gain.is_finite() || zpk.poles.iter().chain(&zpk.zeros).any(|r| !r.is_finite()) {
            return Err(DspError::NotFinite("discrete pole, zero or gain"));
        }
        let from_one = |r: &Complex| (*r - Complex::real(1.0)).abs();
        let (pole_pairs, mut pole_reals) = split(&zpk.poles);
        pole_reals.sort_by(|a, b| from_one(a).total_cmp(&from_one(b)));
        let mut groups: Vec<Vec<Complex>> = pole_pairs.iter().map(|p| vec![p[0], p[1]]).collect();
        let n = pole_reals.len();
        for i in 0..n / 2 {
            groups.push(vec![pole_reals[i], pole_reals[n - 1 - i]]);
        }
        if n % 2 == 1 {
            groups.push(vec![pole_reals[n / 2]]);
        }
        groups.sort_by(|a, b| max_abs(b).total_cmp(&max_abs(a)));
        let nearest = |g: &[Complex], z: Complex| {
            g.iter()
                .map(|p| (*p - z).abs())
                .fold(f64::INFINITY, f64::min)
        };
        let mut zeros: Vec<Vec<Complex>> = vec![Vec::new(); groups.len()];
        let (zero_pairs, mut zero_reals) = split(&zpk.zeros);
        for zp in &zero_pairs {
            let best = (0..groups.len())
                .filter(|&i| groups[i].len() == 2 && zeros[i].is_empty())
                .min_by(|&i, &j| nearest(&groups[i], zp[0]).total_cmp(&nearest(&groups[j], zp[0])));
            zeros[best.ok_or_else(non_causal)?].extend_from_slice(zp);
        }
        zero_reals.sort_by(|a, b| from_one(a).total_cmp(&from_one(b)));
        for zr in &zero_reals {
            let best = (0..groups.len())
                .filter(|&i| zeros[i].len() < groups[i].len())
                .min_by(|&i, &j| nearest(&groups[i], *zr).total_cmp(&nearest(&groups[j], *zr)));
            zeros[best.ok_or_else(non_causal)?].push(*zr);
        }
        let sections = groups
            .iter()
            .zip(&zeros)
            .map(|(p, z)| section(p, z))
            .collect();
        Ok(Self {
            gain: zpk.gain,
            sections,
        })
    }

    /// One sample through the filter. RT-safe: yes.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let mut v = self.gain * x;
        for s in &mut self.sections {
            v = s.step(v);
        }
        v
    }

    /// The direct feedthrough: how much of this tick's input reaches this tick's output.
    pub fn feedthrough(&self) -> f64 {
        self.sections.iter().fold(self.gain, |g, s| g * s.b[0])
    }

    /// The output this tick would give for a zero input, from the past only (the state's
    /// contribution). `step(x) == feedthrough() * x + peek()`. RT-safe: yes.
    #[inline]
    pub fn peek(&self) -> f64 {
        let mut v = 0.0;
        for s in &self.sections {
            v = s.b[0] * v + s.s1;
        }
        v
    }

    /// Advances the state with input `x`, discarding the output (after a [`peek`]).
    ///
    /// [`peek`]: SosFilter::peek
    #[inline]
    pub fn commit(&mut self, x: f64) {
        self.step(x);
    }

    /// Returns the filter to rest.
    pub fn reset(&mut self) {
        for s in &mut self.sections {
            s.s1 = 0.0;
            s.s2 = 0.0;
        }
    }

    /// Sets the state as if the input `x` had been applied forever, and returns the output
    /// that state gives. Meaningful for a stable filter only.
    pub fn set_steady_state(&mut self, x: f64) -> f64 {
        let mut v = self.gain * x;
        for s in &mut self.sections {
            v = s.set_steady_state(v);
        }
        v
    }

    /// The gain at z = 1.
    pub fn dc_gain(&self) -> f64 {
        self.sections.iter().fold(self.gain, |g, s| g * s.dc_gain())
    }

    /// The value at a point `z` on (or off) the unit circle.
    pub fn eval(&self, z: Complex) -> Complex {
        let zi = z.recip();
        let mut v = Complex::real(self.gain);
        for s in &self.sections {
            let num = Complex::real(s.b[0]) + zi * (Complex::real(s.b[1]) + zi * s.b[2]);
            let den = Complex::real(1.0) + zi * (Complex::real(s.a[0]) + zi * s.a[1]);
            v = v * num / den;
        }
        v
    }

    /// True when every section is stable.
    pub fn is_stable(&self) -> bool {
        self.sections.iter().all(Biquad::is_stable)
    }

    /// The sections.
    pub fn sections(&self) -> &[Biquad] {
        &self.sections
    }

    /// The input gain.
    pub fn input_gain(&self) -> f64 {
        self.gain
    }

    /// True when every state is finite.
    pub fn is_finite(&self) -> bool {
        self.sections
            .iter()
            .all(|s| s.s1.is_finite() && s.s2.is_finite())
    }
}

fn max_abs(g: &[Complex]) -> f64 {
    g.iter().map(|c| c.abs()).fold(0.0, f64::max)
}

/// Conjugate pairs (adjacent, as `pair_conjugates` leaves them) and real roots.
fn split(roots: &[Complex]) -> (Vec<[Complex; 2]>, Vec<Complex>) {
    let mut pairs = Vec::new();
    let mut reals = Vec::new();
    let mut i = 0;
    while i < roots.len() {
        if roots[i].im != 0.0 && i + 1 < roots.len() {
            pairs.push([roots[i], roots[i + 1]]);
            i += 2;
        } else {
            reals.push(Complex::real(roots[i].re));
            i += 1;
        }
    }
    (pairs, reals)
}

fn section(poles: &[Complex], zeros: &[Complex]) -> Biquad {
    let quad = |r: &[Complex]| -> [f64; 3] {
        match r.len() {
            0 => [1.0, 0.0, 0.0],
            1 => [1.0, -r[0].re, 0.0],
            _ => [1.0, -(r[0] + r[1]).re, (r[0] * r[1]).re],
        }
    };
    let a = quad(poles);
    let q = quad(zeros);
    // With fewer zeros than poles, the numerator is delayed: z^-(np - nz).
    let shift = poles.len() - zeros.len();
    let mut b = [0.0; 3];
    b[shift..].copy_from_slice(&q[..3 - shift]);
    Biquad::new(b, [a[1], a[2]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{discretise, ContinuousTf, Discretisation};

    #[test]
    fn peek_and_commit_equal_step() {
        let tf = ContinuousTf::new(
            -0.158,
            vec![vec![1.0, 5.9e4], vec![1.0, 236.0], vec![1.0, 13.7]],
            vec![vec![1.0, 5.5e4], vec![1.0, 224.0], vec![1.0, 12.9]],
        )
        .unwrap();
        let z = discretise(&tf, Discretisation::Tustin, 50e-6).unwrap();
        let mut a = SosFilter::from_zpk(&z).unwrap();
        let mut b = a.clone();
        for k in 0..200 {
            let x = ((k * 37) % 11) as f64 - 5.0;
            let ya = a.step(x);
            let yb = b.feedthrough() * x + b.peek();
            b.commit(x);
            assert!((ya - yb).abs() <= 1e-12 * ya.abs().max(1.0));
        }
    }

    #[test]
    fn sections_reproduce_the_zpk_response() {
        let tf = ContinuousTf::new(
            163.0,
            vec![vec![1.0, 8e4], vec![1.0, 3876.0], vec![1.0, 54.0, 1.36e7]],
            vec![
                vec![1.0, 5e4],
                vec![1.0, 4137.0],
                vec![1.0, 0.001],
                vec![1.0, 519.0, 1.4e7],
            ],
        )
        .unwrap();
        let z = discretise(
            &tf,
            Discretisation::TustinPrewarp {
                prewarp_rad_s: 3688.0,
            },
            50e-6,
        )
        .unwrap();
        let f = SosFilter::from_zpk(&z).unwrap();
        assert!(f.is_stable());
        // Near the pole at 1 - 5e-8 the section form holds 1 - p to ~2e-9 relative (the
        // f64 spacing near 1 over 5e-8): the controller splits that pole out for this reason.
        for (w, tol) in [
            (1e-4, 1e-7),
            (0.3, 1e-10),
            (10.0, 1e-10),
            (3688.0, 1e-10),
            (2e4, 1e-10),
        ] {
            let p = Complex::unit(w * 50e-6);
            let (a, b) = (f.eval(p), z.eval(p));
            assert!((a - b).abs() < tol * b.abs(), "w={w}");
        }
        // The DC gain of K: 163 * 8e4*3876*1.36e7 / (5e4*4137*0.001*1.4e7).
        let k0 = 163.0 * 8e4 * 3876.0 * 1.36e7 / (5e4 * 4137.0 * 0.001 * 1.4e7);
        assert!((f.dc_gain() - k0).abs() < 1e-6 * k0);
    }

    #[test]
    fn zoh_of_the_paper_plant_pairs_into_sections() {
        // Regression (observer and control reports): the greedy pairing gave the real zero
        // to the resonant pole pair first and left the complex zero pair nowhere.
        let d = ContinuousTf::new(
            0.690e-6 * 5.752e-3,
            vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
            vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
        )
        .unwrap();
        for m in [Discretisation::Zoh, Discretisation::Tustin] {
            let z = discretise(&d, m, 50e-6).unwrap();
            let f = SosFilter::from_zpk(&z).unwrap();
            for w in [1.0, 3688.0, 3e4] {
                let p = Complex::unit(w * 50e-6);
                assert!(
                    (f.eval(p) - z.eval(p)).abs() < 1e-9 * z.eval(p).abs(),
                    "{m:?} w={w}"
                );
            }
        }
    }

    #[test]
    fn steady_state_holds_its_output() {
        let tf = ContinuousTf::new(1.0, vec![vec![1.0, 2.0]], vec![vec![1.0, 3.0, 50.0]]).unwrap();
        let z = discretise(&tf, Discretisation::Tustin, 1e-3).unwrap();
        let mut f = SosFilter::from_zpk(&z).unwrap();
        let y0 = f.set_steady_state(2.5);
        assert!((y0 - 2.5 * 2.0 / 50.0).abs() < 1e-13);
        for _ in 0..10 {
            assert!((f.step(2.5) - y0).abs() < 1e-13);
        }
    }

    #[test]
    fn zoh_matches_the_step_invariance() {
        // The ZOH discretisation reproduces the continuous step response at the samples.
        // For 1/((s+1)(s+2)) the step response is 1/2 - e^-t + e^-2t / 2.
        let tf = ContinuousTf::new(1.0, vec![], vec![vec![1.0, 1.0], vec![1.0, 2.0]]).unwrap();
        let ts = 0.1;
        let z = discretise(&tf, Discretisation::Zoh, ts).unwrap();
        let mut f = SosFilter::from_zpk(&z).unwrap();
        for k in 1..=50 {
            let y = f.step(1.0);
            // Output at sample k reflects inputs up to k-1 (strictly proper): t = (k-1) ts.
            let t = (k - 1) as f64 * ts;
            let exact = 0.5 - (-t).exp() + 0.5 * (-2.0 * t).exp();
            assert!((y - exact).abs() < 1e-13, "k={k}: {y} vs {exact}");
        }
    }
}
