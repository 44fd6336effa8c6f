//! Continuous and discrete transfer functions, and the conversion between them.
#![allow(clippy::needless_range_loop)] // index loops read as the matrix formulas they code

use crate::mat::{balance, solve_shifted, Mat};
use crate::poly::pair_conjugates;
use crate::{Complex, DspError, Poly};

/// A continuous transfer function in the form the paper prints: a gain times products of
/// real polynomial factors in s, each factor highest power first.
///
/// ```
/// use selfsense_dsp::ContinuousTf;
/// // 2 (s + 3) / (s^2 + 4 s + 5)
/// let g = ContinuousTf::new(2.0, vec![vec![1.0, 3.0]], vec![vec![1.0, 4.0, 5.0]]).unwrap();
/// assert!((g.dc_gain() - 1.2).abs() < 1e-15);
/// ```
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContinuousTf {
    /// The leading gain.
    pub gain: f64,
    /// Numerator factors.
    pub num: Vec<Vec<f64>>,
    /// Denominator factors.
    pub den: Vec<Vec<f64>>,
}

impl ContinuousTf {
    /// A transfer function from its gain and factors; checks that every coefficient is
    /// finite, that no factor is empty or has a zero leading coefficient, and that it is
    /// proper.
    pub fn new(gain: f64, num: Vec<Vec<f64>>, den: Vec<Vec<f64>>) -> Result<Self, DspError> {
        let tf = Self { gain, num, den };
        tf.validate()?;
        Ok(tf)
    }

    /// A constant gain.
    pub fn constant(gain: f64) -> Self {
        Self {
            gain,
            num: Vec::new(),
            den: Vec::new(),
        }
    }

    /// From expanded numerator and denominator polynomials.
    pub fn from_poly(num: Vec<f64>, den: Vec<f64>) -> Result<Self, DspError> {
        Self::new(1.0, vec![num], vec![den])
    }

    /// Checks the invariants [`ContinuousTf::new`] enforces.
    pub fn validate(&self) -> Result<(), DspError> {
        if !self.gain.is_finite() {
            return Err(DspError::NotFinite("gain"));
        }
        for (side, factors) in [("num", &self.num), ("den", &self.den)] {
            for (i, f) in factors.iter().enumerate() {
                if f.is_empty() {
                    return Err(DspError::EmptyFactor { side, index: i });
                }
                if f.iter().any(|c| !c.is_finite()) {
                    return Err(DspError::NotFinite("factor coefficient"));
                }
                if f[0] == 0.0 {
                    return Err(DspError::ZeroLeadingCoefficient { side, index: i });
                }
            }
        }
        if self.numerator().degree() > self.denominator().degree() {
            return Err(DspError::Improper {
                num_degree: self.numerator().degree(),
                den_degree: self.denominator().degree(),
            });
        }
        Ok(())
    }

    /// The expanded numerator, gain included.
    pub fn numerator(&self) -> Poly {
        self.num
            .iter()
            .fold(Poly(vec![self.gain]), |acc, f| acc.mul(&Poly(f.clone())))
    }

    /// The expanded denominator.
    pub fn denominator(&self) -> Poly {
        self.den
            .iter()
            .fold(Poly::one(), |acc, f| acc.mul(&Poly(f.clone())))
    }

    /// The zeros (roots of every numerator factor).
    pub fn zeros(&self) -> Result<Vec<Complex>, DspError> {
        roots_of_factors(&self.num)
    }

    /// The poles (roots of every denominator factor).
    pub fn poles(&self) -> Result<Vec<Complex>, DspError> {
        roots_of_factors(&self.den)
    }

    /// The gain of the monic form: `gain * prod(lead num) / prod(lead den)`.
    pub fn root_gain(&self) -> f64 {
        let ln: f64 = self.num.iter().map(|f| f[0]).product();
        let ld: f64 = self.den.iter().map(|f| f[0]).product();
        self.gain * ln / ld
    }

    /// The value at a complex frequency `s`.
    pub fn eval(&self, s: Complex) -> Complex {
        let mut v = Complex::real(self.gain);
        for f in &self.num {
            v = v * Poly(f.clone()).eval(s);
        }
        for f in &self.den {
            v = v / Poly(f.clone()).eval(s);
        }
        v
    }

    /// The gain at s = 0 (infinite for a pole at the origin).
    pub fn dc_gain(&self) -> f64 {
        self.numerator().eval_real(0.0) / self.denominator().eval_real(0.0)
    }

    /// The limit at s -> infinity (0 when strictly proper).
    pub fn hf_gain(&self) -> f64 {
        let n = self.numerator().trimmed();
        let d = self.denominator().trimmed();
        if n.degree() < d.degree() {
            0.0
        } else {
            n.0[0] / d.0[0]
        }
    }

    /// True when every pole has a negative real part.
    pub fn is_stable(&self) -> Result<bool, DspError> {
        Ok(self.poles()?.iter().all(|p| p.re < 0.0))
    }
}

fn roots_of_factors(factors: &[Vec<f64>]) -> Result<Vec<Complex>, DspError> {
    let mut out = Vec::new();
    for f in factors {
        out.extend(Poly(f.clone()).roots()?);
    }
    Ok(pair_conjugates(out))
}

/// How a continuous filter becomes a discrete one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Discretisation {
    /// Zero-order hold on the input (exact for piecewise-constant inputs).
    Zoh,
    /// The bilinear transform, s = (2/Ts)(z-1)/(z+1).
    Tustin,
    /// The bilinear transform prewarped so the response is exact at `prewarp_rad_s`.
    TustinPrewarp {
        /// The frequency where the discrete and continuous responses agree, rad/s.
        prewarp_rad_s: f64,
    },
}

impl Discretisation {
    /// From the config's method name (`"zoh"`, `"tustin"`, `"tustin-prewarp"`) and the
    /// prewarp frequency (required by, and only allowed with, `"tustin-prewarp"`).
    pub fn parse(name: &str, prewarp_rad_s: Option<f64>) -> Result<Self, DspError> {
        match (name, prewarp_rad_s) {
            ("zoh", None) => Ok(Self::Zoh),
            ("tustin", None) => Ok(Self::Tustin),
            ("tustin-prewarp", Some(w)) if w.is_finite() && w > 0.0 => {
                Ok(Self::TustinPrewarp { prewarp_rad_s: w })
            }
            ("tustin-prewarp", Some(w)) => Err(DspError::BadPrewarp(w)),
            ("tustin-prewarp", None) => Err(DspError::MissingPrewarp),
            ("zoh" | "tustin", Some(_)) => Err(DspError::UnexpectedPrewarp(name.to_owned())),
            (other, _) => Err(DspError::UnknownMethod(other.to_owned())),
        }
    }
}

/// A discrete transfer function in pole-zero-gain form,
/// `H(z) = gain * prod(z - zeros) / prod(z - poles)`, with no more zeros than poles.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteZpk {
    /// The gain.
    pub gain: f64,
    /// The zeros, conjugate pairs adjacent.
    pub zeros: Vec<Complex>,
    /// The poles, conjugate pairs adjacent.
    pub poles: Vec<Complex>,
}

impl DiscreteZpk {
    /// The value at a point `z`.
    pub fn eval(&self, z: Complex) -> Complex {
        let mut v = Complex::real(self.gain);
        for q in &self.zeros {
            v = v * (z - *q);
        }
        for p in &self.poles {
            v = v / (z - *p);
        }
        v
    }

    /// The gain at z = 1.
    pub fn dc_gain(&self) -> f64 {
        self.eval(Complex::real(1.0)).re
    }

    /// True when every pole is strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        self.poles.iter().all(|p| p.abs() < 1.0)
    }

    /// The largest pole modulus (the spectral radius).
    pub fn spectral_radius(&self) -> f64 {
        self.poles.iter().map(|p| p.abs()).fold(0.0, f64::max)
    }

    /// The expanded form in powers of z^-1.
    pub fn to_tf(&self) -> DiscreteTf {
        let n = self.poles.len();
        let a = Poly::from_roots(&self.poles).0;
        let zb = Poly::from_roots(&self.zeros).scale(self.gain).0;
        let mut b = vec![0.0; n + 1 - zb.len()];
        b.extend(zb);
        DiscreteTf { b, a }
    }
}

/// A discrete transfer function `B(z^-1) / A(z^-1)`, coefficients of increasing powers of
/// z^-1, `a[0] = 1`, `b.len() == a.len()`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteTf {
    /// Numerator coefficients.
    pub b: Vec<f64>,
    /// Denominator coefficients, `a[0] = 1`.
    pub a: Vec<f64>,
}

impl DiscreteTf {
    /// The value at a point `z`.
    pub fn eval(&self, z: Complex) -> Complex {
        let zi = z.recip();
        let horner = |c: &[f64]| {
            c.iter()
                .rev()
                .fold(Complex::default(), |acc, v| acc * zi + Complex::real(*v))
        };
        horner(&self.b) / horner(&self.a)
    }
}

/// Converts a continuous transfer function to a discrete one with sample period `ts_s`.
pub fn discretise(
    tf: &ContinuousTf,
    method: Discretisation,
    ts_s: f64,
) -> Result<DiscreteZpk, DspError> {
    tf.validate()?;
    if !(ts_s.is_finite() && ts_s > 0.0) {
        return Err(DspError::BadSamplePeriod(ts_s));
    }
    match method {
        Discretisation::Zoh => zoh(tf, ts_s),
        Discretisation::Tustin => bilinear(tf, 2.0 / ts_s),
        Discretisation::TustinPrewarp { prewarp_rad_s: w } => {
            let half = w * ts_s / 2.0;
            if half >= core::f64::consts::FRAC_PI_2 {
                return Err(DspError::BadPrewarp(w));
            }
            bilinear(tf, w / half.tan())
        }
    }
}

/// s = c (z - 1) / (z + 1): roots map exactly, z = (c + r) / (c - r).
fn bilinear(tf: &ContinuousTf, c: f64) -> Result<DiscreteZpk, DspError> {
    let zs = tf.zeros()?;
    let ps = tf.poles()?;
    let map = |r: &Complex| -> Result<Complex, DspError> {
        let d = Complex::real(c) - *r;
        if d.abs() == 0.0 {
            return Err(DspError::RootAtBilinearPole(r.re));
        }
        Ok((Complex::real(c) + *r) / d)
    };
    let mut zeros = zs.iter().map(map).collect::<Result<Vec<_>, _>>()?;
    // The products over conjugate pairs are real.
    let gain = tf.root_gain() * pair_product(&zs, c) / pair_product(&ps, c);
    for _ in zs.len()..ps.len() {
        zeros.push(Complex::real(-1.0));
    }
    let poles = ps.iter().map(map).collect::<Result<Vec<_>, _>>()?;
    Ok(DiscreteZpk {
        gain,
        zeros: pair_conjugates(zeros),
        poles: pair_conjugates(poles),
    })
}

/// `prod (c - r)` over roots whose conjugates are present: a real number.
fn pair_product(roots: &[Complex], c: f64) -> f64 {
    roots
        .iter()
        .fold(Complex::real(1.0), |acc, r| acc * (Complex::real(c) - *r))
        .re
}

/// Zero-order hold through a balanced companion realisation and the matrix exponential;
/// the discrete poles are `e^(p Ts)` exactly, the numerator is interpolated on a circle of
/// radius 2 (away from every stable pole) and its roots are the discrete zeros.
fn zoh(tf: &ContinuousTf, ts: f64) -> Result<DiscreteZpk, DspError> {
    let num = tf.numerator().trimmed();
    let den = tf.denominator().trimmed();
    let n = den.degree();
    let lead = den.0[0];
    let den_m: Vec<f64> = den.0.iter().map(|c| c / lead).collect();
    let mut num_m: Vec<f64> = vec![0.0; n + 1 - num.0.len()];
    num_m.extend(num.0.iter().map(|c| c / lead));
    let d = num_m[0];
    let ps = tf.poles()?;
    if n == 0 {
        return Ok(DiscreteZpk {
            gain: d,
            zeros: Vec::new(),
            poles: Vec::new(),
        });
    }
    // Controllable canonical form: x' = A x + B u, y = C x + D u.
    let mut a = Mat::zeros(n, n);
    for j in 0..n {
        a[(0, j)] = -den_m[j + 1];
    }
    for i in 1..n {
        a[(i, i - 1)] = 1.0;
    }
    let mut b = vec![0.0; n];
    b[0] = 1.0;
    let c: Vec<f64> = (0..n).map(|j| num_m[j + 1] - d * den_m[j + 1]).collect();
    let (ab, dg) = balance(&a);
    // After A' = D^-1 A D: B' = D^-1 B, C' = C D.
    let bb: Vec<f64> = b.iter().zip(&dg).map(|(v, s)| v / s).collect();
    let cb: Vec<f64> = c.iter().zip(&dg).map(|(v, s)| v * s).collect();
    // Augmented exponential [[A, B], [0, 0]] * ts gives Ad and Bd together.
    let mut m = Mat::zeros(n + 1, n + 1);
    for i in 0..n {
        for j in 0..n {
            m[(i, j)] = ab[(i, j)] * ts;
        }
        m[(i, n)] = bb[i] * ts;
    }
    let e = m.exp();
    let ad = e.view((0, 0), (n, n)).into_owned();
    let bd: Vec<f64> = (0..n).map(|i| e[(i, n)]).collect();
    let zpoles: Vec<Complex> = ps.iter().map(|p| (*p * ts).exp()).collect();
    // N(z) = H(z) prod(z - p_d), degree <= n, interpolated at z_j = rho w^j.
    let rho = 2.0;
    let m_pts = n + 1;
    let mut vals = Vec::with_capacity(m_pts);
    for j in 0..m_pts {
        let z = Complex::unit(2.0 * core::f64::consts::PI * j as f64 / m_pts as f64) * rho;
        let x = solve_shifted(&ad, z, &bd).ok_or(DspError::SingularResolvent)?;
        let mut h = Complex::real(d);
        for (ci, xi) in cb.iter().zip(&x) {
            h = h + *xi * *ci;
        }
        let mut den_z = Complex::real(1.0);
        for p in &zpoles {
            den_z = den_z * (z - *p);
        }
        vals.push(h * den_z);
    }
    // Coefficient of z^k: (1/m) sum_j N(z_j) w^(-jk) / rho^k.
    let mut coef_by_power = vec![0.0; m_pts];
    for (k, ck) in coef_by_power.iter_mut().enumerate() {
        let mut acc = Complex::default();
        for (j, v) in vals.iter().enumerate() {
            acc = acc
                + *v * Complex::unit(-2.0 * core::f64::consts::PI * (j * k) as f64 / m_pts as f64);
        }
        *ck = acc.re / m_pts as f64 / rho.powi(k as i32);
    }
    if d == 0.0 {
        coef_by_power[n] = 0.0;
    }
    let scale = coef_by_power.iter().fold(0.0_f64, |m, c| m.max(c.abs()));
    let mut hi = n;
    while hi > 0 && coef_by_power[hi].abs() <= 1e-13 * scale {
        hi -= 1;
    }
    let numz = Poly(coef_by_power[..=hi].iter().rev().copied().collect());
    let zeros = numz.roots()?;
    Ok(DiscreteZpk {
        gain: numz.0[0],
        zeros,
        poles: pair_conjugates(zpoles),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_d() -> ContinuousTf {
        ContinuousTf::new(
            5.752e-3,
            vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
            vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
        )
        .unwrap()
    }

    #[test]
    fn paper_dynamics_dc_gain() {
        // docs/model.md section 2: D(0) = 0.99929 with the rounded coefficients.
        assert!((paper_d().dc_gain() - 0.99929).abs() < 5e-6);
    }

    #[test]
    fn tustin_and_zoh_keep_the_dc_gain() {
        let d = paper_d();
        for m in [
            Discretisation::Zoh,
            Discretisation::Tustin,
            Discretisation::TustinPrewarp {
                prewarp_rad_s: 3688.0,
            },
        ] {
            let z = discretise(&d, m, 50e-6).unwrap();
            assert!(z.is_stable());
            assert!(
                (z.dc_gain() - d.dc_gain()).abs() < 1e-10,
                "{m:?}: {}",
                z.dc_gain()
            );
        }
    }

    #[test]
    fn prewarped_tustin_is_exact_at_the_prewarp_frequency() {
        let d = paper_d();
        let w = 3688.0;
        let ts = 50e-6;
        let z = discretise(&d, Discretisation::TustinPrewarp { prewarp_rad_s: w }, ts).unwrap();
        let hd = z.eval(Complex::unit(w * ts));
        let hc = d.eval(Complex::new(0.0, w));
        assert!((hd - hc).abs() < 1e-9 * hc.abs());
    }

    #[test]
    fn zoh_of_a_first_order_lag_is_exact() {
        // a / (s + a) -> (1 - e^-aT) / (z - e^-aT)
        let a = 1234.0;
        let ts = 50e-6;
        let tf = ContinuousTf::new(a, vec![], vec![vec![1.0, a]]).unwrap();
        let z = discretise(&tf, Discretisation::Zoh, ts).unwrap();
        let p = (-a * ts).exp();
        assert!(z.zeros.is_empty());
        assert!((z.poles[0].re - p).abs() < 1e-15);
        assert!((z.gain - (1.0 - p)).abs() < 1e-14);
    }
}
