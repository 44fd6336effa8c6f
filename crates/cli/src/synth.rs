//! `selfsense synth`: mixed-sensitivity H-infinity synthesis for an actuator model.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use selfsense_synth::{synthesize, tf, SynthError, SynthOptions, SynthProblem, Tf};

/// Arguments of `selfsense synth`.
#[derive(Debug, clap::Args)]
pub struct SynthArgs {
    /// The actuator model whose plant G = d_p D(s) is used (its piezo section; default:
    /// $SELFSENSE_MODEL, else the shipped paper-actuator.toml, from any directory).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Weight W1 on the error as `NUM/DEN`, polynomial coefficients highest power first,
    /// comma-separated (default: the paper's Eq. 39, `0.03,1/1,0.001`).
    #[arg(long, default_value = "0.03,1/1,0.001")]
    pub w1: String,
    /// Weight W2 on the control as `NUM/DEN` (default: Eq. 39, `2e-5,1/6.25e-5,5`).
    #[arg(long, default_value = "2e-5,1/6.25e-5,5")]
    pub w2: String,
    /// Compute the controller at this gamma instead of just above the optimum.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Relative margin above the optimal gamma at which the central controller is computed.
    #[arg(long, default_value_t = 1e-3)]
    pub backoff: f64,
    /// Reduce the controller to this order (balanced truncation; the near-integrator kept).
    #[arg(long)]
    pub reduce: Option<usize>,
    /// Write the controller section here (a TOML fragment).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Put the controller section into this model file in place of its `[controller]`,
    /// keeping the rest of the file and its comments (written atomically). It may be the
    /// `--config` file itself.
    #[arg(long, value_name = "MODEL")]
    pub into: Option<PathBuf>,
}

fn parse_poly(text: &str, what: &str) -> Result<Vec<f64>> {
    let v: Result<Vec<f64>, _> = text.split(',').map(|c| c.trim().parse::<f64>()).collect();
    let v =
        v.with_context(|| format!("{what}: `{text}` is not a comma-separated list of numbers"))?;
    if v.is_empty() || v.iter().any(|c| !c.is_finite()) || v[0] == 0.0 {
        bail!("{what}: `{text}` needs finite coefficients and a non-zero leading one");
    }
    Ok(v)
}

fn parse_weight(text: &str, what: &str) -> Result<Tf> {
    let (n, d) = text
        .split_once('/')
        .with_context(|| format!("{what}: `{text}`: write NUM/DEN, e.g. 0.03,1/1,0.001"))?;
    Ok(tf(
        1.0,
        vec![parse_poly(n, &format!("{what} numerator"))?],
        vec![parse_poly(d, &format!("{what} denominator"))?],
    ))
}

/// Runs the synthesis and prints the report; writes the TOML section if asked.
pub fn run(a: &SynthArgs) -> Result<()> {
    let config = crate::paths::model_or_default(a.config.as_deref())?;
    crate::paths::refuse_daemon_config(&config, "--config")?;
    let plan = selfsense_config::load_actuator(&config, &[])?;
    let d = &plan.observer.dynamics.tf;
    let plant = tf(
        d.gain * plan.observer.d_p_m_per_v * 1e6,
        d.num.clone(),
        d.den.clone(),
    );
    let problem = SynthProblem {
        plant,
        w1: parse_weight(&a.w1, "--w1")?,
        w2: parse_weight(&a.w2, "--w2")?,
    };
    if !(a.backoff.is_finite() && a.backoff > 0.0) {
        bail!("--backoff {}: must be a positive number", a.backoff);
    }
    let opts = SynthOptions {
        gamma_backoff: a.backoff,
        fixed_gamma: a.gamma,
        reduce_to: a.reduce,
        sample_rate_hz: 1.0 / plan.ts_s,
        ..SynthOptions::default()
    };
    let syn = match synthesize(&problem, &opts) {
        Ok(s) => s,
        Err(e @ SynthError::GammaInfeasible { .. }) => {
            // Say where the feasible gammas start: the optimum, from the bisection.
            let free = SynthOptions {
                fixed_gamma: None,
                ..opts.clone()
            };
            return Err(match synthesize(&problem, &free) {
                Ok(s) => anyhow::anyhow!(
                    "H-infinity synthesis: {e}; the optimum for these weights is gamma = {:.6}: \
                     give --gamma above it, or leave --gamma out (then {:.6}, the optimum plus \
                     the --backoff margin)",
                    s.gamma_opt,
                    s.gamma
                ),
                Err(_) => anyhow::Error::new(e).context("H-infinity synthesis"),
            });
        }
        Err(e) => return Err(anyhow::Error::new(e).context("H-infinity synthesis")),
    };
    println!("{syn}");
    let toml = syn.to_toml();
    if let Some(p) = &a.out {
        std::fs::write(p, &toml).with_context(|| format!("writing {}", p.display()))?;
        println!("controller section written to {}", p.display());
    }
    if let Some(model) = &a.into {
        crate::paths::write_into_model(model, &toml)?;
        println!(
            "[controller] of {} replaced (the rest kept)",
            model.display()
        );
    }
    if a.out.is_none() && a.into.is_none() {
        println!("{toml}");
    }
    Ok(())
}
