//! The per-tick code of selfsense, the same for the real-time daemon and the offline
//! simulator. Workspace crates it depends on: `config`, `control`, `dsp`, `hal`, `observer`,
//! `telemetry` (`plant` in tests only). [`Engine::tick`] and [`Engine::apply`] run on the RT
//! thread in the daemon (offline, on a virtual clock); preparing a [`Command`] does not.
//!
//! One [`Engine::tick`] does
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
//! Every channel faults (ramps to 0 V, latched until [`Command::ClearFault`]) on a
//! non-finite estimate or output, on more than `io_error_limit` failed exchanges in a row,
//! on a stuck U_o (U moved, U_o did not: `[limits] uo_stuck_window_ms`, event
//! `UO_STUCK`), on bridging longer than `[limits] max_bridging_ms` (event
//! `BRIDGING_TIMEOUT`), and on [`Command::Fault`]; [`Engine::fault_reason`] says which
//! came first. After persistent write errors the DAC keeps its last code whatever the
//! engine asks: [`Engine::output_lost`] tells the caller to give up on the backend
//! (`docs/safety.md`, rows R6, R7, R9).
//!
//! RT contract: `tick` and `apply` allocate nothing, take no lock, log nothing, and make no
//! system call but the backend's I/O.
#![forbid(unsafe_code)]

mod command;
mod fault;
mod grasp;
mod guard;
mod tick;
mod waveform;

pub use command::{CalibrationControl, Command};
pub use fault::FaultReason;
use fault::StuckCheck;
pub use grasp::{GraspPhase, GraspSpec};
pub use guard::{GuardParams, GuardSample, RunawayCause, RunawayGuard};
pub use waveform::{Table, Waveform, WaveformError};

use selfsense_config::ActuatorPlan;
use selfsense_control::{build_controller, Controller, OutputStage, VoltageLimits};
use selfsense_hal::{Daq, Inputs, Outputs, MAX_CHANNELS};
use selfsense_observer::CompleteObserver;
use selfsense_telemetry::{Frame, Mode};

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
/// voltage moves only away from the force: the controller's output where it goes further
/// away than the action (a reference that needs less force), else the action, with the
/// controller preset to the voltage applied (no windup, bumpless release). Each frame
/// carries `events::FORCE_LIMIT`.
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
    /// Also trigger one on a schedule: when a channel's amplifier has not been reset for this
    /// long, s (None: never). A charge amplifier whose output drifts slowly (leakage, the op
    /// amp's bias current) is reset before it nears its rail, as a bench's amplifier is.
    pub auto_reset_interval_s: Option<f64>,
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
            auto_reset_interval_s: None,
            io_error_limit: 10,
            leave_control: LeaveControl::Hold,
            force_limit: None,
        }
    }
}

/// A waveform the engine no longer uses, to be dropped off the real-time thread.
pub type Garbage = Box<Waveform>;

pub(crate) struct Channel {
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
    /// Ticks since this channel's amplifier was last reset (the scheduled automatic reset).
    since_reset_ticks: u64,
    mode_changed: bool,
    last_y_hat_m: f64,
    /// The voltage model's free displacement at the last tick, m (the grasp's grip check).
    last_y_u_m: f64,
    /// The force limit is acting (control only).
    force_limited: bool,
    /// The stuck-U_o check (None: off).
    stuck: Option<StuckCheck>,
    /// Fault after more than this many bridged ticks in a row (None: never).
    max_bridging_ticks: Option<u32>,
    /// Bridged ticks in a row.
    bridged_in_a_row: u32,
    /// The runaway guard (None: off) and whether it must restart from the present values.
    guard: Option<RunawayGuard>,
    guard_restart: bool,
    /// 1 / alpha, m/C: the voltage model's free displacement from its charges.
    inv_alpha: f64,
    /// The `force` mode's loop (None: the model has no `[force_control]`).
    force: Option<ForceLoop>,
    /// The last finite F_hat, N (entering force control holds it).
    last_f_hat_n: f64,
    /// The grasp sequencer of this finger.
    grasp: grasp::Grasp,
    /// d_p of the model, m/V (the release's voltage rate from its speed).
    d_p_m_per_v: f64,
}

/// The `force` mode of one channel: its controller on `F_ref - F_hat` and its reference.
struct ForceLoop {
    controller: Box<dyn Controller>,
    reference: Box<Waveform>,
    origin_s: f64,
    /// Overrides `reference` (entering force control holds the present F_hat).
    hold: Option<f64>,
    /// A force reference was set since force control was last entered.
    explicit: bool,
}

/// A duration in whole ticks (at least 1).
fn ticks_of(t_s: f64, ts_s: f64) -> u32 {
    (t_s / ts_s).round().clamp(1.0, f64::from(u32::MAX / 2)) as u32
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
    /// The scheduled automatic reset's interval in ticks (None: none).
    auto_reset_interval_ticks: Option<u64>,
    io_error_limit: u32,
    io_errors_in_a_row: u32,
    /// Failed exchanges in a row that did not write the outputs
    /// ([`selfsense_hal::Error::outputs_written`]).
    write_errors_in_a_row: u32,
    /// The previous exchange failed (its outputs may not have been written).
    io_error_before: bool,
    /// The outputs of the last successful exchange, volts.
    confirmed_v: [f64; MAX_CHANNELS],
    fault_reason: Option<FaultReason>,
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
                since_reset_ticks: 0,
                mode_changed: false,
                last_y_hat_m: 0.0,
                last_y_u_m: 0.0,
                force_limited: false,
                stuck: p.uo_stuck.and_then(|s| {
                    StuckCheck::new(
                        ticks_of(s.window_s, ts_s),
                        s.tolerance_v,
                        p.observer.min_uo_gain(),
                    )
                }),
                max_bridging_ticks: p.max_bridging_s.map(|t| ticks_of(t, ts_s)),
                bridged_in_a_row: 0,
                guard: p.runaway_guard.map(|g| {
                    RunawayGuard::new(GuardParams {
                        max_force_n: g.max_force_n,
                        s_p_m_per_n: p.observer.s_p_m_per_n,
                        model_margin: g.model_margin,
                        margin_m: g.margin_m,
                        force_factor: g.force_factor,
                        window_ticks: ticks_of(0.05, ts_s),
                        persist_ticks: ticks_of(g.persist_s, ts_s),
                        du_min_v: 0.5,
                        dy_min_m: 50e-9,
                        ts_s,
                    })
                }),
                guard_restart: true,
                inv_alpha: 1.0 / p.observer.alpha_c_per_m,
                force: match &p.force_control {
                    Some(f) => Some(ForceLoop {
                        controller: build_controller(&f.controller, ts_s).map_err(|e| {
                            EngineError::Control {
                                channel: i,
                                message: format!("force control: {e}"),
                            }
                        })?,
                        reference: Box::new(Waveform::Constant(0.0)),
                        origin_s: 0.0,
                        hold: None,
                        explicit: false,
                    }),
                    None => None,
                },
                last_f_hat_n: 0.0,
                grasp: grasp::Grasp::default(),
                d_p_m_per_v: p.observer.d_p_m_per_v,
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
            auto_reset_interval_ticks: opts
                .auto_reset_interval_s
                .filter(|t| t.is_finite() && *t > 0.0)
                .map(|t| (t / ts_s).round().max(1.0) as u64),
            io_error_limit: opts.io_error_limit,
            io_errors_in_a_row: 0,
            write_errors_in_a_row: 0,
            io_error_before: false,
            confirmed_v: [0.0; MAX_CHANNELS],
            fault_reason: None,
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

    /// The observer of `channel` (its calibration, its last static estimate), if there is
    /// such a channel.
    pub fn observer(&self, channel: usize) -> Option<&CompleteObserver> {
        self.channels.get(channel).map(|c| &c.observer)
    }

    /// The frame of `channel` from the last tick (a copy).
    pub fn frame(&self, channel: usize) -> Frame {
        self.frames[channel.min(MAX_CHANNELS - 1)]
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

    /// True when `channel` has a force controller (`[force_control]` in its model), so
    /// that [`Mode::Force`] can be entered.
    pub fn has_force_control(&self, channel: usize) -> bool {
        self.channels
            .get(channel)
            .is_some_and(|c| c.force.is_some())
    }

    /// Where `channel` is in a grasp.
    pub fn grasp_phase(&self, channel: usize) -> GraspPhase {
        self.channels
            .get(channel)
            .map_or(GraspPhase::Idle, |c| c.grasp.phase)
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

    /// Why the engine is in fault: the first cause since the last clear (None: no fault
    /// since). RT-safe: yes.
    pub fn fault_reason(&self) -> Option<FaultReason> {
        self.fault_reason
    }

    /// True when more than `io_error_limit` exchanges in a row failed to write (a write
    /// error, the device gone, or a failed read on a backend whose transaction then stops
    /// before its writes, as Comedi's does): the engine has faulted, but the DAC keeps the last code
    /// it took ([`confirmed_voltage`](Self::confirmed_voltage)) and the ramp to 0 V never
    /// reaches the piezo. The caller must treat the backend as lost: try
    /// [`Daq::safe_state`], stop, and rely on the hardware interlock (the HV amplifier's
    /// enable line). False again once a write succeeds. RT-safe: yes.
    pub fn output_lost(&self) -> bool {
        self.write_errors_in_a_row > self.io_error_limit
    }

    /// The voltage of a channel as of the last successful exchange (what the DAC holds
    /// when the exchanges since failed), volts.
    pub fn confirmed_voltage(&self, channel: usize) -> f64 {
        self.confirmed_v[channel]
    }

    /// The stuck-U_o check's threshold on the range of U, volts (None: the check is off,
    /// by the model file or because the model lets U_o stand still while U moves).
    pub fn uo_stuck_threshold_v(&self, channel: usize) -> Option<f64> {
        self.channels[channel].stuck.map(|s| s.du_v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use selfsense_config::load_actuator;
    use selfsense_plant::{PlantParams, SimulatedPlant};
    use selfsense_telemetry::events;
    use std::path::Path;

    /// The paper actuator, contact declared free.
    fn plan() -> ActuatorPlan {
        let cfg = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/paper-actuator.toml"
        ));
        load_actuator(cfg, &["observer.contact.mode=free".into()]).unwrap()
    }

    fn engine(opts: EngineOptions) -> Engine<SimulatedPlant> {
        let plan = plan();
        let plant = SimulatedPlant::new(1.0 / plan.ts_s, &[PlantParams::default()]).unwrap();
        Engine::new(plant, &[plan], opts).unwrap()
    }

    /// Every channel in observe at a constant `volts`.
    fn observe_at<D: Daq>(e: &mut Engine<D>, volts: f64) {
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Observe,
        });
        e.apply(Command::SetVoltage {
            channel: 0,
            wave: Box::new(Waveform::Constant(volts)),
        });
    }

    fn run(e: &mut Engine<SimulatedPlant>, ticks: usize) -> Vec<Frame> {
        (0..ticks).flat_map(|_| e.tick().to_vec()).collect()
    }

    /// The largest change of `x` between consecutive frames.
    fn max_step(frames: &[Frame], x: impl Fn(&Frame) -> f64) -> f64 {
        frames
            .windows(2)
            .map(|w| (x(&w[1]) - x(&w[0])).abs())
            .fold(0.0, f64::max)
    }

    /// A backend whose transaction stops at a failed read, as Comedi's instruction list does:
    /// from tick `from` every exchange fails before writing (the piezo keeps its voltage).
    struct ReadStopsWrites {
        plant: SimulatedPlant,
        tick: u64,
        from: u64,
        written_on_error: bool,
    }

    #[derive(Debug)]
    struct ReadFailed {
        written: bool,
    }

    impl selfsense_hal::Error for ReadFailed {
        fn kind(&self) -> selfsense_hal::ErrorKind {
            selfsense_hal::ErrorKind::Read
        }
        fn outputs_written(&self) -> bool {
            self.written
        }
    }

    impl selfsense_hal::ErrorType for ReadStopsWrites {
        type Error = ReadFailed;
    }

    impl Daq for ReadStopsWrites {
        fn channels(&self) -> usize {
            1
        }
        fn exchange(
            &mut self,
            outputs: &selfsense_hal::Outputs,
            inputs: &mut selfsense_hal::Inputs,
        ) -> Result<(), ReadFailed> {
            self.tick += 1;
            if self.tick > self.from {
                return Err(ReadFailed {
                    written: self.written_on_error,
                });
            }
            self.plant
                .exchange(outputs, inputs)
                .map_err(|_| ReadFailed { written: false })
        }
    }

    fn read_failures(written_on_error: bool) -> (Engine<ReadStopsWrites>, Vec<Frame>) {
        let plan = plan();
        let plant = SimulatedPlant::new(1.0 / plan.ts_s, &[PlantParams::default()]).unwrap();
        let daq = ReadStopsWrites {
            plant,
            tick: 0,
            from: 4_000,
            written_on_error,
        };
        let mut e = Engine::new(daq, &[plan], EngineOptions::default()).unwrap();
        observe_at(&mut e, 20.0);
        let frames = (0..4_020).flat_map(|_| e.tick().to_vec()).collect();
        (e, frames)
    }

    #[test]
    fn read_errors_that_stop_the_writes_lose_the_outputs_after_the_limit() {
        let (e, f) = read_failures(false);
        // 10 failed exchanges are bridged, the 11th faults; the DAC kept 20 V all along.
        assert!(f[4_009].events & events::IO_READ_ERROR != 0);
        assert_eq!(f[4_009].mode, Mode::Observe);
        assert_eq!(f[4_010].mode, Mode::Fault);
        assert!(e.output_lost());
        assert_eq!(e.fault_reason(), Some(FaultReason::ReadErrors));
        assert!((e.confirmed_voltage(0) - 20.0).abs() < 1e-9);
        // A backend that still writes on a read error (the simulated plant) is not lost: its
        // ramp to 0 V reaches the piezo.
        let (e, f) = read_failures(true);
        assert_eq!(f[4_010].mode, Mode::Fault);
        assert!(!e.output_lost());
        assert_eq!(e.fault_reason(), Some(FaultReason::ReadErrors));
    }

    #[test]
    fn observe_to_control_is_bumpless_and_control_back_holds() {
        let mut e = engine(EngineOptions::default());
        observe_at(&mut e, 30.0);
        let before = run(&mut e, 4000);
        let u0 = e.voltage(0);
        assert!((u0 - 30.0).abs() < 1e-9, "{u0}");
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Control,
        });
        let after = run(&mut e, 2000);
        // Holding the present estimate at the present voltage: the voltage barely moves.
        let max_jump = max_step(&after, |f| f.u_v);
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
        observe_at(&mut e, 50.0);
        run(&mut e, 2000);
        e.apply(Command::SetMode {
            channel: None,
            mode: Mode::Off,
        });
        let frames = run(&mut e, 1000);
        // 2000 V/s at 20 kHz is 0.1 V per tick: 50 V take 500 ticks.
        let step = max_step(&frames, |f| f.u_v);
        assert!(step <= 0.1 + 1e-12, "{step}");
        assert_eq!(e.voltage(0), 0.0);
        assert!(frames[10].events & events::RAMPING_DOWN != 0);
    }

    #[test]
    fn fault_latches_and_ramps_to_zero() {
        let mut e = engine(EngineOptions::default());
        observe_at(&mut e, 10.0);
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
        observe_at(&mut e, 20.0);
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
        observe_at(&mut e, 20.0);
        run(&mut e, 8000);
        e.apply(Command::ResetChargeAmp { channel: Some(0) });
        let frames = run(&mut e, 400);
        let relay: Vec<_> = frames
            .iter()
            .filter(|f| f.events & events::RESET_RELAY != 0)
            .collect();
        assert_eq!(relay.len(), 40, "2 ms at 20 kHz");
        let jump = max_step(&frames, |f| f.y_hat_m);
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
        // Neither the resets' bridging (~3 ms each) nor the ramp trips the stuck-U_o
        // check or the bridging limit.
        assert!(frames.iter().all(|f| f.mode == Mode::Observe));
        assert_eq!(e.fault_reason(), None);
        let last = frames[frames.len() - 1];
        assert!((last.y_hat_m - last.y_true_m).abs() < 0.3e-6, "{:?}", last);
    }

    #[test]
    fn scheduled_auto_reset_resets_each_amplifier_every_interval_and_a_manual_one_restarts_it() {
        let mut e = engine(EngineOptions {
            auto_reset_interval_s: Some(0.5),
            ..EngineOptions::default()
        });
        // 5 V: U_o stays far from the rail, so only the schedule resets.
        observe_at(&mut e, 5.0);
        let frames = run(&mut e, 24_000);
        // The relay's first tick of each reset (the tick the AUTO_RESET event names).
        let starts: Vec<u64> = frames
            .windows(2)
            .filter(|w| {
                w[1].events & events::RESET_RELAY != 0 && w[0].events & events::RESET_RELAY == 0
            })
            .map(|w| w[1].tick)
            .collect();
        let autos = frames
            .iter()
            .filter(|f| f.events & events::AUTO_RESET != 0)
            .count();
        // 1.2 s at 0.5 s: two resets, 0.5 s (10 000 ticks) after the relay opened.
        assert_eq!(starts.len(), 2, "{starts:?}");
        assert_eq!(autos, 2);
        assert!(
            (10_000..=10_100).contains(&(starts[1] - starts[0])),
            "{starts:?}"
        );
        // A manual reset restarts the count: the next scheduled one 0.5 s after it.
        e.apply(Command::ResetChargeAmp { channel: Some(0) });
        let manual = e.frame(0).tick + 1;
        let frames = run(&mut e, 12_000);
        let next = frames
            .iter()
            .find(|f| f.events & events::AUTO_RESET != 0)
            .expect("the next scheduled reset");
        let since = next.tick - manual;
        assert!(
            (10_000..=10_100).contains(&since),
            "{since} ticks after the manual reset"
        );
        // Bridged each time, never faulted; y_hat still on the truth.
        assert_eq!(e.fault_reason(), None);
        let last = frames[frames.len() - 1];
        assert!((last.y_hat_m - last.y_true_m).abs() < 0.2e-6, "{last:?}");
    }

    /// The check with the paper model's numbers: 10 ms at 20 kHz, 1.5 mV, g = 0.112.
    fn check() -> StuckCheck {
        StuckCheck::new(200, 1.5e-3, 0.112).unwrap()
    }

    /// U_o = g U, quantised to 16-bit codes on +/-10 V: the slowest a live U_o can be.
    fn live_uo(u: f64) -> f64 {
        let lsb = 20.0 / 65536.0;
        (-0.112 * u / lsb).round() * lsb
    }

    #[test]
    fn a_live_uo_never_trips_the_stuck_check_whatever_u_does() {
        let mut s = check();
        // Steps, ramps of every speed (down to 1 V/s), a 1 kHz sine, and tiny dithering:
        // U_o always moves by g times what U does.
        let mut u = 0.0_f64;
        for k in 0..200_000_u32 {
            let t = f64::from(k) * 50e-6;
            u = match k / 20_000 {
                0 => 20.0,
                1 => 20.0 + t,
                2 => 40.0 * (2.0 * std::f64::consts::PI * 1000.0 * t).sin(),
                3 => u + if k % 2 == 0 { 0.05 } else { -0.05 },
                4 => 5.0 + 0.01 * f64::from(k % 400),
                _ => 30.0 - 0.5 * t,
            };
            assert!(!s.step(u, live_uo(u), true), "tripped at tick {k}, U = {u}");
        }
    }

    #[test]
    fn a_stuck_uo_trips_one_window_after_u_moves_past_the_threshold() {
        let mut s = check();
        let du = s.du_v;
        assert!((du - 0.1339).abs() < 1e-3, "{du}");
        // Anchored; U creeps up to just below the threshold: nothing.
        for k in 0..150 {
            assert!(!s.step(f64::from(k) * du / 150.0 * 0.99, -2.0, true));
        }
        // Past it: 200 ticks to show a move of U_o, then the trip, once.
        let trips: Vec<u32> = (0..1000_u32)
            .filter(|_| s.step(du * 1.5, -2.0, true))
            .collect();
        assert_eq!(trips, vec![200]);
        // A slow HV amplifier (20 ms lag) after a step of 1.5 thresholds: the check is
        // pending at once, U_o passes the tolerance some 30 ticks later, well within the
        // window, which cancels it.
        let mut s = check();
        s.step(0.0, 0.0, true);
        for k in 1..2000_u32 {
            let lagged = du * 1.5 * (1.0 - (-f64::from(k) / 400.0).exp());
            assert!(!s.step(du * 1.5, -0.112 * lagged, true), "tick {k}");
            if k == 1 {
                assert_eq!(s.pending, 1);
            }
        }
    }

    #[test]
    fn slow_moves_and_untrusted_samples_restart_the_stuck_check() {
        // 0.9 threshold per window for ever: each window starts afresh.
        let mut s = check();
        for k in 0..100_000_u32 {
            let u = f64::from(k) * s.du_v * 0.9 / 200.0;
            assert!(!s.step(u, 1.0, true), "tick {k}");
        }
        // A step seen across bridged samples only (the reset relay): no trip.
        let mut s = check();
        s.step(0.0, 1.0, true);
        for _ in 0..100 {
            assert!(!s.step(20.0, 1.0, false));
        }
        for _ in 0..1000 {
            assert!(!s.step(20.0, 1.0, true));
        }
    }

    #[test]
    fn fault_reasons_round_trip_through_their_codes() {
        for r in [
            FaultReason::Commanded,
            FaultReason::NonFinite { channel: 3 },
            FaultReason::ReadErrors,
            FaultReason::WriteErrors,
            FaultReason::UoStuck { channel: 7 },
            FaultReason::BridgingTimeout { channel: 1 },
            FaultReason::Runaway {
                channel: 0,
                cause: RunawayCause::Deflection,
            },
            FaultReason::Runaway {
                channel: 2,
                cause: RunawayCause::AgainstVoltage,
            },
            FaultReason::Runaway {
                channel: 1,
                cause: RunawayCause::Force,
            },
            FaultReason::Runaway {
                channel: 1,
                cause: RunawayCause::ForceAgainstVoltage,
            },
        ] {
            assert_ne!(r.code(), 0);
            assert_eq!(FaultReason::from_code(r.code()), Some(r));
        }
        assert_eq!(FaultReason::from_code(0), None);
        assert_eq!(FaultReason::from_code(0xb00), None);
    }

    #[test]
    fn the_paper_model_gives_the_stuck_threshold_and_a_commanded_fault_its_reason() {
        let mut e = engine(EngineOptions::default());
        // 10 x 1.5 mV / 0.1122 (the shipped model's smallest |dU_o/dU|).
        let du = e.uo_stuck_threshold_v(0).unwrap();
        assert!((du - 0.1337).abs() < 1e-3, "{du}");
        e.apply(Command::Fault);
        e.apply(Command::Fault);
        assert_eq!(e.fault_reason(), Some(FaultReason::Commanded));
        assert!(!e.output_lost());
        e.apply(Command::ClearFault);
        assert_eq!(e.fault_reason(), None);
    }
}
