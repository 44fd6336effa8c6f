//! `selfsense watch`: the live view. The daemon streams decimated frames (1 to 50 Hz); this
//! draws, per channel, the present y_hat, F_hat and U and a small chart of each over the last
//! few seconds, with plain ANSI escapes (no terminal library). `--plain` prints one line per
//! frame instead, for scripts.

use std::collections::VecDeque;
use std::io::Write;
use std::path::Path;

use std::io::IsTerminal;

use anyhow::{bail, Result};
use selfsense_proto::status::{ContactState, WatchFrame};
use selfsense_proto::ServerMessage;

const HISTORY: usize = 60;
const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];

/// A one-line chart of `values` scaled to their own range, with the range printed.
pub fn sparkline(values: &VecDeque<f64>) -> String {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return String::new();
    }
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = hi - lo;
    values
        .iter()
        .map(|v| {
            if !v.is_finite() {
                ' '
            } else if span <= 0.0 {
                BARS[3]
            } else {
                let i = ((v - lo) / span * 7.0).round() as usize;
                BARS[i.min(7)]
            }
        })
        .collect()
}

#[derive(Default)]
struct History {
    y: VecDeque<f64>,
    f: VecDeque<f64>,
    u: VecDeque<f64>,
}

fn push(q: &mut VecDeque<f64>, v: f64) {
    if q.len() == HISTORY {
        q.pop_front();
    }
    q.push_back(v);
}

fn range(q: &VecDeque<f64>, scale: f64) -> String {
    let lo = q
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(f64::INFINITY, f64::min);
    let hi = q
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    if lo.is_finite() {
        format!("[{:.3} .. {:.3}]", lo * scale, hi * scale)
    } else {
        String::new()
    }
}

/// The frame rates the daemon streams: 1 to 50 per second (0 would stop the stream and
/// leave `watch` waiting for ever).
pub fn check_rate(rate_hz: f64) -> Result<()> {
    if !(rate_hz.is_finite() && (1.0..=50.0).contains(&rate_hz)) {
        bail!("--rate {rate_hz}: use 1 to 50 frames per second");
    }
    Ok(())
}

/// One line per frame: `t_s ch y_hat_um f_hat_mN u_v contact` for each channel.
pub fn plain_line(f: &WatchFrame) -> String {
    let mut s = format!("t={:.4}s tick={}", f.t_s, f.tick);
    for c in &f.channels {
        s.push_str(&format!(
            " | ch{} y_hat={:.4}um F_hat={:.4}mN U={:.3}V {}",
            c.channel,
            c.y_hat_m * 1e6,
            c.f_hat_n * 1e3,
            c.u_v,
            match c.contact {
                ContactState::Contact => "contact",
                ContactState::Free => "free",
            }
        ));
    }
    if f.dropped > 0 {
        s.push_str(&format!(" | dropped {}", f.dropped));
    }
    s
}

/// Streams frames from the daemon at `rate_hz` until `count` frames (or forever).
pub fn run(socket: &Path, rate_hz: f64, count: Option<u64>, plain: bool) -> Result<()> {
    check_rate(rate_hz)?;
    // Escape codes only on a terminal: piped or redirected, one plain line per frame.
    let plain = plain || !std::io::stdout().is_terminal();
    let mut client = crate::remote::conn::subscribe(socket, rate_hz)?;
    let mut hist: Vec<History> = Vec::new();
    let mut n = 0u64;
    let mut dropped = 0u64;
    let out = std::io::stdout();
    if !plain {
        print!("\x1b[2J");
    }
    while count.is_none_or(|c| n < c) {
        let ServerMessage::Frame(f) = client.next_message()? else {
            continue;
        };
        n += 1;
        dropped += f.dropped;
        if plain {
            println!("{}", plain_line(&f));
            continue;
        }
        if hist.len() < f.channels.len() {
            hist.resize_with(f.channels.len(), History::default);
        }
        let mut s = String::from("\x1b[H");
        s.push_str(&format!(
            "selfsense watch: t = {:>9.3} s  tick {:>10}  {} Hz  dropped {}\x1b[K\n\x1b[K\n",
            f.t_s, f.tick, rate_hz, dropped
        ));
        for (c, h) in f.channels.iter().zip(hist.iter_mut()) {
            push(&mut h.y, c.y_hat_m);
            push(&mut h.f, c.f_hat_n);
            push(&mut h.u, c.u_v);
            s.push_str(&format!(
                "channel {}  {}  y_ref {}\x1b[K\n",
                c.channel,
                match c.contact {
                    ContactState::Contact => "IN CONTACT",
                    ContactState::Free => "free      ",
                },
                c.y_ref_m
                    .map_or("-".to_string(), |v| format!("{:.3} um", v * 1e6))
            ));
            s.push_str(&format!(
                "  y_hat {:>10.3} um  {} {}\x1b[K\n",
                c.y_hat_m * 1e6,
                sparkline(&h.y),
                range(&h.y, 1e6)
            ));
            s.push_str(&format!(
                "  F_hat {:>10.3} mN  {} {}\x1b[K\n",
                c.f_hat_n * 1e3,
                sparkline(&h.f),
                range(&h.f, 1e3)
            ));
            s.push_str(&format!(
                "  U     {:>10.2} V   {} {}\x1b[K\n\x1b[K\n",
                c.u_v,
                sparkline(&h.u),
                range(&h.u, 1.0)
            ));
        }
        s.push_str("Ctrl-C to quit\x1b[K\n");
        let mut o = out.lock();
        o.write_all(s.as_bytes())?;
        o.flush()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sparkline_spans_the_bars() {
        let q: VecDeque<f64> = [0.0, 1.0, 2.0, 7.0, f64::NAN].into_iter().collect();
        assert_eq!(sparkline(&q), "▁▂▃█ ");
        let flat: VecDeque<f64> = [5.0, 5.0].into_iter().collect();
        assert_eq!(sparkline(&flat), "▄▄");
    }
}
