//! `selfsense watch`: the live view. The daemon streams decimated frames (1 to 50 Hz). On a
//! terminal this draws with ratatui on the alternate screen, sized to the terminal (a resize
//! redraws): per channel the present y_hat, F_hat and U, each with a chart of its recent
//! history as wide as the terminal leaves, and its range when there is room; `q`, Esc or
//! Ctrl-C quits and gives the terminal back as it was. When stdout is not a terminal (piped,
//! redirected) or with `--plain`, one plain line per frame, for scripts.

use std::collections::VecDeque;
use std::io::{IsTerminal, Write};
use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use ratatui::buffer::Buffer;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::crossterm::terminal::{self, EnterAlternateScreen, LeaveAlternateScreen};
use ratatui::crossterm::ExecutableCommand;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Paragraph, Sparkline, Widget};
use selfsense_proto::status::{ContactState, WatchFrame};
use selfsense_proto::ServerMessage;

/// Samples kept per signal: more than any terminal is wide.
const HISTORY: usize = 1024;

/// The frame rates the daemon streams: 1 to 50 per second (0 would stop the stream and
/// leave `watch` waiting for ever).
pub fn check_rate(rate_hz: f64) -> Result<()> {
    if !(rate_hz.is_finite() && (1.0..=50.0).contains(&rate_hz)) {
        bail!("--rate {rate_hz}: use 1 to 50 frames per second");
    }
    Ok(())
}

/// One line per frame: `t_s ch y_hat_um f_hat_mN u_v contact` for each channel, and the
/// self-calibration's state where the channel has one (`cal applied`, `cal learning 4.2 s`).
pub fn plain_line(f: &WatchFrame) -> String {
    let mut s = format!("t={:.4}s tick={}", f.t_s, f.tick);
    for c in &f.channels {
        s.push_str(&format!(
            " | ch{} y_hat={:.4}um F_hat={:.4}mN U={:.3}V {}",
            c.channel,
            c.signals.y_hat_m * 1e6,
            c.signals.f_hat_n * 1e3,
            c.signals.u_v,
            match c.contact {
                ContactState::Contact => "contact",
                ContactState::Free => "free",
            }
        ));
        if let Some(cal) = &c.calibration {
            s.push(' ');
            s.push_str(&cal.brief());
        }
    }
    if f.dropped > 0 {
        s.push_str(&format!(" | dropped {}", f.dropped));
    }
    s
}

/// Streams frames from the daemon at `rate_hz` until `count` frames (or until quit).
pub fn run(socket: &Path, rate_hz: f64, count: Option<u64>, plain: bool) -> Result<()> {
    check_rate(rate_hz)?;
    // Escape codes only on a terminal: piped or redirected, one plain line per frame.
    let plain = plain || !std::io::stdout().is_terminal();
    let mut client = crate::remote::conn::subscribe(socket, rate_hz)?;
    if plain {
        let mut n = 0u64;
        let mut out = std::io::stdout().lock();
        while count.is_none_or(|c| n < c) {
            if let ServerMessage::Frame(f) = client.next_message()? {
                n += 1;
                writeln!(out, "{}", plain_line(&f))?;
                out.flush()?;
            }
        }
        return Ok(());
    }
    // The frames are read on their own thread; this one draws and reads the keyboard.
    let (tx, rx) = mpsc::channel::<Result<WatchFrame>>();
    std::thread::Builder::new()
        .name("watch-frames".into())
        .spawn(move || loop {
            let sent = match client.next_message() {
                Ok(ServerMessage::Frame(f)) => tx.send(Ok(f)),
                Ok(_) => Ok(()),
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            if sent.is_err() {
                return;
            }
        })
        .context("starting the frame reader")?;
    let mut screen = Screen::enter()?;
    let mut view = View::new(rate_hz);
    let mut n = 0u64;
    let mut redraw = true;
    while count.is_none_or(|c| n < c) {
        if event::poll(Duration::from_millis(20)).context("reading the terminal")? {
            match event::read().context("reading the terminal")? {
                Event::Key(k) if k.kind == KeyEventKind::Press => {
                    let ctrl_c =
                        k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                    if ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) {
                        break;
                    }
                }
                Event::Resize(..) => redraw = true,
                _ => {}
            }
        }
        loop {
            match rx.try_recv() {
                Ok(Ok(f)) => {
                    view.push(&f);
                    n += 1;
                    redraw = true;
                }
                Ok(Err(e)) => return Err(e),
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => {
                    return Err(anyhow!("the daemon's frame stream ended"))
                }
            }
        }
        if redraw {
            screen
                .term
                .draw(|fr| view.render(fr.area(), fr.buffer_mut()))
                .context("drawing")?;
            redraw = false;
        }
    }
    screen.leave();
    Ok(())
}

/// The terminal in raw mode on its alternate screen; given back as it was when dropped
/// (on every return path, an error's included).
struct Screen {
    term: ratatui::Terminal<ratatui::backend::CrosstermBackend<std::io::Stdout>>,
    active: bool,
}

impl Screen {
    fn enter() -> Result<Screen> {
        terminal::enable_raw_mode().context("the terminal's raw mode")?;
        let mut out = std::io::stdout();
        if let Err(e) = out.execute(EnterAlternateScreen) {
            let _ = terminal::disable_raw_mode();
            return Err(e).context("the terminal's alternate screen");
        }
        let mut s = Screen {
            term: ratatui::Terminal::new(ratatui::backend::CrosstermBackend::new(out))
                .context("the terminal")?,
            active: true,
        };
        s.term.clear().context("clearing the terminal")?;
        Ok(s)
    }

    fn leave(&mut self) {
        if std::mem::replace(&mut self.active, false) {
            let _ = terminal::disable_raw_mode();
            let _ = self.term.backend_mut().execute(LeaveAlternateScreen);
            let _ = self.term.show_cursor();
        }
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        self.leave();
    }
}

/// The recent history of one signal.
#[derive(Debug, Default)]
struct Trace(VecDeque<f64>);

impl Trace {
    fn push(&mut self, v: f64) {
        if self.0.len() == HISTORY {
            self.0.pop_front();
        }
        self.0.push_back(v);
    }

    fn last(&self) -> f64 {
        self.0.back().copied().unwrap_or(f64::NAN)
    }

    /// Min and max of the finite values of the last `n`.
    fn range(&self, n: usize) -> Option<(f64, f64)> {
        let (lo, hi) = self
            .0
            .iter()
            .rev()
            .take(n)
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        (lo <= hi).then_some((lo, hi))
    }

    /// The last `n` values as bar heights 1 to 100 over their own range (0: no value).
    fn bars(&self, n: usize) -> Vec<u64> {
        let Some((lo, hi)) = self.range(n) else {
            return vec![0; n.min(self.0.len())];
        };
        let skip = self.0.len().saturating_sub(n);
        self.0
            .iter()
            .skip(skip)
            .map(|&v| {
                if !v.is_finite() {
                    0
                } else if hi > lo {
                    1 + ((v - lo) / (hi - lo) * 99.0).round() as u64
                } else {
                    50
                }
            })
            .collect()
    }
}

/// One channel's view.
#[derive(Debug, Default)]
struct ChannelView {
    channel: u8,
    contact: bool,
    /// The self-calibration in a few words (empty: none).
    calibration: String,
    y_ref_m: Option<f64>,
    f_ref_n: Option<f64>,
    y: Trace,
    f: Trace,
    u: Trace,
}

/// What the terminal shows: the latest frame's time and every channel's history.
#[derive(Debug)]
struct View {
    rate_hz: f64,
    t_s: f64,
    tick: u64,
    dropped: u64,
    channels: Vec<ChannelView>,
}

impl View {
    fn new(rate_hz: f64) -> View {
        View {
            rate_hz,
            t_s: f64::NAN,
            tick: 0,
            dropped: 0,
            channels: Vec::new(),
        }
    }

    fn push(&mut self, f: &WatchFrame) {
        self.t_s = f.t_s;
        self.tick = f.tick;
        self.dropped += f.dropped;
        for c in &f.channels {
            let i = match self.channels.iter().position(|v| v.channel == c.channel) {
                Some(i) => i,
                None => {
                    self.channels.push(ChannelView {
                        channel: c.channel,
                        ..ChannelView::default()
                    });
                    self.channels.len() - 1
                }
            };
            let v = &mut self.channels[i];
            v.contact = c.contact == ContactState::Contact;
            v.calibration = c
                .calibration
                .as_ref()
                .map(|k| k.brief())
                .unwrap_or_default();
            v.y_ref_m = c.signals.y_ref_m;
            v.f_ref_n = c.signals.f_ref_n;
            v.y.push(c.signals.y_hat_m);
            v.f.push(c.signals.f_hat_n);
            v.u.push(c.signals.u_v);
        }
    }

    /// Draws into `area` of `buf`: whatever its size, nothing is drawn outside it.
    fn render(&self, area: Rect, buf: &mut Buffer) {
        let mut rows = vec![Constraint::Length(1), Constraint::Length(1)];
        rows.extend(self.channels.iter().map(|_| Constraint::Length(5)));
        rows.push(Constraint::Length(1));
        rows.push(Constraint::Min(0));
        let parts = Layout::vertical(rows).split(area);
        Paragraph::new(format!(
            "selfsense watch  t {:.3} s  tick {}  {} Hz  dropped {}",
            self.t_s, self.tick, self.rate_hz, self.dropped
        ))
        .style(Style::new().add_modifier(Modifier::BOLD))
        .render(parts[0], buf);
        for (c, part) in self.channels.iter().zip(&parts[2..]) {
            render_channel(c, *part, buf);
        }
        let footer = parts[parts.len() - 2];
        Paragraph::new("q, Esc or Ctrl-C: quit").render(footer, buf);
    }
}

fn render_channel(c: &ChannelView, area: Rect, buf: &mut Buffer) {
    let rows = Layout::vertical([Constraint::Length(1); 4]).split(area);
    // The reference of the channel's closed loop: a displacement in control, a force in
    // force mode, none in observe.
    let reference = match (c.y_ref_m, c.f_ref_n) {
        (Some(y), _) => format!("y_ref {:.3} um", y * 1e6),
        (None, Some(f)) => format!("F_ref {:.3} mN", f * 1e3),
        (None, None) => "y_ref -".to_string(),
    };
    let title = format!(
        "channel {}  {}  {reference}  {}",
        c.channel,
        if c.contact { "IN CONTACT" } else { "free" },
        c.calibration,
    );
    let title_style = if c.contact {
        Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED)
    } else {
        Style::new().add_modifier(Modifier::BOLD)
    };
    Paragraph::new(Line::styled(title, title_style)).render(rows[0], buf);
    for (row, (name, trace, scale, unit, prec)) in rows[1..].iter().zip([
        ("y_hat", &c.y, 1e6, "um", 3usize),
        ("F_hat", &c.f, 1e3, "mN", 3),
        ("U", &c.u, 1.0, "V", 2),
    ]) {
        let label = format!(" {name:<5} {:>9.*} {unit:<2} ", prec, trace.last() * scale);
        let label_w = (label.chars().count() as u16).min(row.width);
        // The range beside the chart only where the chart keeps 20 columns.
        let range_w = if row.width >= label_w + 20 + 26 {
            26
        } else {
            0
        };
        let [l, chart, r] = Layout::horizontal([
            Constraint::Length(label_w),
            Constraint::Min(0),
            Constraint::Length(range_w),
        ])
        .areas(*row);
        Paragraph::new(label).render(l, buf);
        let bars = trace.bars(chart.width as usize);
        Sparkline::default().data(&bars).max(100).render(chart, buf);
        if range_w > 0 {
            if let Some((lo, hi)) = trace.range(chart.width as usize) {
                Paragraph::new(format!(
                    " [{:.*} .. {:.*}]",
                    prec,
                    lo * scale,
                    prec,
                    hi * scale
                ))
                .render(r, buf);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame as the daemon sends it (built from its JSON, as the CLI reads it).
    fn frame(k: u64) -> WatchFrame {
        let channels: Vec<serde_json::Value> = (0..2)
            .map(|ch| {
                serde_json::json!({
                    "channel": ch,
                    "y_ref_m": if ch == 0 { Some(5e-6) } else { None },
                    "f_ref_n": if ch == 1 { Some(2e-3) } else { None },
                    "y_hat_m": 1e-6 * k as f64,
                    "f_hat_n": 1e-4,
                    "u_v": 0.5 * k as f64,
                    "uo_v": 0.0,
                    "contact": if ch == 1 { "contact" } else { "free" },
                })
            })
            .collect();
        serde_json::from_value(serde_json::json!({
            "tick": k * 1000,
            "t_s": k as f64 * 0.05,
            "channels": channels,
            "dropped": 0,
        }))
        .expect("a watch frame")
    }

    /// The lines of a view of `frames` frames drawn into `width` x 16 cells.
    fn rendered(frames: u64, width: u16) -> Vec<String> {
        let mut v = View::new(20.0);
        for k in 0..frames {
            v.push(&frame(k));
        }
        let area = Rect::new(0, 0, width, 16);
        let mut buf = Buffer::empty(area);
        v.render(area, &mut buf);
        (0..area.height)
            .map(|y| (0..area.width).map(|x| buf[(x, y)].symbol()).collect())
            .collect()
    }

    /// Issue 14: `watch` overflowed a 40-column terminal. Drawn into 40 columns, every line
    /// fits (the buffer is the terminal) and still shows each value with its unit.
    #[test]
    fn issue14_the_view_fits_a_40_column_terminal() {
        let lines = rendered(100, 40);
        let all = lines.join("\n");
        assert!(all.contains("channel 0  free  y_ref 5.000 um"), "{all}");
        assert!(
            all.contains("channel 1  IN CONTACT  F_ref 2.000 mN"),
            "{all}"
        );
        assert!(all.contains("y_hat    99.000 um"), "{all}");
        assert!(all.contains("U         49.50 V"), "{all}");
        // No range column at 40 columns; a chart of what is left.
        assert!(!all.contains(".. "), "{all}");
        assert!(lines[3].contains('█'), "{all}");
    }

    /// A wide terminal gets the range of what the chart shows.
    #[test]
    fn a_wide_terminal_shows_the_ranges() {
        let all = rendered(10, 120).join("\n");
        assert!(all.contains("[0.000 .. 9.000]"), "{all}");
        assert!(all.contains("[0.00 .. 4.50]"), "{all}");
    }

    #[test]
    fn bars_span_their_range_and_leave_gaps_empty() {
        let mut t = Trace::default();
        for v in [0.0, 1.0, f64::NAN, 2.0] {
            t.push(v);
        }
        assert_eq!(t.bars(10), [1, 51, 0, 100]);
        assert_eq!(t.bars(2), [0, 50]);
        let mut flat = Trace::default();
        flat.push(5.0);
        assert_eq!(flat.bars(3), [50]);
    }
}
