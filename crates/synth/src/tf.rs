//! Transfer functions in the config's factored form and their state-space realisation.

use nalgebra::Complex;
use selfsense_dsp::Poly;

use crate::linalg::Mat;
use crate::ss::StateSpace;
use crate::SynthError;

/// A SISO transfer function `gain * prod(num[i](s)) / prod(den[j](s))`, each factor a real
/// polynomial in s listed highest power first: the form of the config files
/// (`gain = 2.0, num = [[1.0, 3.0]], den = [[1.0, 4.0, 5.0]]` is 2 (s + 3) / (s^2 + 4 s + 5)).
/// The workspace's one transfer-function type, `selfsense_dsp::ContinuousTf`; what synthesis
/// adds to it is [`TfExt`].
pub use selfsense_dsp::ContinuousTf as Tf;

/// `gain * prod(num) / prod(den)`, unchecked: [`TfExt::check`] validates where it is used.
pub fn tf(gain: f64, num: Vec<Vec<f64>>, den: Vec<Vec<f64>>) -> Tf {
    Tf { gain, num, den }
}

/// Evaluates a polynomial (highest power first) at a complex point (Horner).
pub fn poly_eval(p: &[f64], s: Complex<f64>) -> Complex<f64> {
    p.iter().fold(Complex::new(0.0, 0.0), |acc, &c| {
        acc * s + Complex::new(c, 0.0)
    })
}

/// Strips leading zeros of a polynomial.
fn trim(p: &[f64]) -> &[f64] {
    let k = p.iter().position(|&c| c != 0.0).unwrap_or(p.len());
    &p[k..]
}

/// Roots of a real polynomial (highest power first, leading zeros stripped): the
/// workspace's one root finder, `selfsense_dsp::Poly::roots` (closed forms to degree 2, then
/// Aberth-Ehrlich with a Newton polish). NaN roots for a polynomial that is not finite.
pub fn poly_roots(p: &[f64]) -> Vec<Complex<f64>> {
    let p = trim(p);
    match selfsense_dsp::Poly(p.to_vec()).roots() {
        Ok(r) => r.iter().map(|z| Complex::new(z.re, z.im)).collect(),
        Err(_) => vec![Complex::new(f64::NAN, f64::NAN); p.len().saturating_sub(1)],
    }
}

/// What synthesis needs of a transfer function beyond `selfsense_dsp`'s: evaluation and
/// roots in nalgebra's complex type, its checks with synthesis errors, the balanced
/// state-space realisation.
pub trait TfExt {
    /// Value at a complex frequency s.
    fn eval_at(&self, s: Complex<f64>) -> Complex<f64>;
    /// Zeros (roots of the numerator factors).
    fn zero_roots(&self) -> Vec<Complex<f64>>;
    /// Poles (roots of the denominator factors).
    fn pole_roots(&self) -> Vec<Complex<f64>>;
    /// Degree of the numerator and the denominator.
    fn degrees(&self) -> (usize, usize);
    /// Checks the coefficients are finite, the factors non-zero and the function proper.
    fn check(&self, what: &'static str) -> Result<(), SynthError>;
    /// A minimal, well-scaled state-space realisation: a cascade of first- and second-order
    /// sections (each real pole or complex pair with the zeros closest to it), then diagonal
    /// balancing.
    fn to_state_space(&self) -> Result<StateSpace, SynthError>;
}

impl TfExt for Tf {
    fn eval_at(&self, s: Complex<f64>) -> Complex<f64> {
        let n = self
            .num
            .iter()
            .fold(Complex::new(self.gain, 0.0), |acc, f| acc * poly_eval(f, s));
        let d = self
            .den
            .iter()
            .fold(Complex::new(1.0, 0.0), |acc, f| acc * poly_eval(f, s));
        n / d
    }

    fn zero_roots(&self) -> Vec<Complex<f64>> {
        self.num.iter().flat_map(|f| poly_roots(f)).collect()
    }

    fn pole_roots(&self) -> Vec<Complex<f64>> {
        self.den.iter().flat_map(|f| poly_roots(f)).collect()
    }

    fn degrees(&self) -> (usize, usize) {
        let deg = |fs: &[Vec<f64>]| {
            fs.iter()
                .map(|f| trim(f).len().saturating_sub(1))
                .sum::<usize>()
        };
        (deg(&self.num), deg(&self.den))
    }

    fn check(&self, what: &'static str) -> Result<(), SynthError> {
        let bad = |reason: String| SynthError::InvalidTf { what, reason };
        if !self.gain.is_finite() || self.gain == 0.0 {
            return Err(bad(format!(
                "gain {} must be finite and non-zero",
                self.gain
            )));
        }
        for (name, fs) in [("num", &self.num), ("den", &self.den)] {
            for (i, f) in fs.iter().enumerate() {
                if f.iter().any(|c| !c.is_finite()) {
                    return Err(bad(format!("{name}[{i}] has a non-finite coefficient")));
                }
                if trim(f).is_empty() {
                    return Err(bad(format!("{name}[{i}] is the zero polynomial")));
                }
            }
        }
        let (nz, np) = self.degrees();
        if nz > np {
            return Err(bad(format!(
                "improper: numerator degree {nz} > denominator degree {np}"
            )));
        }
        Ok(())
    }

    fn to_state_space(&self) -> Result<StateSpace, SynthError> {
        self.check("transfer function")?;
        let poles = self.pole_roots();
        let zeros = self.zero_roots();
        let k = leading(self);
        let sections = group_sections(&poles, &zeros);
        let mut sys = StateSpace::gain(k);
        for (den, num) in sections {
            sys = section_ss(&num, &den).series_after(&sys);
        }
        sys.balance();
        Ok(sys)
    }
}

/// The leading coefficient ratio: gain * prod(lead num) / prod(lead den), leading zeros
/// of a factor skipped.
fn leading(tf: &Tf) -> f64 {
    let lead = |fs: &[Vec<f64>]| {
        fs.iter()
            .map(|f| trim(f).first().copied().unwrap_or(0.0))
            .product::<f64>()
    };
    tf.gain * lead(&tf.num) / lead(&tf.den)
}

/// The factored form of real first- and second-order monic factors from poles, zeros and a
/// leading gain (the high-frequency coefficient).
pub fn from_roots(gain: f64, zeros: &[Complex<f64>], poles: &[Complex<f64>]) -> Tf {
    tf(gain, real_factors(zeros), real_factors(poles))
}

/// Monic real factors: [1, -2 Re, |z|^2] for each complex pair, [1, -z] for each real root.
pub fn real_factors(roots: &[Complex<f64>]) -> Vec<Vec<f64>> {
    let (reals, pairs) = split_roots(roots);
    let mut out: Vec<(f64, Vec<f64>)> = Vec::new();
    for z in pairs {
        out.push((z.norm(), vec![1.0, -2.0 * z.re, z.norm_sqr()]));
    }
    for r in reals {
        out.push((r.abs(), vec![1.0, -r]));
    }
    // Fast factors first, as the paper prints them.
    out.sort_by(|a, b| b.0.total_cmp(&a.0));
    out.into_iter().map(|(_, f)| f).collect()
}

/// Splits roots into real ones and complex pairs (one representative with Im > 0 per pair).
pub fn split_roots(roots: &[Complex<f64>]) -> (Vec<f64>, Vec<Complex<f64>>) {
    let mut reals = Vec::new();
    let mut pos = Vec::new();
    let mut neg = Vec::new();
    for z in roots {
        if z.im.abs() <= 1e-9 * z.norm().max(1e-300) {
            reals.push(z.re);
        } else if z.im > 0.0 {
            pos.push(*z);
        } else {
            neg.push(*z);
        }
    }
    // Pair each upper root with the nearest lower conjugate; unmatched ones become real.
    let mut pairs = Vec::new();
    for z in pos {
        let best = neg
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1.conj() - z).norm().total_cmp(&(b.1.conj() - z).norm()))
            .map(|(i, _)| i);
        match best {
            Some(i) => {
                let w = neg.remove(i);
                pairs.push(Complex::new(0.5 * (z.re + w.re), 0.5 * (z.im - w.im)));
            }
            None => reals.push(z.re),
        }
    }
    reals.extend(neg.iter().map(|z| z.re));
    (reals, pairs)
}

/// Groups poles into first/second-order sections and assigns the zeros to them.
/// Returns (den, num) monic polynomials per section.
fn group_sections(poles: &[Complex<f64>], zeros: &[Complex<f64>]) -> Vec<(Vec<f64>, Vec<f64>)> {
    let (mut preal, ppairs) = split_roots(poles);
    let (zreal, zpairs) = split_roots(zeros);
    preal.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Section: (den, capacity, zeros assigned (num poly), natural frequency)
    struct Sec {
        den: Vec<f64>,
        cap: usize,
        num: Vec<f64>,
        w: f64,
    }
    let mut secs: Vec<Sec> = ppairs
        .iter()
        .map(|p| Sec {
            den: vec![1.0, -2.0 * p.re, p.norm_sqr()],
            cap: 2,
            num: vec![1.0],
            w: p.norm(),
        })
        .collect();
    // More complex zero pairs than complex pole sections: merge real poles pairwise.
    let need = zpairs.len().saturating_sub(secs.len());
    let mut merged = 0;
    while merged < need && preal.len() >= 2 {
        let a = preal.remove(0);
        let b = preal.remove(0);
        secs.push(Sec {
            den: vec![1.0, -(a + b), a * b],
            cap: 2,
            num: vec![1.0],
            w: (a * b).abs().sqrt(),
        });
        merged += 1;
    }
    for p in &preal {
        secs.push(Sec {
            den: vec![1.0, -p],
            cap: 1,
            num: vec![1.0],
            w: p.abs(),
        });
    }
    let lw = |x: f64| x.abs().max(1e-300).ln();
    for z in &zpairs {
        let best = secs
            .iter()
            .enumerate()
            .filter(|(_, s)| s.cap == 2 && s.num.len() == 1)
            .min_by(|a, b| {
                (lw(a.1.w) - lw(z.norm()))
                    .abs()
                    .total_cmp(&(lw(b.1.w) - lw(z.norm())).abs())
            })
            .map(|(i, _)| i);
        if let Some(i) = best {
            secs[i].num = vec![1.0, -2.0 * z.re, z.norm_sqr()];
            secs[i].cap = 0;
        }
    }
    for z in &zreal {
        let best = secs
            .iter()
            .enumerate()
            .filter(|(_, s)| s.cap > 0)
            .min_by(|a, b| {
                (lw(a.1.w) - lw(*z))
                    .abs()
                    .total_cmp(&(lw(b.1.w) - lw(*z)).abs())
            })
            .map(|(i, _)| i);
        if let Some(i) = best {
            secs[i].num = Poly(std::mem::take(&mut secs[i].num))
                .mul(&Poly(vec![1.0, -z]))
                .0;
            secs[i].cap -= 1;
        }
    }
    secs.into_iter().map(|s| (s.den, s.num)).collect()
}

/// Realisation of a monic section num(s)/den(s), deg num <= deg den <= 2.
fn section_ss(num: &[f64], den: &[f64]) -> StateSpace {
    let n = den.len() - 1;
    let mut b = vec![0.0; n + 1];
    let off = n + 1 - num.len();
    b[off..].copy_from_slice(num);
    let d = b[0];
    // Strictly proper remainder r(s) = num - d den, coefficients of s^(n-1) .. s^0.
    let r: Vec<f64> = (1..=n).map(|i| b[i] - d * den[i]).collect();
    let mut a = Mat::zeros(n, n);
    for j in 0..n {
        a[(0, j)] = -den[j + 1];
    }
    for i in 1..n {
        a[(i, i - 1)] = 1.0;
    }
    let mut bm = Mat::zeros(n, 1);
    bm[(0, 0)] = 1.0;
    let cm = Mat::from_row_slice(1, n, &r);
    StateSpace {
        a,
        b: bm,
        c: cm,
        d: Mat::from_element(1, 1, d),
    }
}

impl StateSpace {
    /// The factored transfer function (real first/second-order monic factors). Here, beside
    /// [`TfExt::to_state_space`], so that the state-space module needs no transfer functions.
    pub fn to_tf(&self) -> Tf {
        let (_, lead) = self.relative_degree();
        from_roots(lead, &self.zeros_siso(), &self.poles())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_d() -> Tf {
        tf(
            5.752e-3,
            vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
            vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
        )
    }

    #[test]
    fn dc_gain_of_paper_dynamics() {
        // docs/model.md section 2: D(0) = 0.99929 with the rounded coefficients.
        let d = paper_d().eval_at(Complex::new(0.0, 0.0)).re;
        assert!((d - 0.99929).abs() < 5e-6, "{d}");
    }

    #[test]
    fn state_space_matches_tf_over_frequency() {
        let g_tf = paper_d();
        let ss = g_tf.to_state_space().expect("ss");
        assert_eq!(ss.order(), 3);
        for w in [0.0, 1.0, 100.0, 3688.0, 2e4, 1e6] {
            let s = Complex::new(0.0, w);
            let a = g_tf.eval_at(s);
            let b = ss.eval_siso(s).expect("eval");
            assert!((a - b).norm() <= 1e-10 * a.norm(), "w = {w}: {a} vs {b}");
        }
    }

    #[test]
    fn roots_and_factors_round_trip() {
        let g_tf = crate::paper_controller();
        let back = from_roots(163.0, &g_tf.zero_roots(), &g_tf.pole_roots());
        assert_eq!(back.num.len(), 3);
        assert_eq!(back.den.len(), 4);
        for w in [1e-4, 1.0, 3688.0, 1e5] {
            let s = Complex::new(0.0, w);
            assert!((g_tf.eval_at(s) - back.eval_at(s)).norm() < 1e-9 * g_tf.eval_at(s).norm());
        }
    }

    #[test]
    fn improper_is_rejected() {
        let g_tf = tf(1.0, vec![vec![1.0, 0.0, 1.0]], vec![vec![1.0, 1.0]]);
        assert!(matches!(
            g_tf.to_state_space(),
            Err(SynthError::InvalidTf { .. })
        ));
    }

    #[test]
    fn zeros_of_strictly_proper_and_biproper() {
        // (s + 2)(s + 5) / ((s + 1)(s + 3)(s + 4)): relative degree 1.
        let g_tf = tf(
            3.0,
            vec![vec![1.0, 2.0], vec![1.0, 5.0]],
            vec![vec![1.0, 1.0], vec![1.0, 3.0], vec![1.0, 4.0]],
        );
        let ss = g_tf.to_state_space().expect("ss");
        let mut z: Vec<f64> = ss.zeros_siso().iter().map(|z| z.re).collect();
        z.sort_by(f64::total_cmp);
        assert_eq!(z.len(), 2);
        assert!(
            (z[0] + 5.0).abs() < 1e-9 && (z[1] + 2.0).abs() < 1e-9,
            "{z:?}"
        );
        assert!((ss.relative_degree().1 - 3.0).abs() < 1e-12);
        // Relative degree 2: 1 / ((s + 1)(s^2 + s + 1)) * (s - 7).
        let g_tf2 = tf(
            -2.0,
            vec![vec![1.0, -7.0]],
            vec![vec![1.0, 1.0], vec![1.0, 1.0, 1.0], vec![1.0, 10.0]],
        );
        let ss2 = g_tf2.to_state_space().expect("ss");
        let z2 = ss2.zeros_siso();
        assert_eq!(z2.len(), 1);
        assert!((z2[0].re - 7.0).abs() < 1e-8, "{z2:?}");
        let (r, lead) = ss2.relative_degree();
        assert_eq!(r, 3);
        assert!((lead + 2.0).abs() < 1e-12);
    }
}
