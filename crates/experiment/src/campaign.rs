//! Robustness campaigns: one experiment run over many simulated plants drawn from
//! distributions on any `[plant]` key, in parallel, with the metrics of each run computed
//! from the truth columns.
//!
//! ```toml
//! name = "drift-contact"
//! experiment = "drift-contact.toml"     # relative to this file
//! plants = 200
//! seed = 11
//! [plant]                               # merged over the experiment's [plant]
//! creep = { fractions = [0.05], time_constants_s = [10.0] }
//! [[vary]]
//! key = "creep.fractions"               # an array: every element drawn independently
//! dist = "uniform"
//! low = 0.0
//! high = 0.10
//! [[vary]]
//! key = "hysteresis.weights_m_per_v"
//! low = -0.15
//! high = 0.15
//! relative = true                       # value = base x (1 + draw)
//! [[vary]]
//! key = "mechanics.dynamics.resonance"  # virtual key: the resonance, damping ratio and
//! low = -0.03                           # static gain kept
//! high = 0.03
//! relative = true
//! ```
//!
//! Draw `i` is a pure function of `(seed, i)`: a shard of a campaign (`i % n == k`) run on
//! another machine draws the same plants, and [`Campaign::experiment_file`] writes the
//! experiment of any draw so that `selfsense simulate` reproduces it.
//!
//! Guarantees: a draw that gives an invalid plant is reported as such, never dropped; the
//! runs share nothing but the read-only campaign; results arrive in completion order and
//! carry their index.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use selfsense_config::FileError;
use selfsense_plant::{PlantParams, Rng};
use selfsense_telemetry::{events, Frame, Mode};
use serde::{Deserialize, Serialize};

use crate::{Experiment, ExperimentError};

/// A distribution of one `[plant]` key.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vary {
    /// Dotted path into `[plant]` (`charge_amp.r_leak_ohm`, `creep.fractions`,
    /// `creep.fractions[1]`), or `mechanics.dynamics.resonance`.
    pub key: String,
    /// `uniform` (default) or `normal`.
    #[serde(default = "uniform")]
    pub dist: String,
    /// Uniform: low end.
    pub low: Option<f64>,
    /// Uniform: high end.
    pub high: Option<f64>,
    /// Normal: mean (default 0).
    pub mean: Option<f64>,
    /// Normal: standard deviation.
    pub sd: Option<f64>,
    /// The draw is a relative change of the base value (`base x (1 + draw)`); otherwise
    /// the draw is the value itself.
    #[serde(default)]
    pub relative: bool,
}

fn uniform() -> String {
    "uniform".into()
}

/// Pass/fail thresholds of the runaway metric.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunawaySpec {
    /// A tracking error |y_true - y_ref| beyond this, um ...
    pub error_um: f64,
    /// ... for longer than this, ms, is a runaway (unless a guard acted).
    pub duration_ms: f64,
}

impl Default for RunawaySpec {
    fn default() -> Self {
        Self {
            error_um: 2.0,
            duration_ms: 50.0,
        }
    }
}

/// A campaign file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawCampaign {
    /// Name.
    pub name: String,
    /// What it measures.
    #[serde(default)]
    pub description: String,
    /// The experiment file, relative to the campaign file.
    pub experiment: PathBuf,
    /// Number of plants drawn.
    pub plants: usize,
    /// Seed of the draws.
    #[serde(default)]
    pub seed: u64,
    /// Base overrides merged over the experiment's `[plant]`.
    #[serde(default)]
    pub plant: Option<toml::Table>,
    /// The distributions.
    #[serde(default)]
    pub vary: Vec<Vary>,
    /// Runaway thresholds.
    #[serde(default)]
    pub runaway: RunawaySpec,
    /// Model overrides (`key=value`) after the experiment's own, for every draw: compare
    /// the same campaign with a feature off (`observer.calibration.enabled=false`).
    #[serde(default)]
    pub model_overrides: Vec<String>,
}

/// A loaded campaign.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// The file.
    pub path: PathBuf,
    /// As written.
    pub raw: RawCampaign,
    /// The experiment (its plant is the base; each draw replaces it).
    pub experiment: Experiment,
    /// The base plant table: defaults, the experiment's `[plant]`, the campaign's.
    base: toml::Table,
}

/// One draw: its plant and what was drawn.
#[derive(Debug, Clone)]
pub struct Draw {
    /// Index in the campaign.
    pub index: usize,
    /// The plant's noise seed.
    pub seed: u64,
    /// The complete `[plant]` table.
    pub table: toml::Table,
    /// `key = value` of every drawn value (relative draws as the factor), for the report.
    pub drawn: Vec<(String, f64)>,
}

/// The metrics of one run, from the truth columns.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Draw index.
    pub index: usize,
    /// The plant's noise seed.
    pub seed: u64,
    /// Empty, or why the draw did not run (invalid plant, engine error).
    pub error: String,
    /// Worst steady tracking error |mean(y_true - y_ref)| over the experiment's windows in
    /// control, percent of the window's mean |y_ref|. Only the ticks in control count: a run
    /// that faulted before a window shows no error there; read `faults` with it.
    pub y_track_err_pct: f64,
    /// The same in um.
    pub y_track_err_um: f64,
    /// Worst |mean(y_hat - y_true)| over the windows, percent of the window's mean
    /// |y_true|.
    pub y_hat_err_pct: f64,
    /// Worst |mean(F_hat - F_true)| over the windows with a force (mean |F_true| > 0.1
    /// mN), percent of it.
    pub f_hat_err_pct: f64,
    /// max |U|, V.
    pub peak_u_v: f64,
    /// Largest overshoot of y_true over the experiment's steps, percent.
    pub overshoot_pct: f64,
    /// Rising edges of the contact flag while the true force is 0.
    pub false_contacts: u32,
    /// 1 if the run entered the fault state.
    pub faults: u32,
    /// 1 if a finger of a grasp went to `slipped` (the force lost while held, or the grip
    /// opened: `docs/gripper.md`).
    #[serde(default)]
    pub slips: u32,
    /// The largest true force of a finger on the tick it went to `slipped`, percent of its
    /// last force reference (0 without a slip): how much force a slip declared was still
    /// there (near 0: the force was truly lost; near 100: a false alarm).
    #[serde(default)]
    pub slip_f_true_pct: f64,
    /// Ticks on which a guard (force limit, runaway guard) acted.
    pub guard_ticks: u64,
    /// Longest stretch in control with |y_true - y_ref| past the runaway threshold and no
    /// guard acting, ms.
    pub runaway_ms: f64,
    /// max |F_true|, mN.
    pub max_f_true_mn: f64,
    /// From the first touch (F_true becomes non-zero) to the contact flag, ms (0 without a
    /// touch; the run's length if never flagged).
    pub contact_delay_ms: f64,
    /// max |y_hat - y_true| from the first touch until 20 ms after the flag, nm.
    pub onset_err_nm: f64,
    /// Largest standard deviation of y_hat - y_true over the windows, nm (the noise).
    pub y_hat_sd_nm: f64,
    /// The drawn values, `key=value;...`.
    pub drawn: String,
}

/// The metric columns of [`RunMetrics`] that the report ranks: (name, unit, getter).
pub type MetricColumn = (&'static str, &'static str, fn(&RunMetrics) -> f64);

/// Every ranked metric; larger is worse for each.
pub const METRICS: [MetricColumn; 15] = [
    ("y_track_err_pct", "%", |m| m.y_track_err_pct),
    ("y_track_err_um", "um", |m| m.y_track_err_um),
    ("y_hat_err_pct", "%", |m| m.y_hat_err_pct),
    ("f_hat_err_pct", "%", |m| m.f_hat_err_pct),
    ("peak_u_v", "V", |m| m.peak_u_v),
    ("overshoot_pct", "%", |m| m.overshoot_pct),
    ("false_contacts", "", |m| f64::from(m.false_contacts)),
    ("faults", "", |m| f64::from(m.faults)),
    ("slips", "", |m| f64::from(m.slips)),
    ("slip_f_true_pct", "%", |m| m.slip_f_true_pct),
    ("runaway_ms", "ms", |m| m.runaway_ms),
    ("max_f_true_mn", "mN", |m| m.max_f_true_mn),
    ("contact_delay_ms", "ms", |m| m.contact_delay_ms),
    ("onset_err_nm", "nm", |m| m.onset_err_nm),
    ("y_hat_sd_nm", "nm", |m| m.y_hat_sd_nm),
];

fn campaign_err(path: &Path, key: &str, message: impl Into<String>) -> ExperimentError {
    FileError::invalid(path, key, message.into()).into()
}

impl Campaign {
    /// Loads and validates a campaign file and its experiment; checks every key of
    /// `[[vary]]` against the base plant.
    pub fn load(path: &Path) -> Result<Self, ExperimentError> {
        Self::load_with(path, &[])
    }

    /// As [`load`](Self::load), with `extra` model overrides after the file's.
    pub fn load_with(path: &Path, extra: &[String]) -> Result<Self, ExperimentError> {
        let text = FileError::read(path)?;
        let mut raw: RawCampaign = toml::from_str(&text).map_err(|e| FileError::parse(path, e))?;
        raw.model_overrides.extend(extra.iter().cloned());
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut experiment = Experiment::load(&dir.join(&raw.experiment))?;
        // Every channel runs the drawn plant and the campaign's overrides, through the top
        // level's `[plant]` and `model_overrides`: a channel with its own would silently
        // run the file's (a two-finger grasp drew finger 0 only, and its draw files, which
        // `simulate` runs with both drawn, did not reproduce the campaign's runs).
        for (i, c) in experiment.raw.channel.iter().enumerate() {
            for (key, own) in [
                ("plant", c.plant.is_some()),
                ("model_overrides", c.model_overrides.is_some()),
            ] {
                if own {
                    return Err(campaign_err(
                        &experiment.path,
                        &format!("channel[{i}].{key}"),
                        format!(
                            "a campaign draws the top level's [plant] and adds its overrides \
                             to the top level's model_overrides for every channel: move \
                             channel {i}'s {key} to the top level"
                        ),
                    ));
                }
            }
        }
        if !raw.model_overrides.is_empty() {
            let edir = experiment.path.parent().unwrap_or(Path::new("."));
            let mut all = experiment.raw.model_overrides.clone();
            all.extend(raw.model_overrides.iter().cloned());
            experiment.plan =
                selfsense_config::load_actuator(&edir.join(&experiment.raw.model), &all)?;
            experiment.raw.model_overrides = all;
        }
        if raw.plants == 0 || raw.plants > 1_000_000 {
            return Err(campaign_err(path, "plants", "must be 1 to 1000000"));
        }
        if raw.seed > i64::MAX as u64 {
            return Err(campaign_err(path, "seed", "must be below 2^63"));
        }
        let mut base = match toml::Value::try_from(PlantParams::default()) {
            Ok(toml::Value::Table(t)) => t,
            _ => {
                return Err(campaign_err(
                    path,
                    "plant",
                    "the default plant does not serialise",
                ))
            }
        };
        if let Some(t) = &experiment.raw.plant {
            merge(&mut base, t);
        }
        if let Some(t) = &raw.plant {
            merge(&mut base, t);
        }
        let me = Self {
            path: path.to_owned(),
            raw,
            experiment,
            base,
        };
        for (i, v) in me.raw.vary.iter().enumerate() {
            let key = format!("vary[{i}]");
            match (v.dist.as_str(), v.low, v.high, v.sd) {
                ("uniform", Some(lo), Some(hi), None)
                    if lo.is_finite() && hi >= lo && hi.is_finite() => {}
                ("uniform", ..) => {
                    return Err(campaign_err(
                        path,
                        &key,
                        "uniform needs finite low <= high (and no sd)",
                    ))
                }
                ("normal", None, None, Some(sd))
                    if sd.is_finite() && sd >= 0.0 && v.mean.unwrap_or(0.0).is_finite() => {}
                ("normal", ..) => {
                    return Err(campaign_err(
                        path,
                        &key,
                        "normal needs a finite sd >= 0 (and mean, no low/high)",
                    ))
                }
                (other, ..) => {
                    return Err(campaign_err(
                        path,
                        &format!("{key}.dist"),
                        format!("\"{other}\": use \"uniform\" or \"normal\""),
                    ))
                }
            }
            let mut probe = me.base.clone();
            apply(&mut probe, v, &mut || 0.0, &mut Vec::new())
                .map_err(|e| campaign_err(path, &format!("{key}.key"), e))?;
        }
        // The base must be a plant: a bad `[plant]` shows here, not after an hour of runs.
        PlantParams::deserialize(toml::Value::Table(me.base.clone()))
            .map_err(|e| campaign_err(path, "plant", e.to_string()))?;
        Ok(me)
    }

    /// Draw `index`: a pure function of the campaign's seed and `index`.
    pub fn draw(&self, index: usize) -> Draw {
        let mut rng = Rng::new(self.raw.seed ^ (index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let mut table = self.base.clone();
        let mut drawn = Vec::new();
        for v in &self.raw.vary {
            let mut sample = || match v.dist.as_str() {
                "normal" => v.mean.unwrap_or(0.0) + v.sd.unwrap_or(0.0) * rng.normal_pair().0,
                _ => {
                    let (lo, hi) = (v.low.unwrap_or(0.0), v.high.unwrap_or(0.0));
                    lo + (hi - lo) * (1.0 - rng.uniform_open0())
                }
            };
            // Keys were checked at load.
            let _ = apply(&mut table, v, &mut sample, &mut drawn);
        }
        let seed = rng.next_u64() >> 1;
        table.insert("seed".into(), toml::Value::Integer(seed as i64));
        Draw {
            index,
            seed,
            table,
            drawn,
        }
    }

    /// The experiment with draw `d`'s plant.
    pub fn experiment_of(&self, d: &Draw) -> Result<Experiment, ExperimentError> {
        let plant = PlantParams::deserialize(toml::Value::Table(d.table.clone()))
            .map_err(|e| campaign_err(&self.path, "plant", format!("draw {}: {e}", d.index)))?;
        plant
            .validate()
            .map_err(|e| campaign_err(&self.path, "plant", format!("draw {}: {e}", d.index)))?;
        // The draw's own experiment file, parsed as `simulate` parses it: the run is the
        // one its file reproduces, every channel with the drawn plant.
        let text = self.experiment_file(d)?;
        Experiment::parse(&self.experiment.path, &text)
    }

    /// The experiment file of draw `d`, self-contained (absolute model and table paths),
    /// for `selfsense simulate`.
    pub fn experiment_file(&self, d: &Draw) -> Result<String, ExperimentError> {
        let exp = &self.experiment;
        let mut t: toml::Table =
            toml::from_str(&exp.text).map_err(|e| FileError::parse(&exp.path, e))?;
        let dir = exp.path.parent().unwrap_or(Path::new("."));
        let abs = |p: &Path| -> String {
            let p = dir.join(p);
            std::fs::canonicalize(&p).unwrap_or(p).display().to_string()
        };
        t.insert("model".into(), abs(&exp.raw.model).into());
        t.insert(
            "name".into(),
            format!("{}-{}-draw-{}", exp.raw.name, self.raw.name, d.index).into(),
        );
        t.insert(
            "description".into(),
            format!(
                "draw {} of campaign {} ({}): {}",
                d.index,
                self.raw.name,
                self.path.display(),
                d.drawn
                    .iter()
                    .map(|(k, v)| format!("{k}={v:.6}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            )
            .into(),
        );
        t.remove("seed");
        t.insert(
            "model_overrides".into(),
            toml::Value::Array(
                exp.raw
                    .model_overrides
                    .iter()
                    .map(|o| toml::Value::String(o.clone()))
                    .collect(),
            ),
        );
        for key in ["voltage_v", "reference_um"] {
            if let Some(toml::Value::Table(w)) = t.get_mut(key) {
                absolute_file(w, &abs);
            }
        }
        if let Some(toml::Value::Table(c)) = t.get_mut("contact") {
            if let Some(toml::Value::Table(w)) = c.get_mut("position_um") {
                absolute_file(w, &abs);
            }
        }
        t.insert("plant".into(), toml::Value::Table(d.table.clone()));
        toml::to_string(&t).map_err(|e| campaign_err(&self.path, "plant", e.to_string()))
    }

    /// Runs one draw and measures it.
    pub fn run_one(&self, index: usize) -> RunMetrics {
        let d = self.draw(index);
        let drawn = d
            .drawn
            .iter()
            .map(|(k, v)| format!("{k}={v:.6}"))
            .collect::<Vec<_>>()
            .join(";");
        let base = RunMetrics {
            index,
            seed: d.seed,
            drawn,
            ..RunMetrics::default()
        };
        let exp = match self.experiment_of(&d) {
            Ok(e) => e,
            Err(e) => {
                return RunMetrics {
                    error: e.to_string(),
                    ..base
                }
            }
        };
        // One accumulator per channel: a contact edge, a window's mean or a runaway stretch
        // is one finger's, and the run's metric is the worst finger's (false contacts and
        // guard ticks add up).
        let template = RunAccumulator::new(&exp, self.raw.runaway);
        let mut accs: Vec<RunAccumulator> = Vec::new();
        match exp.run(&mut |f| {
            let ch = usize::from(f.channel);
            while accs.len() <= ch {
                accs.push(template.clone());
            }
            accs[ch].push(f);
            Ok(())
        }) {
            Ok(_) => accs
                .into_iter()
                .map(|a| a.finish(base.clone()))
                .reduce(worst_of)
                .unwrap_or(base),
            Err(e) => RunMetrics {
                error: e.to_string(),
                ..base
            },
        }
    }

    /// Runs the draws `indices` on `jobs` threads; `progress(done, total, &result)` is
    /// called on the caller's thread as each run ends. Results in index order.
    pub fn run(
        &self,
        indices: &[usize],
        jobs: usize,
        progress: &mut dyn FnMut(usize, usize, &RunMetrics),
    ) -> Vec<RunMetrics> {
        let next = AtomicUsize::new(0);
        let (tx, rx) = crossbeam_channel::unbounded();
        let mut out = Vec::with_capacity(indices.len());
        std::thread::scope(|s| {
            for _ in 0..jobs.clamp(1, indices.len().max(1)) {
                let tx = tx.clone();
                let next = &next;
                s.spawn(move || loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = indices.get(k) else { break };
                    if tx.send(self.run_one(i)).is_err() {
                        break;
                    }
                });
            }
            drop(tx);
            for m in rx {
                out.push(m);
                progress(out.len(), indices.len(), &out[out.len() - 1]);
            }
        });
        out.sort_by_key(|m| m.index);
        out
    }
}

fn absolute_file(w: &mut toml::Table, abs: &dyn Fn(&Path) -> String) {
    if let Some(toml::Value::String(f)) = w.get("file") {
        let a = abs(Path::new(f));
        w.insert("file".into(), a.into());
    }
}

/// Deep merge: tables merge key by key, anything else replaces.
fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

fn as_f64(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// Applies one distribution to `table`, drawing with `sample`; records what was drawn.
fn apply(
    table: &mut toml::Table,
    v: &Vary,
    sample: &mut dyn FnMut() -> f64,
    drawn: &mut Vec<(String, f64)>,
) -> Result<(), String> {
    let set = |old: f64, x: f64| if v.relative { old * (1.0 + x) } else { x };
    if let Some(prefix) = v.key.strip_suffix(".resonance") {
        let tf = lookup(table, prefix)?;
        let den = tf
            .get_mut("den")
            .and_then(|d| d.as_array_mut())
            .ok_or(format!("`{prefix}` has no `den` list"))?;
        let quad = den
            .iter_mut()
            .rev()
            .find(|f| f.as_array().is_some_and(|a| a.len() == 3))
            .and_then(|f| f.as_array_mut())
            .ok_or(format!("`{prefix}.den` has no quadratic factor"))?;
        let (Some(a1), Some(a0)) = (as_f64(&quad[1]), as_f64(&quad[2])) else {
            return Err(format!("`{prefix}.den`: quadratic factor not numeric"));
        };
        let x = sample();
        let f = if v.relative { 1.0 + x } else { x / a0.sqrt() };
        quad[1] = toml::Value::Float(a1 * f);
        quad[2] = toml::Value::Float(a0 * f * f);
        let gain = tf
            .get_mut("gain")
            .ok_or(format!("`{prefix}` has no gain"))?;
        let g = as_f64(gain).ok_or(format!("`{prefix}.gain` not numeric"))?;
        *gain = toml::Value::Float(g * f * f);
        drawn.push((v.key.clone(), x));
        return Ok(());
    }
    let (path, index) = match v.key.strip_suffix(']').and_then(|k| k.rsplit_once('[')) {
        Some((p, i)) => (
            p,
            Some(
                i.parse::<usize>()
                    .map_err(|_| format!("`{}`: bad index", v.key))?,
            ),
        ),
        None => (v.key.as_str(), None),
    };
    let (parent, leaf) = match path.rsplit_once('.') {
        Some((p, l)) => (lookup(table, p)?, l),
        None => (table, path),
    };
    let slot = parent.get_mut(leaf).ok_or(format!(
        "`{path}`: no such key in the plant (or absent by default)"
    ))?;
    match (slot, index) {
        (toml::Value::Array(a), Some(i)) => {
            let len = a.len();
            let e = a
                .get_mut(i)
                .ok_or(format!("`{}`: index past the {len} elements", v.key))?;
            let old = as_f64(e).ok_or(format!("`{}` is not a number", v.key))?;
            let x = sample();
            *e = toml::Value::Float(set(old, x));
            drawn.push((v.key.clone(), x));
        }
        (toml::Value::Array(a), None) => {
            for (i, e) in a.iter_mut().enumerate() {
                let old = as_f64(e).ok_or(format!("`{path}[{i}]` is not a number"))?;
                let x = sample();
                *e = toml::Value::Float(set(old, x));
                drawn.push((format!("{path}[{i}]"), x));
            }
        }
        (e, None) => {
            let old = as_f64(e).ok_or(format!("`{path}` is not a number"))?;
            let x = sample();
            *e = toml::Value::Float(set(old, x));
            drawn.push((v.key.clone(), x));
        }
        (_, Some(_)) => return Err(format!("`{path}` is not a list")),
    }
    Ok(())
}

fn lookup<'a>(table: &'a mut toml::Table, path: &str) -> Result<&'a mut toml::Table, String> {
    let mut t = table;
    for part in path.split('.') {
        t = t
            .get_mut(part)
            .and_then(|v| v.as_table_mut())
            .ok_or(format!("`{path}`: no table `{part}` in the plant"))?;
    }
    Ok(t)
}

/// One window's sums.
#[derive(Debug, Clone, Copy, Default)]
struct WindowAcc {
    n: u64,
    track: f64,
    track_n: u64,
    yref_abs: f64,
    est: f64,
    est_sq: f64,
    y_abs: f64,
    f_err: f64,
    f_abs: f64,
}

/// The streaming metrics of one run.
#[derive(Debug, Clone)]
struct RunAccumulator {
    windows: Vec<(f64, f64, WindowAcc)>,
    steps: Vec<(f64, f64, f64, f64, f64)>,
    runaway_m: f64,
    ts_s: f64,
    stretch: u64,
    longest: u64,
    peak_u: f64,
    max_f: f64,
    was_contact: bool,
    false_contacts: u32,
    fault: bool,
    /// A slip seen; the last frame slipped; the last force reference, N; the largest true
    /// force at a slip, percent of it.
    slipped: bool,
    was_slipped: bool,
    last_f_ref: f64,
    slip_f_pct: f64,
    guard_ticks: u64,
    /// Time of the first touch, of the flag after it, and the onset's largest error.
    touch_s: Option<f64>,
    flagged_s: Option<f64>,
    onset_err: f64,
    last_t: f64,
}

impl RunAccumulator {
    fn new(exp: &Experiment, r: RunawaySpec) -> Self {
        let m = &exp.raw.metrics;
        Self {
            windows: m
                .window
                .iter()
                .map(|w| (w.t_start_s, w.t_end_s, WindowAcc::default()))
                .collect(),
            steps: m
                .step
                .iter()
                .map(|s| {
                    (
                        s.t_start_s,
                        s.t_end_s,
                        s.from_um * 1e-6,
                        s.to_um * 1e-6,
                        0.0,
                    )
                })
                .collect(),
            runaway_m: r.error_um * 1e-6,
            ts_s: exp.plan.ts_s,
            stretch: 0,
            longest: 0,
            peak_u: 0.0,
            max_f: 0.0,
            was_contact: false,
            false_contacts: 0,
            fault: false,
            slipped: false,
            was_slipped: false,
            last_f_ref: f64::NAN,
            slip_f_pct: 0.0,
            guard_ticks: 0,
            touch_s: None,
            flagged_s: None,
            onset_err: 0.0,
            last_t: 0.0,
        }
    }

    fn push(&mut self, f: &Frame) {
        let t = f.t_s;
        self.peak_u = self.peak_u.max(f.u_v.abs());
        self.max_f = self.max_f.max(f.f_true_n.abs());
        let contact = f.events & events::CONTACT != 0;
        if contact && !self.was_contact && f.f_true_n == 0.0 {
            self.false_contacts += 1;
        }
        self.was_contact = contact;
        self.last_t = t;
        if self.touch_s.is_none() && f.f_true_n != 0.0 {
            self.touch_s = Some(t);
        }
        if self.touch_s.is_some() && self.flagged_s.is_none() && contact {
            self.flagged_s = Some(t);
        }
        if self.touch_s.is_some() && self.flagged_s.is_none_or(|t0| t <= t0 + 0.02) {
            self.onset_err = self.onset_err.max((f.y_hat_m - f.y_true_m).abs());
        }
        self.fault |= f.mode == Mode::Fault;
        let slip = f.events & events::GRASP_SLIPPED != 0;
        if f.f_ref_n.is_finite() && f.f_ref_n != 0.0 {
            self.last_f_ref = f.f_ref_n;
        }
        if slip && !self.was_slipped {
            let pct = 100.0 * f.f_true_n.abs() / self.last_f_ref.abs();
            if pct.is_finite() {
                self.slip_f_pct = self.slip_f_pct.max(pct);
            }
        }
        self.slipped |= slip;
        self.was_slipped = slip;
        let guard =
            f.events & (events::FORCE_LIMIT | events::RUNAWAY_GUARD) != 0 || f.mode == Mode::Fault;
        if guard {
            self.guard_ticks += 1;
        }
        let err = f.y_true_m - f.y_ref_m;
        if f.mode == Mode::Control && !guard && err.abs() > self.runaway_m {
            self.stretch += 1;
            self.longest = self.longest.max(self.stretch);
        } else {
            self.stretch = 0;
        }
        for (t0, t1, w) in &mut self.windows {
            if t >= *t0 && t <= *t1 {
                w.n += 1;
                if f.y_ref_m.is_finite() {
                    w.track += err;
                    w.track_n += 1;
                    w.yref_abs += f.y_ref_m.abs();
                }
                w.est += f.y_hat_m - f.y_true_m;
                w.est_sq += (f.y_hat_m - f.y_true_m).powi(2);
                w.y_abs += f.y_true_m.abs();
                w.f_err += f.f_hat_n - f.f_true_n;
                w.f_abs += f.f_true_n.abs();
            }
        }
        for (t0, t1, from, to, peak) in &mut self.steps {
            if t >= *t0 && t <= *t1 {
                let step = *to - *from;
                *peak = peak.max((f.y_true_m - *to) * step.signum() / step.abs() * 100.0);
            }
        }
    }

    fn finish(self, base: RunMetrics) -> RunMetrics {
        let mut m = base;
        for (_, _, w) in &self.windows {
            if w.n == 0 {
                continue;
            }
            let n = w.n as f64;
            if w.track_n > 0 {
                let tn = w.track_n as f64;
                let e = (w.track / tn).abs();
                m.y_track_err_um = m.y_track_err_um.max(e * 1e6);
                m.y_track_err_pct = m
                    .y_track_err_pct
                    .max(100.0 * e / (w.yref_abs / tn).max(1e-9));
            }
            let mean = w.est / n;
            let sd = (w.est_sq / n - mean * mean).max(0.0).sqrt();
            m.y_hat_sd_nm = m.y_hat_sd_nm.max(sd * 1e9);
            m.y_hat_err_pct = m
                .y_hat_err_pct
                .max(100.0 * (w.est / n).abs() / (w.y_abs / n).max(1e-9));
            if w.f_abs / n > 1e-4 {
                m.f_hat_err_pct = m.f_hat_err_pct.max(100.0 * (w.f_err / w.f_abs).abs());
            }
        }
        m.overshoot_pct = self.steps.iter().fold(0.0, |a, s| a.max(s.4));
        m.peak_u_v = self.peak_u;
        m.max_f_true_mn = self.max_f * 1e3;
        m.false_contacts = self.false_contacts;
        m.faults = u32::from(self.fault);
        m.slips = u32::from(self.slipped);
        m.slip_f_true_pct = self.slip_f_pct;
        m.guard_ticks = self.guard_ticks;
        m.runaway_ms = self.longest as f64 * self.ts_s * 1e3;
        if let Some(t0) = self.touch_s {
            m.contact_delay_ms = (self.flagged_s.unwrap_or(self.last_t) - t0) * 1e3;
            m.onset_err_nm = self.onset_err * 1e9;
        }
        m
    }
}

/// The worse of two channels' metrics, metric by metric (false contacts and guard ticks
/// summed).
fn worst_of(a: RunMetrics, b: RunMetrics) -> RunMetrics {
    RunMetrics {
        y_track_err_pct: a.y_track_err_pct.max(b.y_track_err_pct),
        y_track_err_um: a.y_track_err_um.max(b.y_track_err_um),
        y_hat_err_pct: a.y_hat_err_pct.max(b.y_hat_err_pct),
        f_hat_err_pct: a.f_hat_err_pct.max(b.f_hat_err_pct),
        peak_u_v: a.peak_u_v.max(b.peak_u_v),
        overshoot_pct: a.overshoot_pct.max(b.overshoot_pct),
        false_contacts: a.false_contacts + b.false_contacts,
        faults: a.faults.max(b.faults),
        slips: a.slips.max(b.slips),
        slip_f_true_pct: a.slip_f_true_pct.max(b.slip_f_true_pct),
        guard_ticks: a.guard_ticks + b.guard_ticks,
        runaway_ms: a.runaway_ms.max(b.runaway_ms),
        max_f_true_mn: a.max_f_true_mn.max(b.max_f_true_mn),
        contact_delay_ms: a.contact_delay_ms.max(b.contact_delay_ms),
        onset_err_nm: a.onset_err_nm.max(b.onset_err_nm),
        y_hat_sd_nm: a.y_hat_sd_nm.max(b.y_hat_sd_nm),
        ..a
    }
}

/// Is this run a runaway by the campaign's thresholds?
pub fn is_runaway(m: &RunMetrics, r: RunawaySpec) -> bool {
    m.runaway_ms > r.duration_ms
}

/// One metric's distribution over a campaign's runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricSummary {
    /// The metric.
    pub name: &'static str,
    /// Its unit.
    pub unit: &'static str,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// The worst (largest).
    pub max: f64,
    /// The worst run's draw index.
    pub worst_index: usize,
    /// The worst run's plant seed.
    pub worst_seed: u64,
}

/// Percentiles (nearest rank) and the worst case of every metric over the runs that ran.
pub fn summarize(runs: &[RunMetrics]) -> Vec<MetricSummary> {
    let ok: Vec<&RunMetrics> = runs.iter().filter(|r| r.error.is_empty()).collect();
    METRICS
        .iter()
        .map(|(name, unit, get)| {
            let mut v: Vec<(f64, &RunMetrics)> = ok.iter().map(|r| (get(r), *r)).collect();
            v.sort_by(|a, b| a.0.total_cmp(&b.0));
            let rank = |p: f64| -> f64 {
                if v.is_empty() {
                    return f64::NAN;
                }
                let k = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
                v[k].0
            };
            let worst = v.last();
            MetricSummary {
                name,
                unit,
                p50: rank(0.5),
                p95: rank(0.95),
                max: worst.map_or(f64::NAN, |w| w.0),
                worst_index: worst.map_or(0, |w| w.1.index),
                worst_seed: worst.map_or(0, |w| w.1.seed),
            }
        })
        .collect()
}
