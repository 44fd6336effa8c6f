//! The synthesis against the independent python-control / slycot reference
//! (tests/golden/synth/reference.json, written by scripts/synth/reference.py).

use std::sync::OnceLock;

use selfsense_synth::{
    analysis, evaluate, paper_controller, synthesize, tf, Complex, SynthOptions, SynthProblem,
    Synthesis, Tf, TfExt,
};
use serde_json::Value;

/// Default synthesis of each golden problem, shared by the tests (computed once).
fn default_syntheses() -> &'static Vec<Synthesis> {
    static CELL: OnceLock<Vec<Synthesis>> = OnceLock::new();
    CELL.get_or_init(|| {
        problems()
            .iter()
            .map(|(_, p, _)| synthesize(p, &SynthOptions::default()).expect("synthesis"))
            .collect()
    })
}

/// Synthesis of each golden problem at the reference gamma (1.1 gamma_opt of slycot).
fn reference_syntheses() -> &'static Vec<Synthesis> {
    static CELL: OnceLock<Vec<Synthesis>> = OnceLock::new();
    CELL.get_or_init(|| {
        problems()
            .iter()
            .map(|(_, p, g)| {
                let opts = SynthOptions {
                    fixed_gamma: Some(f(&g["controller_ref"]["gamma"])),
                    ..SynthOptions::default()
                };
                synthesize(p, &opts).expect("synthesis")
            })
            .collect()
    })
}

fn golden() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/golden/synth/reference.json"
    );
    let text = std::fs::read_to_string(path).expect("golden file");
    serde_json::from_str(&text).expect("golden json")
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn tf_of(v: &Value) -> Tf {
    let factors = |x: &Value| -> Vec<Vec<f64>> {
        x.as_array()
            .expect("factors")
            .iter()
            .map(|p| p.as_array().expect("factor").iter().map(f).collect())
            .collect()
    };
    tf(f(&v["gain"]), factors(&v["num"]), factors(&v["den"]))
}

fn problem_of(p: &Value) -> SynthProblem {
    SynthProblem {
        plant: tf_of(&p["plant"]),
        w1: tf_of(&p["w1"]),
        w2: tf_of(&p["w2"]),
    }
}

fn problems() -> Vec<(String, SynthProblem, Value)> {
    let g = golden();
    g["problems"]
        .as_array()
        .expect("problems")
        .iter()
        .map(|p| {
            (
                p["name"].as_str().expect("name").to_string(),
                problem_of(p),
                p.clone(),
            )
        })
        .collect()
}

/// gamma_opt of the bisection against slycot's sb10ad. Ours is the smallest gamma found
/// feasible, within the bisection tolerance (1e-5 relative) above the true optimum; sb10ad
/// iterates to gtol = 1e-9. So ours must lie in [ref (1 - 1e-6), ref (1 + 1.5 tol)].
#[test]
fn gamma_opt_matches_slycot_on_four_problems() {
    let opts = SynthOptions::default();
    let tol = opts.gamma_rel_tol;
    assert!(tol <= 1e-4);
    for ((name, _, golden), syn) in problems().iter().zip(default_syntheses()) {
        let want = f(&golden["gamma_opt"]);
        eprintln!("{name}: gamma_opt {:.7} vs slycot {want:.7}", syn.gamma_opt);
        let rel = syn.gamma_opt / want - 1.0;
        assert!(
            (-1e-6..=1.5 * tol).contains(&rel),
            "{name}: gamma_opt {} vs slycot {want} (rel {rel:.2e})",
            syn.gamma_opt
        );
        // The controller is computed at gamma_opt (1 + backoff) and must achieve it.
        assert!(syn.evaluation.stable, "{name}");
        assert!(
            syn.evaluation.mixed_norm <= syn.gamma * (1.0 + 1e-6),
            "{name}: achieved {} > gamma {}",
            syn.evaluation.mixed_norm,
            syn.gamma
        );
        // And it is close to the optimum (a suboptimal controller achieves at least it).
        assert!(syn.evaluation.mixed_norm >= want * (1.0 - 1e-6), "{name}");
    }
}

/// At the same gamma (1.1 gamma_opt of slycot), our central controller and sb10fd's are the
/// same transfer function: both are the central (minimum-entropy) controller of the
/// Glover-Doyle parametrisation, so the closed loops agree up to the round-off of the two
/// Riccati solutions: within 1e-6 relative, or 1e-10 absolute. The absolute floor is for
/// |S| ~ 5e-6 at low frequency on the third problem, set by K's slow pole next to W1's pole
/// at -0.03, which is ill-conditioned: changing gamma by 1e-9 (relative) moves |S(1e-4 j)|
/// by 3e-6 (relative), and the two codes differ there by 2e-11 absolute (5e-6 relative).
/// (At gamma_opt itself the central controller degenerates and the codes differ more,
/// hence the 10 % margin above the optimum.)
#[test]
fn closed_loop_responses_match_sb10fd_at_the_same_gamma() {
    let g = golden();
    let grid: Vec<f64> = g["w_rad_s"]
        .as_array()
        .expect("grid")
        .iter()
        .map(f)
        .collect();
    for ((name, problem, golden), syn) in problems().iter().zip(reference_syntheses()) {
        let want = &golden["controller_ref"];
        let gamma = f(&want["gamma"]);
        let order = want["state_space"]["a"].as_array().expect("a").len();
        assert_eq!(syn.controller.order(), order, "{name}");
        let mut worst: f64 = 0.0;
        for (key, pick) in [("s_mag", 0usize), ("ks_mag", 1usize), ("t_mag", 2usize)] {
            let mags = want["freq"][key].as_array().expect("mags");
            for (w, m) in grid.iter().zip(mags) {
                let r =
                    analysis::loop_response(&problem.plant, &syn.controller, *w).expect("response");
                let got = [r.s, r.ks, r.t][pick].norm();
                let m = f(m);
                let err = (got - m).abs() / m.abs();
                worst = worst.max(err.min((got - m).abs() * 1e4));
                assert!(
                    err < 1e-6 || (got - m).abs() < 1e-10,
                    "{name}: |{key}| at {w:.3e} rad/s: {got:.9e} vs sb10fd {m:.9e}"
                );
            }
        }
        // The achieved norm agrees too (both grids refined around the peak).
        let an = f(&want["achieved_norm"]);
        assert!(
            (syn.evaluation.mixed_norm - an).abs() < 1e-6 * an,
            "{name}: achieved norm {} vs {an}",
            syn.evaluation.mixed_norm
        );
        assert!(syn.evaluation.mixed_norm <= gamma, "{name}");
        // The Hamiltonian-certified norm of the closed loop w -> z is the same number.
        let p = selfsense_synth::augment(problem).expect("augment");
        let tzw = p.sys.lower_lft(&syn.controller, 1, 1).expect("lft");
        let (hn, _) = analysis::hinf_norm(&tzw, 1e-9).expect("hamiltonian test");
        assert!(
            (hn - an).abs() < 1e-6 * an,
            "{name}: Hamiltonian norm {hn} vs {an}"
        );
        eprintln!("{name}: worst relative closed-loop error {worst:.2e}");
    }
}

/// Step metrics of the continuous loop against python-control's step_response on a uniform
/// grid (1-4 us steps). Our grid is exact at its samples but coarser late in the response
/// (doubling steps), so settling times agree to the coarser of the two steps (and 0.5 %).
#[test]
fn step_metrics_match_python_control() {
    for ((name, _, golden), syn) in problems().iter().zip(reference_syntheses()) {
        let want = &golden["controller_ref"]["step"];
        let st = syn.evaluation.step.expect("stable loop has step metrics");
        let ts = f(&want["settling_time_s"]);
        assert!(
            (st.settling_time_s - ts).abs() <= 0.005 * ts + 2e-4,
            "{name}: settling {} vs {ts}",
            st.settling_time_s
        );
        let os = f(&want["overshoot_pct"]);
        assert!(
            (st.overshoot_pct - os).abs() < 0.01 * os.max(1.0),
            "{name}: overshoot {} vs {os}",
            st.overshoot_pct
        );
        let se = f(&want["static_error"]);
        assert!((st.static_error - se).abs() < 1e-9, "{name}: static error");
        let pu = f(&want["peak_u_v_per_um"]);
        assert!(
            (st.peak_u_v_per_um - pu).abs() < 1e-3 * pu,
            "{name}: peak |U| {} vs {pu}",
            st.peak_u_v_per_um
        );
    }
}

/// The paper's printed K (Eq. 40) achieves ||[W1 S; W2 KS]||_inf = 0.2901 on G = d_p D, not
/// the printed gamma = 0.2; on G = D (d_p left out) it gives 0.2002. Reference values from
/// python-control on a 20001-point grid with refinement.
#[test]
fn paper_controller_true_gamma() {
    let g = golden();
    let pk = &g["paper_controller"];
    let k = paper_controller().to_state_space().expect("K");
    for key in ["g_dp_d", "g_d"] {
        let problem = SynthProblem {
            plant: tf_of(&pk[key]["plant"]),
            ..SynthProblem::paper()
        };
        let ev = evaluate(&problem, &k).expect("evaluate");
        let want = f(&pk[key]["mixed_norm"]);
        assert!(
            (ev.mixed_norm - want).abs() < 1e-5 * want,
            "{key}: {} vs {want}",
            ev.mixed_norm
        );
        assert!(ev.stable, "{key}");
        // Both are within 0.03 % of the optimum of their plant (the DC bound).
        let opt = f(&pk[key]["gamma_opt"]);
        assert!(ev.mixed_norm / opt - 1.0 < 3e-4, "{key}");
    }
    let ev = evaluate(&SynthProblem::paper(), &k).expect("evaluate");
    assert!((ev.mixed_norm - 0.2901).abs() < 1e-4);
    // The DC bound that fixes the optimum (python: 1 / sqrt(1/|W1(0)|^2 + G(0)^2/|W2(0)|^2)).
    let want = f(&pk["g_dp_d"]["dc_lower_bound"]);
    let got = selfsense_synth::gamma_dc_bound(&SynthProblem::paper());
    assert!((got - want).abs() < 1e-12 * want, "{got} vs {want}");
    assert!((default_syntheses()[0].gamma_dc_bound - want).abs() < 1e-12 * want);
}

/// The TOML section parses, has the daemon's keys, and its factored K is the synthesised K.
#[test]
fn toml_round_trips_the_controller() {
    let syn = &default_syntheses()[0];
    assert_eq!(problems()[0].1, SynthProblem::paper());
    let text = syn.to_toml();
    let v: toml::Value = toml::from_str(&text).expect("valid TOML");
    let c = &v["controller"];
    // The same keys as the shipped config's [controller], the form the daemon loads.
    let config_path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper-actuator.toml"
    );
    let config: toml::Value =
        toml::from_str(&std::fs::read_to_string(config_path).expect("config")).expect("toml");
    let keys = |t: &toml::Value| -> Vec<String> {
        let mut k: Vec<String> = t.as_table().expect("table").keys().cloned().collect();
        k.sort();
        k
    };
    assert_eq!(keys(c), keys(&config["controller"]));
    assert_eq!(c["kind"].as_str(), Some("hinf"));
    assert_eq!(c["discretisation"].as_str(), Some("tustin-prewarp"));
    let prewarp = c["prewarp_rad_s"].as_float().expect("prewarp");
    assert!((prewarp - 1.36e7f64.sqrt()).abs() < 1e-3, "{prewarp}");
    let factors = |x: &toml::Value| -> Vec<Vec<f64>> {
        x.as_array()
            .expect("array")
            .iter()
            .map(|p| {
                p.as_array()
                    .expect("factor")
                    .iter()
                    .map(|c| c.as_float().expect("float"))
                    .collect()
            })
            .collect()
    };
    let k = tf(
        c["gain_v_per_um"].as_float().expect("gain"),
        factors(&c["num"]),
        factors(&c["den"]),
    );
    // Every factor is first or second order and monic.
    for fac in k.num.iter().chain(k.den.iter()) {
        assert!(fac.len() == 2 || fac.len() == 3);
        assert_eq!(fac[0], 1.0);
    }
    // 10 significant digits in the file: the response agrees with what was meant to be
    // written (the strictly proper form) to 1e-7.
    let (loadable, note) = syn.loadable_tf();
    assert!(note.is_some(), "the paper's central controller is biproper");
    for w in [1e-4, 1.0, 100.0, 3688.0, 1e5] {
        let s = Complex::new(0.0, w);
        let a = k.eval_at(s);
        let b = loadable.eval_at(s);
        assert!((a - b).norm() < 1e-7 * b.norm(), "w = {w}: {a} vs {b}");
    }
    // And that form is the synthesised K but for the dropped zero's factor (its zero is at
    // 2.05e6 rad/s, so atan(w / 2.05e6): 0.10 degree at the resonance, 0.31 at 3x it).
    for (w, mag, deg) in [
        (1e-4, 1e-6, 1e-4),
        (1.0, 1e-6, 1e-4),
        (100.0, 1e-6, 0.01),
        (3688.0, 1e-5, 0.15),
        (1.1e4, 5e-5, 0.35),
    ] {
        let s = Complex::new(0.0, w);
        let a = loadable.eval_at(s);
        let b = syn.controller.eval_siso(s).expect("eval");
        assert!(
            (a.norm() / b.norm() - 1.0).abs() < mag,
            "w = {w}: |{a}| vs |{b}|"
        );
        let dphi = (a / b).arg().to_degrees().abs();
        assert!(dphi < deg, "w = {w}: phase {dphi} deg");
    }
}

/// Balanced truncation keeps the near-integrator pole, keeps the loop stable, and the
/// reduction error obeys the balanced-truncation bound ||K - Kr||_inf <= 2 sum(tail HSV).
#[test]
fn reduced_controller_obeys_the_truncation_bound() {
    let problem = SynthProblem::paper();
    let full = &default_syntheses()[0];
    let opts = SynthOptions {
        reduce_to: Some(4),
        ..SynthOptions::default()
    };
    let red = synthesize(&problem, &opts).expect("reduced");
    assert_eq!(red.controller.order(), 4);
    assert_eq!(red.full_order, 5);
    assert!(red.evaluation.stable);
    assert!(red
        .poles
        .iter()
        .any(|p| (p.re + 1e-3).abs() < 1e-9 && p.im == 0.0));
    let hsv = red.hankel_singular_values.clone().expect("hsv");
    let bound = 2.0 * hsv.iter().skip(3).sum::<f64>();
    let (err, _) = analysis::sup_over_frequency(|w| {
        let s = Complex::new(0.0, w);
        match (full.controller.eval_siso(s), red.controller.eval_siso(s)) {
            (Some(a), Some(b)) => (a - b).norm(),
            _ => f64::INFINITY,
        }
    });
    assert!(err <= bound * (1.0 + 1e-6), "error {err} > bound {bound}");
    // The error is not trivially zero: a state was really removed.
    assert!(err > 0.0);
}

/// Weights that violate the assumptions are refused with the weight named.
#[test]
fn invalid_weights_are_refused() {
    let mut p = SynthProblem::paper();
    p.w2 = tf(1.0, vec![], vec![vec![6.25e-5, 5.0]]);
    let e = synthesize(&p, &SynthOptions::default()).expect_err("strictly proper W2");
    assert!(e.to_string().contains("w2"), "{e}");
    let mut p = SynthProblem::paper();
    p.w1 = tf(1.0, vec![vec![0.03, 1.0]], vec![vec![1.0, 0.0]]);
    let e = synthesize(&p, &SynthOptions::default()).expect_err("integrator in W1");
    assert!(e.to_string().contains("w1"), "{e}");
}

/// A gamma below the optimum is refused with the reason, and the optimum itself is bracketed:
/// infeasible just below slycot's gamma_opt, feasible just above.
#[test]
fn gamma_below_the_optimum_is_infeasible() {
    let g = golden();
    let opt = f(&g["problems"][0]["gamma_opt"]);
    let below = SynthOptions {
        fixed_gamma: Some(opt * (1.0 - 1e-4)),
        ..SynthOptions::default()
    };
    let e = synthesize(&SynthProblem::paper(), &below).expect_err("below the optimum");
    assert!(
        matches!(e, selfsense_synth::SynthError::GammaInfeasible { .. }),
        "{e}"
    );
    let p = selfsense_synth::augment(&SynthProblem::paper()).expect("augment");
    let np = selfsense_synth::hinf::Normalised::new(&p).expect("normalise");
    assert!(np.solve(opt * (1.0 + 1e-4)).is_ok());
}

/// Gain, phase and modulus margins, without and with the 75 us loop delay, against a dense
/// (1e6-point, unrefined) python grid: the crossings agree to the grid's resolution.
#[test]
fn margins_match_python_with_and_without_loop_delay() {
    for ((name, _, golden), syn) in problems().iter().zip(reference_syntheses()) {
        let want = golden["controller_ref"]["margins"]
            .as_array()
            .expect("margins");
        let delayed = syn
            .delayed_margins
            .expect("delayed margins (default 75 us)");
        assert_eq!(delayed.0, f(&want[1]["delay_s"]));
        for (m, w) in [(syn.evaluation.margins, &want[0]), (delayed.1, &want[1])] {
            let tag = format!("{name}, delay {}", f(&w["delay_s"]));
            match (m.gain_margin_db, w["gain_margin_db"].as_f64()) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 0.02, "{tag}: GM {a} vs {b}"),
                (a, b) => assert_eq!(a.is_some(), b.is_some(), "{tag}: GM {a:?} vs {b:?}"),
            }
            match (m.phase_margin_deg, w["phase_margin_deg"].as_f64()) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 0.02, "{tag}: PM {a} vs {b}"),
                (a, b) => assert_eq!(a.is_some(), b.is_some(), "{tag}: PM {a:?} vs {b:?}"),
            }
            let mm = f(&w["modulus_margin"]);
            assert!(
                (m.modulus_margin - mm).abs() < 1e-4 * mm,
                "{tag}: modulus {} vs {mm}",
                m.modulus_margin
            );
        }
    }
}
