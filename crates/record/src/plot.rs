//! PNG plots of a recording, min/max-decimated per pixel column so that an hour at 20 kHz
//! plots in two streaming passes with memory bounded by the image width.
//!
//! For each channel: `ch<N>_displacement.png` (y_ref, y_true, y_hat, y_hat_qs in µm),
//! `ch<N>_force.png` (F_true, F_hat in mN), `ch<N>_voltage.png` (U in V), against time in
//! seconds. Series that are NaN throughout (no truth on the bench, no reference outside
//! control) are left out. The title is the sidecar's experiment name (or the file name).
//!
//! Text is drawn with plotters' `ab_glyph` renderer from a TrueType file read at run time:
//! `$SELFSENSE_PLOT_FONT` if set, else the first of [`FONT_CANDIDATES`] that exists (Debian:
//! package `fonts-dejavu-core`). No system font library is needed.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::meta::{meta_path_for, RecordingMeta};
use crate::reader::{ReadError, RecordingReader};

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

/// Min and max of the samples that fell in one pixel column, in the order they came.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    min: f64,
    max: f64,
    min_first: bool,
    n: u32,
}

impl Bucket {
    const EMPTY: Bucket = Bucket {
        min: f64::INFINITY,
        max: f64::NEG_INFINITY,
        min_first: true,
        n: 0,
    };

    fn push(&mut self, y: f64) {
        if !y.is_finite() {
            return;
        }
        if y < self.min {
            self.min = y;
            if self.n > 0 && y < self.max {
                self.min_first = false;
            }
        }
        if y > self.max {
            self.max = y;
            if self.n > 0 && y > self.min {
                self.min_first = true;
            }
        }
        self.n += 1;
    }
}

/// One decimated series.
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
        self.buckets.iter().all(|b| b.n == 0)
    }

    fn points(&self, t0: f64, dt: f64, scale: f64) -> Vec<(f64, f64)> {
        let mut v = Vec::with_capacity(2 * self.buckets.len());
        for (i, b) in self.buckets.iter().enumerate() {
            if b.n == 0 {
                continue;
            }
            let x = t0 + (i as f64 + 0.5) * dt;
            let (a, c) = if b.min_first {
                (b.min, b.max)
            } else {
                (b.max, b.min)
            };
            v.push((x, a * scale));
            if c != a {
                v.push((x, c * scale));
            }
        }
        v
    }
}

const SERIES: [&str; 7] = [
    "y_ref", "y_true", "y_hat", "y_hat_qs", "F_true", "F_hat", "U",
];

/// Plots a recording with the default size; returns the PNGs written.
pub fn plot_recording(csv: &Path, out_dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    plot_recording_with(csv, out_dir, &PlotOptions::default())
}

/// Plots a recording; returns the PNGs written (three per channel).
pub fn plot_recording_with(
    csv: &Path,
    out_dir: &Path,
    opts: &PlotOptions,
) -> Result<Vec<PathBuf>, PlotError> {
    ensure_font()?;
    // Pass 1: time range and channels.
    let mut range: Option<(f64, f64)> = None;
    let mut channels: Vec<u8> = Vec::new();
    for f in RecordingReader::open(csv)? {
        let f = f?;
        range = Some(match range {
            None => (f.t_s, f.t_s),
            Some((a, b)) => (a.min(f.t_s), b.max(f.t_s)),
        });
        if !channels.contains(&f.channel) {
            channels.push(f.channel);
        }
    }
    let Some((t0, mut t1)) = range else {
        return Err(PlotError::Empty(csv.to_owned()));
    };
    if t1 <= t0 {
        t1 = t0 + 1e-3;
    }
    channels.sort_unstable();
    let nb = opts.width.max(16) as usize;
    let dt = (t1 - t0) / nb as f64;
    // Pass 2: min/max per pixel column.
    let mut data: Vec<Vec<Series>> = channels
        .iter()
        .map(|_| SERIES.iter().map(|n| Series::new(n, nb)).collect())
        .collect();
    for f in RecordingReader::open(csv)? {
        let f = f?;
        let Some(ci) = channels.iter().position(|c| *c == f.channel) else {
            continue;
        };
        let b = (((f.t_s - t0) / dt) as usize).min(nb - 1);
        let s = &mut data[ci];
        for (k, y) in [
            f.y_ref_m,
            f.y_true_m,
            f.y_hat_m,
            f.y_hat_qs_m,
            f.f_true_n,
            f.f_hat_n,
            f.u_v,
        ]
        .into_iter()
        .enumerate()
        {
            s[k].buckets[b].push(y);
        }
    }
    let title = RecordingMeta::read(&meta_path_for(csv))
        .map(|m| m.experiment)
        .ok()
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
    for (ci, ch) in channels.iter().enumerate() {
        let s = &data[ci];
        let panels: [(&str, &str, f64, &[usize]); 3] = [
            ("displacement", "displacement [µm]", 1e6, &[0, 1, 2, 3]),
            ("force", "force [mN]", 1e3, &[4, 5]),
            ("voltage", "voltage U [V]", 1.0, &[6]),
        ];
        for (file, ylabel, scale, which) in panels {
            let path = out_dir.join(format!("ch{ch}_{file}.png"));
            let series: Vec<(&'static str, Vec<(f64, f64)>)> = which
                .iter()
                .map(|&k| &s[k])
                .filter(|se| !se.is_empty())
                .map(|se| (se.name, se.points(t0, dt, scale)))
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
        "y_ref" | "U" => RGBColor(0, 0, 0),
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
            "y_ref" => 3,
            _ => 2,
        };
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(w)))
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
        for y in [1.0, 9.0, 2.0, -5.0, 1.0] {
            s.buckets[0].push(y);
        }
        // Bucket 1: empty (gap). Bucket 2: min before max, with a NaN in between.
        for y in [0.5, f64::NAN, 3.0] {
            s.buckets[2].push(y);
        }
        // Bucket 3: a single sample.
        s.buckets[3].push(7.0);
        let p = s.points(10.0, 2.0, 1e6);
        assert_eq!(
            p,
            [
                (11.0, 9e6),
                (11.0, -5e6),
                (15.0, 0.5e6),
                (15.0, 3e6),
                (17.0, 7e6)
            ]
        );
        assert!(!s.is_empty());
        assert!(Series::new("x", 3).is_empty());
    }
}
