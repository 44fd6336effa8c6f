//! The paper's H-infinity controller K(s) (Eq. 40), realised in sections with the
//! near-integrator split out.

use selfsense_dsp::{
    discretise, Complex, ContinuousTf, Discretisation, FirstOrderSection, SosFilter,
};

use crate::error::{sample_period, ControlError};
use crate::integrator::TrackingIntegrator;
use crate::stability::{first_order, mul};
use crate::{Controller, VoltageLimits};

/// The paper's K(s) (Eq. 40, the zero at -3876 as printed), tracking error in metres to
/// volts: the `[controller]` of `config/paper-actuator.toml` (given there in V/um). For
/// tests, benchmarks and examples; a bench loads its controller from its model file.
pub fn paper_k() -> ContinuousTf {
    ContinuousTf::new(
        163.0e6,
        vec![vec![1.0, 8e4], vec![1.0, 3876.0], vec![1.0, 54.0, 1.36e7]],
        vec![
            vec![1.0, 5e4],
            vec![1.0, 4137.0],
            vec![1.0, 0.001],
            vec![1.0, 519.0, 1.4e7],
        ],
    )
    .expect("the paper's K is a valid transfer function")
}

/// The discretisation the paper model ships with for K: Tustin prewarped at the 3688 rad/s
/// resonance (the notch).
pub const PAPER_K_METHOD: Discretisation = Discretisation::TustinPrewarp {
    prewarp_rad_s: 3688.0,
};

/// A real pole of K(s) closer to the origin than this (rad/s) is split out as the
/// anti-windup integrator section.
pub const INTEGRATOR_SPLIT_RAD_S: f64 = 1.0;

/// A transfer function controller K(s), error (m) -> voltage (V), realised as
///
/// ```text
/// e --> [ biproper rest of K: second-order sections ] --x--> [ 1/(s + a) ] --> u
/// ```
///
/// - the real pole `-a` nearest the origin, when `a < INTEGRATOR_SPLIT_RAD_S` (the paper's
///   -0.001 rad/s), becomes a [`FirstOrderSection`] placed last, discretised with the same
///   method (Tustin: `s = c (z - 1)/(z + 1)` with the same prewarp constant `c`; ZOH:
///   `e^(-a Ts)`), in its `leak` form so that `1 - p` (5e-8 for the paper's K at 20 kHz)
///   keeps its full precision;
/// - its output is the voltage: its state follows the output clamped to the
///   [`VoltageLimits`] and is re-based on `applied_v` when the output stage limited the
///   last output, so it never winds up; the value returned is the unclamped wish, so that
///   the [`OutputStage`](crate::OutputStage) stays the one place that clamps (and flags);
/// - the rest of K (the paper's: biproper, order 4) runs as an [`SosFilter`] discretised
///   with the configured method.
///
/// Under Tustin (prewarped or not) the cascade is exactly the bilinear transform of K(s):
/// the bilinear map is applied root by root. Under ZOH it is the product of the ZOH of each
/// part, not the ZOH of K. Without a pole below the split frequency, the whole K runs as
/// sections (a stable K cannot wind up); bumpless start then uses an output offset.
///
/// Bumpless start: the sections at rest (zero output for a zero error) and the integrator
/// preset to the current voltage. The paper's integrator leaks by `leak` = 5e-8 per tick,
/// so with exactly zero error the output decays by 2e-6 V per tick at 40 V; in closed loop
/// a static error of u / K(0) (0.17 nm at 40 V) holds it. Measured on the paper's plant:
/// over the 100 ms after a switch at 40 V the voltage stays within 2.5e-4 V of 40 V.
#[derive(Debug, Clone)]
pub struct HinfController {
    rest: SosFilter,
    integrator: Option<TrackingIntegrator>,
    /// Output offset (only without an integrator section).
    offset_v: f64,
    ts_s: f64,
}

/// Bilinear constant of a Tustin method: `2/Ts`, or `w / tan(w Ts / 2)` prewarped.
fn bilinear_constant(method: Discretisation, ts_s: f64) -> Option<f64> {
    match method {
        Discretisation::Zoh => None,
        Discretisation::Tustin => Some(2.0 / ts_s),
        Discretisation::TustinPrewarp { prewarp_rad_s: w } => Some(w / (w * ts_s / 2.0).tan()),
    }
}

/// Polynomial factors, highest power first, of the monic polynomial with these roots
/// (conjugate pairs adjacent, as `ContinuousTf::poles` returns them).
fn factors_of(roots: &[Complex]) -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < roots.len() {
        let r = roots[i];
        if r.im != 0.0 && i + 1 < roots.len() {
            out.push(vec![1.0, -2.0 * r.re, r.re * r.re + r.im * r.im]);
            i += 2;
        } else {
            out.push(vec![1.0, -r.re]);
            i += 1;
        }
    }
    out
}

/// Splits K into (rest, a) with K = rest / (s + a), when K has a real pole `-a` with
/// `0 <= a < INTEGRATOR_SPLIT_RAD_S`.
fn split_integrator(k: &ContinuousTf) -> Result<(ContinuousTf, Option<f64>), ControlError> {
    let what = "controller K(s)";
    let poles = k.poles().map_err(ControlError::filter(what))?;
    let near = poles
        .iter()
        .filter(|p| p.im == 0.0 && p.re.abs() < INTEGRATOR_SPLIT_RAD_S)
        .min_by(|a, b| a.re.abs().total_cmp(&b.re.abs()))
        .copied();
    let Some(p0) = near else {
        return Ok((k.clone(), None));
    };
    if p0.re > 0.0 {
        return Err(ControlError::Unstable {
            what,
            detail: format!("real pole at s = {:e} rad/s", p0.re),
        });
    }
    let a = -p0.re;
    // Prefer removing a first-order factor given as such (the config's [1, 0.001]): the
    // other factors then stay exactly as written.
    let same = |f: &Vec<f64>| f.len() == 2 && (f[1] / f[0] - a).abs() <= 1e-12 * a.max(1e-300);
    let rest = if let Some(i) = k.den.iter().position(same) {
        let mut den = k.den.clone();
        let f = den.remove(i);
        ContinuousTf::new(k.gain / f[0], k.num.clone(), den)
    } else {
        let mut others = poles.clone();
        if let Some(i) = others.iter().position(|p| *p == p0) {
            others.remove(i);
        }
        let zeros = k.zeros().map_err(ControlError::filter(what))?;
        ContinuousTf::new(k.root_gain(), factors_of(&zeros), factors_of(&others))
    }
    .map_err(ControlError::filter(
        "controller K(s) without its integrator",
    ))?;
    Ok((rest, Some(a)))
}

impl HinfController {
    /// Realises `k_v_per_m` (V/m) at sample period `ts_s`. Fails when a coefficient is not
    /// finite, K is improper, K has a pole in the right half plane, or a discretised
    /// section is not stable. RT-safe: no.
    pub fn new(
        k_v_per_m: &ContinuousTf,
        method: Discretisation,
        ts_s: f64,
    ) -> Result<Self, ControlError> {
        let ts_s = sample_period(ts_s)?;
        k_v_per_m
            .validate()
            .map_err(ControlError::filter("controller K(s)"))?;
        let (rest_tf, a) = split_integrator(k_v_per_m)?;
        if let Some(p) = rest_tf
            .poles()
            .map_err(ControlError::filter("controller K(s)"))?
            .iter()
            .find(|p| p.re >= 0.0)
        {
            return Err(ControlError::Unstable {
                what: "controller K(s)",
                detail: format!("pole at s = {:e} {:+e}j rad/s", p.re, p.im),
            });
        }
        let zpk = discretise(&rest_tf, method, ts_s)
            .map_err(ControlError::filter("controller K(s), sections"))?;
        let rest =
            SosFilter::from_zpk(&zpk).map_err(ControlError::filter("controller K(s), sections"))?;
        if !rest.is_stable() {
            return Err(ControlError::Unstable {
                what: "discretised controller K(z), sections",
                detail: format!("spectral radius {}", zpk.spectral_radius()),
            });
        }
        let integrator = a.map(|a| {
            let sec = match bilinear_constant(method, ts_s) {
                Some(c) => FirstOrderSection::tustin_lag(1.0, a, c),
                None => {
                    // ZOH of 1/(s + a): (1 - e^-aT)/a z^-1 / (1 - e^-aT z^-1).
                    let leak = -(-a * ts_s).exp_m1();
                    let b1 = if a > 0.0 { leak / a } else { ts_s };
                    FirstOrderSection::with_leak([0.0, b1], leak)
                }
            };
            TrackingIntegrator::new(sec)
        });
        if let Some(i) = &integrator {
            let s = i.section();
            if !(s.leak >= 0.0 && s.leak < 2.0 && s.b.iter().all(|b| b.is_finite())) {
                return Err(ControlError::Unstable {
                    what: "discretised controller K(z), integrator section",
                    detail: format!("leak {}", s.leak),
                });
            }
        }
        Ok(Self {
            rest,
            integrator,
            offset_v: 0.0,
            ts_s,
        })
    }

    /// The biproper sections (everything but the integrator).
    pub fn sections(&self) -> &SosFilter {
        &self.rest
    }

    /// The split-out integrator section, if K has a pole below [`INTEGRATOR_SPLIT_RAD_S`].
    pub fn integrator(&self) -> Option<&FirstOrderSection> {
        self.integrator.as_ref().map(TrackingIntegrator::section)
    }

    /// The discrete frequency response (V/m) at a point `z`, of the whole cascade.
    pub fn eval(&self, z: Complex) -> Complex {
        let mut v = self.rest.eval(z);
        if let Some(i) = self.integrator() {
            let zi = z.recip();
            let num = Complex::real(i.b[0]) + zi * i.b[1];
            let den = Complex::real(1.0) - zi * (1.0 - i.leak);
            v = v * num / den;
        }
        v
    }

    /// The response at `w_rad_s` on the unit circle, `z = e^(j w Ts)`.
    pub fn frequency_response(&self, w_rad_s: f64) -> Complex {
        self.eval(Complex::unit(w_rad_s * self.ts_s))
    }

    /// The gain at z = 1 (V/m).
    pub fn dc_gain(&self) -> f64 {
        let i = self.integrator().map_or(1.0, FirstOrderSection::dc_gain);
        self.rest.dc_gain() * i
    }
}

impl Controller for HinfController {
    #[inline]
    fn step(&mut self, error_m: f64, applied_v: f64, limits: &VoltageLimits) -> f64 {
        if !error_m.is_finite() {
            return f64::NAN;
        }
        let (lo, hi) = limits.ordered();
        let x = self.rest.step(error_m);
        let u = match &mut self.integrator {
            Some(i) => {
                let u = i.step(x, applied_v, lo, hi);
                if !i.is_finite() {
                    f64::NAN
                } else {
                    u
                }
            }
            None => x + self.offset_v,
        };
        if !u.is_finite() || !self.rest.is_finite() {
            return crate::rebase_after_overflow(self, applied_v);
        }
        u
    }

    fn bumpless_start(&mut self, u_now_v: f64) {
        self.rest.reset();
        match &mut self.integrator {
            Some(i) => i.preset(u_now_v),
            None => self.offset_v = u_now_v,
        }
    }

    fn reset(&mut self) {
        self.rest.reset();
        if let Some(i) = &mut self.integrator {
            i.reset();
        }
        self.offset_v = 0.0;
    }

    fn transfer_function(&self) -> (Vec<f64>, Vec<f64>) {
        let sos = self.sections();
        let mut num = vec![sos.input_gain()];
        let mut den = vec![1.0];
        for b in sos.sections() {
            num = mul(&num, &b.b);
            den = mul(&den, &[1.0, b.a[0], b.a[1]]);
        }
        if let Some(i) = self.integrator() {
            let (n, d) = first_order(i);
            num = mul(&num, &n);
            den = mul(&den, &d);
        }
        (num, den)
    }

    fn name(&self) -> &'static str {
        "hinf"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 50e-6;

    const PREWARP: Discretisation = PAPER_K_METHOD;

    #[test]
    fn splits_the_paper_integrator_and_keeps_its_leak_precise() {
        let k = HinfController::new(&paper_k(), PREWARP, TS).unwrap();
        let i = k.integrator().unwrap();
        // leak = 2a/(c + a), c = 3688 / tan(3688 * 25e-6).
        let c = 3688.0 / (3688.0_f64 * 25e-6).tan();
        let leak = 2.0 * 0.001 / (c + 0.001);
        assert!((i.leak - leak).abs() < 1e-15 * leak, "{}", i.leak);
        assert_eq!(k.sections().sections().len(), 2);
        // K(0) = 163e6 * 8e4*3876*1.36e7 / (5e4*4137*0.001*1.4e7) V/m, exactly preserved by
        // the bilinear map.
        let k0 = 163.0e6 * 8e4 * 3876.0 * 1.36e7 / (5e4 * 4137.0 * 0.001 * 1.4e7);
        assert!((k.dc_gain() - k0).abs() < 1e-9 * k0, "{}", k.dc_gain());
    }

    #[test]
    fn cascade_is_the_bilinear_transform_of_k() {
        // Tustin: K(z) = K(s) at s = c (z - 1)/(z + 1), exactly; evaluate the continuous K
        // there as the reference.
        let kc = paper_k();
        let k = HinfController::new(&kc, PREWARP, TS).unwrap();
        let c = 3688.0 / (3688.0_f64 * TS / 2.0).tan();
        let whole = discretise(&kc, PREWARP, TS).unwrap();
        for w in [1e-4, 1e-2, 1.0, 100.0, 3000.0, 3688.0, 2e4, 6e4] {
            let z = Complex::unit(w * TS);
            let one = Complex::real(1.0);
            let exact = kc.eval((z - one) / (z + one) * c);
            // Below 1 rad/s, z - 1 itself (cos(w Ts) - 1 ~ 1e-17) limits both sides to ~1e-10.
            let a = k.eval(z);
            let tol = if w < 1.0 { 1e-9 } else { 1e-10 };
            assert!(
                (a - exact).abs() < tol * exact.abs(),
                "w = {w}: {a:?} vs {exact:?}"
            );
            // The unsplit pole-zero form holds 1 - p = 5e-8 to only ~2e-9 relative: the
            // reason for the split (see dsp's sections_reproduce_the_zpk_response).
            let b = whole.eval(z);
            let tol = if w < 1.0 { 1e-7 } else { 1e-10 };
            assert!((b - exact).abs() < tol * exact.abs(), "w = {w}: {b:?}");
        }
        // And exact at the prewarp frequency against the continuous K.
        let hc = kc.eval(Complex::new(0.0, 3688.0));
        let hd = k.frequency_response(3688.0);
        assert!((hd - hc).abs() < 1e-9 * hc.abs());
    }

    #[test]
    fn a_pole_given_inside_a_quadratic_is_split_too() {
        // 1e3 (s + 10) / ((s^2 + 100.5 s + 50) (s + 20)): poles -0.5, -100, -20.
        let k = ContinuousTf::new(
            1e3,
            vec![vec![1.0, 10.0]],
            vec![vec![1.0, 100.5, 50.0], vec![1.0, 20.0]],
        )
        .unwrap();
        let h = HinfController::new(&k, Discretisation::Tustin, TS).unwrap();
        let i = h.integrator().unwrap();
        assert!((i.leak - 2.0 * 0.5 / (2.0 / TS + 0.5)).abs() < 1e-15);
        let whole = discretise(&k, Discretisation::Tustin, TS).unwrap();
        for w in [0.1, 10.0, 1000.0] {
            let z = Complex::unit(w * TS);
            assert!((h.eval(z) - whole.eval(z)).abs() < 1e-9 * whole.eval(z).abs());
        }
    }

    #[test]
    fn refuses_an_unstable_k() {
        let k = ContinuousTf::new(1.0, vec![], vec![vec![1.0, -0.01], vec![1.0, 10.0]]).unwrap();
        assert!(matches!(
            HinfController::new(&k, PREWARP, TS),
            Err(ControlError::Unstable { .. })
        ));
        let k = ContinuousTf::new(1.0, vec![], vec![vec![1.0, -10.0]]).unwrap();
        assert!(matches!(
            HinfController::new(&k, PREWARP, TS),
            Err(ControlError::Unstable { .. })
        ));
        assert!(matches!(
            HinfController::new(&paper_k(), PREWARP, 0.0),
            Err(ControlError::BadSamplePeriod(_))
        ));
    }

    #[test]
    fn zoh_integrator_section() {
        let k = HinfController::new(&paper_k(), Discretisation::Zoh, TS).unwrap();
        let i = k.integrator().unwrap();
        // e^(-0.001 * 50e-6) = 1 - 5e-8 + 1.25e-15 ...
        assert!((i.leak - (5e-8 - 1.25e-15)).abs() < 1e-22);
        assert!((i.dc_gain() - 1000.0).abs() < 1e-6);
    }

    #[test]
    fn non_finite_error_returns_nan_and_keeps_the_state() {
        let mut k = HinfController::new(&paper_k(), PREWARP, TS).unwrap();
        let l = VoltageLimits::symmetric(150.0);
        k.bumpless_start(12.0);
        assert!(k.step(f64::NAN, 12.0, &l).is_nan());
        assert!(k.step(f64::INFINITY, 12.0, &l).is_nan());
        let u = k.step(0.0, 12.0, &l);
        assert!((u - 12.0).abs() < 1e-5, "{u}");
        // An error so large the state overflows: NaN out, then re-based on the applied value.
        assert!(k.step(f64::MAX, 12.0, &l).is_nan());
        let u = k.step(0.0, 7.0, &l);
        assert!((u - 7.0).abs() < 1e-5, "{u}");
    }

    #[test]
    fn the_transfer_function_matches_the_controller_it_describes() {
        // K's (num, den) against its own eval at a few points of the unit circle.
        let k = HinfController::new(&paper_k(), PREWARP, TS).unwrap();
        let (n, d) = k.transfer_function();
        for w in [10.0, 1000.0, 3688.0, 20000.0] {
            let z = Complex::unit(w * TS);
            let zi = z.recip();
            let h = |c: &[f64]| {
                c.iter()
                    .rev()
                    .fold(Complex::default(), |acc, v| acc * zi + Complex::real(*v))
            };
            let ours = h(&n) / h(&d);
            let theirs = k.eval(z);
            assert!(
                (ours - theirs).abs() <= 1e-9 * theirs.abs(),
                "{w}: {ours:?} {theirs:?}"
            );
        }
    }
}
