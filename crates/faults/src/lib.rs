//! Test-only support for the fault scenarios of `docs/safety.md` (crate `selfsense-faults`,
//! not published).
//! Workspace crates it depends on: `config`, `engine`, `hal`, `plant`, `proto`, `record`,
//! `telemetry`. Not on the RT thread: tests drive the engine's tick offline.
//!
//! - [`paper_plan`]: the shipped `config/paper-actuator.toml` (contact mode forced free so
//!   that scenarios are not disturbed by contact detection);
//! - [`Probe`]: a [`Daq`] wrapper that records every voltage the engine hands to the
//!   backend (what the DAC is asked to write) and can replace the sampled U_o by a value
//!   such as NaN over a [`FaultWindow`] (the non-finite-observer row);
//! - [`sim_engine`]: the engine over a probed [`SimulatedPlant`] with given truth
//!   parameters (the plant's own `faults` table injects the HAL-level faults);
//! - [`observe_at`]: every channel observing, channel 0 at a constant voltage;
//! - [`run`]: ticks and collects the frames.
//!
//! - [`fuzz`]: the bodies of the cargo-fuzz targets in `fuzz/`, also run by the normal test
//!   suite over the committed corpora.
//!
//! The scenarios themselves are in `tests/scenarios.rs`, one test per row of the safety
//! table; the property tests of the output invariants are in `tests/invariants.rs`.
#![forbid(unsafe_code)]

pub mod fuzz;

use std::path::Path;

use selfsense_config::{load_actuator, ActuatorPlan};
use selfsense_engine::{Command, Engine, EngineOptions, Waveform};
use selfsense_hal::{Daq, ErrorType, Inputs, Outputs, Truth, MAX_CHANNELS};
use selfsense_plant::{FaultWindow, PlantParams, SimulatedPlant};
use selfsense_telemetry::{Frame, Mode};

/// The shipped actuator model, `config/paper-actuator.toml`, with `extra` overrides
/// (`key=value`, as `--set` takes them) after `observer.contact.mode=free`.
///
/// # Panics
/// If the shipped file does not load (a test-only crate: that is a failed test).
pub fn paper_plan(extra: &[&str]) -> ActuatorPlan {
    let cfg = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper-actuator.toml"
    ));
    let mut overrides = vec!["observer.contact.mode=free".to_string()];
    overrides.extend(extra.iter().map(|s| s.to_string()));
    match load_actuator(cfg, &overrides) {
        Ok(p) => p,
        Err(e) => panic!("config/paper-actuator.toml: {e}"),
    }
}

/// A value to put in place of the sampled U_o of one channel while a window is active.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UoOverride {
    /// Channel.
    pub channel: usize,
    /// When (in exchange ticks, the first exchange is tick 0).
    pub window: FaultWindow,
    /// The value the engine sees (NaN, infinity, anything).
    pub value_v: f64,
}

/// A [`Daq`] wrapper: records the outputs handed to every exchange and optionally overrides
/// the sampled U_o. Test-only (records into a growing `Vec`, so it allocates).
#[derive(Debug)]
pub struct Probe<D> {
    inner: D,
    tick: u64,
    uo_override: Option<UoOverride>,
    written: Vec<Outputs>,
}

impl<D> Probe<D> {
    /// Wraps `inner`.
    pub fn new(inner: D) -> Self {
        Self {
            inner,
            tick: 0,
            uo_override: None,
            written: Vec::new(),
        }
    }

    /// Replaces the sampled U_o as `o` says (None: no override).
    pub fn set_uo_override(&mut self, o: Option<UoOverride>) {
        self.uo_override = o;
    }

    /// The outputs handed to each exchange so far, in order (index = exchange tick).
    pub fn written(&self) -> &[Outputs] {
        &self.written
    }

    /// The voltages handed to the backend for `channel`, in order.
    pub fn written_v(&self, channel: usize) -> Vec<f64> {
        self.written.iter().map(|o| o.u_volts[channel]).collect()
    }

    /// Forgets the outputs recorded so far (long runs).
    pub fn clear_written(&mut self) {
        self.written.clear();
    }

    /// The wrapped backend.
    pub fn inner(&self) -> &D {
        &self.inner
    }

    /// The wrapped backend, mutably (to change its faults between ticks).
    pub fn inner_mut(&mut self) -> &mut D {
        &mut self.inner
    }
}

impl<D: ErrorType> ErrorType for Probe<D> {
    type Error = D::Error;
}

impl<D: Daq> Daq for Probe<D> {
    fn channels(&self) -> usize {
        self.inner.channels()
    }

    fn exchange(&mut self, outputs: &Outputs, inputs: &mut Inputs) -> Result<(), Self::Error> {
        self.written.push(*outputs);
        let r = self.inner.exchange(outputs, inputs);
        if let Some(o) = self.uo_override {
            if o.channel < MAX_CHANNELS && o.window.active(self.tick) {
                inputs.uo_volts[o.channel] = o.value_v;
            }
        }
        self.tick += 1;
        r
    }

    fn safe_state(&mut self) -> Result<(), Self::Error> {
        self.inner.safe_state()
    }

    fn truth(&self, channel: usize) -> Option<Truth> {
        self.inner.truth(channel)
    }
}

/// The engine over a probed simulated plant, one channel per `(plan, params)` pair.
///
/// # Panics
/// If the plant or the engine cannot be built (a failed test).
pub fn sim_engine(
    channels: &[(ActuatorPlan, PlantParams)],
    opts: EngineOptions,
) -> Engine<Probe<SimulatedPlant>> {
    let plans: Vec<ActuatorPlan> = channels.iter().map(|(p, _)| p.clone()).collect();
    let params: Vec<PlantParams> = channels.iter().map(|(_, p)| p.clone()).collect();
    let plant = match SimulatedPlant::new(1.0 / plans[0].ts_s, &params) {
        Ok(p) => p,
        Err(e) => panic!("plant: {e}"),
    };
    match Engine::new(Probe::new(plant), &plans, opts) {
        Ok(e) => e,
        Err(e) => panic!("engine: {e}"),
    }
}

/// [`sim_engine`] over one channel, switched to control and following `reference` (metres)
/// from tick 0: the start of every closed-loop scenario.
///
/// # Panics
/// As [`sim_engine`].
pub fn sim_in_control(
    plan: ActuatorPlan,
    params: PlantParams,
    opts: EngineOptions,
    reference: Waveform,
) -> Engine<Probe<SimulatedPlant>> {
    let mut e = sim_engine(&[(plan, params)], opts);
    e.apply(Command::SetMode {
        channel: None,
        mode: Mode::Control,
    });
    e.apply(Command::SetReference {
        channel: 0,
        wave: Box::new(reference),
    });
    e
}

/// Every channel of `e` to observe, channel 0 at a constant `volts`: the start of every
/// open-loop scenario.
pub fn observe_at<D: Daq>(e: &mut Engine<D>, volts: f64) {
    e.apply(Command::SetMode {
        channel: None,
        mode: Mode::Observe,
    });
    e.apply(Command::SetVoltage {
        channel: 0,
        wave: Box::new(Waveform::Constant(volts)),
    });
}

/// Runs `ticks` ticks and returns every frame (channel-major within a tick).
pub fn run<D: Daq>(e: &mut Engine<D>, ticks: usize) -> Vec<Frame> {
    let mut out = Vec::with_capacity(ticks * e.channels());
    for _ in 0..ticks {
        out.extend_from_slice(e.tick());
    }
    out
}

/// The largest change between consecutive values.
pub fn max_step(v: &[f64]) -> f64 {
    v.windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max)
}
