//! `selfsense identify`: the actuator model's identified sections from recordings of the
//! `experiments/identify-*.toml` experiments (or the bench's equivalents).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use selfsense_identify::{identify, load_base_model, Options, Order, Recordings, Signals};

/// Identify d_p, D(s), H(s), s_p, beta, the Prandtl-Ishlinskii hysteresis, the creep, the
/// leakage resistance and the dielectric absorption from recordings (any subset); print the
/// fit quality and write the config sections.
#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    /// Long voltage holds in free conditions with an external displacement column
    /// (identify-hold): R_fp, k_DA, tau_DA. The other fits then use these values.
    #[arg(long)]
    pub hold: Option<PathBuf>,
    /// Voltage steps (or a PRBS) in free conditions with an external displacement column
    /// (identify-step): D(s), H(s), alpha, d_p. A recording .csv or its directory.
    #[arg(long)]
    pub step: Option<PathBuf>,
    /// Slow triangular sweep with minor loops, free (identify-sweep): the hysteresis.
    #[arg(long)]
    pub sweep: Option<PathBuf>,
    /// Long voltage step, free (identify-creep): the creep.
    #[arg(long)]
    pub creep: Option<PathBuf>,
    /// Force series at constant voltage with force and displacement columns
    /// (identify-force): s_p and beta.
    #[arg(long)]
    pub force: Option<PathBuf>,
    /// The actuator model whose circuit values (C, C_r, H's discretisation; R_fp, k_DA,
    /// tau_DA without --hold) compute the charge, and whose D and H start the fits
    /// (default: $SELFSENSE_MODEL, else the shipped paper-actuator.toml, from any directory).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Number of plays of the hysteresis, the linear (r = 0) one included.
    #[arg(long, default_value_t = 15)]
    pub n_plays: usize,
    /// The input range the thresholds cover, V (thresholds i * span / n_plays); default:
    /// the sweep's peak |U|.
    #[arg(long)]
    pub threshold_span_v: Option<f64>,
    /// Exponent of the threshold grid, thresholds span * (i / n_plays)^power: 1 uniform,
    /// above 1 denser at low voltage.
    #[arg(long, default_value_t = 1.5)]
    pub threshold_power: f64,
    /// Number of first-order creep terms.
    #[arg(long, default_value_t = 2)]
    pub creep_terms: usize,
    /// Orders of D as `ZEROS/POLES`, each `REAL+PAIRS` (default: the model's, 1+1/1+1).
    #[arg(long)]
    pub d_orders: Option<String>,
    /// Orders of H as `ZEROS/POLES`, each `REAL+PAIRS` (default: the model's, 3+0/3+0).
    #[arg(long)]
    pub h_orders: Option<String>,
    /// Write the config sections (TOML) here; default: standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Put the identified sections into this model file in place of its own, keeping the
    /// rest of the file and its comments (written atomically, after the result loads). It
    /// may be the --model file itself: `cp config/paper-actuator.toml my-actuator.toml`,
    /// then `--model my-actuator.toml --into my-actuator.toml`.
    #[arg(long, value_name = "MODEL")]
    pub into: Option<PathBuf>,
}

fn orders(text: &Option<String>, flag: &str) -> Result<Option<(Order, Order)>> {
    let Some(t) = text else { return Ok(None) };
    let parsed = t
        .split_once('/')
        .and_then(|(z, p)| Some((Order::parse(z)?, Order::parse(p)?)));
    match parsed {
        Some((z, p)) if z.degree() <= p.degree() && p.degree() > 0 => Ok(Some((z, p))),
        Some(_) => bail!("{flag} {t}: the numerator's degree must not exceed the denominator's"),
        None => bail!("{flag} {t}: expected ZEROS/POLES with each REAL+PAIRS, e.g. 1+1/1+1"),
    }
}

fn read(path: &Option<PathBuf>) -> Result<Option<Signals>> {
    let Some(p) = path else { return Ok(None) };
    let csv = if p.is_dir() {
        p.join("recording.csv")
    } else {
        p.clone()
    };
    eprintln!("reading {}", csv.display());
    Ok(Some(Signals::read_csv(&csv)?))
}

/// Runs `selfsense identify`.
pub fn run(args: &IdentifyArgs) -> Result<()> {
    if args.hold.is_none()
        && args.step.is_none()
        && args.sweep.is_none()
        && args.creep.is_none()
        && args.force.is_none()
    {
        bail!("give at least one of --hold, --step, --sweep, --creep, --force");
    }
    let model = crate::paths::model_or_default(args.model.as_deref())?;
    let base = load_base_model(&model)?;
    let opts = Options {
        n_plays: args.n_plays,
        threshold_span_v: args.threshold_span_v,
        threshold_power: args.threshold_power,
        creep_terms: args.creep_terms,
        d_orders: orders(&args.d_orders, "--d-orders")?,
        h_orders: orders(&args.h_orders, "--h-orders")?,
        ..Options::default()
    };
    let rec = Recordings {
        hold: read(&args.hold)?,
        step: read(&args.step)?,
        sweep: read(&args.sweep)?,
        creep: read(&args.creep)?,
        force: read(&args.force)?,
    };
    let id = identify(&base, &rec, &opts)?;
    eprint!("{}", id.report());
    let mut toml = String::new();
    toml.push_str(&format!("# {}\n", command_line(args, &model)));
    toml.push_str(&id.to_toml());
    if let Some(p) = &args.out {
        write(p, &toml)?;
        eprintln!("wrote {}", p.display());
    }
    if let Some(m) = &args.into {
        let tables = crate::paths::write_into_model(m, &toml)?;
        eprintln!(
            "{}: [{}] replaced (the rest kept)",
            m.display(),
            tables.join("], [")
        );
    }
    if args.out.is_none() && args.into.is_none() {
        print!("{toml}");
    }
    Ok(())
}

fn write(p: &Path, text: &str) -> Result<()> {
    std::fs::write(p, text).with_context(|| format!("cannot write {}", p.display()))
}

fn command_line(args: &IdentifyArgs, model: &Path) -> String {
    let mut s = String::from("selfsense identify");
    for (flag, v) in [
        ("--hold", &args.hold),
        ("--step", &args.step),
        ("--sweep", &args.sweep),
        ("--creep", &args.creep),
        ("--force", &args.force),
    ] {
        if let Some(p) = v {
            s.push_str(&format!(" {flag} {}", p.display()));
        }
    }
    s.push_str(&format!(
        " --model {} --n-plays {} --creep-terms {}",
        model.display(),
        args.n_plays,
        args.creep_terms
    ));
    if let Some(v) = args.threshold_span_v {
        s.push_str(&format!(" --threshold-span-v {v}"));
    }
    s.push_str(&format!(" --threshold-power {}", args.threshold_power));
    for (flag, v) in [
        ("--d-orders", &args.d_orders),
        ("--h-orders", &args.h_orders),
    ] {
        if let Some(t) = v {
            s.push_str(&format!(" {flag} {t}"));
        }
    }
    s
}
