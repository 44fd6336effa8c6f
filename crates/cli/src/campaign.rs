//! `selfsense campaign`: an experiment over many drawn plants, the table of percentiles and
//! worst cases, shards for a cluster's job array and their merge.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use selfsense_experiment::campaign::{is_runaway, summarize, Campaign, RunMetrics};

/// `selfsense campaign ...`
#[derive(Debug, Subcommand)]
pub enum CampaignCmd {
    /// Run a campaign file (or one shard of it) and print its table; writes DIR/runs.csv,
    /// DIR/summary.json and the experiment file of each worst case (DIR/draw-N.toml, for
    /// `selfsense simulate`).
    Run(RunArgs),
    /// Merge the runs.csv of shards (the directories of `campaign run --shard K/N`), print
    /// the table of the whole campaign and write the worst cases' experiment files.
    Merge(MergeArgs),
}

/// `selfsense campaign run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The campaign file (experiments/campaign-*.toml).
    pub campaign: PathBuf,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Run only the draws i with i % N == K (K/N, K from 0; a Slurm job array passes
    /// `--shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT`).
    #[arg(long)]
    pub shard: Option<String>,
    /// Override the file's number of plants.
    #[arg(long)]
    pub plants: Option<usize>,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// A model override for every draw, after the file's (repeatable): the same campaign
    /// with a feature off, e.g. `--set observer.calibration.enabled=false`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// `selfsense campaign merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The campaign file the shards ran.
    pub campaign: PathBuf,
    /// The shards' output directories.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Where to write the merged runs.csv, summary.json and worst cases.
    #[arg(long)]
    pub out: PathBuf,
    /// The model overrides the shards ran with (`campaign run --set`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Runs the subcommand.
pub fn run(cmd: CampaignCmd) -> Result<()> {
    match cmd {
        CampaignCmd::Run(a) => run_campaign(&a),
        CampaignCmd::Merge(a) => merge(&a),
    }
}

fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let (k, n) = s
        .split_once('/')
        .with_context(|| format!("--shard {s}: give K/N, for example 0/4"))?;
    let (k, n): (usize, usize) = (
        k.trim()
            .parse()
            .with_context(|| format!("--shard {s}: K"))?,
        n.trim()
            .parse()
            .with_context(|| format!("--shard {s}: N"))?,
    );
    if n == 0 || k >= n {
        bail!("--shard {s}: need 0 <= K < N");
    }
    Ok((k, n))
}

fn run_campaign(a: &RunArgs) -> Result<()> {
    let mut c = Campaign::load_with(&a.campaign, &a.set)?;
    if let Some(n) = a.plants {
        if n == 0 {
            bail!("--plants 0: give at least one plant");
        }
        c.raw.plants = n;
    }
    let (k, n) = match &a.shard {
        Some(s) => parse_shard(s)?,
        None => (0, 1),
    };
    let indices: Vec<usize> = (0..c.raw.plants).filter(|i| i % n == k).collect();
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |p| p.get()));
    if jobs == 0 {
        bail!("--jobs 0: give at least one");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    eprintln!(
        "campaign {}: {} of {} plants x {:.1} s of {}, {jobs} threads",
        c.raw.name,
        indices.len(),
        c.raw.plants,
        c.experiment.ticks as f64 * c.experiment.plan.ts_s,
        c.experiment.raw.name
    );
    let bar = indicatif::ProgressBar::new(indices.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} plants  {elapsed} elapsed, {eta} left  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let start = std::time::Instant::now();
    let mut bad = 0;
    let runs = c.run(&indices, jobs, &mut |done, _, m| {
        bad += usize::from(!m.error.is_empty() || is_runaway(m, c.raw.runaway));
        bar.set_position(done as u64);
        bar.set_message(format!("{bad} failed or ran away"));
    });
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    write_outputs(&c, &runs, &a.out)?;
    println!("{}", table(&c, &runs));
    println!(
        "{} runs in {wall:.1} s on {jobs} threads ({:.0}x real time per thread)",
        runs.len(),
        runs.len() as f64 * c.experiment.ticks as f64 * c.experiment.plan.ts_s
            / wall.max(1e-9)
            / jobs as f64
    );
    Ok(())
}

fn merge(a: &MergeArgs) -> Result<()> {
    let c = Campaign::load_with(&a.campaign, &a.set)?;
    let mut runs: Vec<RunMetrics> = Vec::new();
    for dir in &a.shards {
        let path = dir.join("runs.csv");
        let mut r =
            csv::Reader::from_path(&path).with_context(|| format!("reading {}", path.display()))?;
        for (i, row) in r.deserialize().enumerate() {
            let m: RunMetrics =
                row.with_context(|| format!("{}: row {}", path.display(), i + 2))?;
            if m.index >= c.raw.plants {
                bail!(
                    "{}: row {}: draw {} is past the campaign's {} plants (another campaign?)",
                    path.display(),
                    i + 2,
                    m.index,
                    c.raw.plants
                );
            }
            let want = c.draw(m.index).seed;
            if m.seed != want {
                bail!(
                    "{}: row {}: draw {} has seed {} but this campaign draws {want} (another \
                     campaign file or seed?)",
                    path.display(),
                    i + 2,
                    m.index,
                    m.seed
                );
            }
            runs.push(m);
        }
    }
    runs.sort_by_key(|m| m.index);
    if let Some(w) = runs.windows(2).find(|w| w[0].index == w[1].index) {
        bail!(
            "draw {} appears in two shards: merge each shard once",
            w[0].index
        );
    }
    let missing = c.raw.plants - runs.len();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    write_outputs(&c, &runs, &a.out)?;
    println!("{}", table(&c, &runs));
    if missing > 0 {
        println!(
            "{missing} of {} draws are missing (shards not merged yet?)",
            c.raw.plants
        );
    }
    Ok(())
}

/// Writes `path` through a temporary name, so that it is whole or absent.
fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

fn write_outputs(c: &Campaign, runs: &[RunMetrics], out: &Path) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in runs {
        w.serialize(r).context("runs.csv")?;
    }
    let bytes = w.into_inner().context("runs.csv")?;
    write_atomic(
        &out.join("runs.csv"),
        &String::from_utf8(bytes).context("runs.csv")?,
    )?;
    let summary = serde_json::json!({
        "campaign": c.raw.name,
        "experiment": c.experiment.raw.name,
        "plants": c.raw.plants,
        "runs": runs.len(),
        "invalid_draws": runs.iter().filter(|r| !r.error.is_empty()).count(),
        "runaways": runs.iter().filter(|r| is_runaway(r, c.raw.runaway)).count(),
        "metrics": summarize(runs),
    });
    write_atomic(
        &out.join("summary.json"),
        &(serde_json::to_string_pretty(&summary)? + "\n"),
    )?;
    let mut worst: Vec<usize> = summarize(runs)
        .iter()
        .filter(|s| s.max > 0.0)
        .map(|s| s.worst_index)
        .collect();
    worst.sort_unstable();
    worst.dedup();
    for i in worst {
        let text = c.experiment_file(&c.draw(i))?;
        write_atomic(&out.join(format!("draw-{i}.toml")), &text)?;
    }
    Ok(())
}

fn table(c: &Campaign, runs: &[RunMetrics]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let ok = runs.iter().filter(|r| r.error.is_empty()).count();
    let _ = writeln!(
        s,
        "campaign {} ({}): {ok} runs of {}",
        c.raw.name, c.experiment.raw.name, c.raw.plants
    );
    let _ = writeln!(
        s,
        "{:<16} {:>4} {:>10} {:>10} {:>10} {:>6} {:>20}",
        "metric", "unit", "p50", "p95", "worst", "draw", "plant seed"
    );
    for m in summarize(runs) {
        let _ = writeln!(
            s,
            "{:<16} {:>4} {:>10.4} {:>10.4} {:>10.4} {:>6} {:>20}",
            m.name, m.unit, m.p50, m.p95, m.max, m.worst_index, m.worst_seed
        );
    }
    let r = c.raw.runaway;
    let runaways = runs.iter().filter(|m| is_runaway(m, r)).count();
    let _ = writeln!(
        s,
        "runaways (|y_true - y_ref| > {} um for > {} ms with no guard acting): {runaways}",
        r.error_um, r.duration_ms
    );
    let guarded = runs.iter().filter(|m| m.guard_ticks > 0).count();
    let faults = runs.iter().filter(|m| m.faults > 0).count();
    let slips = runs.iter().filter(|m| m.slips > 0).count();
    let _ = writeln!(
        s,
        "runs where a guard acted: {guarded}, runs that faulted: {faults}, runs where a grasp \
         slipped: {slips}"
    );
    if let Some(fl) = c.experiment.plan.force_limit {
        let over = runs
            .iter()
            .filter(|m| m.max_f_true_mn > 1.1 * fl.max_abs_n * 1e3)
            .count();
        let _ = writeln!(
            s,
            "runs with the true force above the force limit {} mN + 10 %: {over}",
            fl.max_abs_n * 1e3
        );
    }
    for m in runs.iter().filter(|m| !m.error.is_empty()).take(5) {
        let _ = writeln!(s, "draw {} did not run: {}", m.index, m.error);
    }
    let _ = write!(
        s,
        "reproduce a draw: selfsense simulate DIR/draw-N.toml --out out/draw-N --plot"
    );
    s
}
