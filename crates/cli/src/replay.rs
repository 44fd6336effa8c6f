//! `selfsense replay`: the daemon's observer run offline over recorded U and U_o.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::{Context, Result};
use selfsense_replay::{
    contact_override, parse_window, replay_to_dir, variant_override, ColumnMap, ForceCorrection,
    GapPolicy, ReplayOptions, UTiming, DEFAULT_PERIOD_TOLERANCE,
};

/// The observer variant (docs/model.md section 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Variant {
    /// y_hat = Delta (y_s_free - c (beta/alpha) F_s) - c s_p F_s.
    Corrected,
    /// The paper's literal form, y_hat = Delta y_s_free - c s_p F_s.
    Paper,
}

/// Missing samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Gaps {
    /// A gap is an error.
    Error,
    /// Step over it as over a charge-amplifier reset (no output rows for it).
    Bridge,
}

/// What the U column holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UTimingArg {
    /// The voltage held over the interval that ended at the row's sample (ADC reading).
    Held,
    /// The voltage written at the row's instant (a logged command): shifted by one row.
    Written,
}

/// Arguments of `selfsense replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The input: a selfsense recording (recording.csv), or any CSV with a time column
    /// (`t_s`, `t [ms]`, ...) or `tick`, `u_v` and `uo_v` (or `U [V]`, `Uo [mV]`, ...), and
    /// optionally `y_ref_m`, `y_ext_m`, `f_ext_n` (external sensors) and `reset` (relay closed).
    pub input: PathBuf,
    /// The actuator model (observer parameters and sample rate), e.g. config/paper-actuator.toml.
    #[arg(long, value_name = "CFG")]
    pub config: PathBuf,
    /// Output directory: recording.csv, recording.meta.json, summary.json (written only when
    /// the replay completes).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Override a config key before validation, e.g. `--set piezo.s_p_um_per_mn=1.30`
    /// (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The observer variant (default: the config's `observer.force_correction`).
    #[arg(long, value_enum)]
    pub variant: Option<Variant>,
    /// The contact mode for the whole replay: auto, free or contact (default: the config's).
    #[arg(long, value_name = "MODE", value_parser = ["auto", "free", "contact"])]
    pub contact_mode: Option<String>,
    /// The channel to replay (a recording or CSV with a `channel` column).
    #[arg(long, default_value_t = 0)]
    pub channel: u8,
    /// Map a header to a role, optionally with its unit: `y_ext=y [um]`, `u=CH1:V`. Roles:
    /// t, tick, channel, u, uo, y_ref, y_ext, f_ext, reset (repeatable).
    #[arg(long = "columns", value_name = "ROLE=HEADER[:UNIT]")]
    pub columns: Vec<String>,
    /// The sample period of an input that has a `tick` column and no time column, seconds.
    #[arg(long, value_name = "SECONDS")]
    pub tick_period_s: Option<f64>,
    /// Interpolate the input linearly onto the config's sample grid instead of refusing a
    /// different sample period.
    #[arg(long)]
    pub resample: bool,
    /// How far a row's time may lie off the config's grid t0 + n Ts, as a fraction of Ts.
    #[arg(long, value_name = "FRACTION", default_value_t = DEFAULT_PERIOD_TOLERANCE)]
    pub period_tolerance: f64,
    /// Missing samples: an error, or bridged like a charge-amplifier reset.
    #[arg(long, value_enum, default_value = "error")]
    pub gaps: Gaps,
    /// What the U column holds.
    #[arg(long, value_enum, default_value = "held")]
    pub u_timing: UTimingArg,
    /// Write and evaluate rows from this time on (the observer still starts at the first
    /// row), seconds.
    #[arg(long, value_name = "SECONDS")]
    pub from: Option<f64>,
    /// Stop after this time, seconds.
    #[arg(long, value_name = "SECONDS")]
    pub to: Option<f64>,
    /// An error-metrics window `NAME=T0:T1` in seconds (repeatable; default: the whole
    /// replay).
    #[arg(long = "window", value_name = "NAME=T0:T1")]
    pub windows: Vec<String>,
    /// No progress bar (it is shown only when stderr is a terminal anyway).
    #[arg(long)]
    pub no_progress: bool,
}

impl ReplayArgs {
    /// The library's options: overrides from `--set`, `--variant` and `--contact-mode`.
    pub fn options(&self) -> Result<ReplayOptions> {
        let mut overrides = self.set.clone();
        if let Some(v) = self.variant {
            overrides.push(variant_override(match v {
                Variant::Corrected => ForceCorrection::Corrected,
                Variant::Paper => ForceCorrection::Paper,
            }));
        }
        if let Some(m) = &self.contact_mode {
            overrides.push(contact_override(m)?);
        }
        let mut columns = ColumnMap::new();
        for c in &self.columns {
            columns.add(c)?;
        }
        let windows = self
            .windows
            .iter()
            .map(|w| parse_window(w))
            .collect::<Result<Vec<_>, _>>()?;
        let opts = ReplayOptions {
            overrides,
            channel: self.channel,
            columns,
            tick_period_s: self.tick_period_s,
            period_tolerance: self.period_tolerance,
            resample: self.resample,
            gaps: match self.gaps {
                Gaps::Error => GapPolicy::Error,
                Gaps::Bridge => GapPolicy::Bridge,
            },
            u_timing: match self.u_timing {
                UTimingArg::Held => UTiming::Held,
                UTimingArg::Written => UTiming::Written,
            },
            from_s: self.from,
            to_s: self.to,
            windows,
        };
        opts.validate()?;
        Ok(opts)
    }
}

/// Runs `selfsense replay`: prints the summary table and the paths written.
pub fn run(args: &ReplayArgs) -> Result<()> {
    crate::paths::refuse_daemon_config(&args.config, "--config")?;
    let opts = args.options()?;
    let bar = (!args.no_progress && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(0);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "replay [{bar:30}] {bytes}/{total_bytes} {bytes_per_sec} eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut progress = |read: u64, total: u64| {
        if let Some(b) = &bar {
            b.set_length(total.max(read));
            b.set_position(read);
        }
    };
    let result = replay_to_dir(&args.input, &args.config, &args.out, &opts, &mut progress);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let o = result.with_context(|| format!("replaying {}", args.input.display()))?;
    let v = serde_json::to_value(&o.summary)?;
    println!("{}", crate::report::summary_table(&v));
    let r = &o.summary.replay;
    println!(
        "   {} ticks ({} written) at {:.3e} samples/s; {} observer, contact {}",
        r.ticks_stepped, r.rows_written, r.samples_per_s, r.force_correction, r.contact_mode
    );
    if let Some(c) = &r.change_from_recorded {
        let rel = |x: Option<f64>| x.map_or("-".to_owned(), |v| format!("{v:.1e}"));
        println!(
            "   against the recorded estimates: y_hat max {:.3e} m (relative {}), F_hat max {:.3e} N (relative {})",
            c.y_hat_m.max_abs_diff,
            rel(c.y_hat_m.relative),
            c.f_hat_n.max_abs_diff,
            rel(c.f_hat_n.relative)
        );
    }
    for w in &r.warnings {
        eprintln!("warning: {w}");
    }
    println!("recording: {}", o.recording.display());
    println!("summary:   {}", o.summary_path.display());
    Ok(())
}
