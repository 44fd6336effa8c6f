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

mod guard;
mod waveform;

pub use guard::{GuardParams, RunawayCause, RunawayGuard};
pub use waveform::{Table, Waveform, WaveformError};

use selfsense_config::ActuatorPlan;
use selfsense_control::{build_controller, Controller, OutputStage, VoltageLimits};
use selfsense_hal::{Daq, Error as _, Inputs, Outputs, MAX_CHANNELS};
use selfsense_observer::{CompleteObserver, ContactMode, FrameIo};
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

/// Why the engine entered the fault state: the first cause since the last
/// [`Command::ClearFault`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultReason {
    /// [`Command::Fault`] (the daemon's overrun fault uses it too).
    Commanded,
    /// A channel's estimate or output stage went non-finite.
    NonFinite {
        /// The first channel that did.
        channel: u8,
    },
    /// More than `io_error_limit` failed exchanges in a row, the last a read error.
    ReadErrors,
    /// More than `io_error_limit` failed exchanges in a row, the last a write error (or
    /// the device gone): the DAC keeps the last code it took, whatever the engine asks;
    /// see [`Engine::output_lost`].
    WriteErrors,
    /// U moved and U_o did not (stuck charge amplifier, ADC or cable, or no voltage at the
    /// piezo): event `UO_STUCK`.
    UoStuck {
        /// The channel.
        channel: u8,
    },
    /// The observer bridged (ignored U_o) for longer than `max_bridging_ms` in a row:
    /// event `BRIDGING_TIMEOUT`.
    BridgingTimeout {
        /// The channel.
        channel: u8,
    },
    /// The runaway guard saw an estimate no true state explains: event `RUNAWAY_GUARD`.
    Runaway {
        /// The channel.
        channel: u8,
        /// Which check.
        cause: RunawayCause,
    },
}

impl FaultReason {
    /// A compact code (for an atomic shared with another thread): the kind in the high
    /// byte, the channel in the low byte. Never 0.
    pub const fn code(self) -> u16 {
        match self {
            FaultReason::Commanded => 0x100,
            FaultReason::NonFinite { channel } => 0x200 | channel as u16,
            FaultReason::ReadErrors => 0x300,
            FaultReason::WriteErrors => 0x400,
            FaultReason::UoStuck { channel } => 0x500 | channel as u16,
            FaultReason::BridgingTimeout { channel } => 0x600 | channel as u16,
            FaultReason::Runaway { channel, cause } => {
                ((0x6 + cause.index()) << 8) | channel as u16
            }
        }
    }

    /// The reason of a [`code`](Self::code) (None for 0 or an unknown code).
    pub const fn from_code(code: u16) -> Option<Self> {
        let channel = (code & 0xff) as u8;
        match code >> 8 {
            1 => Some(FaultReason::Commanded),
            2 => Some(FaultReason::NonFinite { channel }),
            3 => Some(FaultReason::ReadErrors),
            4 => Some(FaultReason::WriteErrors),
            5 => Some(FaultReason::UoStuck { channel }),
            6 => Some(FaultReason::BridgingTimeout { channel }),
            k @ 7..=9 => match RunawayCause::from_index(k - 6) {
                Some(cause) => Some(FaultReason::Runaway { channel, cause }),
                None => None,
            },
            _ => None,
        }
    }
}

impl core::fmt::Display for FaultReason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FaultReason::Commanded => write!(f, "fault commanded"),
            FaultReason::NonFinite { channel } => {
                write!(f, "channel {channel}: non-finite estimate or output")
            }
            FaultReason::ReadErrors => write!(f, "repeated ADC read errors"),
            FaultReason::WriteErrors => write!(
                f,
                "repeated DAC write errors: the outputs no longer follow the loop"
            ),
            FaultReason::UoStuck { channel } => write!(
                f,
                "channel {channel}: U_o did not follow U (stuck charge amplifier, ADC or \
                 cable, or no voltage at the piezo)"
            ),
            FaultReason::BridgingTimeout { channel } => write!(
                f,
                "channel {channel}: the observer ignored U_o for too long (U_o at a rail \
                 or unreadable)"
            ),
            FaultReason::Runaway { channel, cause } => write!(
                f,
                "channel {channel}: runaway guard: {} (the model no longer fits the \
                 actuator: identify it again or let the self-calibration adapt it)",
                cause.describe()
            ),
        }
    }
}

/// The stuck-U_o check of one channel: O(1) work and no allocation per tick.
///
/// The anchor is the last trusted sample where U_o moved (by more than `tol_v`) or the
/// window expired. While U_o stays within `tol_v` of it, the check tracks the range of U
/// since the anchor; once that exceeds `du_v` (pending), U_o has `window_ticks` more ticks
/// to move (an HV amplifier's lag), else the check trips. With U_o alive the range of U_o
/// over any stretch is at least `g` times the range of U (`g` =
/// `ObserverParams::min_uo_gain`: between the times of U's minimum and maximum Gamma's
/// plays move by 0 to the range), and `du_v = 10 tol_v / g`: it never trips. Untrusted
/// samples (bridged, a failed exchange and the tick after it) drop the anchor.
#[derive(Debug, Clone, Copy)]
struct StuckCheck {
    du_v: f64,
    tol_v: f64,
    window_ticks: u32,
    anchored: bool,
    uo_a: f64,
    u_min: f64,
    u_max: f64,
    age: u32,
    pending: u32,
}

impl StuckCheck {
    /// How many tolerances of U_o the threshold on U's range is worth.
    const MARGIN: f64 = 10.0;

    fn new(window_ticks: u32, tol_v: f64, gain: f64) -> Option<Self> {
        let du_v = Self::MARGIN * tol_v / gain;
        (window_ticks > 0 && du_v.is_finite() && du_v > 0.0).then_some(Self {
            du_v,
            tol_v,
            window_ticks,
            anchored: false,
            uo_a: 0.0,
            u_min: 0.0,
            u_max: 0.0,
            age: 0,
            pending: 0,
        })
    }

    fn anchor(&mut self, u: f64, uo: f64) {
        self.anchored = true;
        self.uo_a = uo;
        self.u_min = u;
        self.u_max = u;
        self.age = 0;
        self.pending = 0;
    }

    /// One sample: `u` held over the interval that ended at `uo`. True when it trips.
    #[inline]
    fn step(&mut self, u: f64, uo: f64, trusted: bool) -> bool {
        if !trusted {
            self.anchored = false;
            return false;
        }
        if !self.anchored || (uo - self.uo_a).abs() > self.tol_v {
            self.anchor(u, uo);
            return false;
        }
        self.u_min = self.u_min.min(u);
        self.u_max = self.u_max.max(u);
        self.age = self.age.saturating_add(1);
        if self.pending > 0 {
            self.pending += 1;
            if self.pending > self.window_ticks {
                self.anchor(u, uo);
                return true;
            }
        } else if self.u_max - self.u_min > self.du_v {
            self.pending = 1;
        } else if self.age >= self.window_ticks {
            self.anchor(u, uo);
        }
        false
    }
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
    /// Turn the free-motion self-calibration's learning on or off, or forget what it
    /// learnt (channels without one ignore it).
    Calibration {
        /// Channel.
        channel: Option<u8>,
        /// What to do.
        action: CalibrationControl,
    },
    /// Enter the fault state: every output ramps to 0 V and stays there.
    Fault,
    /// Leave the fault state (to off).
    ClearFault,
}

/// What [`Command::Calibration`] does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationControl {
    /// Learn (in the free motion the calibration is configured to learn in).
    Enable,
    /// Stop learning; the corrections stay.
    Disable,
    /// Corrections to 0, uncertainty to the prior.
    Reset,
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
                mode_changed: false,
                last_y_hat_m: 0.0,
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
                    c.guard_restart = true;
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
            Command::Calibration { channel, action } => {
                for i in self.each(channel) {
                    if let Some(cal) = self.channels[i].observer.calibration_mut() {
                        match action {
                            CalibrationControl::Enable => cal.set_enabled(true),
                            CalibrationControl::Disable => cal.set_enabled(false),
                            CalibrationControl::Reset => cal.reset(),
                        }
                    }
                }
                None
            }
            Command::Fault => {
                self.fault_all(FaultReason::Commanded);
                None
            }
            Command::ClearFault => {
                self.fault_reason = None;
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

    fn fault_all(&mut self, reason: FaultReason) {
        self.fault_reason.get_or_insert(reason);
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
        let io_error_before = self.io_error_before;
        if let Err(e) = self.daq.exchange(&self.outputs, &mut self.inputs) {
            let kind = e.kind();
            io_events = match kind {
                selfsense_hal::ErrorKind::Write => events::IO_WRITE_ERROR,
                _ => events::IO_READ_ERROR,
            };
            // Outputs not written (a write error, a device gone, or a backend whose failed
            // read stops the transaction): these count towards `output_lost`.
            let write = !e.outputs_written();
            self.inputs = previous;
            self.io_errors_in_a_row = self.io_errors_in_a_row.saturating_add(1);
            self.write_errors_in_a_row = if write {
                self.write_errors_in_a_row.saturating_add(1)
            } else {
                0
            };
            self.io_error_before = true;
            if self.io_errors_in_a_row > self.io_error_limit {
                self.fault_all(match kind {
                    selfsense_hal::ErrorKind::Read | selfsense_hal::ErrorKind::Saturated => {
                        FaultReason::ReadErrors
                    }
                    _ => FaultReason::WriteErrors,
                });
            }
        } else {
            self.io_errors_in_a_row = 0;
            self.write_errors_in_a_row = 0;
            self.io_error_before = false;
            self.confirmed_v = self.outputs.u_volts;
        }
        let mut relays = 0_u8;
        let mut any_fault: Option<FaultReason> = None;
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
                    if let Some(g) = c.guard.as_mut() {
                        let s = c.observer.last_static();
                        let y_u = (s.q_hys_c + s.q_cr_c - s.q_da_c) * c.inv_alpha;
                        if c.guard_restart {
                            g.restart(c.u_held_v, y_u, est.y_hat_m);
                            c.guard_restart = false;
                        } else if let Some(cause) =
                            g.step(c.u_held_v, y_u, est.y_hat_m, f, est.contact_weight > 0.0)
                        {
                            ev |= events::RUNAWAY_GUARD;
                            any_fault.get_or_insert(FaultReason::Runaway {
                                channel: i as u8,
                                cause,
                            });
                        }
                    }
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
                any_fault.get_or_insert(FaultReason::NonFinite { channel: i as u8 });
            }
            // A sample after a failed exchange may show the voltage of the tick before (the
            // DAC kept its code): not trusted by the stuck check either.
            let trusted = !est.bridging && io_events == 0 && !io_error_before;
            if let Some(s) = c.stuck.as_mut() {
                if s.step(c.u_held_v, uo, trusted) {
                    ev |= events::UO_STUCK;
                    any_fault.get_or_insert(FaultReason::UoStuck { channel: i as u8 });
                }
            }
            if est.bridging {
                c.bridged_in_a_row = c.bridged_in_a_row.saturating_add(1);
            } else {
                c.bridged_in_a_row = 0;
            }
            if let Some(max) = c.max_bridging_ticks {
                // Every tick past the limit out of fault (again after a clear: the count
                // runs on while the bridging does).
                if c.bridged_in_a_row > max && c.mode != Mode::Fault {
                    ev |= events::BRIDGING_TIMEOUT;
                    any_fault.get_or_insert(FaultReason::BridgingTimeout { channel: i as u8 });
                }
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
            self.frames[i] = est.frame(FrameIo {
                tick: self.tick,
                t_s,
                channel: i as u8,
                mode: c.mode,
                y_ref_m: y_ref,
                u_v: c.u_held_v,
                uo_v: uo,
                y_true_m: truth.map_or(f64::NAN, |t| t.y_m),
                f_true_n: truth.map_or(f64::NAN, |t| t.f_n),
                events: ev,
            });
            if est.y_hat_m.is_finite() {
                c.last_y_hat_m = est.y_hat_m;
            }
            c.u_held_v = c.u_now_v;
            c.u_now_v = next;
        }
        if let Some(reason) = any_fault {
            // NaN or infinity anywhere, a stuck U_o, bridging for too long: the safe state,
            // latched.
            self.fault_all(reason);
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
        observe_at(&mut e, 50.0);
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
        // Neither the resets' bridging (~3 ms each) nor the ramp trips the stuck-U_o
        // check or the bridging limit.
        assert!(frames.iter().all(|f| f.mode == Mode::Observe));
        assert_eq!(e.fault_reason(), None);
        let last = frames[frames.len() - 1];
        assert!((last.y_hat_m - last.y_true_m).abs() < 0.3e-6, "{:?}", last);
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
        ] {
            assert_ne!(r.code(), 0);
            assert_eq!(FaultReason::from_code(r.code()), Some(r));
        }
        assert_eq!(FaultReason::from_code(0), None);
        assert_eq!(FaultReason::from_code(0xa00), None);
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
