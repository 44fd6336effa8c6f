//! `selfsense grasp` and `selfsense release`: one request each, then the fingers' phases
//! followed through `status` until the grasp is held (or found nothing, or slipped), or the
//! fingers are back where they started.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Result};
use clap::Args;
use selfsense_proto::request::Grasp;
use selfsense_proto::status::StatusReport;
use selfsense_proto::units::{parse_expect, Dimension};
use selfsense_proto::{Command, Payload};

use super::conn::Conn;

/// `selfsense grasp`.
#[derive(Debug, Clone, Args)]
pub struct GraspArgs {
    /// The force each finger holds: `2mN`.
    #[arg(long)]
    pub force: String,
    /// Approach (and release) speed: `20um/s`.
    #[arg(long, default_value = "20um/s")]
    pub speed: String,
    /// The fingers, e.g. `0,1` (default: every channel).
    #[arg(long, value_delimiter = ',')]
    pub fingers: Option<Vec<u8>>,
    /// Stop (no object) after this travel: `30um` (default: the model's
    /// `grasp_max_travel_um`).
    #[arg(long)]
    pub max_travel: Option<String>,
    /// The force that counts as a touch: `0.1mN` (default: the model's `grasp_touch_mn`).
    #[arg(long)]
    pub touch: Option<String>,
    /// Give up waiting after this long: `30s` (the grasp goes on in the daemon).
    #[arg(long, default_value = "30s")]
    pub timeout: String,
    #[command(flatten)]
    pub conn: Conn,
}

/// `selfsense release`.
#[derive(Debug, Clone, Args)]
pub struct ReleaseArgs {
    /// The fingers, e.g. `0,1` (default: every channel).
    #[arg(long, value_delimiter = ',')]
    pub fingers: Option<Vec<u8>>,
    /// Give up waiting after this long.
    #[arg(long, default_value = "30s")]
    pub timeout: String,
    #[command(flatten)]
    pub conn: Conn,
}

fn quantity(field: &str, text: &str, d: Dimension) -> Result<f64> {
    parse_expect(field, text, d).map_err(|e| anyhow!("bad-value: {e}"))
}

fn status(conn: &Conn) -> Result<StatusReport> {
    match conn.request(Command::Status)? {
        Payload::Status(s) => Ok(*s),
        other => bail!("the daemon answered status with {other:?}"),
    }
}

/// The fingers a command means: the list, or every channel of the daemon.
fn fingers_of(list: &Option<Vec<u8>>, s: &StatusReport) -> Vec<usize> {
    match list {
        Some(l) => l.iter().map(|f| usize::from(*f)).collect(),
        None => (0..s.channels.len()).collect(),
    }
}

/// Follows the fingers' phases, printing each change, until `done` says the outcome.
fn follow(
    conn: &Conn,
    fingers: &[usize],
    timeout: Duration,
    done: impl Fn(&[Option<String>]) -> Option<Result<()>>,
    report: impl Fn(&StatusReport, &[usize]) -> String,
) -> Result<()> {
    let start = Instant::now();
    let mut last: Vec<Option<String>> = vec![None; fingers.len()];
    loop {
        let s = status(conn)?;
        let phases: Vec<Option<String>> = fingers
            .iter()
            .map(|f| s.channels.get(*f).and_then(|c| c.grasp.clone()))
            .collect();
        for (i, f) in fingers.iter().enumerate() {
            if phases[i] != last[i] {
                let c = &s.channels[*f];
                println!(
                    "{:7.3} s  finger {f}: {:<22} F_hat {:6.3} mN  y_hat {:7.3} um",
                    start.elapsed().as_secs_f64(),
                    phases[i].as_deref().unwrap_or("idle"),
                    c.signals.f_hat_n * 1e3,
                    c.signals.y_hat_m * 1e6
                );
            }
        }
        if let Some(fault) = s.channels.iter().find_map(|c| c.fault.clone()) {
            bail!("fault: {fault}");
        }
        if let Some(outcome) = done(&phases) {
            match &outcome {
                Ok(()) => println!("{}", report(&s, fingers)),
                Err(_) => println!("{}", fingers_text(&s, fingers)),
            }
            return outcome;
        }
        last = phases;
        if start.elapsed() > timeout {
            bail!(
                "no outcome after {:.0} s (the fingers go on in the daemon: `selfsense status`)",
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn fingers_text(s: &StatusReport, fingers: &[usize]) -> String {
    fingers
        .iter()
        .map(|f| {
            let c = &s.channels[*f];
            format!(
                "finger {f} {:.3} mN at {:.3} um, {:.2} V",
                c.signals.f_hat_n * 1e3,
                c.signals.y_hat_m * 1e6,
                c.signals.u_v
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// `selfsense grasp`: exit 0 once every finger holds the force.
pub fn grasp(a: GraspArgs) -> Result<()> {
    let g = Grasp {
        force_n: quantity("force", &a.force, Dimension::Force)?,
        speed_m_per_s: quantity("speed", &a.speed, Dimension::LengthRate)?,
        fingers: a.fingers.clone(),
        max_travel_m: match &a.max_travel {
            Some(t) => Some(quantity("max-travel", t, Dimension::Length)?),
            None => None,
        },
        touch_n: match &a.touch {
            Some(t) => Some(quantity("touch", t, Dimension::Force)?),
            None => None,
        },
    };
    g.check().map_err(|e| anyhow!("bad-value: {e}"))?;
    let timeout = Duration::from_secs_f64(quantity("timeout", &a.timeout, Dimension::Time)?);
    let before = status(&a.conn)?;
    let fingers = fingers_of(&a.fingers, &before);
    a.conn.request(Command::Grasp(g))?;
    follow(
        &a.conn,
        &fingers,
        timeout,
        |p| {
            let is = |name: &str| p.iter().any(|x| x.as_deref() == Some(name));
            if is("slipped") {
                Some(Err(anyhow!(
                    "slipped: a finger lost the force (the object slipped or dropped); it \
                     holds its position: `selfsense release`"
                )))
            } else if is("no-object") && !is("no-object (returning)") {
                Some(Err(anyhow!(
                    "no object: a finger reached its maximum travel without a touch; the \
                     fingers are back where they started"
                )))
            } else if p.iter().all(|x| x.as_deref() == Some("held")) {
                Some(Ok(()))
            } else {
                None
            }
        },
        |s, f| format!("grasped: {}", fingers_text(s, f)),
    )
}

/// `selfsense release`: exit 0 once every finger is back where its grasp started.
pub fn release(a: ReleaseArgs) -> Result<()> {
    let timeout = Duration::from_secs_f64(quantity("timeout", &a.timeout, Dimension::Time)?);
    let before = status(&a.conn)?;
    let fingers = fingers_of(&a.fingers, &before);
    a.conn.request(Command::Release {
        fingers: a.fingers.clone(),
    })?;
    follow(
        &a.conn,
        &fingers,
        timeout,
        |p| p.iter().all(Option::is_none).then_some(Ok(())),
        |s, f| format!("released: {}", fingers_text(s, f)),
    )
}
