//! Mixed-sensitivity H-infinity synthesis for the selfsense displacement controller
//! (`selfsense synth`, paper Section IV, docs/model.md section 4).
//! Workspace dependencies: `dsp` (its transfer-function type). Never on the RT thread: an
//! offline tool.
//!
//! Given the plant G(s) (um/V) and the weights W1 (on the error) and W2 (on the control
//! voltage), [`synthesize`] finds the smallest gamma with a stabilising K such that
//!
//! ```text
//! || [ W1 S ; W2 K S ] ||_inf < gamma,     S = 1 / (1 + G K),
//! ```
//!
//! by bisection on the Glover-Doyle gamma test (two Riccati equations, solved with the matrix
//! sign function and Newton refinement; D11 != 0 and D22 != 0 handled by the general formulas
//! and loop shifting), then returns the central controller at a gamma slightly above the
//! optimum with its poles, zeros, factored form, closed-loop poles, margins and step metrics,
//! and writes it as the `[controller]` section of a config ([`Synthesis::to_toml`]).
//!
//! ```
//! use selfsense_synth::{synthesize, SynthOptions, SynthProblem};
//! let syn = synthesize(&SynthProblem::paper(), &SynthOptions::default()).unwrap();
//! assert!((syn.gamma_opt - 0.29006).abs() < 1e-3); // not the printed 0.2: docs/synthesis.md
//! assert!(syn.to_toml().contains("kind = \"hinf\""));
//! ```
//!
//! Everything here runs off the real-time loop (it allocates freely).

#![warn(missing_docs)]

pub mod analysis;
pub mod hinf;
pub mod linalg;
pub mod reduce;
pub mod ss;
pub mod tf;

use std::fmt;

pub use nalgebra::Complex;

pub use analysis::{LoopResponse, Margins, StepMetrics};
pub use hinf::{GeneralizedPlant, Infeasible, PlantError};
pub use ss::{Blocks, StateSpace};
pub use tf::{from_roots, tf, Tf, TfExt};

use linalg::{blocks, eigenvalues, Mat};

/// Everything that can go wrong in a synthesis or an analysis.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    /// A transfer function of the problem is unusable.
    #[error("{what}: {reason}")]
    InvalidTf {
        /// Which one (plant, w1, w2, controller).
        what: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The generalized plant violates an assumption of the synthesis.
    #[error("generalized plant: {0}")]
    Plant(#[from] PlantError),
    /// No gamma up to the limit admits a stabilising controller.
    #[error("no stabilising controller for gamma up to {gamma_max:e}: {last}")]
    NoSolution {
        /// The largest gamma tried.
        gamma_max: f64,
        /// Why the last test failed.
        last: String,
    },
    /// The gamma given in the options is infeasible.
    #[error("gamma = {gamma} is infeasible: {reason}")]
    GammaInfeasible {
        /// The gamma asked for.
        gamma: f64,
        /// Why.
        reason: Infeasible,
    },
    /// The closed loop is unstable.
    #[error("closed loop unstable (largest real part of a pole {max_real:.4e})")]
    UnstableClosedLoop {
        /// Largest real part of the closed-loop poles.
        max_real: f64,
    },
    /// Order reduction failed.
    #[error("order reduction: {0}")]
    Reduction(String),
    /// A numerical step failed.
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// Invalid options.
    #[error("invalid option {name}: {reason}")]
    Option {
        /// Option name.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// A mixed-sensitivity problem: the plant and the two weights, all SISO, in the config's
/// factored form. Units: G in um/V, so K is um of error to V.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthProblem {
    /// The plant G(s) = d_p D(s), um/V. Proper.
    pub plant: Tf,
    /// Weight on the error (W1 S). Proper and stable.
    pub w1: Tf,
    /// Weight on the control (W2 K S). Biproper (D12 full rank) and stable.
    pub w2: Tf,
}

impl SynthProblem {
    /// The paper's problem (Eq. 31 with d_p = 0.690 um/V, Eq. 39 weights).
    pub fn paper() -> Self {
        Self {
            plant: paper_plant(),
            w1: tf(1.0, vec![vec![0.03, 1.0]], vec![vec![1.0, 0.001]]),
            w2: tf(1.0, vec![vec![2e-5, 1.0]], vec![vec![6.25e-5, 5.0]]),
        }
    }
}

/// The paper's plant G = d_p D(s) in um/V (docs/model.md section 2).
pub fn paper_plant() -> Tf {
    tf(
        0.690 * 5.752e-3,
        vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
        vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
    )
}

/// The paper's printed controller K (Eq. 40), um to V.
pub fn paper_controller() -> Tf {
    tf(
        163.0,
        vec![vec![1.0, 8.0e4], vec![1.0, 3876.0], vec![1.0, 54.0, 1.36e7]],
        vec![
            vec![1.0, 5.0e4],
            vec![1.0, 4137.0],
            vec![1.0, 0.001],
            vec![1.0, 519.0, 1.4e7],
        ],
    )
}

/// Options of [`synthesize`].
#[derive(Debug, Clone, PartialEq)]
pub struct SynthOptions {
    /// Relative tolerance of the gamma bisection: the optimum lies in
    /// [gamma_opt / (1 + tol), gamma_opt].
    pub gamma_rel_tol: f64,
    /// The controller is computed at gamma_opt * (1 + backoff): exactly at the optimum the
    /// central controller degenerates (poles run off to infinity). On the paper's problem the
    /// closed-loop bandwidth depends strongly on it (docs/synthesis.md): 1e-3 gives a 51 ms
    /// settling time, 1e-2 gives 159 ms (the spec is 100 ms), 1e-4 gives 16 ms with a 9.6 dB
    /// gain margin.
    pub gamma_backoff: f64,
    /// Skip the bisection and compute the central controller at this gamma.
    pub fixed_gamma: Option<f64>,
    /// Give up above this gamma.
    pub gamma_max: f64,
    /// Reduce the controller to this order by balanced truncation.
    pub reduce_to: Option<usize>,
    /// Poles of K with modulus below this (rad/s) are kept out of the reduction.
    pub slow_pole_rad_s: f64,
    /// Prewarp frequency written to the TOML; None: the plant's least damped resonance.
    pub prewarp_rad_s: Option<f64>,
    /// The loop's sample rate, Hz: where the written controller may roll off (ten times its
    /// Nyquist frequency, see [`Synthesis::loadable_tf`]).
    pub sample_rate_hz: f64,
    /// Pure delay added to the loop for the second set of margins, seconds: the daemon's
    /// one sample of computation delay plus half a sample for the zero-order hold
    /// (1.5 / 20 kHz = 75 us). None: no delayed margins.
    pub loop_delay_s: Option<f64>,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            gamma_rel_tol: 1e-5,
            gamma_backoff: 1e-3,
            fixed_gamma: None,
            gamma_max: 1e8,
            reduce_to: None,
            slow_pole_rad_s: 1.0,
            prewarp_rad_s: None,
            sample_rate_hz: 20_000.0,
            loop_delay_s: Some(75e-6),
        }
    }
}

/// The closed-loop properties of a controller on a problem.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// sup_w sqrt(|W1 S|^2 + |W2 K S|^2): the gamma this controller achieves (grid, then
    /// certified by the Hamiltonian test on the closed loop w -> z when it is stable).
    pub mixed_norm: f64,
    /// Frequency of that supremum, rad/s.
    pub mixed_norm_w_rad_s: f64,
    /// ||W1 S||_inf.
    pub w1s_norm: f64,
    /// ||W2 K S||_inf.
    pub w2ks_norm: f64,
    /// Closed-loop poles (G with K).
    pub closed_loop_poles: Vec<Complex<f64>>,
    /// Whether all closed-loop poles are in the open left half plane.
    pub stable: bool,
    /// Stability margins of G K.
    pub margins: Margins,
    /// Step metrics of the continuous closed loop on G (None if unstable).
    pub step: Option<StepMetrics>,
}

/// Evaluates a controller K (um to V) on a problem: mixed norm, closed-loop poles, margins,
/// step metrics.
pub fn evaluate(problem: &SynthProblem, k: &StateSpace) -> Result<Evaluation, SynthError> {
    let g = problem.plant.to_state_space()?;
    let cl = analysis::close_loop(&g, k)?;
    let poles = eigenvalues(&cl.a);
    let stable = poles.iter().all(|p| p.re < 0.0);
    let w1 = &problem.w1;
    let w2 = &problem.w2;
    // The factored form is evaluated much faster than the state space; both agree to the
    // accuracy of the computed zeros (relative 1e-10 or better for these controllers).
    let ktf = k.to_tf();
    let resp = |w: f64| analysis::loop_response(&problem.plant, &ktf, w);
    let c0 = Complex::new(0.0, 1.0);
    let (mut mixed, mut w_peak) = analysis::sup_over_frequency(|w| {
        resp(w).map_or(f64::INFINITY, |r| {
            ((w1.eval_at(c0 * w) * r.s).norm_sqr() + (w2.eval_at(c0 * w) * r.ks).norm_sqr()).sqrt()
        })
    });
    // Certify the mixed norm with the Hamiltonian test on the closed loop w -> z.
    if stable {
        let p = augment(problem)?;
        if let Some(tzw) = p.sys.lower_lft(k, 1, 1) {
            if let Some((n, w)) = analysis::hinf_norm(&tzw, 1e-9) {
                if n >= mixed * (1.0 - 1e-9) {
                    mixed = n;
                    w_peak = w;
                }
            }
        }
    }
    let (w1s, _) = analysis::sup_over_frequency(|w| {
        resp(w).map_or(f64::INFINITY, |r| (w1.eval_at(c0 * w) * r.s).norm())
    });
    let (w2ks, _) = analysis::sup_over_frequency(|w| {
        resp(w).map_or(f64::INFINITY, |r| (w2.eval_at(c0 * w) * r.ks).norm())
    });
    let margins = analysis::margins(&problem.plant, &ktf);
    let step = if stable {
        Some(analysis::step_metrics(&cl)?)
    } else {
        None
    };
    Ok(Evaluation {
        mixed_norm: mixed,
        mixed_norm_w_rad_s: w_peak,
        w1s_norm: w1s,
        w2ks_norm: w2ks,
        closed_loop_poles: sort_roots(poles),
        stable,
        margins,
        step,
    })
}

/// The result of a synthesis.
#[derive(Debug, Clone, PartialEq)]
pub struct Synthesis {
    /// The optimal gamma found by the bisection (within `gamma_rel_tol` above the true
    /// optimum); equal to `gamma` when the options fixed gamma.
    pub gamma_opt: f64,
    /// The gamma at which the controller was computed.
    pub gamma: f64,
    /// Number of gamma tests.
    pub iterations: usize,
    /// The controller, error (um) to voltage (V), in state space.
    pub controller: StateSpace,
    /// Its factored transfer function (real first/second-order monic factors).
    pub controller_tf: Tf,
    /// Poles of K.
    pub poles: Vec<Complex<f64>>,
    /// Zeros of K.
    pub zeros: Vec<Complex<f64>>,
    /// Order of the full controller (before any reduction).
    pub full_order: usize,
    /// Hankel singular values of the reduced part when reduced.
    pub hankel_singular_values: Option<Vec<f64>>,
    /// Closed-loop evaluation of the (possibly reduced) controller.
    pub evaluation: Evaluation,
    /// Margins of G K e^(-s tau) with tau = `loop_delay_s` (the sampled loop's delay).
    pub delayed_margins: Option<(f64, Margins)>,
    /// Prewarp frequency for the TOML (the plant's resonance), rad/s.
    pub prewarp_rad_s: Option<f64>,
    /// The loop's sample rate the controller is written for, Hz.
    pub sample_rate_hz: f64,
    /// The lower bound on gamma that holds for every controller at s = 0,
    /// 1 / sqrt(1/|W1(0)|^2 + |G(0)|^2/|W2(0)|^2) (docs/synthesis.md).
    pub gamma_dc_bound: f64,
}

/// The lower bound on the mixed norm at s = 0 that every controller obeys:
/// S + G K S = 1 gives |W1 S|^2 + |W2 K S|^2 >= 1 / (1/|W1|^2 + |G|^2/|W2|^2).
pub fn gamma_dc_bound(problem: &SynthProblem) -> f64 {
    let z = Complex::new(0.0, 0.0);
    let w1 = problem.w1.eval_at(z).norm();
    let w2 = problem.w2.eval_at(z).norm();
    let g = problem.plant.eval_at(z).norm();
    let inv = 1.0 / (w1 * w1) + (g * g) / (w2 * w2);
    if inv.is_finite() && inv > 0.0 {
        1.0 / inv.sqrt()
    } else {
        0.0
    }
}

/// The mixed-sensitivity generalized plant (python-control `augw` convention):
/// v = w - G u, z = [W1 v; W2 u], y = v; states [x_G; x_W1; x_W2].
pub fn augment(problem: &SynthProblem) -> Result<GeneralizedPlant, SynthError> {
    problem.plant.check("plant")?;
    problem.w1.check("w1")?;
    problem.w2.check("w2")?;
    for (what, tf) in [("w1", &problem.w1), ("w2", &problem.w2)] {
        if let Some(p) = tf.pole_roots().iter().find(|p| p.re >= 0.0) {
            return Err(SynthError::InvalidTf {
                what,
                reason: format!(
                    "pole {:.4e}{:+.4e}j is not in the open left half plane: the weight's \
                     states are not detectable from the error (shift it to -epsilon)",
                    p.re, p.im
                ),
            });
        }
    }
    let (nz2, np2) = problem.w2.degrees();
    if nz2 != np2 {
        return Err(SynthError::InvalidTf {
            what: "w2",
            reason: "must be biproper (equal degrees): D12 = W2(inf) must be non-zero".into(),
        });
    }
    let g = problem.plant.to_state_space()?;
    let w1 = problem.w1.to_state_space()?;
    let w2 = problem.w2.to_state_space()?;
    let (ng, n1, n2) = (g.order(), w1.order(), w2.order());
    let z = |r, c| Mat::zeros(r, c);
    let a = blocks(&[
        &[&g.a, &z(ng, n1), &z(ng, n2)],
        &[&(-&w1.b * &g.c), &w1.a, &z(n1, n2)],
        &[&z(n2, ng), &z(n2, n1), &w2.a],
    ]);
    let bw = blocks(&[&[&z(ng, 1)], &[&w1.b], &[&z(n2, 1)]]);
    let bu = blocks(&[&[&g.b], &[&(-&w1.b * &g.d)], &[&w2.b]]);
    let c = blocks(&[
        &[&(-&w1.d * &g.c), &w1.c, &z(1, n2)],
        &[&z(1, ng), &z(1, n1), &w2.c],
        &[&(-&g.c), &z(1, n1), &z(1, n2)],
    ]);
    let dg = g.d[(0, 0)];
    let d1 = w1.d[(0, 0)];
    let d2 = w2.d[(0, 0)];
    let d = Mat::from_row_slice(3, 2, &[d1, -d1 * dg, 0.0, d2, 1.0, -dg]);
    let mut sys = StateSpace {
        a,
        b: blocks(&[&[&bw, &bu]]),
        c,
        d,
    };
    sys.balance();
    Ok(GeneralizedPlant {
        sys,
        n_u: 1,
        n_y: 1,
    })
}

fn sort_roots(mut r: Vec<Complex<f64>>) -> Vec<Complex<f64>> {
    r.sort_by(|a, b| a.norm().total_cmp(&b.norm()).then(a.im.total_cmp(&b.im)));
    r
}

/// Natural frequency of the plant's least damped complex pole pair.
pub fn resonance_rad_s(plant: &Tf) -> Option<f64> {
    plant
        .pole_roots()
        .into_iter()
        .filter(|p| p.im.abs() > 1e-9 * p.norm())
        .min_by(|a, b| (-a.re / a.norm()).total_cmp(&(-b.re / b.norm())))
        .map(|p| p.norm())
}

/// Synthesises the mixed-sensitivity H-infinity controller of `problem`.
pub fn synthesize(problem: &SynthProblem, opts: &SynthOptions) -> Result<Synthesis, SynthError> {
    if opts.gamma_rel_tol.is_nan() || opts.gamma_rel_tol <= 0.0 || opts.gamma_rel_tol >= 1.0 {
        return Err(SynthError::Option {
            name: "gamma_rel_tol",
            reason: format!("{} must be in (0, 1)", opts.gamma_rel_tol),
        });
    }
    if opts.gamma_backoff.is_nan() || opts.gamma_backoff < 0.0 {
        return Err(SynthError::Option {
            name: "gamma_backoff",
            reason: format!("{} must be >= 0", opts.gamma_backoff),
        });
    }
    let p = augment(problem)?;
    let np = hinf::Normalised::new(&p)?;
    let (gamma_opt, gamma, iterations) = match opts.fixed_gamma {
        Some(g) => (g, g, 1),
        None => {
            let start = 1.0;
            let search = hinf::bisect_gamma(&np, start, opts.gamma_max, opts.gamma_rel_tol)
                .ok_or_else(|| SynthError::NoSolution {
                    gamma_max: opts.gamma_max,
                    last: np
                        .solve(opts.gamma_max)
                        .err()
                        .map_or_else(String::new, |e| e.to_string()),
                })?;
            (
                search.gamma_opt,
                search.gamma_opt * (1.0 + opts.gamma_backoff),
                search.iterations,
            )
        }
    };
    let sol = np
        .solve(gamma)
        .map_err(|reason| SynthError::GammaInfeasible { gamma, reason })?;
    let k_full = np
        .central_controller(&sol)
        .map_err(|reason| SynthError::GammaInfeasible { gamma, reason })?;
    let mut k_full = k_full;
    k_full.balance();
    let full_order = k_full.order();
    let (k, hsv) = match opts.reduce_to {
        Some(r) => {
            let red = reduce::balanced_truncation(&k_full, r, opts.slow_pole_rad_s)?;
            (red.k, Some(red.hankel_singular_values))
        }
        None => (k_full, None),
    };
    let evaluation = evaluate(problem, &k)?;
    let delayed_margins = opts.loop_delay_s.map(|tau| {
        let kd = analysis::Delayed {
            k: &k.to_tf(),
            delay_s: tau,
        };
        (tau, analysis::margins(&problem.plant, &kd))
    });
    if !evaluation.stable {
        let max_real = evaluation
            .closed_loop_poles
            .iter()
            .map(|p| p.re)
            .fold(f64::NEG_INFINITY, f64::max);
        return Err(SynthError::UnstableClosedLoop { max_real });
    }
    let poles = sort_roots(k.poles());
    let zeros = sort_roots(k.zeros_siso());
    let (_, lead) = k.relative_degree();
    let controller_tf = from_roots(lead, &zeros, &poles);
    Ok(Synthesis {
        gamma_opt,
        gamma,
        iterations,
        controller: k,
        controller_tf,
        poles,
        zeros,
        full_order,
        hankel_singular_values: hsv,
        evaluation,
        delayed_margins,
        prewarp_rad_s: opts
            .prewarp_rad_s
            .or_else(|| resonance_rad_s(&problem.plant)),
        sample_rate_hz: opts.sample_rate_hz,
        gamma_dc_bound: gamma_dc_bound(problem),
    })
}

/// A float as TOML: 10 significant digits, shortest form that keeps them.
fn toml_f64(x: f64) -> String {
    let r: f64 = format!("{x:.9e}").parse().unwrap_or(x);
    if r == 0.0 {
        return "0.0".into();
    }
    let a = r.abs();
    if (1e-3..1e6).contains(&a) {
        let s = format!("{r:?}");
        if s.contains('.') || s.contains('e') {
            s
        } else {
            format!("{s}.0")
        }
    } else {
        format!("{r:e}")
    }
}

fn toml_factors(fs: &[Vec<f64>]) -> String {
    let inner: Vec<String> = fs
        .iter()
        .map(|f| {
            let c: Vec<String> = f.iter().map(|&x| toml_f64(x)).collect();
            format!("[{}]", c.join(", "))
        })
        .collect();
    format!("[{}]", inner.join(", "))
}

fn fmt_root(z: &Complex<f64>) -> String {
    if z.im == 0.0 {
        format!("{:.6e}", z.re)
    } else {
        format!(
            "{:.6e} {} {:.6e}j",
            z.re,
            if z.im < 0.0 { '-' } else { '+' },
            z.im.abs()
        )
    }
}

impl Synthesis {
    /// The controller as the daemon's loader realises it: strictly proper (the loader splits
    /// off the near-integrator and needs a proper remainder). The central controller is
    /// usually biproper; then its fastest real zero, when it lies beyond ten times the
    /// Nyquist frequency, becomes its static gain (a Tustin zero that close to z = -1 is one
    /// anyway), else a unit-gain first-order roll-off is added there. Either changes K's
    /// phase by well under a degree below the resonance. Returns the note to print with it.
    pub fn loadable_tf(&self) -> (Tf, Option<String>) {
        let tf = self.controller_tf.clone();
        let (nz, np) = tf.degrees();
        if nz < np {
            return (tf, None);
        }
        let far = 10.0 * std::f64::consts::PI * self.sample_rate_hz;
        let fastest = tf
            .num
            .iter()
            .enumerate()
            .filter(|(_, f)| f.len() == 2 && f[0] != 0.0)
            .max_by(|a, b| (a.1[1] / a.1[0]).abs().total_cmp(&(b.1[1] / b.1[0]).abs()));
        match fastest {
            Some((i, f)) if (f[1] / f[0]).abs() >= far => {
                let z = f[1] / f[0];
                let mut out = tf.clone();
                out.num.remove(i);
                out.gain *= f[1];
                let note = format!(
                    "the zero at {:.4e} rad/s (beyond 10 x Nyquist, {far:.4e} rad/s) is replaced \
                     by its static gain, so that K is strictly proper",
                    -z
                );
                (out, Some(note))
            }
            _ => {
                let mut out = tf;
                out.den.push(vec![1.0, far]);
                out.gain *= far;
                let note = format!(
                    "a unit-gain roll-off pole at -{far:.4e} rad/s (10 x Nyquist) is added, so                      that K is strictly proper"
                );
                (out, Some(note))
            }
        }
    }

    /// The `[controller]` section of a config, in the form the daemon loads (gain times
    /// monic real factors, highest power first, strictly proper: [`Synthesis::loadable_tf`]).
    pub fn to_toml(&self) -> String {
        let (tf, note) = self.loadable_tf();
        let tf = &tf;
        let mut s = String::new();
        s.push_str(&format!(
            "# H-infinity mixed-sensitivity controller from `selfsense synth`: gamma = {:.6} \
             (optimum {:.6}), order {}.\n",
            self.gamma,
            self.gamma_opt,
            self.controller.order()
        ));
        if let Some(k0) = self.controller.dc_gain() {
            s.push_str(&format!(
                "# Static gain K(0) = {k0:.6e} V/um; gain_v_per_um is the leading coefficient of \
                 the monic factors (the high-frequency gain).\n"
            ));
        }
        if let Some(n) = note {
            s.push_str(&format!("# As written here {n}.\n"));
        }
        s.push_str("[controller]\nkind = \"hinf\"\n");
        s.push_str(&format!("gain_v_per_um = {}\n", toml_f64(tf.gain)));
        s.push_str(&format!("num = {}\n", toml_factors(&tf.num)));
        s.push_str(&format!("den = {}\n", toml_factors(&tf.den)));
        match self.prewarp_rad_s {
            Some(w) => {
                s.push_str("discretisation = \"tustin-prewarp\"\n");
                s.push_str(&format!("prewarp_rad_s = {}\n", toml_f64(w)));
            }
            None => s.push_str("discretisation = \"tustin\"\n"),
        }
        s
    }
}

impl fmt::Display for Evaluation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "achieved ||[W1 S; W2 KS]||_inf = {:.6} at {:.4e} rad/s (||W1 S|| = {:.4}, ||W2 KS|| = {:.4})",
            self.mixed_norm, self.mixed_norm_w_rad_s, self.w1s_norm, self.w2ks_norm
        )?;
        writeln!(
            f,
            "closed loop: {} ({} poles)",
            if self.stable { "stable" } else { "UNSTABLE" },
            self.closed_loop_poles.len()
        )?;
        for p in &self.closed_loop_poles {
            writeln!(f, "  {}", fmt_root(p))?;
        }
        let m = &self.margins;
        let opt =
            |x: Option<f64>, unit: &str| x.map_or("none".to_string(), |v| format!("{v:.2} {unit}"));
        writeln!(
            f,
            "margins: gain {} (at {}), phase {} (at {}), modulus {:.3} (|S| peak {:.3}, |T| peak {:.3})",
            opt(m.gain_margin_db, "dB"),
            opt(m.phase_crossover_rad_s, "rad/s"),
            opt(m.phase_margin_deg, "deg"),
            opt(m.gain_crossover_rad_s, "rad/s"),
            m.modulus_margin,
            m.s_peak,
            m.t_peak
        )?;
        if let Some(s) = &self.step {
            writeln!(
                f,
                "step (per um): overshoot {:.3} %, undershoot {:.3} %, 2 % settling {:.3} ms, rise {:.3} ms, static error {:.3e}, peak |U| {:.3} V/um",
                s.overshoot_pct,
                s.undershoot_pct,
                s.settling_time_s * 1e3,
                s.rise_time_s * 1e3,
                s.static_error,
                s.peak_u_v_per_um
            )?;
            let mut missed = Vec::new();
            if s.overshoot_pct > 0.1 {
                missed.push("overshoot");
            }
            if s.settling_time_s >= 0.1 {
                missed.push("settling under 100 ms");
            }
            if s.static_error.abs() > 1e-3 {
                missed.push("static error");
            }
            if s.peak_u_v_per_um > 5.0 {
                missed.push("|U|/|y_r| <= 5 V/um");
            }
            writeln!(
                f,
                "paper specs (Section IV-B: no overshoot, static error < 0.1 %, settling < 100 ms, |U|/|y_r| <= 5 V/um): {}",
                if missed.is_empty() {
                    "met".to_string()
                } else {
                    format!("NOT met ({})", missed.join(", "))
                }
            )?;
        }
        Ok(())
    }
}

impl fmt::Display for Synthesis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "gamma_opt = {:.6} ({} gamma tests); controller at gamma = {:.6}",
            self.gamma_opt, self.iterations, self.gamma
        )?;
        writeln!(
            f,
            "gamma >= {:.6} for every controller (the bound at s = 0){}",
            self.gamma_dc_bound,
            if self.gamma_opt <= self.gamma_dc_bound * (1.0 + 1e-3) {
                ": the optimum sits on it, W1 does not bind, and the bandwidth is set by how \
                 close to gamma_opt the controller is computed (gamma_backoff)"
            } else {
                ""
            }
        )?;
        writeln!(
            f,
            "controller order {} (full order {}), gain {:.6e}",
            self.controller.order(),
            self.full_order,
            self.controller_tf.gain
        )?;
        if let Some(h) = &self.hankel_singular_values {
            let v: Vec<String> = h.iter().map(|x| format!("{x:.3e}")).collect();
            writeln!(f, "Hankel singular values (fast part): {}", v.join(", "))?;
        }
        writeln!(f, "poles of K:")?;
        for p in &self.poles {
            writeln!(f, "  {}", fmt_root(p))?;
        }
        writeln!(f, "zeros of K:")?;
        for z in &self.zeros {
            writeln!(f, "  {}", fmt_root(z))?;
        }
        write!(f, "{}", self.evaluation)?;
        if let Some((tau, m)) = &self.delayed_margins {
            let opt = |x: Option<f64>, unit: &str| {
                x.map_or("none".to_string(), |v| format!("{v:.2} {unit}"))
            };
            writeln!(
                f,
                "margins with a {:.0} us loop delay: gain {}, phase {}, modulus {:.3}",
                tau * 1e6,
                opt(m.gain_margin_db, "dB"),
                opt(m.phase_margin_deg, "deg"),
                m.modulus_margin
            )?;
        }
        Ok(())
    }
}
