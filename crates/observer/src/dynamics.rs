//! The dynamics observer Delta (Fig. 5, docs/model.md section 3, observer-spec.md step 10).

use selfsense_dsp::{pair_conjugates, Complex, ContinuousTf, DiscreteZpk, Poly, SosFilter};

use crate::filters::{build, check_stable, non_zero, positive, sections};
use crate::{DynamicsForm, ObserverError, ObserverParams};

/// The dynamics observer `Delta = G1 / (G2 + G3)`, `G1 = d_p Dd(z)`,
/// `G2 = -(C/alpha) Hd(z)`, `G3 = C_r / alpha`, in the inverse multiplicative structure of
/// Fig. 5 (only the constant `G3` is inverted) or as the equivalent rational filter.
///
/// Both forms are the same discrete filter: the loop solves its algebraic loop in closed
/// form each tick, `yd = (G1(x) - s2) / (G3 + g2_0)`, with `s2` the part of `G2`'s output
/// from past samples and `g2_0` its direct feedthrough; the rational form is
/// `d_p Dd(z) / (G3 - (C/alpha) Hd(z))` built from the discrete poles and zeros.
/// Construction allocates; [`step`](Self::step) is RT-safe.
#[derive(Debug, Clone)]
pub struct DynamicsObserver {
    form: DynamicsForm,
    g1: SosFilter,
    g2: SosFilter,
    g3: f64,
    /// `1 / (G3 + g2_0)`.
    inv_loop: f64,
    rational: SosFilter,
    delta: DiscreteZpk,
}

impl DynamicsObserver {
    /// From the observer parameters (D, H, d_p, C, C_r, alpha, the form). Checks that
    /// `Dd`, `Hd` and the resulting Delta are stable and that the loop is solvable.
    pub fn new(p: &ObserverParams) -> Result<Self, ObserverError> {
        let ts = positive("ts_s", p.ts_s)?;
        let d_p = non_zero("d_p_m_per_v", p.d_p_m_per_v)?;
        let alpha = non_zero("alpha_c_per_m", p.alpha_c_per_m)?;
        let c = positive("c_feedback_f", p.c_feedback_f)?;
        let c_r = crate::filters::finite("c_reference_f", p.c_reference_f)?;
        let (dd, _) = build("dynamics", &p.dynamics, ts)?;
        let (hd, _) = build("charge_amp", &p.charge_amp, ts)?;
        let g3 = c_r / alpha;
        let c_a = c / alpha;
        let err = |name| move |source| ObserverError::Filter { name, source };
        let g1 = sections(&DiscreteZpk {
            gain: d_p * dd.gain,
            ..dd.clone()
        })
        .map_err(err("dynamics"))?;
        let g2 = sections(&DiscreteZpk {
            gain: -c_a * hd.gain,
            ..hd.clone()
        })
        .map_err(err("charge_amp"))?;
        let den = g3 + g2.feedthrough();
        if !(den.is_finite() && den != 0.0) {
            return Err(ObserverError::SingularLoop(den));
        }
        let delta = rational_delta(&dd, &hd, d_p, g3, c_a)?;
        check_stable("delta", &delta)?;
        let rational = sections(&delta).map_err(err("delta"))?;
        Ok(Self {
            form: p.dynamics_form,
            g1,
            g2,
            g3,
            inv_loop: 1.0 / den,
            rational,
            delta,
        })
    }

    /// One tick: the input `x` (the free displacement, force-corrected in contact), m;
    /// returns `Delta * x`, m. RT-safe: yes.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        match self.form {
            DynamicsForm::Loop => {
                let v = self.g1.step(x);
                let yd = (v - self.g2.peek()) * self.inv_loop;
                self.g2.commit(yd);
                yd
            }
            DynamicsForm::Rational => self.rational.step(x),
        }
    }

    /// The realisation in use.
    pub fn form(&self) -> DynamicsForm {
        self.form
    }

    /// The discrete Delta in pole-zero form (what the rational form runs).
    pub fn delta_zpk(&self) -> &DiscreteZpk {
        &self.delta
    }

    /// `G3 = C_r / alpha`.
    pub fn g3(&self) -> f64 {
        self.g3
    }

    /// True when every internal state is finite.
    pub fn is_finite(&self) -> bool {
        self.g1.is_finite() && self.g2.is_finite() && self.rational.is_finite()
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.g1.reset();
        self.g2.reset();
        self.rational.reset();
    }
}

/// The discrete Delta `d_p Dd / (G3 - c_a Hd)` from the discrete poles and zeros:
/// poles = poles of Dd and roots of `G3 Ah(z) - c_a kh Nh(z)`; zeros = zeros of Dd and poles
/// of Hd; gain = `d_p kd / lead`. The polynomial is formed in `w = z - 1` so that the poles
/// near z = 1 (the slow ones) keep their distance from 1 to full relative precision.
fn rational_delta(
    dd: &DiscreteZpk,
    hd: &DiscreteZpk,
    d_p: f64,
    g3: f64,
    c_a: f64,
) -> Result<DiscreteZpk, ObserverError> {
    let shift =
        |r: &[Complex]| -> Vec<Complex> { r.iter().map(|z| *z - Complex::real(1.0)).collect() };
    let ah = Poly::from_roots(&shift(&hd.poles)).scale(g3);
    let nh = Poly::from_roots(&shift(&hd.zeros)).scale(-c_a * hd.gain);
    let full = ah.add(&nh);
    let p = full.trimmed();
    if p.degree() != hd.poles.len() {
        // The leading coefficient G3 - c_a kh vanished: Delta would be improper.
        return Err(ObserverError::SingularLoop(full.0[0]));
    }
    let lead = p.0[0];
    let roots_w = p.roots().map_err(|source| ObserverError::Filter {
        name: "delta",
        source,
    })?;
    let mut poles: Vec<Complex> = dd.poles.clone();
    poles.extend(roots_w.iter().map(|w| *w + Complex::real(1.0)));
    let mut zeros: Vec<Complex> = dd.zeros.clone();
    zeros.extend(hd.poles.iter().copied());
    Ok(DiscreteZpk {
        gain: d_p * dd.gain / lead,
        zeros: pair_conjugates(zeros),
        poles: pair_conjugates(poles),
    })
}

/// The continuous Delta, `alpha d_p D(s) / (C_r - C H(s))`, as a factored transfer function
/// (numerator: D's factors and H's denominator; denominator: D's and
/// `C_r den_H(s) - C num_H(s)`). For checks and reports, not for the tick.
pub fn continuous_delta(p: &ObserverParams) -> Result<ContinuousTf, ObserverError> {
    let d = &p.dynamics.tf;
    let h = &p.charge_amp.tf;
    let err = |source| ObserverError::Filter {
        name: "delta",
        source,
    };
    d.validate().map_err(err)?;
    h.validate().map_err(err)?;
    let q = h
        .denominator()
        .scale(p.c_reference_f)
        .add(&h.numerator().scale(-p.c_feedback_f))
        .trimmed();
    let mut num = d.num.clone();
    num.extend(h.den.iter().cloned());
    let mut den = d.den.clone();
    den.push(q.0);
    ContinuousTf::new(p.alpha_c_per_m * p.d_p_m_per_v * d.gain, num, den).map_err(err)
}
