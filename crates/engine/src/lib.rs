//! The per-tick code of selfsense, the same for the real-time daemon and the offline
//! simulator: one [`Engine::tick`] does
//!
//! 1. `Daq::exchange`: sample U_o of every channel, then write the voltages the previous
//!    tick computed (one transaction; see `docs/observer-spec.md` for the indexing);
//! 2. the complete observer of each channel, fed the voltage held over the past interval;
//! 3. the mode's command: the controller on `y_ref - y_hat` (control), the open-loop voltage
//!    waveform (observe), or a ramp to 0 V (off, fault);
//! 4. the output stage, the one place every voltage goes through (clamp, slew, NaN);
//! 5. one [`Frame`] per channel.
//!
//! Commands ([`Command`]) are prepared off the real-time thread (waveforms built, ranges
//! checked) and applied at the start of a tick by [`Engine::apply`], bumpless: entering
//! control presets the controller to the present voltage and, without a new reference,
//! holds the present estimate. Replaced waveforms are handed back so the caller frees them
//! off the real-time thread.
//!
//! RT contract: `tick` and `apply` allocate nothing, take no lock, log nothing, and make no
//! system call but the backend's I/O.
#![forbid(unsafe_code)]

mod waveform;

pub use waveform::{Table, Waveform, WaveformError};

use selfsense_config::ActuatorPlan;
use selfsense_control::{build_controller, Controller, OutputStage, VoltageLimits};
use selfsense_hal::{Daq, Error as _, Inputs, Outputs, MAX_CHANNELS};
use selfsense_observer::{CompleteObserver, ContactMode};
use selfsense_telemetry::{events, Frame, Mode};

/// Why an engine could not be built.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The backend serves a different number of channels than the config describes.
    #[error("the backend serves {backend} channels but the config describes {config}")]
    ChannelCount {
        /// Channels of the backend.
        backend: usize,
        /// Channels in the config.
        config: usize,
    },
    /// Every channel of one engine must share the sample period.
    #[error("channel {channel} has a sample period of {ts_s} s, channel 0 of {ts0_s} s")]
    SamplePeriod {
        /// Which channel.
        channel: usize,
        /// Its period.
        ts_s: f64,
        /// Channel 0's period.
        ts0_s: f64,
    },
    /// The observer could not be built.
    #[error("channel {channel}: observer: {message}")]
    Observer {
        /// Which channel.
        channel: usize,
        /// Why.
        message: String,
    },
    /// The controller or output stage could not be built.
    #[error("channel {channel}: controller: {message}")]
    Control {
        /// Which channel.
        channel: usize,
        /// Why.
        message: String,
    },
}

/// What happens to the voltage when control hands back to observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LeaveControl {
    /// Keep the voltage where control left it.
    #[default]
    Hold,
    /// Ramp it to 0 V at the ramp-down rate.
    RampToZero,
}

/// What control does while |F_hat| is past the force limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ForceLimitAction {
    /// Hold the present voltage.
    Hold,
    /// Move the voltage away from the force (against the sign of F_hat) at this rate, V/s.
    BackOff {
        /// The rate, V/s (positive).
        v_per_s: f64,
    },
}

/// The optional force limit, protecting the manipulated object: in control, while
/// |F_hat| exceeds `max_abs_n` (and until it falls below `release_fraction` of it), the
/// controller's output is replaced by the action, the controller is preset to the voltage
/// applied (no windup, bumpless release), and each frame carries `events::FORCE_LIMIT`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceLimit {
    /// Largest |F_hat| allowed, newtons (positive).
    pub max_abs_n: f64,
    /// Release below this fraction of `max_abs_n` (0 to 1; hysteresis against chatter).
    pub release_fraction: f64,
    /// What control does past the limit.
    pub action: ForceLimitAction,
}

/// The force limit of a model's `[limits]` (`force_limit_mn`), released at 80 % of it.
fn plan_force_limit(plan: &ActuatorPlan) -> Option<ForceLimit> {
    plan.force_limit.map(|f| ForceLimit {
        max_abs_n: f.max_abs_n,
        release_fraction: 0.8,
        action: match f.back_off_v_per_s {
            Some(v_per_s) => ForceLimitAction::BackOff { v_per_s },
            None => ForceLimitAction::Hold,
        },
    })
}

/// Engine-wide options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineOptions {
    /// How long the charge-amplifier reset relay stays closed, seconds.
    pub reset_duration_s: f64,
    /// Trigger a reset automatically when |U_o| exceeds this fraction of the rail (None: never).
    pub auto_reset_fraction: Option<f64>,
    /// Consecutive I/O errors tolerated before the fault state.
    pub io_error_limit: u32,
    /// What leaving control does to the voltage.
    pub leave_control: LeaveControl,
    /// The optional force limit (None: no limit).
    pub force_limit: Option<ForceLimit>,
}

impl Default for EngineOptions {
    fn default() -> Self {
        Self {
            reset_duration_s: 2e-3,
            auto_reset_fraction: Some(0.9),
            io_error_limit: 10,
            leave_control: LeaveControl::Hold,
            force_limit: None,
        }
    }
}

/// A command to the loop, prepared off the real-time thread. `channel: None` means all.
#[derive(Debug)]
pub enum Command {
    /// Switch mode (bumpless).
    SetMode {
        /// Channel.
        channel: Option<u8>,
        /// The new mode (not [`Mode::Fault`]: use [`Command::Fault`]).
        mode: Mode,
    },
    /// A new displacement reference (metres), starting now. Range-checked by the sender.
    SetReference {
        /// Channel.
        channel: u8,
        /// The waveform, its time origin at the tick the command is applied.
        wave: Box<Waveform>,
    },
    /// A new open-loop voltage (volts) for observe mode, starting now.
    SetVoltage {
        /// Channel.
        channel: u8,
        /// The waveform, its time origin at the tick the command is applied.
        wave: Box<Waveform>,
    },
    /// Close the charge-amplifier reset relay for the configured time.
    ResetChargeAmp {
        /// Channel.
        channel: Option<u8>,
    },
    /// Declare contact, free motion, or let the observer detect it.
    SetContactMode {
        /// Channel.
        channel: Option<u8>,
        /// The mode.
        mode: ContactMode,
    },
    /// Enter the fault state: every output ramps to 0 V and stays there.
    Fault,
    /// Leave the fault state (to off).
    ClearFault,
}

/// A waveform the engine no longer uses, to be dropped off the real-time thread.
pub type Garbage = Box<Waveform>;

struct Channel {
    observer: CompleteObserver,
    controller: Box<dyn Controller>,
    stage: OutputStage,
    limits: VoltageLimits,
    ramp_step_v: f64,
    rail_v: f64,
    mode: Mode,
    reference: Box<Waveform>,
    ref_origin_s: f64,
    /// Overrides `reference` (entering control holds the present estimate).
    ref_hold: Option<f64>,
    /// A reference was set since control was last left: entering control follows it.
    ref_explicit: bool,
    voltage: Box<Waveform>,
    volt_origin_s: f64,
    /// Overrides `voltage` (leaving control holds the present voltage).
    volt_hold: Option<f64>,
    /// w[k-1]: the voltage held over the interval that ended at this tick's sample.
    u_held_v: f64,
    /// w[k]: the voltage written at this tick.
    u_now_v: f64,
    reset_ticks_left: u32,
    mode_changed: bool,
    last_y_hat_m: f64,
    /// The force limit is acting (control only).
    force_limited: bool,
}

/// The loop's per-tick core over a backend `D`.
pub struct Engine<D: Daq> {
    daq: D,
    channels: Vec<Channel>,
    inputs: Inputs,
    outputs: Outputs,
    frames: [Frame; MAX_CHANNELS],
    tick: u64,
    ts_s: f64,
    reset_ticks: u32,
    auto_reset_fraction: Option<f64>,
    io_error_limit: u32,
    io_errors_in_a_row: u32,
    leave_control: LeaveControl,
    /// The force limit with the back-off rate turned into volts per tick.
    force_limit: Option<(ForceLimit, f64)>,
}

impl<D: Daq> Engine<D> {
    /// Builds one channel per plan over `daq` (allocates; not RT).
    pub fn new(daq: D, plans: &[ActuatorPlan], opts: EngineOptions) -> Result<Self, EngineError> {
        if daq.channels() != plans.len() || plans.is_empty() || plans.len() > MAX_CHANNELS {
            return Err(EngineError::ChannelCount {
                backend: daq.channels(),
                config: plans.len(),
            });
        }
        let ts_s = plans[0].ts_s;
        let mut channels = Vec::with_capacity(plans.len());
        for (i, p) in plans.iter().enumerate() {
            if (p.ts_s - ts_s).abs() > 1e-12 * ts_s {
                return Err(EngineError::SamplePeriod {
                    channel: i,
                    ts_s: p.ts_s,
                    ts0_s: ts_s,
                });
            }
            let observer =
                CompleteObserver::new(&p.observer).map_err(|e| EngineError::Observer {
                    channel: i,
                    message: e.to_string(),
                })?;
            let controller =
                build_controller(&p.controller, ts_s).map_err(|e| EngineError::Control {
                    channel: i,
                    message: e.to_string(),
                })?;
            let stage = OutputStage::new(&p.output, ts_s).map_err(|e| EngineError::Control {
                channel: i,
                message: e.to_string(),
            })?;
            channels.push(Channel {
                observer,
                controller,
                limits: stage.limits(),
                stage,
                ramp_step_v: p.output.ramp_down_v_per_s * ts_s,
                rail_v: p.observer.rail_v,
                mode: Mode::Off,
                reference: Box::new(Waveform::Constant(0.0)),
                ref_origin_s: 0.0,
                ref_hold: None,
                ref_explicit: false,
                voltage: Box::new(Waveform::Constant(0.0)),
                volt_origin_s: 0.0,
                volt_hold: None,
                u_held_v: 0.0,
                u_now_v: 0.0,
                reset_ticks_left: 0,
                mode_changed: false,
                last_y_hat_m: 0.0,
                force_limited: false,
            });
        }
        Ok(Self {
            daq,
            channels,
            inputs: Inputs::default(),
            outputs: Outputs::default(),
            frames: [Frame::EMPTY; MAX_CHANNELS],
            tick: 0,
            ts_s,
            reset_ticks: (opts.reset_duration_s / ts_s).ceil().max(1.0) as u32,
            auto_reset_fraction: opts.auto_reset_fraction,
            io_error_limit: opts.io_error_limit,
            io_errors_in_a_row: 0,
            leave_control: opts.leave_control,
            force_limit: opts
                .force_limit
                .or_else(|| plan_force_limit(&plans[0]))
                .map(|f| {
                    let step = match f.action {
                        ForceLimitAction::Hold => 0.0,
                        ForceLimitAction::BackOff { v_per_s } => v_per_s.abs() * ts_s,
                    };
                    (f, step)
                }),
        })
    }

    /// The sample period, seconds.
    pub fn ts_s(&self) -> f64 {
        self.ts_s
    }

    /// Ticks done so far.
    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.channels.len()
    }

    /// The backend.
    pub fn daq(&self) -> &D {
        &self.daq
    }

    /// The backend, for the simulator's scenario (moving the contact object, say).
    pub fn daq_mut(&mut self) -> &mut D {
        &mut self.daq
    }

    /// The mode of a channel.
    pub fn mode(&self, channel: usize) -> Mode {
        self.channels[channel].mode
    }

    /// The voltage written at the last tick on a channel.
    pub fn voltage(&self, channel: usize) -> f64 {
        self.channels[channel].u_now_v
    }

    /// True when every output has reached 0 V.
    pub fn outputs_at_zero(&self) -> bool {
        self.channels.iter().all(|c| c.u_now_v == 0.0)
    }

    fn each(&mut self, channel: Option<u8>) -> core::ops::Range<usize> {
        match channel {
            Some(c) if (c as usize) < self.channels.len() => c as usize..c as usize + 1,
            Some(_) => 0..0,
            None => 0..self.channels.len(),
        }
    }

    /// Applies a command before the next tick. Returns the replaced waveform (if any), which
    /// the caller must drop off the real-time thread. RT-safe: yes.
    pub fn apply(&mut self, cmd: Command) -> Option<Garbage> {
        let t = self.tick as f64 * self.ts_s;
        let leave = self.leave_control;
        match cmd {
            Command::SetMode { channel, mode } => {
                for i in self.each(channel) {
                    let c = &mut self.channels[i];
                    if c.mode == Mode::Fault || c.mode == mode || mode == Mode::Fault {
                        continue;
                    }
                    match mode {
                        Mode::Control => {
                            // Bumpless: the controller continues from the present voltage, the
                            // reference holds the present estimate unless one is set later.
                            c.controller.bumpless_start(c.u_now_v);
                            if !c.ref_explicit {
                                c.ref_hold = Some(c.last_y_hat_m);
                            }
                        }
                        Mode::Observe => {
                            let hold = match (c.mode, leave) {
                                (Mode::Control, LeaveControl::RampToZero) => 0.0,
                                _ => c.u_now_v,
                            };
                            c.volt_hold = Some(hold);
                            c.ref_explicit = false;
                        }
                        Mode::Off | Mode::Fault => {}
                    }
                    c.force_limited = false;
                    c.mode = mode;
                    c.mode_changed = true;
                }
                None
            }
            Command::SetReference { channel, wave } => {
                let c = match self.channels.get_mut(channel as usize) {
                    Some(c) => c,
                    None => return Some(wave),
                };
                c.ref_origin_s = t;
                c.ref_hold = None;
                c.ref_explicit = true;
                Some(core::mem::replace(&mut c.reference, wave))
            }
            Command::SetVoltage { channel, wave } => {
                let c = match self.channels.get_mut(channel as usize) {
                    Some(c) => c,
                    None => return Some(wave),
                };
                c.volt_origin_s = t;
                c.volt_hold = None;
                Some(core::mem::replace(&mut c.voltage, wave))
            }
            Command::ResetChargeAmp { channel } => {
                let n = self.reset_ticks;
                for i in self.each(channel) {
                    self.channels[i].reset_ticks_left = n;
                }
                None
            }
            Command::SetContactMode { channel, mode } => {
                for i in self.each(channel) {
                    self.channels[i].observer.set_contact_mode(mode);
                }
                None
            }
            Command::Fault => {
                self.fault_all();
                None
            }
            Command::ClearFault => {
                let n = self.reset_ticks;
                for c in &mut self.channels {
                    if c.mode == Mode::Fault {
                        c.mode = Mode::Off;
                        c.mode_changed = true;
                        c.stage.resume();
                        c.controller.reset();
                        if !c.observer.is_finite() {
                            // A non-finite state stays non-finite: start the observer
                            // afresh and re-baseline it on a charge-amplifier reset.
                            c.observer.reset();
                            c.last_y_hat_m = 0.0;
                            c.reset_ticks_left = n;
                        }
                    }
                }
                None
            }
        }
    }

    fn fault_all(&mut self) {
        for c in &mut self.channels {
            if c.mode != Mode::Fault {
                c.mode = Mode::Fault;
                c.mode_changed = true;
            }
        }
    }

    /// One tick. Returns one frame per channel. RT-safe: yes.
    pub fn tick(&mut self) -> &[Frame] {
        let t_s = self.tick as f64 * self.ts_s;
        let mut io_events = 0;
        for (i, c) in self.channels.iter().enumerate() {
            self.outputs.u_volts[i] = c.u_now_v;
        }
        let previous = self.inputs;
        if let Err(e) = self.daq.exchange(&self.outputs, &mut self.inputs) {
            io_events = match e.kind() {
                selfsense_hal::ErrorKind::Write => events::IO_WRITE_ERROR,
                _ => events::IO_READ_ERROR,
            };
            self.inputs = previous;
            self.io_errors_in_a_row += 1;
            if self.io_errors_in_a_row > self.io_error_limit {
                self.fault_all();
            }
        } else {
            self.io_errors_in_a_row = 0;
        }
        let mut relays = 0_u8;
        let mut any_fault = false;
        for (i, c) in self.channels.iter_mut().enumerate() {
            let uo = self.inputs.uo_volts[i];
            let resetting = c.reset_ticks_left > 0;
            // A sample beyond the automatic-reset threshold is not trusted either: it may be
            // a rail the ADC reads one code short of (`|U_o| >= rail` misses it), and the
            // reset that follows would re-baseline the observer on it.
            let auto_reset = !resetting
                && self
                    .auto_reset_fraction
                    .is_some_and(|f| uo.abs() > f * c.rail_v);
            let est = c
                .observer
                .step(c.u_held_v, uo, resetting || auto_reset || io_events != 0);
            if auto_reset {
                c.reset_ticks_left = self.reset_ticks;
            }
            let mut ev = io_events;
            let mut y_ref = f64::NAN;
            let wanted = match c.mode {
                Mode::Control => {
                    y_ref = match c.ref_hold {
                        Some(v) => v,
                        None => c.reference.eval(t_s - c.ref_origin_s),
                    };
                    let f = est.f_hat_n;
                    let limit = self.force_limit.filter(|(fl, _)| {
                        let threshold = if c.force_limited {
                            fl.max_abs_n * fl.release_fraction
                        } else {
                            fl.max_abs_n
                        };
                        f.abs() > threshold
                    });
                    c.force_limited = limit.is_some();
                    match limit {
                        Some((_, back_off_step_v)) => {
                            ev |= events::FORCE_LIMIT;
                            // Away from the force: a positive F_hat (the tip pressing along
                            // +y) is relieved by a lower voltage.
                            let v = c.stage.last_v() - back_off_step_v.copysign(f);
                            c.controller.bumpless_start(v);
                            v
                        }
                        None => c
                            .controller
                            .step(y_ref - est.y_hat_m, c.stage.last_v(), &c.limits),
                    }
                }
                Mode::Observe => match c.volt_hold {
                    Some(v) => v,
                    None => c.voltage.eval(t_s - c.volt_origin_s),
                },
                Mode::Off | Mode::Fault => {
                    ev |= events::RAMPING_DOWN;
                    let last = c.stage.last_v();
                    last - last.clamp(-c.ramp_step_v, c.ramp_step_v)
                }
            };
            let next = c.stage.apply(wanted);
            let oe = c.stage.events();
            c.stage.clear_events();
            if oe.clamped {
                ev |= events::CLAMPED;
            }
            if oe.slew_limited {
                ev |= events::SLEW_LIMITED;
            }
            if oe.non_finite_input || !est.y_hat_m.is_finite() || !est.f_hat_n.is_finite() {
                ev |= events::NON_FINITE;
                any_fault = true;
            }
            if est.in_contact {
                ev |= events::CONTACT;
            }
            if est.bridging {
                ev |= events::BRIDGING;
            }
            if est.uo_at_rail {
                ev |= events::UO_AT_RAIL;
            }
            if auto_reset {
                ev |= events::AUTO_RESET;
            }
            if resetting {
                ev |= events::RESET_RELAY;
                relays |= 1 << i;
                c.reset_ticks_left -= 1;
            }
            if c.mode_changed {
                ev |= events::MODE_CHANGE;
                c.mode_changed = false;
            }
            let truth = self.daq.truth(i);
            self.frames[i] = Frame {
                tick: self.tick,
                t_s,
                channel: i as u8,
                mode: c.mode,
                y_ref_m: y_ref,
                u_v: c.u_held_v,
                uo_v: uo,
                y_hat_m: est.y_hat_m,
                f_hat_n: est.f_hat_n,
                y_hat_qs_m: est.y_hat_qs_m,
                y_true_m: truth.map_or(f64::NAN, |t| t.y_m),
                f_true_n: truth.map_or(f64::NAN, |t| t.f_n),
                dropped: 0,
                events: ev,
            };
            if est.y_hat_m.is_finite() {
                c.last_y_hat_m = est.y_hat_m;
            }
            c.u_held_v = c.u_now_v;
            c.u_now_v = next;
        }
        if any_fault {
            // NaN or infinity anywhere: the safe state, latched.
            self.fault_all();
        }
        self.outputs.reset_relays = relays;
        self.tick += 1;
        &self.frames[..self.channels.len()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use selfsense_config::load_actuator;
    use selfsense_plant::{PlantParams, SimulatedPlant};
    use std::path::Path;

    fn engine(opts: EngineOptions) -> Engine<SimulatedPlant> {
        let cfg = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/paper-actuator.toml"
        ));
        let plan = load_actuator(cfg, &["observer.contact.mode=free".into()]).unwrap();
        let plant = SimulatedPlant::new(1.0 / plan.ts_s, &[PlantParams::default()]).unwrap();
        Engine::new(plant, &[plan], opts).unwrap()
    }

    fn run(e: &mut Engine<SimulatedPlant>, ticks: usize) -> Vec<Frame> {
        (0..ticks).flat_map(|_| e.tick().to_vec()).collect()
    }

    #[test]
    fn observe_to_control_is_bumpless_and_control_back_holds() {
        let mut e = engine(EngineOptions::default());
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Constant(30.0)),
        });
        let before = run(&mut e, 4000);
        let u0 = e.voltage(0);
        assert!((u0 - 30.0).abs() < 1e-9, "{u0}");
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Control,
        });
        let after = run(&mut e, 2000);
        // Holding the present estimate at the present voltage: the voltage barely moves.
        let max_jump = after
            .windows(2)
            .map(|w| (w[1].u_v - w[0].u_v).abs())
            .fold(0.0, f64::max);
        assert!(
            max_jump < 0.05,
            "largest step of U after the switch: {max_jump} V"
        );
        assert!((after[0].u_v - before[before.len() - 1].u_v).abs() < 0.05);
        assert!(after.iter().all(|f| f.mode == Mode::Control));
        // Back to observe with the default policy: U stays where control left it.
        let u_ctl = e.voltage(0);
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        run(&mut e, 100);
        assert!((e.voltage(0) - u_ctl).abs() < 1e-9);
    }

    #[test]
    fn off_ramps_to_zero_at_the_ramp_down_rate() {
        let mut e = engine(EngineOptions::default());
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Constant(50.0)),
        });
        run(&mut e, 2000);
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Off,
        });
        let frames = run(&mut e, 1000);
        // 2000 V/s at 20 kHz is 0.1 V per tick: 50 V take 500 ticks.
        let step = frames
            .windows(2)
            .map(|w| (w[1].u_v - w[0].u_v).abs())
            .fold(0.0, f64::max);
        assert!(step <= 0.1 + 1e-12, "{step}");
        assert_eq!(e.voltage(0), 0.0);
        assert!(frames[10].events & events::RAMPING_DOWN != 0);
    }

    #[test]
    fn fault_latches_and_ramps_to_zero() {
        let mut e = engine(EngineOptions::default());
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Constant(10.0)),
        });
        run(&mut e, 500);
        e.apply(Command::Fault);
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Control,
        });
        run(&mut e, 500);
        assert_eq!(e.mode(0), Mode::Fault, "a fault is left only by ClearFault");
        assert_eq!(e.voltage(0), 0.0);
        e.apply(Command::ClearFault);
        assert_eq!(e.mode(0), Mode::Off);
    }

    #[test]
    fn nan_from_a_waveform_puts_the_output_in_the_safe_state() {
        let mut e = engine(EngineOptions::default());
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Constant(20.0)),
        });
        run(&mut e, 500);
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Constant(f64::NAN)),
        });
        let frames = run(&mut e, 1000);
        assert!(frames.iter().all(|f| f.u_v.is_finite()));
        assert!(frames.iter().any(|f| f.events & events::NON_FINITE != 0));
        assert_eq!(e.mode(0), Mode::Fault);
        assert_eq!(e.voltage(0), 0.0);
    }

    #[test]
    fn charge_amp_reset_closes_the_relay_without_a_jump_in_y_hat() {
        let mut e = engine(EngineOptions {
            auto_reset_fraction: None,
            ..EngineOptions::default()
        });
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Constant(20.0)),
        });
        run(&mut e, 8000);
        e.apply(Command::ResetChargeAmp { channel: Some(0) });
        let frames = run(&mut e, 400);
        let relay: Vec<_> = frames
            .iter()
            .filter(|f| f.events & events::RESET_RELAY != 0)
            .collect();
        assert_eq!(relay.len(), 40, "2 ms at 20 kHz");
        let jump = frames
            .windows(2)
            .map(|w| (w[1].y_hat_m - w[0].y_hat_m).abs())
            .fold(0.0, f64::max);
        // Noise alone moves y_hat by tens of nm per tick; a lost baseline would be ~12 um.
        assert!(jump < 0.2e-6, "{jump}");
        assert!((frames[399].y_hat_m - frames[399].y_true_m).abs() < 0.2e-6);
    }

    #[test]
    fn auto_reset_keeps_uo_off_the_rails() {
        let mut e = engine(EngineOptions::default());
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        // 80 V: U_o would settle at -15 V, beyond the 10 V rail.
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Linear(
                Table::new(vec![(0.0, 0.0), (1.0, 80.0)]).unwrap(),
            )),
        });
        let frames = run(&mut e, 30_000);
        assert!(
            frames.iter().all(|f| f.uo_v.abs() < 10.0),
            "U_o reached a rail"
        );
        assert!(frames.iter().any(|f| f.events & events::RESET_RELAY != 0));
        let last = frames[frames.len() - 1];
        assert!((last.y_hat_m - last.y_true_m).abs() < 0.3e-6, "{:?}", last);
    }
}
