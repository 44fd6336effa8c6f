//! The replay driver: input -> grid -> observer -> frames, and the output directory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use selfsense_analysis::Window;
use selfsense_config::{load_actuator, ActuatorPlan};
use selfsense_observer::{ContactMode, ForceCorrection};
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo};
use selfsense_telemetry::Frame;

use crate::columns::ColumnMap;
use crate::grid::{GapPolicy, Grid, GridOptions, UTiming};
use crate::input::{InputFormat, Source};
use crate::summary::{Accumulator, ReplayInfo, ReplaySummary};
use crate::{ReplayError, Replayer, TickInput};

/// Everything a replay can be told besides the input, the config and the output directory.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// `key=value` overrides of the config (`piezo.s_p_um_per_mn=1.30`,
    /// `observer.force_correction=paper`), applied before validation.
    pub overrides: Vec<String>,
    /// The channel to replay (rows of other channels are skipped).
    pub channel: u8,
    /// Explicit column roles and units of a generic input.
    pub columns: ColumnMap,
    /// The sample period of a tick-only generic input, s.
    pub tick_period_s: Option<f64>,
    /// How far a row may lie off the config's grid, fraction of a period.
    pub period_tolerance: f64,
    /// Interpolate the input onto the config's grid instead of checking its period.
    pub resample: bool,
    /// Missing samples: error, or bridge.
    pub gaps: GapPolicy,
    /// Timing of the U column.
    pub u_timing: UTiming,
    /// Rows before this time are stepped (the observer starts at rest at the first row)
    /// but not written or evaluated, s.
    pub from_s: Option<f64>,
    /// The replay stops after this time, s.
    pub to_s: Option<f64>,
    /// Windows of the error metrics (empty: one window over the rows written).
    pub windows: Vec<Window>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            overrides: Vec::new(),
            channel: 0,
            columns: ColumnMap::new(),
            tick_period_s: None,
            period_tolerance: DEFAULT_PERIOD_TOLERANCE,
            resample: false,
            gaps: GapPolicy::Error,
            u_timing: UTiming::Held,
            from_s: None,
            to_s: None,
            windows: Vec::new(),
        }
    }
}

/// The default tolerance of the period check: a row may lie 1 % of a period off the grid
/// `t_0 + n Ts` (this catches a rate 1 % off within one row, and a rate 10 ppm off within a
/// thousand rows).
pub const DEFAULT_PERIOD_TOLERANCE: f64 = 0.01;

impl ReplayOptions {
    /// Checks the options that need no file.
    pub fn validate(&self) -> Result<(), ReplayError> {
        let bad = |option: &'static str, message: String| ReplayError::Option { option, message };
        if !(self.period_tolerance > 0.0 && self.period_tolerance < 0.5) {
            return Err(bad(
                "--period-tolerance",
                format!(
                    "{} must be in (0, 0.5) (a fraction of the sample period)",
                    self.period_tolerance
                ),
            ));
        }
        if let Some(p) = self.tick_period_s {
            if !(p.is_finite() && p > 0.0) {
                return Err(bad("--tick-period-s", format!("{p} must be positive")));
            }
        }
        for (o, v) in [("--from", self.from_s), ("--to", self.to_s)] {
            if let Some(v) = v {
                if !v.is_finite() {
                    return Err(bad(o, format!("{v} is not a finite time")));
                }
            }
        }
        if let (Some(a), Some(b)) = (self.from_s, self.to_s) {
            if b <= a {
                return Err(bad("--to", format!("{b} s must come after --from {a} s")));
            }
        }
        for w in &self.windows {
            if !(w.t_start_s.is_finite() && w.t_end_s.is_finite() && w.t_end_s > w.t_start_s) {
                return Err(bad(
                    "--window",
                    format!(
                        "`{}`: [{}, {}] s is empty or not finite",
                        w.name, w.t_start_s, w.t_end_s
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Parses a `--window NAME=T0:T1` (seconds) into a metrics window.
pub fn parse_window(text: &str) -> Result<Window, ReplayError> {
    let bad = |m: &str| ReplayError::Option {
        option: "--window",
        message: format!("`{text}`: {m}"),
    };
    let (name, span) = text
        .split_once('=')
        .ok_or_else(|| bad("expected NAME=T0:T1 in seconds, e.g. steady=0.5:1.0"))?;
    let (a, b) = span
        .split_once(':')
        .ok_or_else(|| bad("expected T0:T1 after `=`"))?;
    let num = |s: &str| {
        s.trim()
            .parse::<f64>()
            .map_err(|_| bad(&format!("`{s}` is not a number of seconds")))
    };
    let w = Window {
        name: name.trim().to_owned(),
        t_start_s: num(a)?,
        t_end_s: num(b)?,
    };
    if w.name.is_empty() || !(w.t_start_s.is_finite() && w.t_end_s > w.t_start_s) {
        return Err(bad("needs a name and T1 > T0"));
    }
    Ok(w)
}

/// What a replay reports besides its frames.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayStats {
    /// The summary (also written as `summary.json` by [`replay_to_dir`]).
    pub summary: ReplaySummary,
}

/// Replays `input` through `plan`'s complete observer, handing every row inside the time
/// window to `sink` in order; `progress(bytes_read, file_size)` is called now and then.
///
/// Memory is bounded (one row at a time); nothing is written. The observer starts at rest
/// on the input's first row, like the daemon's at its first tick.
pub fn replay_frames(
    input: &Path,
    plan: &ActuatorPlan,
    opts: &ReplayOptions,
    sink: &mut dyn FnMut(&Frame) -> Result<(), ReplayError>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReplayStats, ReplayError> {
    opts.validate()?;
    let start = Instant::now();
    let mut replayer =
        Replayer::new(&plan.observer).map_err(|e| ReplayError::Observer(e.to_string()))?;
    let mut src = Source::open(input, &opts.columns, opts.tick_period_s, opts.channel)?;
    let format = src.format();
    if format == InputFormat::Recording && opts.resample {
        return Err(ReplayError::Option {
            option: "--resample",
            message: "the input is a recording, already on its loop's grid: replay it with a config at the recording's sample rate".into(),
        });
    }
    let ts = plan.ts_s;
    let mut warnings = Vec::new();
    if format == InputFormat::Recording {
        let meta_path = selfsense_record::meta_path_for(input);
        if let Ok(meta) = selfsense_record::RecordingMeta::read(&meta_path) {
            let rate = 1.0 / ts;
            if (meta.sample_rate_hz - rate).abs() > 1e-9 * rate {
                return Err(ReplayError::Option {
                    option: "--config",
                    message: format!(
                        "{} records a loop at {} Hz ({}), the config runs at {rate} Hz: give a config at the recording's rate (--set sample_rate_hz={})",
                        input.display(),
                        meta.sample_rate_hz,
                        meta_path.display(),
                        meta.sample_rate_hz
                    ),
                });
            }
            if !meta.config.contains(plan.text.trim()) {
                warnings.push(format!(
                    "the config (after overrides) is not the one in {}: the estimates differ from the recorded ones by what the change does (see change_from_recorded)",
                    meta_path.display()
                ));
            }
            if !meta.complete {
                warnings.push(format!(
                    "{} says the recording did not close normally (crash?): replaying what it holds",
                    meta_path.display()
                ));
            }
        }
    }
    if let Some(p) = opts.tick_period_s {
        if format == InputFormat::Generic
            && !opts.resample
            && (p - ts).abs() > opts.period_tolerance * ts
        {
            return Err(ReplayError::Option {
                option: "--tick-period-s",
                message: format!(
                    "{p} s differs from the config's sample period {ts} s ({} Hz): pass --resample, or a config at the input's rate",
                    1.0 / ts
                ),
            });
        }
    }
    let mut grid = Grid::new(
        GridOptions {
            ts_s: ts,
            tolerance: opts.period_tolerance,
            resample: opts.resample,
            gaps: opts.gaps,
            u_timing: opts.u_timing,
            tick_period_s: opts.tick_period_s,
        },
        src.path(),
        src.time_column(),
        format,
    );
    let mut acc = Accumulator::new(&opts.windows);
    let mut rows_read = 0_u64;
    let mut stepped = 0_u64;
    let from = opts.from_s.unwrap_or(f64::NEG_INFINITY);
    let to = opts.to_s.unwrap_or(f64::INFINITY);
    let mut done = false;
    while !done {
        let Some(raw) = src.next()? else { break };
        if rows_read == 0 && format == InputFormat::Recording {
            if let Some(t) = raw.tick.filter(|t| *t != 0) {
                warnings.push(format!(
                    "the recording starts at tick {t}, not 0: the observer that recorded it had run {t} ticks before; the replay starts at rest on the first row, so its estimates differ until that history has died out (the leakage sum never does)"
                ));
            }
        }
        rows_read += 1;
        grid.feed(raw)?;
        while let Some(s) = grid.pop() {
            if s.t_s > to {
                done = true;
                break;
            }
            let f = replayer.step(&TickInput {
                tick: s.tick,
                t_s: s.t_s,
                channel: opts.channel,
                mode: s.sig.mode,
                y_ref_m: s.sig.y_ref_m,
                f_ref_n: s.sig.f_ref_n,
                u_v: s.sig.u_v,
                uo_v: s.sig.uo_v,
                y_ext_m: s.sig.y_ext_m,
                f_ext_n: s.sig.f_ext_n,
                resetting: s.sig.resetting,
                events: s.sig.events,
            });
            stepped += 1;
            if s.output && s.t_s >= from {
                acc.push(&f, s.sig.recorded);
                sink(&f)?;
            }
            if stepped & 0xFFFF == 0 {
                let (a, b) = src.progress();
                progress(a, b);
            }
        }
    }
    let (a, b) = src.progress();
    progress(a, b);
    if rows_read == 0 {
        let seen = src.channels_seen();
        return Err(ReplayError::NoRows {
            path: src.path().to_owned(),
            channel: opts.channel,
            seen: if seen.is_empty() {
                "the file has no data rows".into()
            } else {
                format!(
                    "channels in the file: {}",
                    seen.iter()
                        .map(u8::to_string)
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            },
        });
    }
    if acc.frames() == 0 {
        warnings.push("no row inside the time window: nothing to evaluate".into());
    }
    warnings.extend(src.warnings());
    let wall = start.elapsed().as_secs_f64();
    let (ticks, duration_s, channel, change) = acc.finish(opts.channel);
    let obs = &plan.observer;
    let force_correction = match obs.force_correction {
        ForceCorrection::Corrected => "corrected",
        ForceCorrection::Paper => "paper",
    };
    let summary = ReplaySummary {
        experiment: "replay".into(),
        description: format!(
            "{} through {} ({} observer, contact {})",
            input.display(),
            plan.source.display(),
            force_correction,
            ContactMode::as_str(obs.contact.mode)
        ),
        ticks,
        frames: acc.frames(),
        dropped_frames: 0,
        duration_s,
        wall_time_s: wall,
        realtime_factor: stepped as f64 * ts / wall.max(1e-9),
        channels: vec![channel],
        replay: ReplayInfo {
            input: input.display().to_string(),
            input_format: format,
            config: plan.source.display().to_string(),
            overrides: opts.overrides.clone(),
            force_correction: force_correction.into(),
            contact_mode: ContactMode::as_str(obs.contact.mode).into(),
            channel: opts.channel,
            sample_period_s: ts,
            period_tolerance: opts.period_tolerance,
            resampled: opts.resample,
            u_timing: opts.u_timing,
            gaps: opts.gaps,
            rows_read,
            ticks_stepped: stepped,
            bridged_ticks: grid.bridged(),
            rows_written: acc.frames(),
            from_s: opts.from_s,
            to_s: opts.to_s,
            samples_per_s: stepped as f64 / wall.max(1e-9),
            warnings,
            change_from_recorded: change,
        },
    };
    Ok(ReplayStats { summary })
}

/// What [`replay_to_dir`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOutcome {
    /// `DIR/recording.csv`.
    pub recording: PathBuf,
    /// `DIR/recording.meta.json`.
    pub meta: PathBuf,
    /// `DIR/summary.json`.
    pub summary_path: PathBuf,
    /// Its content.
    pub summary: ReplaySummary,
}

/// Removes the staging directory unless the replay completed.
struct Staging {
    dir: PathBuf,
    keep: bool,
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn io<'a>(path: &'a Path, op: &'static str) -> impl FnOnce(std::io::Error) -> ReplayError + 'a {
    move |source| ReplayError::Output {
        path: path.to_owned(),
        op,
        source,
    }
}

/// Loads `config` (with the overrides), replays `input` and writes `out/recording.csv` (the
/// recording format; the external sensors fill `y_true_m` and `f_true_n`), its sidecar and
/// `out/summary.json`.
///
/// Nothing appears in `out` unless the replay completes: the files are written in a staging
/// directory beside `out` and renamed into it at the end (an error removes the staging
/// directory). Existing files of those names in `out` are replaced; the input itself is
/// never overwritten.
pub fn replay_to_dir(
    input: &Path,
    config: &Path,
    out: &Path,
    opts: &ReplayOptions,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReplayOutcome, ReplayError> {
    opts.validate()?;
    let plan = load_actuator(config, &opts.overrides)?;
    let final_csv = out.join("recording.csv");
    if let (Ok(a), Ok(b)) = (input.canonicalize(), final_csv.canonicalize()) {
        if a == b {
            return Err(ReplayError::Option {
                option: "--out",
                message: format!(
                    "{} would replace the input: choose another directory",
                    final_csv.display()
                ),
            });
        }
    }
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(io(&parent, "create directory"))?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "replay".into());
    let staging_dir = parent.join(format!(".{name}.replay-partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&staging_dir);
    std::fs::create_dir(&staging_dir).map_err(io(&staging_dir, "create directory"))?;
    let mut staging = Staging {
        dir: staging_dir.clone(),
        keep: false,
    };
    let info = RecordingInfo {
        experiment: "replay".into(),
        software_version: format!("selfsense-replay {}", env!("CARGO_PKG_VERSION")),
        sample_rate_hz: 1.0 / plan.ts_s,
        channels: vec![opts.channel],
        config: format!(
            "# replay of {}\n# config {} with overrides {:?}\n{}",
            input.display(),
            plan.source.display(),
            opts.overrides,
            plan.text
        ),
    };
    let mut rec = CsvRecorder::create(&staging_dir, "recording", &info, RecorderOptions::ATOMIC)?;
    let stats = replay_frames(
        input,
        &plan,
        opts,
        &mut |f| rec.write_frame(f).map_err(ReplayError::Record),
        progress,
    )?;
    rec.finish()?;
    let summary_tmp = staging_dir.join("summary.json");
    let text = serde_json::to_string_pretty(&stats.summary).map_err(|e| ReplayError::Output {
        path: summary_tmp.clone(),
        op: "serialise",
        source: std::io::Error::other(e),
    })? + "\n";
    std::fs::write(&summary_tmp, text).map_err(io(&summary_tmp, "write"))?;
    std::fs::create_dir_all(out).map_err(io(out, "create directory"))?;
    let files = ["recording.csv", "recording.meta.json", "summary.json"];
    for f in files {
        let from = staging_dir.join(f);
        std::fs::rename(&from, out.join(f)).map_err(io(&from, "rename into the output"))?;
    }
    if let Ok(d) = std::fs::File::open(out) {
        let _ = d.sync_all();
    }
    staging.keep = false;
    drop(staging);
    Ok(ReplayOutcome {
        recording: out.join(files[0]),
        meta: out.join(files[1]),
        summary_path: out.join(files[2]),
        summary: stats.summary,
    })
}

/// The override that selects the observer variant: `observer.force_correction=...`.
pub fn variant_override(v: ForceCorrection) -> String {
    match v {
        ForceCorrection::Corrected => "observer.force_correction=\"corrected\"".into(),
        ForceCorrection::Paper => "observer.force_correction=\"paper\"".into(),
    }
}

/// The override that sets the initial contact mode (`auto`, `free`, `contact`).
pub fn contact_override(mode: &str) -> Result<String, ReplayError> {
    ContactMode::from_wire(mode)
        .map(|_| format!("observer.contact.mode=\"{mode}\""))
        .ok_or_else(|| ReplayError::Option {
            option: "--contact-mode",
            message: format!("`{mode}`: use auto, free or contact"),
        })
}
