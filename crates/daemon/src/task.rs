//! The RT thread's work: one [`LoopTask`] over a backend, run by `selfsense_rt::runner`.
//!
//! Each tick: at most [`COMMANDS_PER_TICK`] prepared commands from the mailbox are applied
//! (replaced waveforms go back to the non-RT side through a second wait-free queue), the
//! engine ticks (read, observe, control, clamp, write), and one [`Frame`] per channel is
//! pushed into the telemetry ring, stamped with the drop count and the overrun bit. After
//! `overrun_limit` consecutive overruns the engine enters fault (outputs ramp to 0 V). A gap
//! between two wake-ups beyond `stall_event_ns` (the thread was stopped or starved) stamps
//! [`events::STALL`] into the tick's frames; beyond `stall_limit_ns` it faults too.
//! A [`RtCommand::Shutdown`] sets every channel off; the loop stops once all outputs are at
//! 0 V. RT-safe: [`LoopTask::tick`] allocates nothing, takes no lock and makes no syscall
//! but the backend's I/O (`tests/no_alloc.rs` counts).
//!
//! Injection on a live daemon (issue 7): [`RtCommand::SimFaults`] replaces a simulated
//! channel's fault table (a `Copy` value: nothing to free on the RT thread), with its windows
//! shifted to the present tick when asked; [`RtCommand::DebugDelay`] makes every tick spin on
//! the monotonic clock for a bounded time (no sleep: an overrun storm for tests of the overrun
//! fault). A shutdown ends the delay.
//!
//! When the engine reports its outputs lost (persistent DAC write errors:
//! `Engine::output_lost`), the task publishes it ([`RtShared::output_lost`]) and ends the
//! loop at once; the runner then calls the backend's safe state once (its result in
//! [`RtShared::safe_state_failed`]) and the daemon exits with `EXIT_OUTPUT_LOST`.

use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use selfsense_engine::{Command, Engine, FaultReason, Garbage};
use selfsense_hal::{Daq, MAX_CHANNELS};
use selfsense_observer::{CalibrationState, LearnWhen, MAX_LAGS, MAX_PARAMS};
use selfsense_plant::{FaultInjection, FaultWindow};
use selfsense_rt::ring::{CommandReceiver, CommandSender, TelemetryProducer};
use selfsense_rt::runner::{Task, TickControl};
use selfsense_rt::TickInfo;
use selfsense_telemetry::{events, Frame, Mode};

/// Commands applied per tick at most (the rest wait for the next tick).
pub const COMMANDS_PER_TICK: usize = 4;

/// The longest compute delay a tick can be given, us (200 periods of 50 us).
pub const MAX_COMPUTE_DELAY_US: u32 = selfsense_proto::request::MAX_DEBUG_DELAY_US;

/// An object at the tip of a simulated channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimContact {
    /// Position of the object's surface, m.
    pub y_c_m: f64,
    /// Its stiffness, N/m.
    pub k_env_n_per_m: f64,
}

/// A backend the daemon can drive: a [`Daq`] that may also simulate.
pub trait Backend: Daq + Send + 'static {
    /// Puts (or removes) an object at the tip of a simulated channel. Returns false where
    /// the backend cannot (real hardware). RT-safe: yes.
    fn set_sim_contact(&mut self, channel: usize, contact: Option<SimContact>) -> bool {
        let _ = (channel, contact);
        false
    }

    /// Replaces the fault table of a simulated channel; with `from_now` every window's
    /// `start_tick` counts from the next exchange instead of the first. Returns false where
    /// the backend cannot (real hardware) or the table is invalid (the server validates it
    /// first). RT-safe: yes.
    fn set_sim_faults(&mut self, channel: usize, faults: FaultInjection, from_now: bool) -> bool {
        let _ = (channel, faults, from_now);
        false
    }
}

/// `faults` with every window's `start_tick` moved on by `by` ticks (saturating). RT-safe:
/// yes.
pub fn shift_faults(mut faults: FaultInjection, by: u64) -> FaultInjection {
    let shift = |w: &mut FaultWindow| w.start_tick = w.start_tick.saturating_add(by);
    if let Some(w) = faults.adc_read_error.as_mut() {
        shift(w);
    }
    if let Some(w) = faults.dac_write_error.as_mut() {
        shift(w);
    }
    if let Some(w) = faults.uo_stuck.as_mut() {
        shift(w);
    }
    if let Some(f) = faults.uo_at_rail.as_mut() {
        shift(&mut f.window);
    }
    if let Some(f) = faults.noise_burst.as_mut() {
        shift(&mut f.window);
    }
    faults
}

impl Backend for selfsense_plant::SimulatedPlant {
    fn set_sim_contact(&mut self, channel: usize, contact: Option<SimContact>) -> bool {
        let c = contact.map(|c| selfsense_plant::Contact::new(c.y_c_m, c.k_env_n_per_m));
        self.set_contact(channel, c).is_ok()
    }

    fn set_sim_faults(&mut self, channel: usize, faults: FaultInjection, from_now: bool) -> bool {
        let faults = if from_now {
            shift_faults(faults, self.ticks_done())
        } else {
            faults
        };
        self.set_faults(channel, faults).is_ok()
    }
}

/// What the non-RT side sends to the loop.
#[derive(Debug)]
pub enum RtCommand {
    /// An engine command (mode, reference, voltage, reset, fault).
    Engine(Command),
    /// Move the simulated object.
    SimContact {
        /// Channel.
        channel: u8,
        /// The object, or none.
        contact: Option<SimContact>,
    },
    /// Replace the simulated channel's fault table (`selfsense_plant::FaultInjection`,
    /// validated by the sender).
    SimFaults {
        /// Channel.
        channel: u8,
        /// The new table (all `None`: no fault).
        faults: FaultInjection,
        /// Windows count from the tick that applies the command (else from tick 0, the
        /// recording's `tick` column).
        from_now: bool,
    },
    /// Ramp every output to 0 V, then end the loop.
    Shutdown,
    /// Panic inside the tick (tests of the panic path; `daemon.debug_commands` only).
    DebugPanic,
    /// Spin this long in every tick from now on, us (at most [`MAX_COMPUTE_DELAY_US`]; 0
    /// ends it): an injected compute delay (`daemon.debug_commands` only).
    DebugDelay {
        /// The delay, us.
        us: u32,
    },
}

/// Why the loop is in fault, as the RT side knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FaultCause {
    /// No fault.
    None = 0,
    /// Too many consecutive overruns.
    Overruns = 1,
    /// A channel entered fault on its own (non-finite estimate, I/O errors).
    Engine = 2,
    /// A `fault` command.
    Commanded = 3,
    /// The loop stalled longer than `stall_limit_ms`.
    Stall = 4,
}

/// State the RT side publishes for the non-RT side (atomics only).
#[derive(Debug, Default)]
pub struct RtShared {
    fault_cause: AtomicU8,
    fault_overruns: AtomicU64,
    fault_stall_ns: AtomicU64,
    engine_fault: AtomicU16,
    output_lost: AtomicBool,
    safe_state_failed: AtomicBool,
    outputs_at_zero: AtomicBool,
    stopping: AtomicBool,
    compute_delay_us: AtomicU32,
    /// The self-calibration of each channel, published every [`CALIBRATION_EVERY`] ticks.
    pub calibration: CalibrationBoard,
}

/// Ticks between two publications of the calibration (0.1 s at 20 kHz).
pub const CALIBRATION_EVERY: u64 = 2000;

/// Words of one channel on the board: configured, enabled, learns, updates, n, n_plays,
/// n_lags, the lags, the parameters, their deviations, the excitation (excited, needed,
/// applied), the hysteresis corrections (how many, their spacing).
const CAL_WORDS: usize = 7 + MAX_LAGS + 2 * MAX_PARAMS + 5;
/// Where the excitation's three words start.
const CAL_EXCITATION: usize = 7 + MAX_LAGS + 2 * MAX_PARAMS;

/// A seqlock of atomics: the RT thread writes a channel's calibration state (O(n) stores,
/// no lock, no allocation); a reader retries while a write is under way. Sized at
/// construction (off the RT thread) for [`MAX_CHANNELS`] channels.
#[derive(Debug)]
pub struct CalibrationBoard {
    seq: AtomicU64,
    words: Vec<AtomicU64>,
}

impl Default for CalibrationBoard {
    fn default() -> Self {
        Self {
            seq: AtomicU64::new(0),
            words: (0..MAX_CHANNELS * CAL_WORDS)
                .map(|_| AtomicU64::new(0))
                .collect(),
        }
    }
}

/// One channel's calibration as read from the board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PublishedCalibration {
    /// The model has one.
    pub configured: bool,
    /// Learning on.
    pub enabled: bool,
    /// Learns in automatic detection too.
    pub auto_free: bool,
    /// The state.
    pub state: CalibrationState,
}

impl CalibrationBoard {
    /// Publishes channel `ch` (None: no calibration). RT-safe: yes (single writer).
    pub fn publish(&self, ch: usize, cal: Option<(&CalibrationState, LearnWhen)>) {
        if ch >= MAX_CHANNELS {
            return;
        }
        let w = &self.words[ch * CAL_WORDS..(ch + 1) * CAL_WORDS];
        let put = |i: usize, v: u64| w[i].store(v, Ordering::Relaxed);
        let f = |x: f64| x.to_bits();
        self.seq.fetch_add(1, Ordering::AcqRel);
        match cal {
            None => put(0, 0),
            Some((s, learn)) => {
                put(0, 1);
                put(1, u64::from(s.enabled));
                put(2, u64::from(learn == LearnWhen::AutoFree));
                put(3, s.updates);
                put(4, s.n as u64);
                put(5, s.n_plays as u64);
                put(6, s.n_lags as u64);
                for k in 0..MAX_LAGS {
                    put(7 + k, f(s.lags_s[k]));
                }
                for k in 0..MAX_PARAMS {
                    put(7 + MAX_LAGS + k, f(s.theta[k]));
                    put(7 + MAX_LAGS + MAX_PARAMS + k, f(s.sd[k]));
                }
                put(CAL_EXCITATION, f(s.excited_s));
                put(CAL_EXCITATION + 1, f(s.apply_after_s));
                put(CAL_EXCITATION + 2, f(s.applied));
                put(CAL_EXCITATION + 3, s.n_corr as u64);
                put(CAL_EXCITATION + 4, f(s.correction_spacing_v));
            }
        }
        self.seq.fetch_add(1, Ordering::AcqRel);
    }

    /// Reads channel `ch` (None: nothing published, or no calibration configured).
    pub fn read(&self, ch: usize) -> Option<PublishedCalibration> {
        if ch >= MAX_CHANNELS {
            return None;
        }
        let w = &self.words[ch * CAL_WORDS..(ch + 1) * CAL_WORDS];
        for _ in 0..1000 {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 % 2 == 1 {
                std::thread::yield_now();
                continue;
            }
            let get = |i: usize| w[i].load(Ordering::Relaxed);
            let g = |i: usize| f64::from_bits(get(i));
            let configured = get(0) == 1;
            let mut state = CalibrationState {
                enabled: get(1) == 1,
                updates: get(3),
                n: (get(4) as usize).min(MAX_PARAMS),
                n_plays: (get(5) as usize).min(MAX_PARAMS),
                n_corr: (get(CAL_EXCITATION + 3) as usize).min(MAX_PARAMS),
                correction_spacing_v: g(CAL_EXCITATION + 4),
                n_lags: (get(6) as usize).min(MAX_LAGS),
                theta: [0.0; MAX_PARAMS],
                sd: [0.0; MAX_PARAMS],
                lags_s: [0.0; MAX_LAGS],
                correction_c: 0.0,
                excited_s: g(CAL_EXCITATION),
                apply_after_s: g(CAL_EXCITATION + 1),
                applied: g(CAL_EXCITATION + 2),
                residual_rms_c: 0.0,
            };
            for k in 0..MAX_LAGS {
                state.lags_s[k] = g(7 + k);
            }
            for k in 0..MAX_PARAMS {
                state.theta[k] = g(7 + MAX_LAGS + k);
                state.sd[k] = g(7 + MAX_LAGS + MAX_PARAMS + k);
            }
            let auto_free = get(2) == 1;
            std::sync::atomic::fence(Ordering::Acquire);
            if self.seq.load(Ordering::Acquire) == s1 {
                return configured.then_some(PublishedCalibration {
                    configured,
                    enabled: state.enabled,
                    auto_free,
                    state,
                });
            }
        }
        None
    }
}

impl RtShared {
    /// Why the loop is in fault. RT-safe: yes.
    pub fn fault_cause(&self) -> FaultCause {
        match self.fault_cause.load(Ordering::Acquire) {
            1 => FaultCause::Overruns,
            2 => FaultCause::Engine,
            3 => FaultCause::Commanded,
            4 => FaultCause::Stall,
            _ => FaultCause::None,
        }
    }

    /// The consecutive overruns that caused an overrun fault.
    pub fn fault_overruns(&self) -> u64 {
        self.fault_overruns.load(Ordering::Acquire)
    }

    /// The gap of the stall that caused a stall fault, ns.
    pub fn fault_stall_ns(&self) -> u64 {
        self.fault_stall_ns.load(Ordering::Acquire)
    }

    /// The engine's own reason for its fault (None: no fault since the last clear).
    pub fn engine_fault(&self) -> Option<FaultReason> {
        FaultReason::from_code(self.engine_fault.load(Ordering::Acquire))
    }

    /// The engine reported its outputs lost (persistent DAC write errors): the loop ended.
    pub fn output_lost(&self) -> bool {
        self.output_lost.load(Ordering::Acquire)
    }

    /// The backend's safe state failed when the loop ended.
    pub fn safe_state_failed(&self) -> bool {
        self.safe_state_failed.load(Ordering::Acquire)
    }

    /// Every output was at 0 V after the last tick.
    pub fn outputs_at_zero(&self) -> bool {
        self.outputs_at_zero.load(Ordering::Acquire)
    }

    /// A shutdown is under way.
    pub fn stopping(&self) -> bool {
        self.stopping.load(Ordering::Acquire)
    }

    /// The injected compute delay of every tick, us (0: none).
    pub fn compute_delay_us(&self) -> u32 {
        self.compute_delay_us.load(Ordering::Acquire)
    }
}

/// The RT task over backend `D`.
pub struct LoopTask<D: Backend> {
    engine: Engine<D>,
    mailbox: CommandReceiver<RtCommand>,
    garbage: CommandSender<Garbage>,
    telemetry: TelemetryProducer<Frame>,
    shared: Arc<RtShared>,
    overrun_limit: u64,
    stall_event_ns: u64,
    stall_limit_ns: u64,
    stopping: bool,
    slack_set: bool,
    delay: Duration,
}

impl<D: Backend> LoopTask<D> {
    /// A task (allocates nothing more; not RT).
    pub fn new(
        engine: Engine<D>,
        mailbox: CommandReceiver<RtCommand>,
        garbage: CommandSender<Garbage>,
        telemetry: TelemetryProducer<Frame>,
        shared: Arc<RtShared>,
        overrun_limit: u64,
    ) -> Self {
        Self {
            engine,
            mailbox,
            garbage,
            telemetry,
            shared,
            overrun_limit,
            stall_event_ns: selfsense_rt::stats::DEFAULT_STALL_NS,
            stall_limit_ns: 0,
            stopping: false,
            slack_set: false,
            delay: Duration::ZERO,
        }
    }

    /// Starts with a compute delay of `us` per tick (clamped to [`MAX_COMPUTE_DELAY_US`]):
    /// `[backend.sim] compute_delay_us`.
    pub fn with_compute_delay_us(mut self, us: u32) -> Self {
        self.set_delay(us);
        self
    }

    /// A gap between two wake-ups beyond `event_ns` stamps [`events::STALL`]; beyond
    /// `limit_ns` (0: never) every channel faults. Default: 10 ms, never.
    pub fn with_stall_limits(mut self, event_ns: u64, limit_ns: u64) -> Self {
        self.stall_event_ns = event_ns;
        self.stall_limit_ns = limit_ns;
        self
    }

    fn set_delay(&mut self, us: u32) {
        let us = us.min(MAX_COMPUTE_DELAY_US);
        self.delay = Duration::from_micros(u64::from(us));
        self.shared.compute_delay_us.store(us, Ordering::Release);
    }

    /// The compute delay per tick now.
    pub fn compute_delay(&self) -> Duration {
        self.delay
    }

    /// The engine (for tests).
    pub fn engine(&self) -> &Engine<D> {
        &self.engine
    }

    fn apply(&mut self, cmd: Command) {
        let faulting = matches!(cmd, Command::Fault);
        if let Some(g) = self.engine.apply(cmd) {
            // A slot was checked before the command was taken: this cannot fail. If it
            // did, the waveform would be freed here (a deallocation on the RT thread), but
            // nothing would be lost.
            let _ = self.garbage.send(g);
        }
        if faulting {
            self.set_cause(FaultCause::Commanded);
        }
    }

    fn set_cause(&self, c: FaultCause) {
        let _ = self.shared.fault_cause.compare_exchange(
            FaultCause::None as u8,
            c as u8,
            Ordering::AcqRel,
            Ordering::Acquire,
        );
    }

    /// The loop's own faults (overruns, a stall): the cause latched, then the engine
    /// faulted, after the caller stored the cause's detail.
    fn fault_with(&mut self, c: FaultCause) {
        self.set_cause(c);
        let _ = self.engine.apply(Command::Fault);
    }

    fn handle(&mut self, cmd: RtCommand) {
        match cmd {
            RtCommand::Engine(c) => {
                if matches!(c, Command::ClearFault) {
                    self.shared
                        .fault_cause
                        .store(FaultCause::None as u8, Ordering::Release);
                    self.shared.engine_fault.store(0, Ordering::Release);
                }
                // During shutdown only the ramp down counts.
                if !self.stopping {
                    self.apply(c)
                } else if let Command::SetReference { wave, .. }
                | Command::SetVoltage { wave, .. } = c
                {
                    let _ = self.garbage.send(wave);
                }
            }
            RtCommand::SimContact { channel, contact } => {
                let _ = self
                    .engine
                    .daq_mut()
                    .set_sim_contact(channel as usize, contact);
            }
            RtCommand::SimFaults {
                channel,
                faults,
                from_now,
            } => {
                let _ = self
                    .engine
                    .daq_mut()
                    .set_sim_faults(channel as usize, faults, from_now);
            }
            RtCommand::DebugPanic => panic!("debug-panic requested over the socket"),
            RtCommand::DebugDelay { us } => self.set_delay(us),
            RtCommand::Shutdown => {
                self.set_delay(0);
                self.stopping = true;
                self.shared.stopping.store(true, Ordering::Release);
                self.apply(Command::SetMode {
                    channel: None,
                    mode: Mode::Off,
                });
            }
        }
    }
}

impl<D: Backend> Task for LoopTask<D> {
    fn tick(&mut self, info: &TickInfo) -> TickControl {
        if !self.slack_set {
            // Once, on the first tick, on this thread: a thread that did not get SCHED_FIFO
            // has 50 us of timer slack by default, which would make every wake-up of a
            // 50 us period late. (SCHED_FIFO threads have none.) The only syscall of the
            // task besides the backend's, and only here.
            self.slack_set = true;
            let _ = nix::sys::prctl::set_timerslack(1);
        }
        for _ in 0..COMMANDS_PER_TICK {
            // Room for the waveform a command may hand back, or the command waits.
            if self.garbage.slots() == 0 {
                break;
            }
            match self.mailbox.try_recv() {
                Some(c) => self.handle(c),
                None => break,
            }
        }
        if self.overrun_limit > 0
            && info.consecutive_overruns >= self.overrun_limit
            && self.shared.fault_cause() == FaultCause::None
        {
            self.shared
                .fault_overruns
                .store(info.consecutive_overruns, Ordering::Release);
            self.fault_with(FaultCause::Overruns);
        }
        let stalled = self.stall_event_ns > 0 && info.gap_ns > self.stall_event_ns;
        if stalled
            && self.stall_limit_ns > 0
            && info.gap_ns > self.stall_limit_ns
            && self.shared.fault_cause() == FaultCause::None
        {
            self.shared
                .fault_stall_ns
                .store(info.gap_ns, Ordering::Release);
            self.fault_with(FaultCause::Stall);
        }
        let overrun = if info.overran { events::OVERRUN } else { 0 }
            | if stalled { events::STALL } else { 0 };
        let mut any_fault = false;
        let Self {
            engine, telemetry, ..
        } = self;
        for f in engine.tick() {
            any_fault |= f.mode == Mode::Fault;
            let _ = telemetry.push_stamped(|d| Frame {
                dropped: d.min(u64::from(u32::MAX)) as u32,
                events: f.events | overrun,
                ..*f
            });
        }
        if let Some(r) = self.engine.fault_reason() {
            self.shared.engine_fault.store(r.code(), Ordering::Release);
        }
        if self.engine.ticks() % CALIBRATION_EVERY == 1 {
            for ch in 0..self.engine.channels() {
                let cal = self
                    .engine
                    .observer(ch)
                    .and_then(|o| o.calibration())
                    .map(|c| (c.state(), c.learn_when()));
                self.shared
                    .calibration
                    .publish(ch, cal.as_ref().map(|(s, l)| (s, *l)));
            }
        }
        if self.engine.output_lost() {
            // The DAC takes no more writes: the ramp to 0 V would never reach the piezo. End
            // the loop now; the runner tries the backend's safe state once.
            self.shared.output_lost.store(true, Ordering::Release);
            self.set_cause(FaultCause::Engine);
            return TickControl::Stop;
        }
        if any_fault {
            self.set_cause(FaultCause::Engine);
        }
        if !self.delay.is_zero() {
            // The injected compute delay: spin on the monotonic clock (vDSO, no syscall, no
            // sleep), as a slow tick would.
            let t0 = Instant::now();
            while t0.elapsed() < self.delay {
                std::hint::spin_loop();
            }
        }
        let zero = self.engine.outputs_at_zero();
        self.shared.outputs_at_zero.store(zero, Ordering::Release);
        if self.stopping && zero {
            TickControl::Stop
        } else {
            TickControl::Continue
        }
    }

    fn safe_state(&mut self) {
        let failed = self.engine.daq_mut().safe_state().is_err();
        self.shared
            .safe_state_failed
            .store(failed, Ordering::Release);
        self.shared
            .outputs_at_zero
            .store(!failed, Ordering::Release);
    }
}
