//! `selfsense`: the command line of the selfsense self-sensing piezo controller.
//!
//! Exit codes: [`EXIT_CODES`] (shown by `--help`, the man page and the README).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use selfsense_manual::{ExitStatus, Shell, EXIT_USAGE};

mod calibration;
mod campaign;
mod identify;
mod paths;
mod remote;
mod replay;
mod report;
mod scope;
mod simulate;
mod synth;
mod watch;

/// The exit codes of `selfsense`. The daemon's own codes (`selfsensed --help`) are other
/// numbers except 0, 1 and 64, which mean the same in both.
const EXIT_CODES: &[ExitStatus] = &[
    ExitStatus {
        code: 0,
        meaning: "success",
    },
    ExitStatus {
        code: 1,
        meaning: "the command failed, or the daemon refused it or cannot be reached (the \
                  message says what and where)",
    },
    ExitStatus {
        code: EXIT_USAGE,
        meaning: "bad arguments: an unknown subcommand or option, a missing or malformed \
                  value (sysexits EX_USAGE)",
    },
];

/// Self-sensing control of piezoelectric cantilevers: offline tools and the daemon's CLI.
#[derive(Debug, Parser)]
#[command(
    name = "selfsense",
    version,
    about,
    after_help = selfsense_manual::exit_codes_help(EXIT_CODES)
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run an experiment file on the simulated plant (virtual clock, as fast as the CPU
    /// allows) and write DIR/recording.csv, its .meta.json and DIR/summary.json.
    Simulate {
        /// The experiment file (experiments/*.toml).
        experiment: PathBuf,
        /// Output directory (created).
        #[arg(long)]
        out: PathBuf,
        /// Run it with this actuator model instead of the one the experiment names (its
        /// `model_overrides` still apply): your own model through the shipped experiments.
        #[arg(long, value_name = "FILE")]
        model: Option<PathBuf>,
        /// Also draw the PNG plots into DIR.
        #[arg(long)]
        plot: bool,
    },
    /// Print the metrics of a run: DIR/summary.json if there is one, else computed from the
    /// recording (estimation errors over the whole run).
    Summary {
        /// A directory holding recording.csv (and maybe summary.json), or a recording .csv.
        recording: PathBuf,
    },
    /// Draw a recording to PNG files (displacement, force, voltage).
    Plot {
        /// A directory holding recording.csv, or a recording .csv file.
        recording: PathBuf,
        /// Where to write the PNGs (default: next to the recording).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Identify the self-sensing parameters (d_p and D, H, s_p, beta, the Prandtl-Ishlinskii
    /// weights, the creep, the leakage R_fp and the dielectric absorption k_DA, tau_DA) from
    /// recordings of the identify-* experiments, and write the model sections in the
    /// config's form.
    Identify(identify::IdentifyArgs),
    /// Mixed-sensitivity H-infinity synthesis (Glover-Doyle, gamma bisection) for the
    /// model's plant d_p D(s): prints gamma, poles, zeros, margins, step metrics, and the
    /// controller section to load.
    Synth(synth::SynthArgs),
    /// Run the observer of a config over recorded U and U_o (a recording, or a CSV with
    /// t_s, u_v, uo_v and optional external sensors) and write DIR/recording.csv and
    /// DIR/summary.json.
    Replay(replay::ReplayArgs),
    /// Robustness campaigns: one experiment over many simulated plants drawn from
    /// distributions on `[plant]` keys, in parallel; percentiles and worst cases of the
    /// truth metrics, shards for a cluster's job array and their merge.
    #[command(subcommand)]
    Campaign(campaign::CampaignCmd),
    /// The metrics of a daemon recording, found in the recording itself: every reference
    /// step it contains (overshoot, 2 % settling, static error) and the estimation errors of
    /// each mode segment, as tables.
    Metrics {
        /// A directory holding recording.csv, or a recording .csv file.
        recording: PathBuf,
        /// Also write the summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Print what a Comedi device offers and a [backend.comedi] section to start from.
    Probe {
        /// The device node.
        #[arg(default_value = "/dev/comedi0")]
        device: PathBuf,
    },
    #[command(flatten)]
    Daemon(remote::DaemonCmd),
    /// Print the completion script for SHELL (bash, zsh, fish, elvish, powershell): the
    /// Debian package installs them; from source, e.g. `selfsense completions bash >
    /// ~/.local/share/bash-completion/completions/selfsense`.
    #[command(hide = true)]
    Completions {
        /// The shell.
        shell: Shell,
    },
    /// Write the man pages (selfsense.1 and one per subcommand) into DIR.
    #[command(hide = true)]
    Man {
        /// The directory (created).
        dir: PathBuf,
    },
}

/// The recording a command is given: DIR/recording.csv for a directory, else the file.
fn recording_csv(path: &std::path::Path) -> PathBuf {
    if path.is_dir() {
        path.join("recording.csv")
    } else {
        path.to_owned()
    }
}

/// An error and its causes, each once: `a: b: c`. A cause whose text a message already
/// carries (an error that prints its source, then the same source in the chain) is not
/// repeated.
fn error_text(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let s = cause.to_string();
        if s.is_empty() || out.ends_with(&s) || out.contains(&format!("{s}: ")) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&s);
    }
    out
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Cmd::Simulate {
            experiment,
            out,
            model,
            plot,
        } => simulate::run(&experiment, model.as_deref(), &out, plot).map(|_| ()),
        Cmd::Summary { recording } => {
            println!("{}", report::summary_of(&recording)?);
            Ok(())
        }
        Cmd::Plot { recording, out } => {
            let csv = recording_csv(&recording);
            let dir = out.unwrap_or_else(|| {
                csv.parent()
                    .map(|p| p.to_path_buf())
                    .unwrap_or_else(|| PathBuf::from("."))
            });
            for png in selfsense_analysis::plot_recording(&csv, &dir)? {
                println!("{}", png.display());
            }
            Ok(())
        }
        Cmd::Identify(a) => identify::run(&a),
        Cmd::Synth(a) => synth::run(&a),
        Cmd::Replay(a) => replay::run(&a),
        Cmd::Campaign(c) => campaign::run(c),
        Cmd::Metrics { recording, json } => {
            report::metrics(&recording_csv(&recording), json.as_deref())
        }
        Cmd::Probe { device } => match selfsense_comedi::probe(&device) {
            Ok(report) => {
                print!("{report}");
                Ok(())
            }
            // The backend's own message names the daemon's feature.
            Err(selfsense_comedi::OpenError::Unsupported) => anyhow::bail!(
                "probe {}: this selfsense was built without Comedi support: rebuild it with \
                 the cargo feature `comedi` of selfsense-cli (`cargo build --release -p \
                 selfsense-cli --features comedi`; needs libcomedi-dev); the Debian \
                 package's selfsense has it",
                device.display()
            ),
            Err(e) => anyhow::bail!("probe {}: {e}", device.display()),
        },
        Cmd::Daemon(c) => remote::run(c),
        Cmd::Completions { shell } => {
            selfsense_manual::completions::<Cli>(shell, &mut std::io::stdout());
            Ok(())
        }
        Cmd::Man { dir } => {
            let pages = selfsense_manual::man_pages::<Cli>(&dir, EXIT_CODES, &["selfsensed(1)"])
                .with_context(|| format!("writing the man pages into {}", dir.display()))?;
            for p in pages {
                println!("{}", p.display());
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    // Every warning of the libraries (a cut line, a reader's anomaly) reaches stderr.
    selfsense_manual::init_logging("warn");
    let cli = match selfsense_manual::parse::<Cli>() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_text(&e));
            ExitCode::FAILURE
        }
    }
}
