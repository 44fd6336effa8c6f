//! Experiments: a TOML scenario (duration, mode schedule, voltage or reference waveform,
//! contact schedule, plant overrides, seed) run on the simulated plant by the very per-tick
//! code of the daemon ([`selfsense_engine::Engine`]), on a virtual clock, as fast as the CPU
//! allows.
//! Workspace crates it depends on: `config`, `engine`, `hal`, `observer`, `plant`, `record`,
//! `telemetry`. Never on the RT thread: an offline tool (the engine's tick without real time).
//!
//! ```toml
//! name = "fig9-step-20v"
//! model = "../config/paper-actuator.toml"   # relative to this file
//! duration_s = 0.2
//! seed = 9
//! [[mode]]
//! at_s = 0.0
//! mode = "observe"
//! [voltage_v]                 # open-loop voltage (observe mode), volts
//! kind = "steps"
//! points = [[0.0, 0.0], [0.01, 20.0]]
//! ```
//!
//! Waveforms (`[voltage_v]`, `[reference_um]`, `[force_mn]`, `[contact].position_um`) are `kind = "steps"`
//! or `"linear"` with `points = [[t_s, value], ...]`, `"sine"` with `amplitude`,
//! `frequency_hz`, `offset`, `cycles`, or `"table"` with `file` (a CSV with columns `t_s` and
//! `value`, piecewise linear). Values are in the unit the section's name says.
#![forbid(unsafe_code)]

pub mod campaign;

use std::path::{Path, PathBuf};

use selfsense_config::{load_actuator, ActuatorPlan, ConfigError, FileError};
use selfsense_engine::{
    Command, Engine, EngineError, EngineOptions, GraspSpec, Table, Waveform, WaveformError,
};
use selfsense_observer::ContactMode;
use selfsense_plant::{Contact, ObjectParams, PlantParams, SimulatedPlant};
use selfsense_telemetry::{Frame, Mode};
use serde::Deserialize;

/// Why an experiment could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// Unreadable, malformed, or a value refused.
    #[error(transparent)]
    File(#[from] FileError),
    /// The actuator model named by `model`.
    #[error("model: {0}")]
    Model(#[from] ConfigError),
    /// The plant.
    #[error("plant: {0}")]
    Plant(String),
    /// The engine.
    #[error("engine: {0}")]
    Engine(#[from] EngineError),
    /// The frame sink (the recorder) failed.
    #[error("recording: {0}")]
    Sink(String),
}

/// A waveform as written in an experiment file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawWaveform {
    /// `steps`, `linear`, `sine` or `table`.
    pub kind: String,
    /// `[[t_s, value], ...]` for steps and linear.
    #[serde(default)]
    pub points: Vec<[f64; 2]>,
    /// Sine amplitude.
    pub amplitude: Option<f64>,
    /// Sine frequency, Hz.
    pub frequency_hz: Option<f64>,
    /// Sine offset.
    #[serde(default)]
    pub offset: f64,
    /// Sine periods (forever if absent).
    pub cycles: Option<f64>,
    /// Table file (CSV with `t_s,value`), relative to the experiment file.
    pub file: Option<PathBuf>,
}

/// One entry of the mode schedule.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawModeChange {
    /// When, seconds.
    pub at_s: f64,
    /// `off`, `observe`, `control` or `force`.
    pub mode: String,
    /// Also declare the contact state from then on: `auto`, `free` or `contact` (absent:
    /// unchanged). Free motion declared is when the self-calibration learns.
    pub contact: Option<String>,
}

/// A grasp in the schedule (`[[grasp]]`): the fingers close, touch, and hold the force;
/// what it leaves out comes from the model's `[force_control]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawGrasp {
    /// When, s.
    pub at_s: f64,
    /// The force, mN.
    pub force_mn: f64,
    /// Approach and release speed, um/s.
    pub speed_um_per_s: f64,
    /// The fingers (default: the `[object]`'s, else channel 0).
    pub fingers: Option<Vec<u8>>,
    /// Maximum travel, um (default `grasp_max_travel_um`).
    pub max_travel_um: Option<f64>,
    /// Touch threshold, mN (default `grasp_touch_mn`).
    pub touch_mn: Option<f64>,
}

/// A release in the schedule (`[[release]]`): the fingers open back to where they started.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawRelease {
    /// When, s.
    pub at_s: f64,
    /// The fingers (default: every channel).
    pub fingers: Option<Vec<u8>>,
}

/// A charge-amplifier reset in the schedule (`[[reset]]`), as `selfsense reset-charge-amp`
/// does (the automatic ones need no entry).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawReset {
    /// When, s.
    pub at_s: f64,
}

/// The object at the tip.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawContact {
    /// Stiffness of the object (a force sensor's probe), N/m.
    pub k_env_n_per_m: f64,
    /// Position of its surface over time, um (an object far away never touches).
    pub position_um: RawWaveform,
}

/// A step to evaluate (overshoot, settling, static error).
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawStep {
    /// Window start (the step instant), s.
    pub t_start_s: f64,
    /// Window end, s.
    pub t_end_s: f64,
    /// Level before, um.
    pub from_um: f64,
    /// Level after, um.
    pub to_um: f64,
}

/// An estimation-error window.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawWindow {
    /// A name for the summary.
    pub name: String,
    /// Start, s.
    pub t_start_s: f64,
    /// End, s.
    pub t_end_s: f64,
}

/// `[metrics]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMetrics {
    /// Steps.
    #[serde(default)]
    pub step: Vec<RawStep>,
    /// Error windows.
    #[serde(default)]
    pub window: Vec<RawWindow>,
}

/// One channel of a several-channel experiment (`[[channel]]`): what it leaves out, it takes
/// from the file's top level.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawChannel {
    /// Its actuator model file (default: the top level's `model`).
    pub model: Option<PathBuf>,
    /// Its model overrides (default: the top level's).
    pub model_overrides: Option<Vec<String>>,
    /// Its plant truth overrides (default: the top level's `[plant]`).
    pub plant: Option<toml::Table>,
    /// Its mode schedule (default: the top level's).
    pub mode: Option<Vec<RawModeChange>>,
    /// Its open-loop voltage, V (default: the top level's).
    pub voltage_v: Option<RawWaveform>,
    /// Its displacement reference, um (default: the top level's).
    pub reference_um: Option<RawWaveform>,
    /// Its force reference, mN (default: the top level's).
    pub force_mn: Option<RawWaveform>,
    /// Its own object at the tip (default: the top level's; a finger of `[object]` has
    /// the object's faces instead).
    pub contact: Option<RawContact>,
}

/// An experiment file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawExperiment {
    /// Name (after the paper's figure it reproduces).
    pub name: String,
    /// What it shows.
    #[serde(default)]
    pub description: String,
    /// The actuator model file, relative to the experiment file.
    pub model: PathBuf,
    /// `--set`-style overrides of the model.
    #[serde(default)]
    pub model_overrides: Vec<String>,
    /// Duration, s.
    pub duration_s: f64,
    /// Noise seed of the plant.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Mode schedule.
    #[serde(default)]
    pub mode: Vec<RawModeChange>,
    /// Open-loop voltage in observe mode, V.
    pub voltage_v: Option<RawWaveform>,
    /// Displacement reference in control mode, um.
    pub reference_um: Option<RawWaveform>,
    /// Force reference in force mode, mN (needs `[force_control]` in the model).
    pub force_mn: Option<RawWaveform>,
    /// Contact schedule.
    pub contact: Option<RawContact>,
    /// Plant truth overrides (`selfsense_plant::PlantParams`).
    #[serde(default)]
    pub plant: Option<toml::Table>,
    /// Several channels (`[[channel]]`); absent: one channel, the top level.
    #[serde(default)]
    pub channel: Vec<RawChannel>,
    /// An object between two fingers (`selfsense_plant::ObjectParams`, SI units).
    #[serde(default)]
    pub object: Option<ObjectParams>,
    /// Grasps.
    #[serde(default)]
    pub grasp: Vec<RawGrasp>,
    /// Releases.
    #[serde(default)]
    pub release: Vec<RawRelease>,
    /// Charge-amplifier resets of every channel.
    #[serde(default)]
    pub reset: Vec<RawReset>,
    /// The charge amplifiers' scheduled automatic resets: each channel's is reset when it
    /// has not been for this long, s (the daemon's `auto_reset_interval_s`; absent: only the
    /// automatic reset near the rail).
    #[serde(default)]
    pub auto_reset_interval_s: Option<f64>,
    /// Metrics.
    #[serde(default)]
    pub metrics: RawMetrics,
}

/// A loaded, validated experiment.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// Where it came from.
    pub path: PathBuf,
    /// The file text (recorded in the metadata).
    pub text: String,
    /// The raw file.
    pub raw: RawExperiment,
    /// The actuator of channel 0.
    pub plan: ActuatorPlan,
    /// The plant truth of channel 0 (what a campaign draws).
    pub plant: PlantParams,
    /// The other channels' actuators and plants (`[[channel]]` 1, 2, ...).
    pub others: Vec<(ActuatorPlan, PlantParams)>,
    /// The object between two fingers.
    pub object: Option<ObjectParams>,
    /// Each channel's schedule and waveforms.
    drives: Vec<Drive>,
    /// Grasps and releases, by tick.
    actions: Vec<(u64, Action)>,
    /// Ticks to run.
    pub ticks: u64,
}

/// What drives one channel.
#[derive(Debug, Clone)]
struct Drive {
    /// Mode schedule in ticks (with the contact mode declared, if any).
    schedule: Vec<(u64, Mode, Option<ContactMode>)>,
    voltage: Option<Waveform>,
    reference: Option<Waveform>,
    force: Option<Waveform>,
    contact: Option<(f64, Waveform)>,
}

/// One channel as the file gives it, the top level filling in what `[[channel]]` leaves out.
struct ChannelText<'a> {
    key: String,
    model: &'a Path,
    overrides: &'a [String],
    plant: Option<&'a toml::Table>,
    mode: &'a [RawModeChange],
    voltage: Option<&'a RawWaveform>,
    reference: Option<&'a RawWaveform>,
    force: Option<&'a RawWaveform>,
    contact: Option<&'a RawContact>,
}

impl Experiment {
    /// Loads and validates an experiment file and its model.
    pub fn load(path: &Path) -> Result<Self, ExperimentError> {
        Self::load_with_model(path, None)
    }

    /// Loads an experiment with another actuator model than the one it names (`simulate
    /// --model`: the same experiment on your own model file): channel 0's and every other
    /// channel's that names no model of its own; the file's `model_overrides` still apply.
    pub fn load_with_model(path: &Path, model: Option<&Path>) -> Result<Self, ExperimentError> {
        let text = FileError::read(path)?;
        Self::parse_with_model(path, &text, model)
    }

    /// Parses and validates an experiment (`path` locates relative files and names errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self, ExperimentError> {
        Self::parse_with_model(path, text, None)
    }

    /// [`Experiment::parse`] with the model file `model` instead of the one it names.
    pub fn parse_with_model(
        path: &Path,
        text: &str,
        model: Option<&Path>,
    ) -> Result<Self, ExperimentError> {
        let raw: RawExperiment = toml::from_str(text).map_err(|e| FileError::parse(path, e))?;
        let invalid = |key: &str, message: String| -> ExperimentError {
            FileError::invalid(path, key, message).into()
        };
        let dir = path.parent().unwrap_or(Path::new("."));
        if !(raw.duration_s.is_finite() && raw.duration_s > 0.0 && raw.duration_s <= 7200.0) {
            return Err(invalid(
                "duration_s",
                format!("{} s: must be positive and at most 2 hours", raw.duration_s),
            ));
        }
        if let Some(t) = raw.auto_reset_interval_s {
            if !(t.is_finite() && t >= 0.1) {
                return Err(invalid(
                    "auto_reset_interval_s",
                    format!("{t} s: must be at least 0.1 s (or left out)"),
                ));
            }
        }
        let texts: Vec<ChannelText<'_>> = if raw.channel.is_empty() {
            vec![channel_text(&raw, 0, None)]
        } else {
            raw.channel
                .iter()
                .enumerate()
                .map(|(i, c)| channel_text(&raw, i, Some(c)))
                .collect()
        };
        if texts.len() > selfsense_hal::MAX_CHANNELS {
            return Err(invalid(
                "channel",
                format!(
                    "{} channels: at most {}",
                    texts.len(),
                    selfsense_hal::MAX_CHANNELS
                ),
            ));
        }
        let mut channels = Vec::with_capacity(texts.len());
        for (i, c) in texts.iter().enumerate() {
            // `--model` replaces channel 0's model (the one a single-channel file names) and
            // that of every channel that names none of its own (a gripper's fingers alike).
            let inherits = raw.channel.get(i).is_none_or(|c| c.model.is_none());
            let model_path = match model {
                Some(m) if i == 0 || inherits => m.to_path_buf(),
                _ => dir.join(c.model),
            };
            channels.push(channel(path, dir, &model_path, c, raw.seed)?);
        }
        if let Some(o) = &raw.object {
            o.validate("object", channels.len())
                .map_err(|e| invalid("object", e.to_string()))?;
        }
        let ts = channels[0].0.ts_s;
        if let Some(i) = channels.iter().position(|c| c.0.ts_s != ts) {
            return Err(invalid(
                &format!("channel[{i}].model"),
                "its sample rate differs from channel 0's: one loop runs every channel".into(),
            ));
        }
        let actions = actions(path, &raw, &channels, ts)?;
        let mut channels = channels.into_iter();
        let (plan, plant, first) = channels.next().expect("at least one channel");
        let mut others = Vec::new();
        let mut drives = vec![first];
        for (p, pl, d) in channels {
            others.push((p, pl));
            drives.push(d);
        }
        Ok(Self {
            path: path.to_owned(),
            text: text.to_owned(),
            ticks: (raw.duration_s / ts).round() as u64,
            object: raw.object,
            raw,
            plan,
            plant,
            others,
            drives,
            actions,
        })
    }

    /// The number of channels.
    pub fn channels(&self) -> usize {
        1 + self.others.len()
    }

    /// Runs the experiment, handing every frame to `sink` in tick order.
    pub fn run(
        &self,
        sink: &mut dyn FnMut(&Frame) -> Result<(), String>,
    ) -> Result<RunStats, ExperimentError> {
        self.run_inspect(&mut |f, _| sink(f))
    }

    /// Runs the experiment and returns every frame, in tick order (channel-major within a
    /// tick): for short runs and tests; a long run streams through [`run`](Self::run).
    pub fn frames(&self) -> Result<Vec<Frame>, ExperimentError> {
        let mut frames = Vec::new();
        self.run(&mut |f| {
            frames.push(*f);
            Ok(())
        })?;
        Ok(frames)
    }

    /// As [`run`](Self::run), the sink also seeing the engine after each tick (its
    /// observers' calibration, for example).
    pub fn run_inspect(&self, sink: &mut InspectSink<'_>) -> Result<RunStats, ExperimentError> {
        let rate = 1.0 / self.plan.ts_s;
        let plants: Vec<PlantParams> = std::iter::once(self.plant.clone())
            .chain(self.others.iter().map(|(_, p)| p.clone()))
            .collect();
        let plans: Vec<ActuatorPlan> = std::iter::once(self.plan.clone())
            .chain(self.others.iter().map(|(p, _)| p.clone()))
            .collect();
        let mut plant = SimulatedPlant::new(rate, &plants)
            .map_err(|e| ExperimentError::Plant(e.to_string()))?;
        plant
            .set_object(self.object)
            .map_err(|e| ExperimentError::Plant(e.to_string()))?;
        let fingers = self.object.map_or([u8::MAX; 2], |o| o.fingers);
        let opts = EngineOptions {
            auto_reset_interval_s: self.raw.auto_reset_interval_s,
            ..EngineOptions::default()
        };
        let mut engine = Engine::new(plant, &plans, opts)?;
        let mut next_mode = vec![0; self.drives.len()];
        let mut contacts: Vec<Option<(f64, Waveform)>> =
            self.drives.iter().map(|d| d.contact.clone()).collect();
        let mut peak_u = 0.0_f64;
        let start = std::time::Instant::now();
        let mut next_action = 0;
        for k in 0..self.ticks {
            while next_action < self.actions.len() && self.actions[next_action].0 <= k {
                engine.apply(match self.actions[next_action].1 {
                    Action::Grasp(s) => Command::Grasp(s),
                    Action::Release(fingers) => Command::Release { fingers },
                    Action::Reset => Command::ResetChargeAmp { channel: None },
                });
                next_action += 1;
            }
            for (ch, d) in self.drives.iter().enumerate() {
                let channel = Some(ch as u8);
                while next_mode[ch] < d.schedule.len() && d.schedule[next_mode[ch]].0 <= k {
                    let (_, mode, contact) = d.schedule[next_mode[ch]];
                    engine.apply(Command::SetMode { channel, mode });
                    if let Some(mode) = contact {
                        engine.apply(Command::SetContactMode { channel, mode });
                    }
                    // A waveform in the file starts with the mode that uses it, at its own
                    // t = 0 measured from the start of the experiment.
                    next_mode[ch] += 1;
                }
                if k == 0 {
                    if let Some(v) = &d.voltage {
                        engine.apply(Command::SetVoltage {
                            channel: ch as u8,
                            wave: Box::new(v.clone()),
                        });
                    }
                    if let Some(r) = &d.reference {
                        engine.apply(Command::SetReference {
                            channel: ch as u8,
                            wave: Box::new(r.clone()),
                        });
                    }
                    if let Some(f) = &d.force {
                        engine.apply(Command::SetForceReference {
                            channel: ch as u8,
                            wave: Box::new(f.clone()),
                        });
                    }
                }
                if let (Some((k_env, pos)), false) =
                    (contacts[ch].as_mut(), fingers.contains(&(ch as u8)))
                {
                    let y_c = pos.eval(k as f64 * self.plan.ts_s);
                    engine
                        .daq_mut()
                        .set_contact(ch, Some(Contact::new(y_c, *k_env)))
                        .map_err(|e| ExperimentError::Plant(e.to_string()))?;
                }
            }
            let n = engine.tick().len();
            for i in 0..n {
                let f = engine.frame(i);
                peak_u = peak_u.max(f.u_v.abs());
                sink(&f, &engine).map_err(ExperimentError::Sink)?;
            }
        }
        Ok(RunStats {
            ticks: self.ticks,
            wall_s: start.elapsed().as_secs_f64(),
            peak_u_v: peak_u,
        })
    }
}

/// The engine of an experiment: the daemon's per-tick code over the simulated plant.
pub type SimEngine = Engine<SimulatedPlant>;

/// A sink of [`Experiment::run_inspect`]: each frame with the engine after its tick.
pub type InspectSink<'a> = dyn FnMut(&Frame, &SimEngine) -> Result<(), String> + 'a;

/// What a run measured about itself.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RunStats {
    /// Ticks run.
    pub ticks: u64,
    /// Wall time, s.
    pub wall_s: f64,
    /// Peak |U|, V.
    pub peak_u_v: f64,
}

/// A scheduled grasp or release.
#[derive(Debug, Clone, Copy)]
enum Action {
    Grasp(GraspSpec),
    Release(u32),
    Reset,
}

/// The fingers of a list as a mask, checked against the channels.
fn finger_mask(
    invalid: &dyn Fn(&str, String) -> ExperimentError,
    key: &str,
    list: &[u8],
    channels: usize,
) -> Result<u32, ExperimentError> {
    let mut mask = 0;
    for f in list {
        if usize::from(*f) >= channels {
            return Err(invalid(
                key,
                format!("finger {f}: the experiment has {channels} channel(s)"),
            ));
        }
        mask |= 1 << f;
    }
    if mask == 0 {
        return Err(invalid(key, "no finger".into()));
    }
    Ok(mask)
}

/// `[[grasp]]`, `[[release]]` and `[[reset]]` as engine commands by tick, checked against the channels'
/// models (a grasp needs `[force_control]`, its force within the model's range).
fn actions(
    path: &Path,
    raw: &RawExperiment,
    channels: &[(ActuatorPlan, PlantParams, Drive)],
    ts: f64,
) -> Result<Vec<(u64, Action)>, ExperimentError> {
    let invalid = |key: &str, message: String| -> ExperimentError {
        FileError::invalid(path, key, message).into()
    };
    let default_fingers: Vec<u8> = raw.object.map_or(vec![0], |o| o.fingers.to_vec());
    let at = |key: &str, t: f64| -> Result<u64, ExperimentError> {
        if t.is_finite() && t >= 0.0 {
            Ok((t / ts).round() as u64)
        } else {
            Err(invalid(key, format!("{t} must be >= 0")))
        }
    };
    let mut out = Vec::new();
    for (i, g) in raw.grasp.iter().enumerate() {
        let key = |k: &str| format!("grasp[{i}].{k}");
        let list = g.fingers.clone().unwrap_or_else(|| default_fingers.clone());
        let fingers = finger_mask(&invalid, &key("fingers"), &list, channels.len())?;
        let first = list[0] as usize;
        let Some(fc) = channels[first].0.force_control.as_ref() else {
            return Err(invalid(
                &key("fingers"),
                format!("channel {first}'s model has no [force_control]: a grasp needs one"),
            ));
        };
        let force_n = g.force_mn * 1e-3;
        if !(force_n.is_finite() && force_n > 0.0 && force_n <= fc.f_ref_max_n) {
            return Err(invalid(
                &key("force_mn"),
                format!(
                    "{} mN: use a force above 0 and at most the model's {} mN",
                    g.force_mn,
                    fc.f_ref_max_n * 1e3
                ),
            ));
        }
        let positive = |k: &str, v: f64| -> Result<f64, ExperimentError> {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(invalid(&key(k), format!("{v} must be positive")))
            }
        };
        let spec = GraspSpec {
            fingers,
            force_n,
            speed_m_per_s: positive("speed_um_per_s", g.speed_um_per_s)? * 1e-6,
            max_travel_m: match g.max_travel_um {
                Some(v) => positive("max_travel_um", v)? * 1e-6,
                None => fc.grasp_max_travel_m,
            },
            touch_n: match g.touch_mn {
                Some(v) => positive("touch_mn", v)? * 1e-3,
                None => fc.grasp_touch_n,
            },
            settle_s: fc.grasp_settle_s,
        };
        out.push((at(&key("at_s"), g.at_s)?, Action::Grasp(spec)));
    }
    for (i, r) in raw.release.iter().enumerate() {
        let key = |k: &str| format!("release[{i}].{k}");
        let list: Vec<u8> = r
            .fingers
            .clone()
            .unwrap_or_else(|| (0..channels.len() as u8).collect());
        let fingers = finger_mask(&invalid, &key("fingers"), &list, channels.len())?;
        out.push((at(&key("at_s"), r.at_s)?, Action::Release(fingers)));
    }
    for (i, r) in raw.reset.iter().enumerate() {
        out.push((at(&format!("reset[{i}].at_s"), r.at_s)?, Action::Reset));
    }
    out.sort_by_key(|(t, _)| *t);
    Ok(out)
}

/// Channel `i` as the file gives it: `c`'s keys, else the top level's.
fn channel_text<'a>(
    raw: &'a RawExperiment,
    i: usize,
    c: Option<&'a RawChannel>,
) -> ChannelText<'a> {
    ChannelText {
        key: if raw.channel.is_empty() {
            String::new()
        } else {
            format!("channel[{i}].")
        },
        model: c.and_then(|c| c.model.as_deref()).unwrap_or(&raw.model),
        overrides: c
            .and_then(|c| c.model_overrides.as_deref())
            .unwrap_or(&raw.model_overrides),
        plant: c.and_then(|c| c.plant.as_ref()).or(raw.plant.as_ref()),
        mode: c.and_then(|c| c.mode.as_deref()).unwrap_or(&raw.mode),
        voltage: c
            .and_then(|c| c.voltage_v.as_ref())
            .or(raw.voltage_v.as_ref()),
        reference: c
            .and_then(|c| c.reference_um.as_ref())
            .or(raw.reference_um.as_ref()),
        force: c
            .and_then(|c| c.force_mn.as_ref())
            .or(raw.force_mn.as_ref()),
        contact: c.and_then(|c| c.contact.as_ref()).or(raw.contact.as_ref()),
    }
}

/// One channel's model, plant and drive, checked; errors name `channel[i].` keys.
fn channel(
    path: &Path,
    dir: &Path,
    model_path: &Path,
    c: &ChannelText<'_>,
    seed: Option<u64>,
) -> Result<(ActuatorPlan, PlantParams, Drive), ExperimentError> {
    let invalid = |key: &str, message: String| -> ExperimentError {
        FileError::invalid(path, &format!("{}{key}", c.key), message).into()
    };
    let plan = load_actuator(model_path, c.overrides)?;
    let mut plant = match c.plant {
        Some(t) => PlantParams::deserialize(toml::Value::Table(t.clone()))
            .map_err(|e| invalid("plant", e.to_string()))?,
        None => PlantParams::default(),
    };
    if let Some(seed) = seed {
        plant.seed = seed;
    }
    plant
        .validate()
        .map_err(|e| invalid("plant", e.to_string()))?;
    let ts = plan.ts_s;
    let mut schedule = Vec::new();
    for (i, m) in c.mode.iter().enumerate() {
        let mode = match Mode::parse(&m.mode) {
            Some(Mode::Fault) | None => {
                return Err(invalid(
                    &format!("mode[{i}].mode"),
                    format!(
                        "\"{}\": use \"off\", \"observe\", \"control\" or \"force\"",
                        m.mode
                    ),
                ))
            }
            Some(Mode::Force) if plan.force_control.is_none() => {
                return Err(invalid(
                    &format!("mode[{i}].mode"),
                    "\"force\" needs a [force_control] table in the actuator model".into(),
                ))
            }
            Some(mode) => mode,
        };
        if !(m.at_s.is_finite() && m.at_s >= 0.0) {
            return Err(invalid(
                &format!("mode[{i}].at_s"),
                format!("{} must be >= 0", m.at_s),
            ));
        }
        let contact = match &m.contact {
            None => None,
            Some(cm) => Some(ContactMode::from_wire(cm).ok_or_else(|| {
                invalid(
                    &format!("mode[{i}].contact"),
                    format!("\"{cm}\": use \"auto\", \"free\" or \"contact\""),
                )
            })?),
        };
        schedule.push(((m.at_s / ts).round() as u64, mode, contact));
    }
    schedule.sort_by_key(|(t, _, _)| *t);
    let voltage = match c.voltage {
        Some(w) => {
            let w = waveform(dir, w, 1.0).map_err(|e| invalid("voltage_v", e))?;
            w.check_voltage(plan.output.u_max_v)
                .map_err(|e| invalid("voltage_v", e.to_string()))?;
            Some(w)
        }
        None => None,
    };
    let reference = match c.reference {
        Some(w) => {
            let w = waveform(dir, w, 1e-6).map_err(|e| invalid("reference_um", e))?;
            w.check_reference(plan.y_ref_min_m, plan.y_ref_max_m)
                .map_err(|e| invalid("reference_um", e.to_string()))?;
            Some(w)
        }
        None => None,
    };
    let force = match c.force {
        Some(w) => {
            let Some(fc) = &plan.force_control else {
                return Err(invalid(
                    "force_mn",
                    "a force reference needs a [force_control] table in the actuator model".into(),
                ));
            };
            let w = waveform(dir, w, 1e-3).map_err(|e| invalid("force_mn", e))?;
            w.check_force(fc.f_ref_max_n)
                .map_err(|e| invalid("force_mn", e.to_string()))?;
            Some(w)
        }
        None => None,
    };
    let contact = match c.contact {
        Some(ct) => {
            if !(ct.k_env_n_per_m.is_finite() && ct.k_env_n_per_m >= 0.0) {
                return Err(invalid("contact.k_env_n_per_m", "must be >= 0".into()));
            }
            Some((
                ct.k_env_n_per_m,
                waveform(dir, &ct.position_um, 1e-6)
                    .map_err(|e| invalid("contact.position_um", e))?,
            ))
        }
        None => None,
    };
    Ok((
        plan,
        plant,
        Drive {
            schedule,
            voltage,
            reference,
            force,
            contact,
        },
    ))
}

fn waveform(dir: &Path, w: &RawWaveform, scale: f64) -> Result<Waveform, String> {
    let points = |pts: &[[f64; 2]]| -> Result<Table, String> {
        Table::new(pts.iter().map(|p| (p[0], p[1] * scale)).collect())
            .map_err(|e: WaveformError| e.to_string())
    };
    match w.kind.as_str() {
        "steps" => Ok(Waveform::Steps(points(&w.points)?)),
        "linear" => Ok(Waveform::Linear(points(&w.points)?)),
        "sine" => {
            let a = w.amplitude.ok_or("sine needs amplitude")?;
            let f = w.frequency_hz.ok_or("sine needs frequency_hz")?;
            Waveform::sine(a * scale, f, w.offset * scale, w.cycles).map_err(|e| e.to_string())
        }
        "table" => {
            let file = w.file.as_ref().ok_or("table needs file")?;
            let path = dir.join(file);
            let text = std::fs::read_to_string(&path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            let mut pts = Vec::new();
            for (i, line) in text.lines().enumerate() {
                let line = line.trim();
                if i == 0 {
                    if line != "t_s,value" {
                        return Err(format!(
                            "{}: line 1: header must be `t_s,value`, found `{line}`",
                            path.display()
                        ));
                    }
                    continue;
                }
                if line.is_empty() {
                    continue;
                }
                let mut cells = line.split(',');
                let mut cell = |name: &str| -> Result<f64, String> {
                    cells
                        .next()
                        .and_then(|c| c.trim().parse::<f64>().ok())
                        .ok_or_else(|| {
                            format!(
                                "{}: line {}: column {name}: not a number",
                                path.display(),
                                i + 1
                            )
                        })
                };
                let t = cell("t_s")?;
                let v = cell("value")?;
                pts.push([t, v]);
            }
            Ok(Waveform::Linear(points(&pts)?))
        }
        other => Err(format!(
            "kind \"{other}\": use \"steps\", \"linear\", \"sine\" or \"table\""
        )),
    }
}
