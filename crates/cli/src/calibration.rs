//! `selfsense calibration`: the daemon's free-motion self-calibration, through the typed
//! protocol (`selfsense_proto::Command::Calibration`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use selfsense_proto::request::CalibrationAction;
use selfsense_proto::status::{CalibrationReport, ChannelCalibration};
use selfsense_proto::{Command, Payload};

use crate::remote::{Client, Conn};

/// `selfsense calibration ...`
#[derive(Debug, Clone, Args)]
pub struct CalibrationArgs {
    #[command(subcommand)]
    action: Action,
    /// Channel (default: all).
    #[arg(long, global = true, allow_negative_numbers = true,
          value_parser = crate::remote::conn::channel_arg())]
    channel: Option<u8>,
    #[command(flatten)]
    conn: Conn,
}

#[derive(Debug, Clone, Subcommand)]
enum Action {
    /// Each parameter with its standard deviation, the number of updates, whether it learns.
    Show {
        /// The report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Learn again (in declared free motion: `selfsense contact-mode free`).
    Enable,
    /// Stop learning; the corrections learnt so far stay in use.
    Disable,
    /// Forget what was learnt: corrections 0, uncertainty back to the prior.
    Reset,
    /// Write the learnt parameters of one channel as an `[observer.calibration]` `initial`
    /// fragment to paste into its model file (the daemon starts from them then).
    Save {
        /// The file to write (refused if it exists).
        file: PathBuf,
    },
}

fn report(c: &mut Client, channel: Option<u8>) -> Result<CalibrationReport> {
    match c.request(Command::Calibration {
        action: CalibrationAction::Show,
        channel,
    })? {
        Payload::Calibration(r) => Ok(r),
        other => bail!("the daemon answered calibration with {other:?}"),
    }
}

/// Runs the subcommand.
pub fn run(a: CalibrationArgs) -> Result<()> {
    let mut c = Client::connect(&a.conn.path())?;
    let (action, what) = match a.action {
        Action::Show { json } => {
            let r = report(&mut c, a.channel)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                for ch in &r.channels {
                    print!("{}", text(ch));
                }
            }
            return Ok(());
        }
        Action::Save { file } => {
            let channel = a.channel.unwrap_or(0);
            let r = report(&mut c, Some(channel))?;
            let ch = r
                .channels
                .first()
                .context("the daemon reported no channel")?;
            if !ch.configured {
                bail!("channel {channel} has no self-calibration: nothing to save");
            }
            let text = fragment(ch);
            // create_new: never overwrite; write then rename is not needed for a new file
            // that is whole once written (a crash leaves a file the loader refuses).
            let mut f = std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&file)
                .with_context(|| format!("creating {}", file.display()))?;
            std::io::Write::write_all(&mut f, text.as_bytes())
                .with_context(|| format!("writing {}", file.display()))?;
            println!(
                "ok: channel {channel}'s calibration ({} updates) written to {}",
                ch.updates,
                file.display()
            );
            return Ok(());
        }
        Action::Enable => (CalibrationAction::Enable, "learning enabled"),
        Action::Disable => (CalibrationAction::Disable, "learning disabled"),
        Action::Reset => (CalibrationAction::Reset, "calibration reset"),
    };
    c.request(Command::Calibration {
        action,
        channel: a.channel,
    })?;
    println!("ok: {what}");
    Ok(())
}

fn text(ch: &ChannelCalibration) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    if !ch.configured {
        let _ = writeln!(
            s,
            "channel {}: no self-calibration in its model file",
            ch.channel
        );
        return s;
    }
    let _ = writeln!(
        s,
        "channel {}: {} ({}), {} updates, {}",
        ch.channel,
        if ch.enabled {
            "learning"
        } else {
            "not learning"
        },
        ch.learns,
        ch.updates,
        ch.applied_text()
    );
    for p in &ch.parameters {
        let _ = writeln!(s, "  {:<12} {:+9.4}  +/- {:.4}", p.name, p.value, p.sd);
    }
    s
}

/// The model-file fragment: the parameters in the calibration's order.
fn fragment(ch: &ChannelCalibration) -> String {
    let mut s = format!(
        "# Learnt by selfsensed's free-motion self-calibration, channel {}, {} updates.\n\
         # Paste into the [observer.calibration] table of the channel's model file: the\n\
         # daemon then starts from these corrections (same plays and lags_s).\n\
         # Order: {}\n",
        ch.channel,
        ch.updates,
        ch.parameters
            .iter()
            .map(|p| p.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let values: Vec<String> = ch
        .parameters
        .iter()
        .map(|p| format!("{:e}", p.value))
        .collect();
    s.push_str(&format!("initial = [{}]\n", values.join(", ")));
    s
}
