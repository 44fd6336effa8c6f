//! The control socket: a Unix stream socket speaking the line-delimited JSON protocol of
//! `selfsense-proto` (v1), which also decodes the daemon's extensions
//! (the specs marked `extension` in `selfsense_proto::request::SPECS`): the simulated scene and faults (`sim-contact`, `sim-fault`),
//! `contact-mode`, `clear-fault`, and the debug switches behind `daemon.debug_commands`
//! (`debug-panic`, `debug-delay`, `debug-logger-stall`).
//!
//! One accept thread; one thread per client, at most `max_clients`: when that many are
//! connected, a new client makes the one idle longest (no complete request for at least
//! [`EVICT_IDLE_AFTER`], not watching) be told and closed; only when none is idle is the new
//! one answered with an error and closed. Every request is validated and prepared here, off the RT thread:
//! waveforms are built and range-checked (a reference table arrives inline: no path from a
//! client is ever opened for reading); only then does a prepared command go into the loop's
//! wait-free mailbox. A line longer than
//! [`MAX_LINE_BYTES`] is answered with `line-too-long` and the connection closed; a client
//! that sends no complete request for `client_idle_timeout_s` (and is not watching) is told
//! so and closed; a client that does not read its replies is cut off by a write timeout.
//! None of it can stall the loop: the loop never waits for this side.

use std::io::{ErrorKind as IoKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use selfsense_engine::{
    CalibrationControl, Command as EngineCommand, GraspPhase, GraspSpec, Table,
    Waveform as EngineWave,
};
use selfsense_proto::request::{
    CalibrationAction, Command, CommandSpec, FaultOrigin, Grasp, Mode as ProtoMode, RampPace,
    RecordFormat, Reference, Request, Signal, Waveform,
};
use selfsense_proto::status::{
    CalibrationBrief, CalibrationParameter, CalibrationReport, ChannelCalibration, ChannelSignals,
    ChannelStatus, ContactState, LatencyHistograms, Limits, LoopState, RealtimeGrant,
    RecordingInfo as ProtoRec, StatusReport,
};
use selfsense_proto::{ErrorBody, ErrorCode, Payload, ServerMessage, MAX_LINE_BYTES};
use selfsense_record::RecordingInfo;
use selfsense_rt::ring::CommandSender;
use selfsense_rt::runner::{LoopControl, LoopPhase};
use selfsense_rt::stats::StatsReader;
use selfsense_telemetry::{events, Mode};
use serde_json::Value;

use crate::logger::{LoggerMsg, LoggerShared};
use crate::task::{FaultCause, RtCommand, RtShared, SimContact, MAX_COMPUTE_DELAY_US};

/// The simulated object's stiffness when `sim-contact` gives none, N/m.
pub const DEFAULT_K_ENV_N_PER_M: f64 = 2000.0;

/// One channel's limits, from its model.
#[derive(Debug, Clone, Copy)]
pub struct ChannelLimits {
    /// As `limits` reports them.
    pub limits: Limits,
    /// The grasp's defaults from the model's `[force_control]`: touch (N), maximum travel
    /// (m), settle time (s); None without force control.
    pub grasp: Option<(f64, f64, f64)>,
}

/// What the main thread hears from the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MainEvent {
    /// A `shutdown` request.
    Shutdown,
}

/// Everything the client threads share.
pub struct ServerCtx {
    /// The loop's mailbox (one producer: serialised by the lock, never held across I/O).
    pub commands: Mutex<CommandSender<RtCommand>>,
    /// The logger's requests.
    pub logger_tx: Mutex<mpsc::Sender<LoggerMsg>>,
    /// Latest telemetry and recorder state.
    pub logger: Arc<LoggerShared>,
    /// RT-published state.
    pub rt: Arc<RtShared>,
    /// Loop timing.
    pub stats: StatsReader,
    /// Loop phase and heartbeat.
    pub control: LoopControl,
    /// What the RT thread was granted.
    pub grant: RealtimeGrant,
    /// Per-channel limits.
    pub limits: Vec<ChannelLimits>,
    /// Per channel, the mode this server last asked the loop for and the loop's heartbeat
    /// (tick count) when it did (`ServerCtx::mode_of`).
    pub asked_modes: Mutex<Vec<Option<(Mode, u64)>>>,
    /// Loop rate, Hz.
    pub sample_rate_hz: f64,
    /// `sim` or `comedi`.
    pub backend: &'static str,
    /// Where every recording goes (`daemon.recording_dir`).
    pub recording_dir: PathBuf,
    /// Metadata of every recording.
    pub recording_info: RecordingInfo,
    /// Overrun limit (for the fault message).
    pub overrun_limit: u64,
    /// Stall limit, ns (for the fault message).
    pub stall_limit_ns: u64,
    /// To the main thread.
    pub events: Mutex<crossbeam_channel::Sender<MainEvent>>,
    /// Clients connected now.
    pub clients: AtomicUsize,
    /// The connected clients, for [`ServerCtx::evict_oldest_idle`].
    pub registry: Mutex<Vec<Arc<ClientState>>>,
    /// Clients at once.
    pub max_clients: usize,
    /// Idle timeout.
    pub idle_timeout: Duration,
    /// The daemon is shutting down: clients are closed.
    pub stopping: AtomicBool,
    /// `debug-panic` accepted.
    pub debug_commands: bool,
    /// The simulated plant's fault table of each channel as `status` shows it: `null` (none),
    /// `{"source":"config"}`, or the last `sim-fault` request's table with its origin and
    /// the tick it was asked at. Off the RT thread only.
    pub sim_faults: Mutex<Vec<Value>>,
}

/// The stack of a client's thread, bytes (locked with the rest of the daemon's memory).
pub const CLIENT_STACK_BYTES: usize = 256 * 1024;

/// A client idle this long may be closed to make room for a new one when `max_clients` are
/// connected.
pub const EVICT_IDLE_AFTER: Duration = Duration::from_millis(500);

/// What the accept thread knows of one client's thread.
#[derive(Debug)]
pub struct ClientState {
    connected: Instant,
    /// Ms since `connected` of its last complete request.
    last_request_ms: AtomicU64,
    watching: AtomicBool,
    /// Set by the accept thread: close now, the room is needed.
    evict: AtomicBool,
}

impl ClientState {
    fn new() -> Self {
        Self {
            connected: Instant::now(),
            last_request_ms: AtomicU64::new(0),
            watching: AtomicBool::new(false),
            evict: AtomicBool::new(false),
        }
    }

    fn touch(&self) {
        self.last_request_ms.store(
            self.connected.elapsed().as_millis() as u64,
            Ordering::Release,
        );
    }

    /// How long since its last complete request (or its connection).
    fn idle(&self) -> Duration {
        self.connected
            .elapsed()
            .saturating_sub(Duration::from_millis(
                self.last_request_ms.load(Ordering::Acquire),
            ))
    }
}

fn err(code: ErrorCode, msg: impl Into<String>) -> ErrorBody {
    ErrorBody::new(code, msg)
}

impl ServerCtx {
    /// Marks the client idle longest (no complete request for at least
    /// [`EVICT_IDLE_AFTER`], not watching, not already marked) to be closed, so that a new
    /// client can be served: idle connections cannot lock the operator out. Returns whether
    /// one was found; its thread closes it within 0.1 s.
    pub fn evict_oldest_idle(&self) -> bool {
        let reg = match self.registry.lock() {
            Ok(r) => r,
            Err(p) => p.into_inner(),
        };
        let victim = reg
            .iter()
            .filter(|c| {
                !c.watching.load(Ordering::Acquire)
                    && !c.evict.load(Ordering::Acquire)
                    && c.idle() >= EVICT_IDLE_AFTER
            })
            .max_by_key(|c| c.idle());
        match victim {
            Some(c) => {
                c.evict.store(true, Ordering::Release);
                true
            }
            None => false,
        }
    }

    fn send(&self, cmd: RtCommand) -> Result<(), ErrorBody> {
        if self.control.phase() != LoopPhase::Running {
            return Err(err(
                ErrorCode::Fault,
                "the real-time loop is not running (see the daemon's log)",
            ));
        }
        let mut tx = match self.commands.lock() {
            Ok(t) => t,
            Err(p) => p.into_inner(),
        };
        tx.send(cmd).map_err(|_| {
            err(
                ErrorCode::BadState,
                "the loop's command queue is full: retry in a moment",
            )
        })
    }

    fn channels(&self) -> usize {
        self.limits.len()
    }

    fn check_channel(&self, c: Option<u8>) -> Result<std::ops::Range<usize>, ErrorBody> {
        match c {
            None => Ok(0..self.channels()),
            Some(c) if (c as usize) < self.channels() => Ok(c as usize..c as usize + 1),
            Some(c) => Err(err(
                ErrorCode::BadValue,
                format!(
                    "channel {c} does not exist: this daemon has {} channel(s), 0 to {}",
                    self.channels(),
                    self.channels() - 1
                ),
            )),
        }
    }

    /// `calibration`: `show` reads what the RT thread published (at most 0.1 s old); the
    /// others are engine commands.
    fn calibration(
        &self,
        action: CalibrationAction,
        channel: Option<u8>,
    ) -> Result<Payload, ErrorBody> {
        let range = self.check_channel(channel)?;
        let control = match action {
            CalibrationAction::Show => {
                let channels = range
                    .map(|ch| channel_calibration(ch as u8, self.rt.calibration.read(ch)))
                    .collect();
                return Ok(Payload::Calibration(CalibrationReport { channels }));
            }
            CalibrationAction::Enable => CalibrationControl::Enable,
            CalibrationAction::Disable => CalibrationControl::Disable,
            CalibrationAction::Reset => CalibrationControl::Reset,
        };
        for ch in range {
            if self.rt.calibration.read(ch).is_none() {
                return Err(err(
                    ErrorCode::BadState,
                    format!(
                        "channel {ch} has no self-calibration: add [observer.calibration] to \
                         its model file"
                    ),
                ));
            }
        }
        self.send(RtCommand::Engine(EngineCommand::Calibration {
            channel,
            action: control,
        }))?;
        Ok(Payload::Ack)
    }

    /// Why the loop is in fault, in words (the status's reason, the log's).
    pub fn fault_reason(&self) -> String {
        match self.rt.fault_cause() {
            FaultCause::Overruns => format!(
                "{} consecutive overruns (limit {}): outputs ramped to 0 V",
                self.rt.fault_overruns(),
                self.overrun_limit
            ),
            FaultCause::Engine => match self.rt.engine_fault() {
                Some(r) => format!("{r}: outputs ramped to 0 V"),
                None => "a channel faulted (non-finite estimate or repeated I/O errors): \
                         outputs ramped to 0 V"
                    .into(),
            },
            FaultCause::Stall => format!(
                "the loop stalled for {:.3} s (no tick; daemon.stall_limit_ms = {}): outputs \
                 ramped to 0 V",
                self.rt.fault_stall_ns() as f64 * 1e-9,
                self.stall_limit_ns as f64 * 1e-6
            ),
            FaultCause::Commanded => "fault commanded".into(),
            FaultCause::None => "fault".into(),
        }
    }

    fn loop_state(&self, modes: &[Mode]) -> LoopState {
        match self.control.phase() {
            LoopPhase::Starting => return LoopState::Configured,
            LoopPhase::Ended | LoopPhase::Panicked => {
                return LoopState::Fault {
                    reason: "the real-time loop has ended".into(),
                }
            }
            LoopPhase::Running => {}
        }
        if self.rt.fault_cause() != FaultCause::None || modes.contains(&Mode::Fault) {
            LoopState::Fault {
                reason: self.fault_reason(),
            }
        } else if modes
            .iter()
            .any(|m| matches!(m, Mode::Observe | Mode::Control))
        {
            LoopState::Active
        } else {
            LoopState::Inactive
        }
    }

    /// The status report.
    pub fn status(&self) -> StatusReport {
        let latest = self.logger.latest();
        let modes: Vec<Mode> = latest
            .frames
            .iter()
            .map(|f| f.map_or(Mode::Off, |f| f.mode))
            .collect();
        let reason = self.fault_reason();
        let channels = latest
            .frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let f = f.unwrap_or(selfsense_telemetry::Frame::EMPTY);
                let contact = f.events & events::CONTACT != 0;
                ChannelStatus {
                    channel: i as u8,
                    mode: ProtoMode::reported(f.mode),
                    contact: if contact {
                        ContactState::Contact
                    } else {
                        ContactState::Free
                    },
                    contact_weight: f64::NAN,
                    signals: ChannelSignals::of(&f),
                    fault: (f.mode == Mode::Fault).then(|| reason.clone()),
                    grasp: match GraspPhase::from_events(f.events) {
                        GraspPhase::Idle => None,
                        p => Some(p.as_str().to_string()),
                    },
                }
            })
            .collect();
        let rec = self.logger.recorder();
        StatusReport {
            loop_state: self.loop_state(&modes),
            sample_rate_hz: self.sample_rate_hz,
            channels,
            timing: Some(self.stats.snapshot()),
            realtime: Some(self.grant.clone()),
            recording: rec.active.as_ref().map(|(p, f)| ProtoRec {
                path: p.display().to_string(),
                format: *f,
            }),
            telemetry_dropped: latest.dropped_total,
            backend: self.backend.to_string(),
            ticks: self.control.heartbeat(),
            modes: modes.iter().map(|m| m.as_str().to_string()).collect(),
            frames_tick: latest.frames.iter().flatten().map(|f| f.tick).max(),
            recording_error: rec.error,
            last_recording: rec.last.map(|p| p.display().to_string()),
            recording_hdf5: rec.hdf5.map(|p| p.display().to_string()),
            calibration: (0..self.channels())
                .map(|ch| {
                    let c = channel_calibration(ch as u8, self.rt.calibration.read(ch));
                    CalibrationBrief {
                        configured: c.configured,
                        enabled: c.enabled,
                        applies: c.applied_text(),
                        learns: c.learns,
                        updates: c.updates,
                    }
                })
                .collect(),
            compute_delay_us: u64::from(self.rt.compute_delay_us()),
            logger_stall_ms: self.logger.stall_ms.load(Ordering::Acquire),
            sim_faults: match self.sim_faults.lock() {
                Ok(v) => v.clone(),
                Err(p) => p.into_inner().clone(),
            },
        }
    }

    fn current(&self, channel: usize, signal: Signal) -> f64 {
        let latest = self.logger.latest();
        let f = latest.frames.get(channel).copied().flatten();
        match (f, signal) {
            (Some(f), Signal::Displacement) if f.mode == Mode::Control && f.y_ref_m.is_finite() => {
                f.y_ref_m
            }
            (Some(f), Signal::Displacement) if f.y_hat_m.is_finite() => f.y_hat_m,
            (Some(f), Signal::Voltage) if f.u_v.is_finite() => f.u_v,
            (Some(f), Signal::Force) if f.mode == Mode::Force && f.f_ref_n.is_finite() => f.f_ref_n,
            (Some(f), Signal::Force) if f.f_hat_n.is_finite() => f.f_hat_n,
            _ => 0.0,
        }
    }

    /// The fingers of a grasp or a release as a mask (None: every channel), each checked.
    fn finger_mask(&self, fingers: Option<&[u8]>) -> Result<u32, ErrorBody> {
        let all: Vec<u8> = (0..self.channels() as u8).collect();
        let mut mask = 0;
        for &f in fingers.unwrap_or(&all) {
            if usize::from(f) >= self.channels() {
                return Err(err(
                    ErrorCode::BadValue,
                    format!(
                        "finger {f} does not exist: this daemon has {} channel(s)",
                        self.channels()
                    ),
                ));
            }
            mask |= 1 << f;
        }
        Ok(mask)
    }

    /// `grasp`: checked against each finger's model (force control, the force range, the
    /// touch below the force), then one engine command for all fingers.
    fn grasp(&self, g: &Grasp) -> Result<Payload, ErrorBody> {
        let fingers = self.finger_mask(g.fingers.as_deref())?;
        let mut spec = None;
        for ch in (0..self.channels()).filter(|c| fingers & (1 << c) != 0) {
            let l = &self.limits[ch];
            let (Some(max), Some((touch, travel, settle))) = (l.limits.f_ref_max_n, l.grasp) else {
                return Err(err(
                    ErrorCode::NotPermitted,
                    format!(
                        "finger {ch}: its model has no [force_control]: a grasp needs one \
                         (docs/gripper.md)"
                    ),
                ));
            };
            if g.force_n > max {
                return Err(err(
                    ErrorCode::NotPermitted,
                    format!(
                        "finger {ch}: {} mN is beyond the model's force range (+/-{} mN)",
                        g.force_n * 1e3,
                        max * 1e3
                    ),
                ));
            }
            let touch_n = g.touch_n.unwrap_or(touch);
            if touch_n >= g.force_n {
                return Err(err(
                    ErrorCode::BadValue,
                    format!(
                        "the touch threshold ({} mN) must be below the force ({} mN)",
                        touch_n * 1e3,
                        g.force_n * 1e3
                    ),
                ));
            }
            if self.mode_of(ch) == Mode::Fault {
                return Err(err(
                    ErrorCode::Fault,
                    format!("finger {ch} is in fault: clear it first (`selfsense clear-fault`)"),
                ));
            }
            let max_travel_m = g.max_travel_m.unwrap_or(travel);
            if max_travel_m > l.limits.y_ref_max_m - l.limits.y_ref_min_m {
                return Err(err(
                    ErrorCode::NotPermitted,
                    format!(
                        "finger {ch}: a travel of {} um is beyond the model's reference range",
                        max_travel_m * 1e6
                    ),
                ));
            }
            spec.get_or_insert(GraspSpec {
                fingers,
                force_n: g.force_n,
                speed_m_per_s: g.speed_m_per_s,
                max_travel_m,
                touch_n,
                settle_s: settle,
            });
        }
        let spec = spec.ok_or_else(|| err(ErrorCode::BadValue, "no finger to grasp with"))?;
        self.send(RtCommand::Engine(EngineCommand::Grasp(spec)))?;
        Ok(Payload::Ack)
    }

    /// The mode `channel` is in, as far as this server knows: the mode it last asked for
    /// until the loop's published frames show a tick after that request, then the
    /// frames' (which also show a fault).
    fn mode_of(&self, ch: usize) -> Mode {
        let latest = self.logger.latest();
        let frame = latest.frames.get(ch).copied().flatten();
        let asked = self
            .asked_modes
            .lock()
            .map_or(None, |m| m.get(ch).copied().flatten());
        match (asked, frame) {
            (Some((mode, heartbeat)), Some(f)) if f.tick <= heartbeat => mode,
            (Some((mode, _)), None) => mode,
            (_, Some(f)) => f.mode,
            (None, None) => Mode::Off,
        }
    }

    /// A reference applies to the mode that uses it, now: a displacement to control, a force
    /// to force control, a voltage to observation. Anything else is refused with what to do
    /// (it is not kept for later: entering a closed loop is bumpless, holding the present
    /// estimate, and a reference kept from before would make it jump).
    fn check_mode(&self, ch: usize, signal: Signal) -> Result<(), ErrorBody> {
        let mode = self.mode_of(ch);
        let (wanted, what, example) = match signal {
            Signal::Displacement => (Mode::Control, "a displacement reference", "5um"),
            Signal::Force => (Mode::Force, "a force reference", "2mN"),
            Signal::Voltage => (Mode::Observe, "a voltage", "20V"),
        };
        if mode == wanted {
            return Ok(());
        }
        let how = if mode == Mode::Fault {
            "clear the fault first (`selfsense clear-fault`), then ".to_string()
        } else {
            String::new()
        };
        Err(err(
            ErrorCode::BadState,
            format!(
                "channel {ch} is in {} mode: {what} needs {} mode; {how}`selfsense mode {}` \
                 (bumpless: it holds the present {}), then `selfsense ref {example}`",
                mode.as_str(),
                wanted.as_str(),
                wanted.as_str(),
                match wanted {
                    Mode::Control => "position",
                    Mode::Force => "force",
                    _ => "voltage",
                }
            ),
        ))
    }

    fn check_range(&self, ch: usize, signal: Signal, w: &EngineWave) -> Result<(), ErrorBody> {
        let l = &self.limits[ch].limits;
        let checked = match signal {
            Signal::Displacement => w.check_reference(l.y_ref_min_m, l.y_ref_max_m),
            Signal::Voltage => w.check_voltage(l.u_max_v),
            Signal::Force => match l.f_ref_max_n {
                Some(max) => w.check_force(max),
                None => {
                    return Err(err(
                        ErrorCode::NotPermitted,
                        format!(
                            "channel {ch}: its model has no [force_control]: force references \
                             need one (docs/gripper.md)"
                        ),
                    ))
                }
            },
        };
        checked.map_err(|e| {
            let what = match signal {
                Signal::Voltage => "the voltage",
                _ => "the reference",
            };
            err(ErrorCode::NotPermitted, format!("channel {ch}: {what} {e}"))
        })
    }

    fn build_wave(&self, ch: usize, w: &Waveform) -> Result<(Signal, EngineWave), ErrorBody> {
        let bad = |e: selfsense_engine::WaveformError| err(ErrorCode::BadValue, e.to_string());
        let (signal, wave) = match w {
            Waveform::Hold { signal, value } => (*signal, EngineWave::Constant(*value)),
            Waveform::Step { signal, to, at_s } => {
                let from = self.current(ch, *signal);
                let pts = if *at_s > 0.0 {
                    vec![(0.0, from), (*at_s, *to)]
                } else {
                    vec![(0.0, *to)]
                };
                (*signal, EngineWave::Steps(Table::new(pts).map_err(bad)?))
            }
            Waveform::Ramp { signal, to, pace } => {
                let from = self.current(ch, *signal);
                let dur = match pace {
                    RampPace::DurationS(d) => *d,
                    RampPace::RatePerS(r) => (to - from).abs() / r,
                };
                let pts = if dur > 0.0 && dur.is_finite() {
                    vec![(0.0, from), (dur, *to)]
                } else {
                    vec![(0.0, *to)]
                };
                (*signal, EngineWave::Linear(Table::new(pts).map_err(bad)?))
            }
            Waveform::Sine {
                signal,
                amplitude,
                frequency_hz,
                offset,
                cycles,
            } => (
                *signal,
                EngineWave::sine(*amplitude, *frequency_hz, *offset, *cycles).map_err(bad)?,
            ),
            Waveform::Table(t) => {
                let pts: Vec<(f64, f64)> = t
                    .times_s
                    .iter()
                    .copied()
                    .zip(t.values.iter().copied())
                    .collect();
                (t.signal, EngineWave::Linear(Table::new(pts).map_err(bad)?))
            }
        };
        self.check_range(ch, signal, &wave)?;
        self.check_mode(ch, signal)?;
        Ok((signal, wave))
    }

    fn reference(&self, r: &Reference) -> Result<Payload, ErrorBody> {
        let range = self.check_channel(r.channel)?;
        // Prepare every channel's waveform before sending any, so that a refusal leaves the
        // loop untouched.
        let mut prepared = Vec::new();
        for ch in range {
            let (signal, wave) = self.build_wave(ch, &r.waveform)?;
            prepared.push((ch, signal, wave));
        }
        for (ch, signal, wave) in prepared {
            let wave = Box::new(wave);
            let channel = ch as u8;
            self.send(RtCommand::Engine(match signal {
                Signal::Voltage => EngineCommand::SetVoltage { channel, wave },
                Signal::Force => EngineCommand::SetForceReference { channel, wave },
                Signal::Displacement => EngineCommand::SetReference { channel, wave },
            }))?;
        }
        Ok(Payload::Ack)
    }

    fn record_start(&self, path: Option<&str>, format: RecordFormat) -> Result<Payload, ErrorBody> {
        #[cfg(not(feature = "hdf5"))]
        if format == RecordFormat::Hdf5 {
            return Err(err(ErrorCode::NotPermitted, crate::logger::NO_HDF5));
        }
        std::fs::create_dir_all(&self.recording_dir).map_err(|e| {
            err(
                ErrorCode::BadState,
                format!(
                    "cannot create the recording directory {} (daemon.recording_dir): {e}",
                    self.recording_dir.display()
                ),
            )
        })?;
        let (dir, name) = resolve_record_path(path, &self.recording_dir)?;
        let (tx, rx) = mpsc::channel();
        self.logger_send(LoggerMsg::Start {
            dir,
            name,
            info: self.recording_info.clone(),
            format,
            reply: tx,
        })?;
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(p)) => Ok(Payload::Recording(ProtoRec {
                path: p.display().to_string(),
                format,
            })),
            Ok(Err(m)) => Err(err(ErrorCode::BadState, m)),
            Err(_) => Err(err(ErrorCode::Internal, "the logger did not answer")),
        }
    }

    /// `scope`: subscribes this client to buckets of every tick's extrema (`crate::scope`),
    /// replacing a `watch` or an earlier `scope`; 0 ends it.
    fn scope(
        &self,
        bucket_ticks: u32,
        sub: &mut Option<crate::scope::Subscription>,
    ) -> Result<Payload, ErrorBody> {
        let channels = self.limits.len();
        *sub = None;
        if bucket_ticks > 0 {
            let (tx, rx) = mpsc::sync_channel(crate::scope::ScopeSubscriber::QUEUE);
            let s = crate::scope::ScopeSubscriber::new(
                channels,
                bucket_ticks,
                1.0 / self.sample_rate_hz,
                tx,
            );
            self.logger_send(LoggerMsg::Scope(Box::new(s)))?;
            *sub = Some(crate::scope::Subscription::Scope(rx));
        }
        Ok(Payload::Scoping {
            bucket_ticks,
            sample_rate_hz: self.sample_rate_hz,
            channels: channels as u8,
        })
    }

    fn record_stop(&self) -> Result<Payload, ErrorBody> {
        let (tx, rx) = mpsc::channel();
        self.logger_send(LoggerMsg::Stop { reply: tx })?;
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(Ok((p, format))) => Ok(Payload::Recording(ProtoRec {
                path: p.display().to_string(),
                format,
            })),
            Ok(Err(m)) => Err(err(ErrorCode::BadState, m)),
            Err(_) => Err(err(ErrorCode::Internal, "the logger did not answer")),
        }
    }

    fn logger_send(&self, m: LoggerMsg) -> Result<(), ErrorBody> {
        let tx = match self.logger_tx.lock() {
            Ok(t) => t,
            Err(p) => p.into_inner(),
        };
        tx.send(m)
            .map_err(|_| err(ErrorCode::Internal, "the logger thread has ended"))
    }

    /// Executes one decoded request.
    fn execute(
        &self,
        req: &Request,
        watch: &mut Option<crate::scope::Subscription>,
    ) -> Result<Payload, ErrorBody> {
        if self.stopping.load(Ordering::Acquire)
            && !matches!(req.command, Command::Status | Command::Limits { .. })
        {
            return Err(err(ErrorCode::BadState, "the daemon is shutting down"));
        }
        match &req.command {
            Command::Status => {
                let report = self.status();
                Ok(Payload::Status(Box::new(report)))
            }
            Command::Mode { mode, channel } => {
                let range = self.check_channel(*channel)?;
                let latest = self.logger.latest();
                for ch in range.clone() {
                    if latest.frames[ch].is_some_and(|f| f.mode == Mode::Fault) {
                        return Err(err(
                            ErrorCode::Fault,
                            format!(
                                "channel {ch} is in fault ({}): clear it first with \
                                 `selfsense clear-fault`",
                                self.fault_reason()
                            ),
                        ));
                    }
                }
                let wanted: Mode = (*mode).into();
                if wanted == Mode::Force {
                    if let Some(ch) = range
                        .clone()
                        .find(|c| self.limits[*c].limits.f_ref_max_n.is_none())
                    {
                        return Err(err(
                            ErrorCode::NotPermitted,
                            format!(
                                "channel {ch}: its model has no [force_control]: force mode \
                                 needs one (docs/gripper.md)"
                            ),
                        ));
                    }
                }
                self.send(RtCommand::Engine(EngineCommand::SetMode {
                    channel: *channel,
                    mode: wanted,
                }))?;
                let heartbeat = self.control.heartbeat();
                if let Ok(mut asked) = self.asked_modes.lock() {
                    for ch in range {
                        if let Some(a) = asked.get_mut(ch) {
                            *a = Some((wanted, heartbeat));
                        }
                    }
                }
                Ok(Payload::Ack)
            }
            Command::Ref(r) => self.reference(r),
            Command::RecordStart { path, format } => self.record_start(path.as_deref(), *format),
            Command::RecordStop => self.record_stop(),
            Command::ResetChargeAmp { channel } => {
                self.check_channel(*channel)?;
                self.send(RtCommand::Engine(EngineCommand::ResetChargeAmp {
                    channel: *channel,
                }))?;
                Ok(Payload::Ack)
            }
            Command::Limits { channel } => {
                let ch = usize::from(channel.unwrap_or(0));
                let l = self.limits.get(ch).ok_or_else(|| {
                    err(
                        ErrorCode::BadValue,
                        format!(
                            "channel {ch} does not exist: this daemon has {} channel(s)",
                            self.limits.len()
                        ),
                    )
                })?;
                Ok(Payload::Limits(l.limits))
            }
            Command::Watch { rate_hz } => {
                if *rate_hz == 0.0 {
                    *watch = None;
                    return Ok(Payload::Watching { rate_hz: 0.0 });
                }
                let every = (self.sample_rate_hz / rate_hz).round().max(1.0) as u64;
                let (tx, rx) = mpsc::sync_channel(8);
                self.logger_send(LoggerMsg::Watch {
                    every_ticks: every,
                    tx,
                })?;
                *watch = Some(crate::scope::Subscription::Watch(rx));
                Ok(Payload::Watching { rate_hz: *rate_hz })
            }
            Command::Scope { bucket_ticks } => self.scope(*bucket_ticks, watch),
            Command::Grasp(g) => self.grasp(g),
            Command::Release { fingers } => {
                let mask = self.finger_mask(fingers.as_deref())?;
                self.send(RtCommand::Engine(EngineCommand::Release { fingers: mask }))?;
                Ok(Payload::Ack)
            }
            Command::Shutdown => {
                let tx = match self.events.lock() {
                    Ok(t) => t,
                    Err(p) => p.into_inner(),
                };
                let _ = tx.send(MainEvent::Shutdown);
                Ok(Payload::Ack)
            }
            Command::SimContact {
                position_m,
                k_env_n_per_m,
                channel,
            } => self.sim_contact(*position_m, *k_env_n_per_m, *channel),
            Command::SimFault {
                faults,
                origin,
                channel,
            } => self.sim_fault(faults.as_ref(), *origin, *channel),
            Command::ContactMode { mode, channel } => {
                self.check_channel(*channel)?;
                self.send(RtCommand::Engine(EngineCommand::SetContactMode {
                    channel: *channel,
                    mode: *mode,
                }))?;
                Ok(Payload::Ack)
            }
            Command::Calibration { action, channel } => self.calibration(*action, *channel),
            Command::ClearFault => {
                self.send(RtCommand::Engine(EngineCommand::ClearFault))?;
                Ok(Payload::Ack)
            }
            Command::Version => Ok(Payload::Version {
                daemon: env!("CARGO_PKG_VERSION").to_string(),
                protocol: selfsense_proto::PROTOCOL_VERSION,
                backend: self.backend.to_string(),
            }),
            Command::LatencyHistograms => {
                let t = self.stats.snapshot();
                Ok(Payload::LatencyHistograms(LatencyHistograms {
                    period_ns: t.period_ns,
                    ticks: t.ticks,
                    overruns: t.overruns,
                    wake_lateness: self.stats.lateness().nonzero_buckets(),
                    compute: self.stats.compute().nonzero_buckets(),
                }))
            }
            Command::DebugPanic => {
                self.debug_allowed(&req.command)?;
                self.send(RtCommand::DebugPanic)?;
                Ok(Payload::Ack)
            }
            Command::DebugDelay { compute_delay_us } => {
                self.debug_allowed(&req.command)?;
                self.send(RtCommand::DebugDelay {
                    us: (*compute_delay_us).min(MAX_COMPUTE_DELAY_US),
                })?;
                Ok(Payload::Ack)
            }
            Command::DebugLoggerStall { stall_ms } => {
                self.debug_allowed(&req.command)?;
                self.logger_send(LoggerMsg::DebugStall {
                    per_batch: Duration::from_millis(*stall_ms),
                })?;
                Ok(Payload::Ack)
            }
            other => Err(err(
                ErrorCode::UnknownCommand,
                format!(
                    "command '{}' is not implemented by this daemon",
                    other.name()
                ),
            )),
        }
    }

    /// `sim-contact`: moves (or removes) the simulated object.
    fn sim_contact(
        &self,
        position_m: Option<f64>,
        k_env_n_per_m: Option<f64>,
        channel: Option<u8>,
    ) -> Result<Payload, ErrorBody> {
        self.sim_only("sim-contact moves the simulated object")?;
        let range = self.check_channel(channel)?;
        let contact = position_m.map(|y| SimContact {
            y_c_m: y,
            k_env_n_per_m: k_env_n_per_m.unwrap_or(DEFAULT_K_ENV_N_PER_M),
        });
        for ch in range {
            self.send(RtCommand::SimContact {
                channel: ch as u8,
                contact,
            })?;
        }
        Ok(Payload::Ack)
    }

    /// Refuses a simulated-plant command (`what` it does) on any other backend.
    fn sim_only(&self, what: &str) -> Result<(), ErrorBody> {
        if self.backend == "sim" {
            return Ok(());
        }
        Err(err(
            ErrorCode::NotPermitted,
            format!("{what}: this daemon drives the {} backend", self.backend),
        ))
    }

    /// `sim-fault`: replaces the fault table of the simulated channel(s), checked here against
    /// the simulated plant's type.
    fn sim_fault(
        &self,
        table: Option<&serde_json::Map<String, Value>>,
        origin: FaultOrigin,
        channel: Option<u8>,
    ) -> Result<Payload, ErrorBody> {
        self.sim_only("sim-fault injects faults into the simulated plant")?;
        let range = self.check_channel(channel)?;
        let faults = match table {
            None => selfsense_plant::FaultInjection::default(),
            Some(t) => {
                let f: selfsense_plant::FaultInjection =
                    serde_json::from_value(Value::Object(t.clone()))
                        .map_err(|e| err(ErrorCode::BadValue, format!("faults: {e}")))?;
                f.validate("faults")
                    .map_err(|e| err(ErrorCode::BadValue, e.to_string()))?;
                f
            }
        };
        let shown = match table {
            None => Value::Null,
            Some(t) => serde_json::json!({
                "source": "socket",
                "faults": t,
                "origin": if origin == FaultOrigin::Now { "now" } else { "start" },
                "at_tick": self.control.heartbeat(),
            }),
        };
        for ch in range {
            self.send(RtCommand::SimFaults {
                channel: ch as u8,
                faults,
                from_now: origin == FaultOrigin::Now,
            })?;
            let mut shown_now = match self.sim_faults.lock() {
                Ok(v) => v,
                Err(p) => p.into_inner(),
            };
            if let Some(slot) = shown_now.get_mut(ch) {
                *slot = shown.clone();
            }
        }
        Ok(Payload::Ack)
    }

    fn debug_allowed(&self, cmd: &Command) -> Result<(), ErrorBody> {
        if self.debug_commands {
            Ok(())
        } else {
            Err(err(
                ErrorCode::NotPermitted,
                format!(
                    "{} is for tests: set daemon.debug_commands = true",
                    cmd.name()
                ),
            ))
        }
    }

    /// Answers one line. `None` for a blank line.
    fn answer(
        &self,
        line: &[u8],
        watch: &mut Option<crate::scope::Subscription>,
    ) -> Option<String> {
        if line.iter().all(|b| b.is_ascii_whitespace()) {
            return None;
        }
        let req = match Request::decode(line) {
            Ok(r) => r,
            Err(mut e) => {
                if e.error.code == ErrorCode::UnknownCommand {
                    e.error.message = format!(
                        "{}, and this daemon's {}",
                        e.error.message,
                        CommandSpec::names(true).join(", ")
                    );
                }
                return Some(ServerMessage::from_decode_error(e).encode_line());
            }
        };
        let outcome = self.execute(&req, watch);
        Some(
            ServerMessage::Response {
                id: req.id,
                outcome,
            }
            .encode_line(),
        )
    }
}

/// Where `record start [name]` writes: `(dir, stem)`, always under `recording_dir`. `name`
/// is relative to it: plain components only (no `..`, `.`, or root: an absolute path from
/// the socket is refused), each directory on the way an existing real directory (not a
/// symbolic link) inside `recording_dir`; `x.csv` names the recording `x`, an existing
/// directory gets a time-stamped name. Nothing outside `recording_dir` is looked at, so the
/// answer says nothing about other paths.
pub fn resolve_record_path(
    name: Option<&str>,
    recording_dir: &Path,
) -> Result<(PathBuf, String), ErrorBody> {
    use std::path::Component;
    let stamp = || {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        format!("selfsense-{secs}")
    };
    let Some(name) = name else {
        return Ok((recording_dir.to_owned(), stamp()));
    };
    let bad = |why: String| {
        err(
            ErrorCode::BadValue,
            format!(
                "recording name '{}': {why}; recordings go under the daemon's recording \
                 directory (daemon.recording_dir), named relative to it, e.g. run1 or \
                 session/run1",
                name.chars().take(100).collect::<String>()
            ),
        )
    };
    let rel = Path::new(name);
    let mut parts = Vec::new();
    for c in rel.components() {
        match c {
            Component::Normal(p) => parts.push(p.to_owned()),
            Component::RootDir | Component::Prefix(_) => {
                return Err(bad("an absolute path is not accepted".into()))
            }
            Component::ParentDir => return Err(bad("'..' is not accepted".into())),
            Component::CurDir => return Err(bad("'.' is not accepted".into())),
        }
    }
    let Some(last) = parts.pop() else {
        return Err(bad("empty".into()));
    };
    // Every directory on the way must be a real directory inside recording_dir.
    let mut dir = recording_dir.to_owned();
    for p in &parts {
        dir.push(p);
        match std::fs::symlink_metadata(&dir) {
            Ok(m) if m.is_dir() => {}
            Ok(_) => {
                return Err(bad(format!(
                    "'{}' is not a directory of the recording directory",
                    Path::new(p).display()
                )))
            }
            Err(_) => {
                return Err(bad(format!(
                    "directory '{}' does not exist in the recording directory",
                    Path::new(p).display()
                )))
            }
        }
    }
    let here = dir.join(&last);
    if std::fs::symlink_metadata(&here).is_ok_and(|m| m.is_dir()) {
        return Ok((here, stamp()));
    }
    let file = last.to_string_lossy().into_owned();
    let stem = file.strip_suffix(".csv").unwrap_or(&file).to_string();
    if stem.is_empty() || stem.starts_with('.') {
        return Err(bad("no usable file name".into()));
    }
    Ok((dir, stem))
}

fn write_line(stream: &mut UnixStream, line: &str) -> bool {
    stream.write_all(line.as_bytes()).is_ok()
}

/// Serves one client until it closes, errs, idles, is evicted or the daemon stops.
pub fn serve_client(ctx: &ServerCtx, stream: UnixStream) {
    let me = Arc::new(ClientState::new());
    match ctx.registry.lock() {
        Ok(mut r) => r.push(me.clone()),
        Err(p) => p.into_inner().push(me.clone()),
    }
    serve(ctx, stream, &me);
    match ctx.registry.lock() {
        Ok(mut r) => r.retain(|c| !Arc::ptr_eq(c, &me)),
        Err(p) => p.into_inner().retain(|c| !Arc::ptr_eq(c, &me)),
    }
}

fn serve(ctx: &ServerCtx, mut stream: UnixStream, me: &ClientState) {
    let _ = stream.set_write_timeout(Some(Duration::from_secs(2)));
    let mut pending: Vec<u8> = Vec::new();
    let mut buf = [0u8; 8192];
    let mut last_request = Instant::now();
    let mut watch: Option<crate::scope::Subscription> = None;
    loop {
        if ctx.stopping.load(Ordering::Acquire) {
            return;
        }
        if me.evict.load(Ordering::Acquire) {
            let _ = write_line(
                &mut stream,
                &closing(
                    ErrorCode::BadState,
                    format!(
                        "idle for {:.1} s while daemon.max_clients = {} clients were connected: \
                         the connection is closed to make room for a new client",
                        me.idle().as_secs_f64(),
                        ctx.max_clients
                    ),
                ),
            );
            return;
        }
        me.watching.store(watch.is_some(), Ordering::Release);
        let timeout = if watch.is_some() { 10 } else { 100 };
        let _ = stream.set_read_timeout(Some(Duration::from_millis(timeout)));
        if let Some(sub) = &watch {
            match sub.drain(&mut stream) {
                Ok(true) => {}
                Ok(false) => watch = None,
                Err(_) => return,
            }
        }
        match stream.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => {
                pending.extend_from_slice(&buf[..n]);
                while let Some(i) = pending.iter().position(|&b| b == b'\n') {
                    let mut line: Vec<u8> = pending.drain(..=i).collect();
                    line.pop();
                    if line.last() == Some(&b'\r') {
                        line.pop();
                    }
                    last_request = Instant::now();
                    me.touch();
                    if line.len() > MAX_LINE_BYTES {
                        let _ = write_line(&mut stream, &too_long());
                        return;
                    }
                    if let Some(reply) = ctx.answer(&line, &mut watch) {
                        if !write_line(&mut stream, &reply) {
                            return;
                        }
                    }
                }
                if pending.len() > MAX_LINE_BYTES {
                    let _ = write_line(&mut stream, &too_long());
                    return;
                }
            }
            Err(e) if matches!(e.kind(), IoKind::WouldBlock | IoKind::TimedOut) => {
                if watch.is_none() && last_request.elapsed() >= ctx.idle_timeout {
                    let _ = write_line(
                        &mut stream,
                        &closing(
                            ErrorCode::BadState,
                            format!(
                                "no complete request for {:.1} s: the connection is closed",
                                ctx.idle_timeout.as_secs_f64()
                            ),
                        ),
                    );
                    return;
                }
            }
            Err(e) if e.kind() == IoKind::Interrupted => {}
            Err(_) => return,
        }
    }
}

/// The line of the error sent before the server closes a connection (it answers no request).
fn closing(code: ErrorCode, text: String) -> String {
    ServerMessage::error(None, code, text).encode_line()
}

fn too_long() -> String {
    closing(
        ErrorCode::LineTooLong,
        format!("request line longer than {MAX_LINE_BYTES} bytes: the connection is closed"),
    )
}

/// Accepts clients until the daemon stops. Runs on its own thread.
pub fn accept_loop(ctx: Arc<ServerCtx>, listener: UnixListener) {
    let _ = listener.set_nonblocking(true);
    while !ctx.stopping.load(Ordering::Acquire) {
        match listener.accept() {
            Ok((mut stream, _)) => {
                let _ = stream.set_nonblocking(false);
                let n = ctx.clients.fetch_add(1, Ordering::AcqRel);
                // Full: close the client idle longest instead of refusing this one (its
                // thread ends within 0.1 s; meanwhile one more thread runs).
                if n >= ctx.max_clients && !ctx.evict_oldest_idle() {
                    ctx.clients.fetch_sub(1, Ordering::AcqRel);
                    let _ = stream.set_write_timeout(Some(Duration::from_millis(200)));
                    let _ = write_line(
                        &mut stream,
                        &closing(
                            ErrorCode::NotPermitted,
                            format!(
                                "too many clients ({} connected, daemon.max_clients = {}): \
                                 try again later",
                                n, ctx.max_clients
                            ),
                        ),
                    );
                    continue;
                }
                let c = ctx.clone();
                let spawned = std::thread::Builder::new()
                    .name("selfsense-client".into())
                    .stack_size(CLIENT_STACK_BYTES)
                    .spawn(move || {
                        serve_client(&c, stream);
                        c.clients.fetch_sub(1, Ordering::AcqRel);
                    });
                if spawned.is_err() {
                    ctx.clients.fetch_sub(1, Ordering::AcqRel);
                }
            }
            Err(e) if e.kind() == IoKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) if e.kind() == IoKind::Interrupted => {}
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

/// Why a directory on the socket's path cannot be trusted, if it cannot: it must be owned by
/// root or by `euid`, and not writable by group or others, except (for an ancestor, not the
/// socket's own directory) with the sticky bit, as `/tmp`: there only an entry's owner can
/// remove or rename it.
fn untrusted_dir(meta: &std::fs::Metadata, euid: u32, own_dir: bool) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let mode = meta.mode() & 0o7777;
    if meta.uid() != 0 && meta.uid() != euid {
        return Some(format!(
            "it is owned by uid {} (neither root nor this daemon's uid {euid})",
            meta.uid()
        ));
    }
    let sticky = mode & 0o1000 != 0;
    if mode & 0o022 != 0 && (own_dir || !sticky) {
        return Some(format!(
            "group or others can write to it (mode {mode:o}{})",
            if sticky { ", sticky" } else { "" }
        ));
    }
    None
}

/// Checks the whole path of the socket: its directory and every ancestor up to `/`, both as
/// written (each link included) and as resolved, must be directories that only root or this
/// daemon's user can change: owned by root or that user, not writable by group or others
/// (an ancestor may be sticky, as `/tmp`). Otherwise someone else could replace the socket
/// and answer the operator in the daemon's place.
pub fn check_socket_path(path: &Path, euid: u32) -> anyhow::Result<()> {
    use anyhow::Context;
    let abs = if path.is_absolute() {
        path.to_owned()
    } else {
        std::env::current_dir()
            .context("the current directory")?
            .join(path)
    };
    let dir = abs.parent().unwrap_or(Path::new("/"));
    if !dir.is_dir() {
        anyhow::bail!(
            "{}: directory {} does not exist (systemd creates /run/selfsense with \
             RuntimeDirectory=selfsense)",
            path.display(),
            dir.display()
        );
    }
    let refuse = |d: &Path, why: String| {
        anyhow::anyhow!(
            "{}: refusing a control socket under {}: {why}; anyone who can change that \
             directory could replace the socket. Use a directory such as /run/selfsense \
             (RuntimeDirectory=selfsense) owned by root or by this daemon's user, with every \
             directory above it the same (or sticky, like /tmp)",
            path.display(),
            d.display()
        )
    };
    // As written: each prefix, without following a final link (a link itself can only be
    // replaced by whoever can write the directory holding it, which is checked as its parent).
    let mut chains = vec![dir.to_owned()];
    let real = dir
        .canonicalize()
        .with_context(|| format!("resolving {}", dir.display()))?;
    if real != dir {
        chains.push(real);
    }
    for d in &chains {
        for (k, a) in d.ancestors().enumerate() {
            let meta = std::fs::symlink_metadata(a)
                .with_context(|| format!("reading the mode of {}", a.display()))?;
            if meta.file_type().is_symlink() {
                continue;
            }
            if let Some(why) = untrusted_dir(&meta, euid, k == 0) {
                return Err(refuse(a, why));
            }
        }
    }
    Ok(())
}

/// Binds the socket: checks its whole path ([`check_socket_path`]); refuses if another daemon
/// answers on it; removes a stale socket, but refuses (and keeps) anything else at that path
/// (a regular file, a directory, a link); sets mode 0660 and the group.
pub fn bind(path: &Path, group: Option<(&str, u32)>) -> anyhow::Result<UnixListener> {
    use anyhow::Context;
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    check_socket_path(path, nix::unistd::geteuid().as_raw())?;
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_socket() {
            let what = if meta.file_type().is_symlink() {
                "a symbolic link"
            } else if meta.is_dir() {
                "a directory"
            } else if meta.is_file() {
                "a regular file"
            } else {
                "not a socket"
            };
            anyhow::bail!(
                "{}: {what} is at the socket's path: refusing to replace it (it is kept; remove \
                 it yourself, or give another daemon.socket)",
                path.display()
            );
        }
        if UnixStream::connect(path).is_ok() {
            anyhow::bail!(
                "{}: another selfsensed is listening on this socket",
                path.display()
            );
        }
        std::fs::remove_file(path)
            .with_context(|| format!("removing the stale socket {}", path.display()))?;
    }
    let listener =
        UnixListener::bind(path).with_context(|| format!("binding {}", path.display()))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))
        .with_context(|| format!("chmod 0660 {}", path.display()))?;
    if let Some((name, gid)) = group {
        std::os::unix::fs::chown(path, None, Some(gid))
            .with_context(|| format!("chgrp {name} {}", path.display()))?;
    }
    Ok(listener)
}

/// The report of one channel from what the board holds (`None`: no calibration).
fn channel_calibration(
    channel: u8,
    p: Option<crate::task::PublishedCalibration>,
) -> ChannelCalibration {
    let Some(p) = p else {
        return ChannelCalibration {
            channel,
            configured: false,
            enabled: false,
            learns: String::new(),
            updates: 0,
            parameters: Vec::new(),
            excited_s: 0.0,
            apply_after_s: 0.0,
            applied: 0.0,
        };
    };
    let s = p.state;
    let parameters = crate::calstate::state_names(&s)
        .into_iter()
        .enumerate()
        .map(|(i, name)| CalibrationParameter {
            name,
            value: s.theta[i],
            sd: s.sd[i],
        })
        .collect();
    ChannelCalibration {
        channel,
        configured: true,
        enabled: p.enabled,
        learns: if p.auto_free {
            "auto-free"
        } else {
            "declared-free"
        }
        .to_string(),
        updates: s.updates,
        parameters,
        excited_s: s.excited_s,
        apply_after_s: s.apply_after_s,
        applied: s.applied,
    }
}

#[cfg(test)]
mod bind_tests {
    use super::{bind, check_socket_path};
    use std::os::unix::fs::PermissionsExt;

    fn mode(p: &std::path::Path, m: u32) {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(m)).unwrap();
    }

    #[test]
    fn a_socket_directory_that_others_can_write_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let open = dir.path().join("open");
        std::fs::create_dir(&open).unwrap();
        mode(&open, 0o777);
        let e = bind(&open.join("s.sock"), None).unwrap_err().to_string();
        assert!(e.contains("group or others can write to it"), "{e}");
        assert!(!open.join("s.sock").exists());
        // Group-writable, or sticky: the socket's own directory is refused too.
        mode(&open, 0o770);
        assert!(bind(&open.join("s.sock"), None).is_err());
        mode(&open, 0o1777);
        assert!(bind(&open.join("s.sock"), None).is_err());
        // The same directory without g+w, o+w is accepted, and the socket is 0660.
        mode(&open, 0o750);
        let _l = bind(&open.join("s.sock"), None).unwrap();
        let m = std::fs::metadata(open.join("s.sock"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(m & 0o777, 0o660);
    }

    /// Issue 13, defect 5: only the "others" write bit of the immediate parent was read.
    /// Every ancestor counts: one that others can write (not sticky) is refused, by name.
    #[test]
    fn an_ancestor_that_others_can_write_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let open = dir.path().join("open");
        let inner = open.join("inner");
        std::fs::create_dir_all(&inner).unwrap();
        mode(&inner, 0o700);
        mode(&open, 0o777);
        let e = check_socket_path(&inner.join("s.sock"), 0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("under {}:", open.display())) && e.contains("mode 777"),
            "{e}"
        );
        // Sticky, like /tmp: an ancestor may be.
        mode(&open, 0o1777);
        check_socket_path(&inner.join("s.sock"), 0).unwrap();
        // Reached through a link: the link's target chain is checked too.
        mode(&open, 0o777);
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&inner, &link).unwrap();
        let e = check_socket_path(&link.join("s.sock"), 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("under {}:", open.display())), "{e}");
    }

    /// Issue 13, defect 5: with the socket in a 0700 directory owned by another user, that
    /// user replaced the socket and answered the operator. A directory on the path owned by
    /// neither root nor the daemon's user is refused.
    #[test]
    fn a_socket_directory_owned_by_another_user_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let theirs = dir.path().join("theirs");
        std::fs::create_dir(&theirs).unwrap();
        mode(&theirs, 0o700);
        // As root: give the directory to nobody. Otherwise: check as a uid that owns
        // nothing here.
        let me = nix::unistd::geteuid().as_raw();
        let euid = if me == 0 {
            std::os::unix::fs::chown(&theirs, Some(65534), None).unwrap();
            0
        } else {
            me.wrapping_add(12345)
        };
        let e = check_socket_path(&theirs.join("s.sock"), euid)
            .unwrap_err()
            .to_string();
        assert!(e.contains("it is owned by uid"), "{e}");
    }

    /// Issue 13, defect 5: binding deleted whatever file was at the socket path, even a
    /// regular file, before refusing. Anything but a stale socket is refused and kept.
    #[test]
    fn a_non_socket_file_at_the_socket_path_is_refused_and_kept() {
        let dir = tempfile::tempdir().unwrap();
        mode(dir.path(), 0o700);
        let p = dir.path().join("s.sock");
        std::fs::write(&p, b"precious").unwrap();
        let e = bind(&p, None).unwrap_err().to_string();
        assert!(e.contains("a regular file is at the socket's path"), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), b"precious");
        std::fs::remove_file(&p).unwrap();
        std::os::unix::fs::symlink("/etc/passwd", &p).unwrap();
        let e = bind(&p, None).unwrap_err().to_string();
        assert!(e.contains("a symbolic link"), "{e}");
        assert!(std::fs::symlink_metadata(&p)
            .unwrap()
            .file_type()
            .is_symlink());
        std::fs::remove_file(&p).unwrap();
        // A stale socket (nobody listening) is replaced.
        drop(std::os::unix::net::UnixListener::bind(&p).unwrap());
        let _l = bind(&p, None).unwrap();
    }
}
