//! PNG plots of a recording, min/max-decimated per pixel column so that an hour at 20 kHz
//! plots in one streaming pass with memory bounded by the image width.
//!
//! For each channel: `ch<N>_displacement.png` (y_ref, y_true, y_hat, y_hat_qs in µm),
//! `ch<N>_force.png` (F_ref, F_true, F_hat in mN), `ch<N>_voltage.png` (U in V), against time in
//! seconds. Series that are NaN throughout (no truth on the bench, no reference outside
//! control) are left out. The title is the sidecar's experiment name (or the file name).
//!
//! Text is drawn with plotters' `ab_glyph` renderer from a TrueType file read at run time:
//! `$SELFSENSE_PLOT_FONT` if set, else the first of [`FONT_CANDIDATES`] that exists (Debian:
//! package `fonts-dejavu-core`). No system font library is needed.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;

use selfsense_record::{meta_path_for, RecordingMeta};
use selfsense_telemetry::Frame;

use selfsense_record::{ReadError, RecordingReader};

/// Font files tried in order when `$SELFSENSE_PLOT_FONT` is not set.
pub const FONT_CANDIDATES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Plot errors.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The recording could not be read.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The recording has no rows.
    #[error("{0}: no rows to plot")]
    Empty(PathBuf),
    /// No usable font.
    #[error("no TrueType font found (tried $SELFSENSE_PLOT_FONT and {tried}); install Debian's fonts-dejavu-core or set SELFSENSE_PLOT_FONT")]
    NoFont {
        /// The paths tried.
        tried: String,
    },
    /// The output directory could not be created.
    #[error("{path}: {source}")]
    Io {
        /// The directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Drawing or encoding failed.
    #[error("{path}: drawing failed: {message}")]
    Draw {
        /// The PNG.
        path: PathBuf,
        /// plotters' message.
        message: String,
    },
}

/// Image size and decimation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlotOptions {
    /// Width, pixels (also the number of min/max buckets).
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            width: 1200,
            height: 500,
        }
    }
}

static FONT: OnceLock<Result<(), String>> = OnceLock::new();

fn ensure_font() -> Result<(), PlotError> {
    FONT.get_or_init(|| {
        let mut paths: Vec<PathBuf> = Vec::new();
        if let Some(p) = std::env::var_os("SELFSENSE_PLOT_FONT") {
            paths.push(p.into());
        }
        paths.extend(FONT_CANDIDATES.iter().map(PathBuf::from));
        for p in &paths {
            if let Ok(bytes) = std::fs::read(p) {
                // Registered once per process: the font lives as long as the program.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err(paths
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "))
    })
    .clone()
    .map_err(|tried| PlotError::NoFont { tried })
}

/// Min and max of the samples that fell in one time bucket, with their times, and whether
/// samples without a value (NaN: y_ref in observe mode, a truth column a bench does not
/// have) came before or after the bucket's values: the line breaks there.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Bucket {
    min: f64,
    t_min: f64,
    max: f64,
    t_max: f64,
    gap_before: bool,
    gap_after: bool,
}

impl Bucket {
    const EMPTY: Bucket = Bucket {
        min: f64::INFINITY,
        t_min: f64::NAN,
        max: f64::NEG_INFINITY,
        t_max: f64::NAN,
        gap_before: false,
        gap_after: false,
    };

    fn is_empty(&self) -> bool {
        self.min > self.max
    }

    fn push(&mut self, t: f64, y: f64) {
        if !y.is_finite() {
            if self.is_empty() {
                self.gap_before = true;
            } else {
                self.gap_after = true;
            }
            return;
        }
        // A gap inside one bucket is narrower than a pixel column: not drawn.
        self.gap_after = false;
        if y < self.min {
            self.min = y;
            self.t_min = t;
        }
        if y > self.max {
            self.max = y;
            self.t_max = t;
        }
    }

    fn merge(a: Bucket, b: Bucket) -> Bucket {
        let mut m = a;
        // A gap inside the merged bucket (between a's values and b's) is narrower than one
        // bucket, and so than a pixel column: only the gaps at its ends are kept.
        match (a.is_empty(), b.is_empty()) {
            (true, _) => {
                m.gap_before = a.gap_before || b.gap_before;
                m.gap_after = b.gap_after;
            }
            (false, true) => m.gap_after = a.gap_after || b.gap_before,
            (false, false) => m.gap_after = b.gap_after,
        }
        if b.min < m.min {
            m.min = b.min;
            m.t_min = b.t_min;
        }
        if b.max > m.max {
            m.max = b.max;
            m.t_max = b.t_max;
        }
        m
    }
}

/// One decimated series: `n` buckets of equal length over `[t0, t0 + span)`.
#[derive(Debug, Clone)]
struct Series {
    name: &'static str,
    buckets: Vec<Bucket>,
}

impl Series {
    fn new(name: &'static str, n: usize) -> Self {
        Series {
            name,
            buckets: vec![Bucket::EMPTY; n],
        }
    }

    fn is_empty(&self) -> bool {
        self.buckets.iter().all(Bucket::is_empty)
    }

    /// Halves the resolution: bucket `i` becomes buckets `2i` and `2i + 1` merged.
    fn zoom_out(&mut self) {
        let n = self.buckets.len();
        for i in 0..n / 2 {
            self.buckets[i] = Bucket::merge(self.buckets[2 * i], self.buckets[2 * i + 1]);
        }
        for b in &mut self.buckets[n / 2..] {
            *b = Bucket::EMPTY;
        }
    }

    /// The extremes of every bucket in time order, scaled: a line through them shows every
    /// peak of the full-rate signal. A point of NaN marks a gap, where the line stops.
    fn points(&self, scale: f64) -> Vec<(f64, f64)> {
        const GAP: (f64, f64) = (f64::NAN, f64::NAN);
        let mut v = Vec::with_capacity(2 * self.buckets.len());
        for b in &self.buckets {
            if b.gap_before {
                v.push(GAP);
            }
            if b.is_empty() {
                continue;
            }
            let (a, c) = if b.t_min <= b.t_max {
                ((b.t_min, b.min), (b.t_max, b.max))
            } else {
                ((b.t_max, b.max), (b.t_min, b.min))
            };
            v.push((a.0, a.1 * scale));
            if c != a {
                v.push((c.0, c.1 * scale));
            }
            if b.gap_after {
                v.push(GAP);
            }
        }
        v
    }
}

const SERIES: [&str; 8] = [
    "y_ref", "y_true", "y_hat", "y_hat_qs", "F_true", "F_hat", "U", "F_ref",
];

/// Min/max decimation in one pass of unknown length: the buckets cover `[t0, t0 + span)`;
/// a sample past the end doubles the span and merges the buckets pairwise, so between half
/// and all of the buckets are in use at the end.
#[derive(Debug)]
struct Decimator {
    nb: usize,
    t0: f64,
    t_last: f64,
    span: f64,
    channels: Vec<(u8, Vec<Series>)>,
}

impl Decimator {
    fn new(nb: usize, initial_span_s: f64) -> Self {
        Decimator {
            nb,
            t0: f64::NAN,
            t_last: f64::NAN,
            span: initial_span_s,
            channels: Vec::new(),
        }
    }

    fn push(&mut self, f: &Frame) {
        if self.t0.is_nan() {
            self.t0 = f.t_s;
        }
        self.t_last = if self.t_last.is_nan() {
            f.t_s
        } else {
            self.t_last.max(f.t_s)
        };
        while f.t_s - self.t0 >= self.span {
            self.span *= 2.0;
            for (_, ss) in &mut self.channels {
                ss.iter_mut().for_each(Series::zoom_out);
            }
        }
        let ci = match self.channels.iter().position(|(c, _)| *c == f.channel) {
            Some(i) => i,
            None => {
                let ss = SERIES.iter().map(|n| Series::new(n, self.nb)).collect();
                self.channels.push((f.channel, ss));
                self.channels.len() - 1
            }
        };
        let b = ((((f.t_s - self.t0) / self.span) * self.nb as f64) as usize).min(self.nb - 1);
        let ss = &mut self.channels[ci].1;
        for (k, y) in [
            f.y_ref_m,
            f.y_true_m,
            f.y_hat_m,
            f.y_hat_qs_m,
            f.f_true_n,
            f.f_hat_n,
            f.u_v,
            f.f_ref_n,
        ]
        .into_iter()
        .enumerate()
        {
            ss[k].buckets[b].push(f.t_s, y);
        }
    }
}

/// Plots a recording with the default size; returns the PNGs written.
pub fn plot_recording(csv: &Path, out_dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    plot_recording_with(csv, out_dir, &PlotOptions::default())
}

/// Plots a recording in one streaming pass; returns the PNGs written (three per channel, in
/// channel order).
pub fn plot_recording_with(
    csv: &Path,
    out_dir: &Path,
    opts: &PlotOptions,
) -> Result<Vec<PathBuf>, PlotError> {
    ensure_font()?;
    let meta = RecordingMeta::read(&meta_path_for(csv)).ok();
    // Twice the pixel width, so that at least one bucket per pixel column is in use.
    let nb = 2 * opts.width.max(16) as usize;
    // Start at one sample per bucket; the span doubles as the data comes.
    let initial_span_s = meta
        .as_ref()
        .map(|m| m.sample_rate_hz)
        .filter(|r| r.is_finite() && *r > 0.0)
        .map_or(1e-3, |r| nb as f64 / r);
    let mut dec = Decimator::new(nb, initial_span_s);
    for f in RecordingReader::open(csv)? {
        dec.push(&f?);
    }
    if dec.channels.is_empty() {
        return Err(PlotError::Empty(csv.to_owned()));
    }
    dec.channels.sort_by_key(|(c, _)| *c);
    let (t0, mut t1) = (dec.t0, dec.t_last);
    if t1 <= t0 {
        t1 = t0 + 1e-3;
    }
    let title = meta
        .map(|m| m.experiment)
        .filter(|e| !e.is_empty())
        .unwrap_or_else(|| {
            csv.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
    std::fs::create_dir_all(out_dir).map_err(|source| PlotError::Io {
        path: out_dir.to_owned(),
        source,
    })?;
    let mut out = Vec::new();
    for (ch, s) in &dec.channels {
        let panels: [(&str, &str, f64, &[usize]); 3] = [
            ("displacement", "displacement [µm]", 1e6, &[0, 1, 2, 3]),
            ("force", "force [mN]", 1e3, &[7, 4, 5]),
            ("voltage", "voltage U [V]", 1.0, &[6]),
        ];
        for (file, ylabel, scale, which) in panels {
            let path = out_dir.join(format!("ch{ch}_{file}.png"));
            let series: Vec<(&'static str, Vec<(f64, f64)>)> = which
                .iter()
                .map(|&k| &s[k])
                .filter(|se| !se.is_empty())
                .map(|se| (se.name, se.points(scale)))
                .collect();
            draw(
                &path,
                opts,
                &format!("{title} - channel {ch} - {file}"),
                ylabel,
                (t0, t1),
                &series,
            )
            .map_err(|message| PlotError::Draw {
                path: path.clone(),
                message,
            })?;
            out.push(path);
        }
    }
    Ok(out)
}

fn colour(name: &str) -> RGBColor {
    match name {
        "y_ref" | "F_ref" | "U" => RGBColor(0, 0, 0),
        "y_true" | "F_true" => RGBColor(120, 170, 230),
        "y_hat" | "F_hat" => RGBColor(214, 39, 40),
        _ => RGBColor(44, 160, 44),
    }
}

fn draw(
    path: &Path,
    opts: &PlotOptions,
    title: &str,
    ylabel: &str,
    (t0, t1): (f64, f64),
    series: &[(&'static str, Vec<(f64, f64)>)],
) -> Result<(), String> {
    let (mut lo, mut hi) = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.1))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        (lo, hi) = (-1.0, 1.0);
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        0.05 * hi.abs().max(1e-3)
    };
    let (lo, hi) = (lo - pad, hi + pad);
    let root = BitMapBackend::new(path, (opts.width, opts.height)).into_drawing_area();
    let e = |e: &dyn std::fmt::Display| e.to_string();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(t0..t1, lo..hi)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("time [s]")
        .y_desc(ylabel)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .draw()
        .map_err(|x| e(&x))?;
    for (name, pts) in series {
        let c = colour(name);
        // Truth and reference wide underneath, estimates narrow on top: overlaps stay visible.
        let w = match *name {
            "y_true" | "F_true" => 4,
            "y_ref" | "F_ref" => 3,
            _ => 2,
        };
        // Separate segments, not one wide polyline: plotters joins wide polylines with miters,
        // which spike far out of the chart at the acute angles of min/max zig-zags.
        chart
            .draw_series(
                pts.windows(2)
                    .filter(|s| s[0].0.is_finite() && s[1].0.is_finite())
                    .map(|s| PathElement::new(vec![s[0], s[1]], c.stroke_width(w))),
            )
            .map_err(|x| e(&x))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(w)));
    }
    if !series.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|x| e(&x))?;
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes_in_time_order_and_skips_gaps_and_nan() {
        let mut s = Series::new("y_hat", 4);
        // Bucket 0: rises to a one-sample spike, then a dip: max before min.
        for (t, y) in [(0.0, 1.0), (0.1, 9.0), (0.2, 2.0), (0.3, -5.0), (0.4, 1.0)] {
            s.buckets[0].push(t, y);
        }
        // Bucket 1: empty (gap). Bucket 2: min before max, with a NaN in between.
        for (t, y) in [(2.0, 0.5), (2.1, f64::NAN), (2.2, 3.0)] {
            s.buckets[2].push(t, y);
        }
        // Bucket 3: a single sample.
        s.buckets[3].push(3.5, 7.0);
        let p = s.points(1e6);
        assert_eq!(
            p,
            [
                (0.1, 9e6),
                (0.3, -5e6),
                (2.0, 0.5e6),
                (2.2, 3e6),
                (3.5, 7e6)
            ]
        );
        // Zooming out merges pairs and keeps the extremes and their times.
        s.zoom_out();
        assert_eq!(
            s.points(1.0),
            [(0.1, 9.0), (0.3, -5.0), (2.0, 0.5), (3.5, 7.0)]
        );
        assert!(!s.is_empty());
        assert!(Series::new("x", 3).is_empty());
    }

    /// Issue 14: y_ref has no value in observe mode; the line stopped at the switch to
    /// observe and started again at the return to control instead of joining the two with a
    /// ramp that never happened.
    #[test]
    fn issue14_no_line_across_samples_without_a_value() {
        let mut d = Decimator::new(8, 0.008);
        for k in 0..8000u64 {
            let t = k as f64 * 1e-3;
            // Control at 1 um for 2 s, observe (no reference) for 4 s, control at 5 um.
            let y_ref = match k {
                0..2000 => 1e-6,
                2000..6000 => f64::NAN,
                _ => 5e-6,
            };
            d.push(&Frame {
                tick: k,
                t_s: t,
                y_ref_m: y_ref,
                ..Frame::EMPTY
            });
        }
        let p = d.channels[0].1[0].points(1e6);
        let gaps: Vec<usize> = (0..p.len()).filter(|&i| p[i].0.is_nan()).collect();
        assert!(!gaps.is_empty(), "{p:?}");
        // Every segment between gaps holds one level only: none joins 1 um to 5 um.
        for seg in p.split(|q| q.0.is_nan()) {
            let levels: Vec<f64> = seg.iter().map(|q| q.1).collect();
            assert!(
                levels.iter().all(|&y| (y - 1.0).abs() < 1e-9)
                    || levels.iter().all(|&y| (y - 5.0).abs() < 1e-9),
                "a segment joins the two levels: {seg:?}"
            );
        }
    }

    #[test]
    fn one_pass_decimation_of_unknown_length_keeps_every_spike() {
        // 100 s at 1 kHz into 64 buckets that start out covering 64 ms: one spike per
        // 10 s must survive all the zooming out, and at least half the buckets are used.
        let mut d = Decimator::new(64, 0.064);
        for k in 0..100_000u64 {
            let spike = k % 10_000 == 5_000;
            d.push(&Frame {
                tick: k,
                t_s: k as f64 * 1e-3,
                u_v: if spike { 100.0 + k as f64 / 1e4 } else { 0.0 },
                ..Frame::EMPTY
            });
        }
        assert!(d.span >= 100.0 && d.span < 200.0, "{}", d.span);
        let u = &d.channels[0].1[6];
        let used = u.buckets.iter().filter(|b| !b.is_empty()).count();
        assert!(used >= 32, "{used}");
        let spikes: Vec<(f64, f64)> = u.points(1.0).into_iter().filter(|p| p.1 > 1.0).collect();
        assert_eq!(spikes.len(), 10);
        for (i, (t, y)) in spikes.iter().enumerate() {
            let k = (i * 10_000 + 5_000) as f64;
            assert_eq!((*t, *y), (k * 1e-3, 100.0 + k / 1e4));
        }
    }
}
