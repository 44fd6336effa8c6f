//! `selfsensed`, the real-time daemon of selfsense (see `docs/daemon.md`).
//! Workspace crates it depends on: `comedi`, `config`, `engine`, `observer`, `hal`, `plant`,
//! `proto`, `record`, `rt`, `telemetry`. It owns the RT thread: the `task` module runs there
//! (the engine's tick over the backend, in `selfsense-rt`'s runner); the socket server, the
//! logger, the signal thread and the main thread are not real-time.
//!
//! Threads and queues:
//!
//! ```text
//!  clients --socket--> client threads --mailbox (wait-free, RtCommand)--> RT thread (SCHED_FIFO)
//!                          |   ^                                            |  Engine<D>::tick
//!                          |   '-- latest frames, recorder state (locks,   |  one Frame per channel
//!                          |       non-RT only)                            v
//!                          '-----> logger thread <--telemetry ring (wait-free, Frame, drops counted)
//!                                    | CSV recording, watch streams,  <--garbage queue (waveforms to free)
//!                                    | scope buckets (`scope`)
//!  main thread: config, backend, spawn, sd_notify READY / WATCHDOG (only while the heartbeat
//!               advances), shutdown; signal thread: signalfd(every stop signal, STOP_SIGNALS
//!               and SIGRTMIN..SIGRTMAX)
//! ```
//!
//! Exit codes of `selfsensed` ([`EXIT_CODES`], shown by `--help` and the man page): 0 clean
//! shutdown; 1 runtime error; 2 config (or its backend cannot be opened); 3 the RT thread
//! panicked (outputs were put in their safe state first); 4 real-time refused while driving
//! hardware without `--allow-non-rt`; 5 the outputs were lost (more than `io_error_limit`
//! failed exchanges in a row that did not write the outputs: the DAC keeps its last code, the
//! backend's safe state was tried once, and only the hardware interlock, the HV amplifier's
//! enable line, can take the voltage off the piezo; `docs/safety.md` row R6); 64 bad
//! arguments (sysexits `EX_USAGE`, as the CLI's).
#![forbid(unsafe_code)]

pub mod calstate;
pub mod config;
pub mod logger;
pub mod memory;
pub mod notify;
pub mod scope;
pub mod server;
pub mod task;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use nix::sys::signal::{SigSet, Signal};
use selfsense_engine::{Command, Engine};
use selfsense_manual::{ExitStatus, Shell};
use selfsense_proto::status::Limits;
use selfsense_proto::strict::MAX_VALUES;
use selfsense_proto::table::MAX_INLINE_TABLE_POINTS;
use selfsense_proto::MAX_LINE_BYTES;
use selfsense_record::RecordingInfo;
use selfsense_rt::ring::{command_mailbox, telemetry_ring_prefaulted};
use selfsense_rt::runner::{spawn_loop, LoopConfig, LoopExit, RtPolicy, SpawnError};
use selfsense_rt::MonotonicClock;

use crate::config::{BackendPlan, DaemonPlan};
use crate::logger::{Logger, LoggerMsg, LoggerShared};
use crate::server::{ChannelLimits, MainEvent, ServerCtx};
use crate::task::{Backend, FaultCause, LoopTask, RtCommand, RtShared};

/// The most memory one client connection can make the daemon hold at once, bytes: its
/// thread's stack ([`server::CLIENT_STACK_BYTES`]); its receive buffer, up to twice a
/// maximal line as a `Vec` grows ([`MAX_LINE_BYTES`] and the 8 KiB read); the line itself;
/// the line's parse tree, at most [`MAX_VALUES`] values at up to 96 bytes each (32 for the
/// value, twice that for the growth of its array or an object's entry and key) and the
/// line's strings; and the decoded request, at most an inline table of
/// [`MAX_INLINE_TABLE_POINTS`] points (times and values, 16 bytes a point), counted four
/// times (the decoded table, the engine's waveform, their growth). About 10.1 MiB.
/// `daemon.max_clients` times this, plus the daemon at rest, bounds the daemon's memory
/// (`docs/daemon.md`, "Memory"; the unit's `MemoryMax`).
pub const CLIENT_MEMORY_BOUND_BYTES: u64 = {
    let line = MAX_LINE_BYTES as u64;
    let stack = server::CLIENT_STACK_BYTES as u64;
    let pending = 2 * (line + 8192);
    let tree = MAX_VALUES as u64 * 96 + line;
    let table = 4 * 16 * MAX_INLINE_TABLE_POINTS as u64;
    stack + pending + (line + 1) + tree + table
};

/// Exit code: clean shutdown.
pub const EXIT_OK: u8 = 0;
/// Exit code: a runtime error.
pub const EXIT_ERROR: u8 = 1;
/// Exit code: the config (or a model it names) is invalid, or its backend cannot be opened.
pub const EXIT_CONFIG: u8 = 2;
/// Exit code: the RT thread panicked.
pub const EXIT_PANIC: u8 = 3;
/// Exit code: real-time refused on hardware.
pub const EXIT_NOT_RT: u8 = 4;
/// Exit code: the outputs were lost (persistent DAC write errors); the piezo may still hold
/// its last voltage.
pub const EXIT_OUTPUT_LOST: u8 = 5;
/// Exit code: bad arguments (clap's usage errors; sysexits `EX_USAGE`, the same as the CLI's).
pub use selfsense_manual::EXIT_USAGE;

/// Every exit code of `selfsensed` and its meaning: `--help` and the man page show this table,
/// `systemd/selfsensed.service`'s `RestartPreventExitStatus` names the codes that a restart
/// cannot help.
pub const EXIT_CODES: &[ExitStatus] = &[
    ExitStatus {
        code: EXIT_OK,
        meaning: "clean shutdown (SIGTERM, SIGINT or the shutdown command), or --check, \
                  --safe-outputs done",
    },
    ExitStatus {
        code: EXIT_ERROR,
        meaning: "runtime error (the socket, a thread, the safe outputs could not be written)",
    },
    ExitStatus {
        code: EXIT_CONFIG,
        meaning: "the config or a model it names is invalid (the message names the key), or \
                  the backend cannot be opened",
    },
    ExitStatus {
        code: EXIT_PANIC,
        meaning: "the RT thread panicked; the outputs were put in their safe state first",
    },
    ExitStatus {
        code: EXIT_NOT_RT,
        meaning: "real time (SCHED_FIFO, mlockall) refused while driving hardware without \
                  --allow-non-rt",
    },
    ExitStatus {
        code: EXIT_OUTPUT_LOST,
        meaning: "the outputs were lost (persistent DAQ errors): the piezo may still hold its \
                  last voltage, only the hardware interlock takes it off; systemd does not \
                  restart",
    },
    ExitStatus {
        code: EXIT_USAGE,
        meaning: "bad arguments (sysexits EX_USAGE); systemd does not restart",
    },
];

/// Command-line options of `selfsensed`.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "selfsensed",
    version,
    about = "The selfsense real-time daemon",
    long_about = "The selfsense real-time daemon: the 20 kHz observer and control loop of \
                  self-sensing piezo actuators over a Comedi card or the simulated plant, its \
                  recorder and its control socket (driven by selfsense(1)). Run it as the \
                  systemd service selfsensed.service.",
    after_help = selfsense_manual::exit_codes_help(EXIT_CODES)
)]
pub struct Args {
    /// The daemon config (config/selfsensed.toml; installed: /etc/selfsense/selfsensed.toml).
    #[arg(long, required_unless_present_any = ["man", "completions"])]
    pub config: Option<PathBuf>,
    /// Drive hardware even where SCHED_FIFO, mlockall or a PREEMPT_RT kernel is missing.
    #[arg(long)]
    pub allow_non_rt: bool,
    /// Override `daemon.socket`.
    #[arg(long)]
    pub socket: Option<PathBuf>,
    /// Override `daemon.recording_dir` (every recording goes there, named relative to it).
    #[arg(long)]
    pub recording_dir: Option<PathBuf>,
    /// Validate the config (and every model it names), print a summary and exit.
    #[arg(long)]
    pub check: bool,
    /// Write the safe state (0 V at every piezo, relays open) to the configured hardware and
    /// exit: systemd's ExecStopPost after a crash that did not unwind. No-op for `sim`.
    #[arg(long)]
    pub safe_outputs: bool,
    /// Where the log goes: `auto` is journald (with priorities) when stderr is the journal's
    /// stream, as under systemd, and stderr otherwise. The level: `$SELFSENSE_LOG` (else
    /// `$RUST_LOG`), else `daemon.log_level`, else info.
    #[arg(long, value_enum, default_value_t = selfsense_manual::LogTarget::Auto)]
    pub log: selfsense_manual::LogTarget,
    /// Write the man page selfsensed.1 into DIR and exit (packaging).
    #[arg(long, value_name = "DIR", hide = true, exclusive = true)]
    pub man: Option<PathBuf>,
    /// Print the completion script for SHELL and exit (packaging).
    #[arg(long, value_name = "SHELL", hide = true, exclusive = true)]
    pub completions: Option<Shell>,
}

/// The target of the daemon's own log events: shown as `LEVEL selfsensed: ...` on stderr;
/// in the journal the identifier is `selfsensed` and the message has no prefix.
pub const LOG_TARGET: &str = "selfsensed";

/// Installs the daemon's log subscriber ([`selfsense_manual::init_daemon_logging`]): journald
/// under systemd (or `--log journald`), else stderr; `info` and up unless `$SELFSENSE_LOG`,
/// `$RUST_LOG` or `daemon.log_level` says otherwise.
pub fn init_logging(target: selfsense_manual::LogTarget) -> selfsense_manual::Logging {
    selfsense_manual::init_daemon_logging(target, LOG_TARGET, "info")
}

/// How often the main thread reads what the loop publishes (its end, stalls, faults) and
/// logs what changed.
const SUPERVISE_PERIOD: Duration = Duration::from_millis(100);

/// What the daemon says at info level (the journal's priority 5).
fn say(msg: impl AsRef<str>) {
    tracing::info!(target: LOG_TARGET, "{}", msg.as_ref());
}

/// A warning: the daemon goes on, but not as configured or asked (priority 4).
fn warn(msg: impl AsRef<str>) {
    tracing::warn!(target: LOG_TARGET, "{}", msg.as_ref());
}

/// An error: a fault, lost outputs, what stops the daemon or a part of it (priority 3).
fn error(msg: impl AsRef<str>) {
    tracing::error!(target: LOG_TARGET, "{}", msg.as_ref());
}

// Each backend's place in this file: its `Backend` impl here (real hardware simulates
// nothing: the trait's defaults; the simulated plant's impl is in `task.rs`), its arm in
// `initial_sim_faults`, in `--safe-outputs`, where `run` opens it and in the non-RT warning.
impl Backend for selfsense_comedi::ComediDaq {}

/// What `status` shows of the simulated plant's fault tables at start: `{"source":"config"}`
/// for a channel whose `[backend.sim.plant] faults` is set, `null` otherwise.
fn initial_sim_faults(plan: &config::DaemonPlan) -> Vec<serde_json::Value> {
    match &plan.backend {
        BackendPlan::Sim(params) => params
            .iter()
            .map(|p| {
                if p.faults == selfsense_plant::FaultInjection::default() {
                    serde_json::Value::Null
                } else {
                    serde_json::json!({ "source": "config" })
                }
            })
            .collect(),
        BackendPlan::Comedi(_) => vec![serde_json::Value::Null; plan.channels.len()],
    }
}

/// The daemon's main: returns the exit code. `logging` is what [`init_logging`] installed
/// (the config's `daemon.log_level` is applied to it).
pub fn run(args: Args, logging: &selfsense_manual::Logging) -> ExitCode {
    if let Some(shell) = args.completions {
        selfsense_manual::completions::<Args>(shell, &mut std::io::stdout());
        return ExitCode::from(EXIT_OK);
    }
    if let Some(dir) = &args.man {
        return match selfsense_manual::man_pages::<Args>(dir, EXIT_CODES, &["selfsense(1)"]) {
            Ok(pages) => {
                for p in pages {
                    println!("{}", p.display());
                }
                ExitCode::from(EXIT_OK)
            }
            Err(e) => {
                error(format!("writing the man page into {}: {e}", dir.display()));
                ExitCode::from(EXIT_ERROR)
            }
        };
    }
    // clap requires --config unless --man or --completions is given.
    let Some(config_path) = &args.config else {
        error("--config FILE is required");
        return ExitCode::from(EXIT_USAGE);
    };
    let mut plan = match config::load(config_path) {
        Ok(p) => p,
        Err(e) => {
            error(format!("config: {e}"));
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    if let Some(level) = &plan.log_level {
        // Checked at load: the directives parse.
        if let Err(e) = logging.set_config_filter(level) {
            error(format!("config: daemon.log_level: {e}"));
            return ExitCode::from(EXIT_CONFIG);
        }
    }
    if let Some(s) = &args.socket {
        plan.socket = s.clone();
    }
    if let Some(d) = &args.recording_dir {
        plan.recording_dir = d.clone();
    }
    if let Some(p) = plan.calibration_state.clone() {
        for line in calstate::restore(&p, &mut plan.channels) {
            say(line);
        }
    }
    say(format!(
        "config {}: {} channel(s) at {} Hz, backend {}, start mode {}, socket {}",
        plan.path.display(),
        plan.channels.len(),
        plan.sample_rate_hz(),
        plan.backend.kind(),
        plan.start_mode.as_str(),
        plan.socket.display()
    ));
    if args.safe_outputs {
        return match &plan.backend {
            BackendPlan::Sim(_) => ExitCode::from(EXIT_OK),
            BackendPlan::Comedi(cfg) => match selfsense_comedi::write_safe_outputs(cfg) {
                Ok(()) => {
                    say("safe outputs written (0 V at every piezo, relays open)");
                    ExitCode::from(EXIT_OK)
                }
                Err(e) => {
                    error(format!("cannot write the safe outputs: {e}"));
                    ExitCode::from(EXIT_ERROR)
                }
            },
        };
    }
    if args.check {
        println!("config OK");
        return ExitCode::from(EXIT_OK);
    }
    // Signals go to the signal thread alone: block them before any thread exists.
    let sigs = handled_signals();
    if let Err(e) = sigs.thread_block() {
        error(format!("cannot block the stop signals: {e}"));
        return ExitCode::from(EXIT_ERROR);
    }
    let u_max = plan
        .channels
        .iter()
        .map(|c| c.output.u_max_v)
        .fold(0.0, f64::max);
    match plan.backend.clone() {
        BackendPlan::Sim(params) => {
            let plant = selfsense_plant::SimulatedPlant::new(plan.sample_rate_hz(), &params)
                .and_then(|mut p| p.set_object(plan.sim_object).map(|()| p));
            match plant {
                Ok(p) => run_with(p, &plan, sigs, RtPolicy::BestEffort),
                Err(e) => {
                    error(format!("backend.sim: {e}"));
                    ExitCode::from(EXIT_CONFIG)
                }
            }
        }
        BackendPlan::Comedi(cfg) => match selfsense_comedi::ComediDaq::open(&cfg, u_max) {
            Ok(d) => {
                let policy = if args.allow_non_rt {
                    RtPolicy::BestEffort
                } else {
                    RtPolicy::Require
                };
                run_with(d, &plan, sigs, policy)
            }
            Err(e) => {
                error(format!("backend.comedi: {e}"));
                ExitCode::from(EXIT_CONFIG)
            }
        },
    }
}

/// The standard signals that stop the daemon through its safe stop (ramp every output to
/// 0 V, close the recording with its sidecar, remove the socket, exit 0): every catchable
/// signal whose default action ends the process, except the synchronous faults (SIGSEGV,
/// SIGBUS, SIGFPE, SIGILL, SIGTRAP, SIGSYS, SIGABRT), which the kernel delivers to the
/// faulting thread whatever the mask. SIGHUP is one of them: a daemon started from a terminal
/// stops safely when the terminal closes (nothing is reloaded). SIGPIPE sent by `kill` stops
/// it too; a write to a socket whose peer has gone raises SIGPIPE on the writing thread only,
/// where it stays blocked and the write fails with EPIPE (the client is dropped). SIGXFSZ
/// likewise: a recording past the file size limit fails with EFBIG (R18). Every real-time
/// signal (SIGRTMIN to SIGRTMAX, which nix's [`Signal`] cannot name) stops it the same way:
/// [`handled_signals`] holds them too, and the signal thread reads them by number from a
/// signalfd ([`CaughtSignal`]). Only SIGKILL ends the process at once (systemd's
/// `ExecStopPost=selfsensed --safe-outputs` then writes 0 V).
pub const STOP_SIGNALS: [Signal; 15] = [
    Signal::SIGTERM,
    Signal::SIGINT,
    Signal::SIGHUP,
    Signal::SIGQUIT,
    Signal::SIGUSR1,
    Signal::SIGUSR2,
    Signal::SIGALRM,
    Signal::SIGPIPE,
    Signal::SIGXCPU,
    Signal::SIGXFSZ,
    Signal::SIGVTALRM,
    Signal::SIGPROF,
    Signal::SIGIO,
    Signal::SIGPWR,
    Signal::SIGSTKFLT,
];

/// The terminal's stop signals (Ctrl-Z, background reads and writes): logged and ignored,
/// so that a terminal cannot freeze the loop with a voltage held. SIGSTOP cannot be caught:
/// the stall it causes is detected (`daemon.stall_limit_ms`).
pub const IGNORED_SIGNALS: [Signal; 3] = [Signal::SIGTSTP, Signal::SIGTTIN, Signal::SIGTTOU];

/// [`STOP_SIGNALS`], [`IGNORED_SIGNALS`] and every real-time signal (SIGRTMIN to SIGRTMAX):
/// blocked in every thread, read by the signal thread from a signalfd.
///
/// nix's [`SigSet::add`] takes a [`Signal`], which has no real-time variant; the set is
/// therefore built as the full set (`sigfillset`: every signal, the real-time ones included,
/// without the C library's two internal ones, which `pthread_sigmask` would not block
/// anyway) less every standard signal that is neither a stop nor an ignored signal
/// (SIGCHLD, SIGWINCH, the synchronous faults, ...). This keeps the daemon free of `unsafe`:
/// no raw `libc::sigset_t`, no `sigwait` on it ([`SigSet::wait`] would panic converting a
/// real-time number into a [`Signal`]; [`nix::sys::signalfd::SignalFd`] returns the number).
pub fn handled_signals() -> SigSet {
    let mut set = SigSet::all();
    for s in Signal::iterator() {
        if !STOP_SIGNALS.contains(&s) && !IGNORED_SIGNALS.contains(&s) {
            set.remove(s);
        }
    }
    set
}

/// A signal taken by the signal thread, by number: a standard one ([`Signal`]) or a real-time
/// one, which nix cannot name. Shown as the standard name (`SIGHUP`) or `SIGRTMIN+n`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CaughtSignal(pub i32);

impl CaughtSignal {
    /// The standard signal, if the number is one.
    pub fn standard(self) -> Option<Signal> {
        Signal::try_from(self.0).ok()
    }

    /// A terminal stop signal ([`IGNORED_SIGNALS`]): logged and ignored.
    pub fn is_ignored(self) -> bool {
        self.standard()
            .is_some_and(|s| IGNORED_SIGNALS.contains(&s))
    }
}

impl std::fmt::Display for CaughtSignal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(s) = self.standard() {
            return f.write_str(s.as_str());
        }
        let (min, max) = (libc::SIGRTMIN(), libc::SIGRTMAX());
        match self.0 {
            n if n == min => f.write_str("SIGRTMIN"),
            n if n == max => f.write_str("SIGRTMAX"),
            n if n > min && n <= max => write!(f, "SIGRTMIN+{}", n - min),
            n => write!(f, "signal {n}"),
        }
    }
}

/// The signal thread: reads every handled signal from the signalfd; a stop signal goes to
/// the main loop, an ignored one is logged. If the signalfd fails (it should not), the
/// thread unblocks the signals in itself, so that a stop signal still ends the process
/// (without the ramp) rather than being held pending for ever.
fn signal_thread(
    fd: &nix::sys::signalfd::SignalFd,
    sigs: &SigSet,
    tx: &crossbeam_channel::Sender<CaughtSignal>,
) {
    loop {
        match fd.read_signal() {
            Ok(Some(info)) => {
                let sig = CaughtSignal(info.ssi_signo as i32);
                if sig.is_ignored() {
                    warn(format!(
                        "{sig} ignored: the loop cannot be suspended from a terminal (stop the \
                         daemon with `selfsense shutdown` or SIGTERM)"
                    ));
                } else if tx.send(sig).is_err() {
                    return;
                }
            }
            Ok(None) | Err(nix::errno::Errno::EINTR) => {}
            Err(e) => {
                error(format!(
                    "the signal thread failed (signalfd read: {e}): a signal now ends the \
                     daemon at once, without the ramp to 0 V"
                ));
                let _ = sigs.thread_unblock();
                return;
            }
        }
    }
}

fn limits_of(plan: &DaemonPlan) -> Vec<ChannelLimits> {
    plan.channels
        .iter()
        .map(|p| ChannelLimits {
            limits: Limits {
                u_max_v: p.output.u_max_v,
                slew_v_per_s: p.output.slew_v_per_s,
                y_ref_min_m: p.y_ref_min_m,
                y_ref_max_m: p.y_ref_max_m,
                ramp_down_v_per_s: p.output.ramp_down_v_per_s,
                f_ref_max_n: p.force_control.as_ref().map(|f| f.f_ref_max_n),
            },
            grasp: p
                .force_control
                .as_ref()
                .map(|f| (f.grasp_touch_n, f.grasp_max_travel_m, f.grasp_settle_s)),
        })
        .collect()
}

fn run_with<D: Backend>(daq: D, plan: &DaemonPlan, sigs: SigSet, policy: RtPolicy) -> ExitCode {
    let mut engine = match Engine::new(daq, &plan.channels, plan.engine) {
        Ok(e) => e,
        Err(e) => {
            error(format!("engine: {e}"));
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    // Not on the RT thread yet: the start mode is applied directly.
    let _ = engine.apply(Command::SetMode {
        channel: None,
        mode: plan.start_mode,
    });
    let (telemetry_tx, telemetry_rx) =
        telemetry_ring_prefaulted(plan.ring_frames, selfsense_telemetry::Frame::EMPTY);
    let (cmd_tx, cmd_rx) = command_mailbox::<RtCommand>(64);
    let (garbage_tx, garbage_rx) = command_mailbox(256);
    let rt_shared = Arc::new(RtShared::default());
    let task = LoopTask::new(
        engine,
        cmd_rx,
        garbage_tx,
        telemetry_tx,
        rt_shared.clone(),
        plan.overrun_limit,
    )
    .with_compute_delay_us(plan.compute_delay_us)
    .with_stall_limits(plan.stall_event_ns, plan.stall_limit_ns);
    let loop_config = LoopConfig {
        period_ns: plan.period_ns(),
        rt: plan.rt.clone(),
        policy,
        thread_name: "selfsense-rt".into(),
        stall_ns: plan.stall_event_ns,
    };
    let handle = match spawn_loop(loop_config, MonotonicClock::new(), task) {
        Ok(h) => h,
        Err(SpawnError::NotRealtime { report }) => {
            for r in report.non_rt_reasons() {
                error(format!("not real-time: {r}"));
            }
            error(
                "refusing to drive hardware without real-time: run it as the systemd service \
                 (LimitRTPRIO, LimitMEMLOCK) on a PREEMPT_RT kernel, or pass --allow-non-rt",
            );
            return ExitCode::from(EXIT_NOT_RT);
        }
        Err(e) => {
            error(format!("cannot start the loop: {e}"));
            return ExitCode::from(EXIT_ERROR);
        }
    };
    let report = handle.setup_report().clone();
    say(format!("kernel: {}", report.kernel.describe()));
    match memory::check_own(plan.max_clients, plan.ring_frames) {
        Ok(line) => say(line),
        Err(w) => warn(w),
    }
    let reasons = report.non_rt_reasons();
    if reasons.is_empty() {
        say("real-time: SCHED_FIFO, memory locked, PREEMPT_RT: all granted");
    } else {
        for r in &reasons {
            warn(format!("NOT REAL-TIME: {r}"));
        }
        warn(match plan.backend {
            BackendPlan::Sim(_) => "running anyway: the simulated plant needs no real time",
            BackendPlan::Comedi(_) => "running anyway on hardware: --allow-non-rt was given",
        });
    }
    let logger_shared = Arc::new(LoggerShared::new(plan.channels.len()));
    let (logger_tx, logger_rx) = mpsc::channel();
    let logger = Logger {
        telemetry: telemetry_rx,
        garbage: garbage_rx,
        rx: logger_rx,
        shared: logger_shared.clone(),
        channels: plan.channels.len(),
        stats: Some(handle.stats().clone()),
        rt: Some(rt_shared.clone()),
    };
    let logger_join = match std::thread::Builder::new()
        .name("selfsense-log".into())
        .spawn(move || logger.run())
    {
        Ok(j) => j,
        Err(e) => {
            error(format!("cannot start the logger: {e}"));
            let _ = handle.stop();
            return ExitCode::from(EXIT_ERROR);
        }
    };
    let (events_tx, events_rx) = crossbeam_channel::unbounded::<MainEvent>();
    let listener = match server::bind(
        &plan.socket,
        plan.socket_group.as_ref().map(|(n, g)| (n.as_str(), *g)),
    ) {
        Ok(l) => l,
        Err(e) => {
            error(format!("socket: {e:#}"));
            let _ = handle.stop();
            let _ = logger_tx.send(LoggerMsg::Finish);
            let _ = logger_join.join();
            return ExitCode::from(EXIT_ERROR);
        }
    };
    let ctx = Arc::new(ServerCtx {
        commands: Mutex::new(cmd_tx),
        logger_tx: Mutex::new(logger_tx.clone()),
        logger: logger_shared,
        rt: rt_shared.clone(),
        stats: handle.stats().clone(),
        control: handle.control().clone(),
        grant: report.grant(),
        limits: limits_of(plan),
        asked_modes: Mutex::new(vec![None; plan.channels.len()]),
        sample_rate_hz: plan.sample_rate_hz(),
        backend: plan.backend.kind(),
        recording_dir: plan.recording_dir.clone(),
        recording_info: RecordingInfo {
            experiment: format!("selfsensed {}", plan.path.display()),
            software_version: format!("selfsensed {}", env!("CARGO_PKG_VERSION")),
            sample_rate_hz: plan.sample_rate_hz(),
            channels: (0..plan.channels.len() as u8).collect(),
            config: plan.text.clone(),
        },
        overrun_limit: plan.overrun_limit,
        stall_limit_ns: plan.stall_limit_ns,
        events: Mutex::new(events_tx),
        clients: AtomicUsize::new(0),
        registry: Mutex::new(Vec::new()),
        max_clients: plan.max_clients,
        idle_timeout: plan.client_idle_timeout,
        stopping: AtomicBool::new(false),
        debug_commands: plan.debug_commands,
        sim_faults: Mutex::new(initial_sim_faults(plan)),
    });
    {
        let c = ctx.clone();
        if let Err(e) = std::thread::Builder::new()
            .name("selfsense-accept".into())
            .spawn(move || server::accept_loop(c, listener))
        {
            error(format!("cannot start the socket thread: {e}"));
        }
    }
    // The main loop waits on channels alone: the server's events, the signals, and two
    // timers (the supervision of the loop's shared state, the watchdog). The RT thread sends
    // on none of them: it publishes atomics, which the supervision tick reads.
    let (signal_tx, signal_rx) = crossbeam_channel::unbounded::<CaughtSignal>();
    match nix::sys::signalfd::SignalFd::new(&sigs) {
        Ok(fd) => {
            let _ = std::thread::Builder::new()
                .name("selfsense-signal".into())
                .spawn(move || signal_thread(&fd, &sigs, &signal_tx));
        }
        // The signals stay blocked: only `selfsense shutdown` would stop the daemon. Unblock
        // them instead (their default action ends the process at once).
        Err(e) => {
            error(format!(
                "cannot read the signals (signalfd: {e}): a signal now ends the daemon at \
                 once, without the ramp to 0 V"
            ));
            let _ = sigs.thread_unblock();
        }
    }
    let status = format!(
        "running: {} channel(s), backend {}, {}",
        plan.channels.len(),
        plan.backend.kind(),
        if reasons.is_empty() {
            "real-time"
        } else {
            "NOT real-time"
        }
    );
    if let Some(addr) = notify::unsupported_socket() {
        warn(format!(
            "NOTIFY_SOCKET={addr}: an abstract address, which cannot be notified (systemd's \
             is a path): no READY=1, no watchdog pings"
        ));
    }
    notify::notify(&[
        notify::NotifyState::Ready,
        notify::NotifyState::Status(&status),
    ]);
    say(format!(
        "ready: listening on {}, loop started in {} mode",
        plan.socket.display(),
        plan.start_mode.as_str()
    ));
    let wd = notify::watchdog_interval();
    let supervise = crossbeam_channel::tick(SUPERVISE_PERIOD);
    let watchdog = wd.map_or_else(crossbeam_channel::never, |w| crossbeam_channel::tick(w / 4));
    let mut signals = signal_rx;
    let mut last_beat = handle.control().heartbeat();
    let mut stalls_seen = 0;
    let mut fault_seen = FaultCause::None;
    let mut why = String::from("shutdown requested");
    loop {
        crossbeam_channel::select! {
            // The server's sender lives as long as `ctx`: this never disconnects.
            recv(events_rx) -> _ => break,
            recv(signals) -> sig => match sig {
                Ok(sig) => {
                    why = format!("{sig} received");
                    break;
                }
                // The signal thread is gone (a failed send or signalfd: the signals are
                // unblocked then).
                Err(_) => signals = crossbeam_channel::never(),
            },
            recv(supervise) -> _ => {
                if handle.is_finished() {
                    why = "the loop ended".into();
                    break;
                }
                let stalls = handle.stats().stalls();
                if stalls.count != stalls_seen {
                    stalls_seen = stalls.count;
                    warn(format!(
                        "the loop stalled: no tick for {:.3} s, up to tick {} (the thread was \
                         stopped or starved of CPU; {} stall(s) so far, the longest {:.3} s)",
                        stalls.last_ns as f64 * 1e-9,
                        stalls.last_tick,
                        stalls.count,
                        stalls.longest_ns as f64 * 1e-9
                    ));
                }
                let cause = rt_shared.fault_cause();
                if cause != fault_seen {
                    fault_seen = cause;
                    if cause != FaultCause::None {
                        error(format!("FAULT: {}", ctx.fault_reason()));
                    }
                }
            },
            recv(watchdog) -> _ => {
                let beat = handle.control().heartbeat();
                if beat != last_beat {
                    notify::notify(&[notify::NotifyState::Watchdog]);
                }
                last_beat = beat;
            },
        }
    }
    if rt_shared.output_lost() {
        error("the loop ended: the outputs are lost (DAC write errors)");
    } else {
        say(format!("{why}: ramping the outputs to 0 V and stopping"));
    }
    notify::notify(&[notify::NotifyState::Stopping]);
    if !handle.is_finished() {
        if let Ok(mut tx) = ctx.commands.lock() {
            let _ = tx.send(RtCommand::Shutdown);
        }
        // The ramp takes u_max / ramp_down at most (at most MAX_STOP_S, checked at load);
        // then the loop stops by itself.
        let ramp_s = plan
            .channels
            .iter()
            .map(|c| c.output.u_max_v / c.output.ramp_down_v_per_s.max(1e-9))
            .fold(0.0, f64::max);
        let deadline = Instant::now()
            + Duration::from_secs_f64(ramp_s.min(selfsense_config::MAX_STOP_S) + 2.0);
        let deadline = crossbeam_channel::at(deadline);
        let check = crossbeam_channel::tick(Duration::from_millis(5));
        while !handle.is_finished() {
            crossbeam_channel::select! {
                recv(check) -> _ => {},
                recv(deadline) -> _ => break,
            }
        }
        if !handle.is_finished() {
            error("the ramp did not finish in time: stopping the loop (safe state)");
        }
    }
    let final_timing = handle.timing();
    let exit = handle.stop();
    // What the self-calibration learnt, kept for the next start after a clean stop only (a
    // fault may come from a model the calibration learnt wrong).
    if let (Some(p), Some((LoopExit::Stopped | LoopExit::StopRequested, task))) =
        (&plan.calibration_state, &exit)
    {
        let e = task.engine();
        if e.fault_reason().is_none() && !rt_shared.output_lost() {
            let states: Vec<_> = (0..e.channels())
                .map(|i| {
                    e.observer(i)
                        .and_then(|o| o.calibration())
                        .map(|c| c.state())
                })
                .collect();
            match calstate::save(p, &states) {
                Ok(n) => say(format!(
                    "calibration state of {n} channel(s) saved to {}",
                    p.display()
                )),
                Err(e) => error(format!(
                    "cannot save the calibration state to {}: {e}",
                    p.display()
                )),
            }
        }
    }
    ctx.stopping.store(true, Ordering::Release);
    let _ = logger_tx.send(LoggerMsg::Finish);
    drop(logger_tx);
    if logger_join.join().is_err() {
        error("the logger thread panicked: the recording may be incomplete");
    }
    let _ = std::fs::remove_file(&plan.socket);
    say(final_timing.to_string());
    let code = match exit {
        Some((LoopExit::Stopped, task)) if rt_shared.output_lost() => {
            let e = task.engine();
            let held: Vec<String> = (0..e.channels())
                .map(|i| format!("channel {i} {:.3} V", e.confirmed_voltage(i)))
                .collect();
            error(format!(
                "output lost: more than {} failed exchanges in a row did not write the \
                 outputs (DAC write errors, or reads that stop the transaction before its \
                 writes); the DAC keeps the last code it took ({}), so the piezo may still be under voltage. The \
                 backend's safe state (0 V) was tried once and {}. Rely on the hardware \
                 interlock: disable the HV amplifier (its enable line) before touching the \
                 actuator, fix the DAQ, then restart selfsensed",
                plan.engine.io_error_limit,
                held.join(", "),
                if rt_shared.safe_state_failed() {
                    "failed too"
                } else {
                    "was accepted"
                }
            ));
            EXIT_OUTPUT_LOST
        }
        Some((LoopExit::Stopped | LoopExit::StopRequested, task)) => {
            let zero = task.engine().outputs_at_zero();
            say(format!(
                "stopped; outputs {}",
                if zero {
                    "at 0 V"
                } else {
                    "put in their safe state"
                }
            ));
            let _ = rt_shared.stopping();
            EXIT_OK
        }
        Some((
            LoopExit::Panicked {
                message,
                safe_state_panicked,
            },
            _,
        )) => {
            error(format!(
                "the RT thread panicked: {message}; outputs {}",
                if safe_state_panicked {
                    "MAY NOT BE SAFE (safe_state panicked too)"
                } else {
                    "were put in their safe state first"
                }
            ));
            EXIT_PANIC
        }
        Some((LoopExit::ClockFailed(e), _)) => {
            error(format!(
                "the loop's clock failed: {e}; outputs in their safe state"
            ));
            EXIT_ERROR
        }
        None => {
            error("the RT thread died outside its panic guard");
            EXIT_PANIC
        }
    };
    ExitCode::from(code)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked set holds every stop and ignored signal and none of the signals whose
    /// default is harmless or that belong to a faulting thread.
    #[test]
    fn handled_signals_hold_the_stop_signals_and_leave_the_others() {
        let set = handled_signals();
        for s in STOP_SIGNALS.iter().chain(IGNORED_SIGNALS.iter()) {
            assert!(set.contains(*s), "{s} is not blocked");
        }
        for s in [
            Signal::SIGCHLD,
            Signal::SIGCONT,
            Signal::SIGWINCH,
            Signal::SIGURG,
            Signal::SIGSEGV,
            Signal::SIGBUS,
            Signal::SIGFPE,
            Signal::SIGILL,
            Signal::SIGTRAP,
            Signal::SIGSYS,
            Signal::SIGABRT,
            Signal::SIGKILL,
            Signal::SIGSTOP,
        ] {
            assert!(!set.contains(s), "{s} is blocked");
        }
    }

    #[test]
    fn caught_signals_are_named_as_the_shell_names_them() {
        let min = libc::SIGRTMIN();
        assert_eq!(CaughtSignal(libc::SIGHUP).to_string(), "SIGHUP");
        assert_eq!(CaughtSignal(min).to_string(), "SIGRTMIN");
        assert_eq!(CaughtSignal(min + 3).to_string(), "SIGRTMIN+3");
        assert_eq!(CaughtSignal(libc::SIGRTMAX()).to_string(), "SIGRTMAX");
        assert!(CaughtSignal(libc::SIGTSTP).is_ignored());
        assert!(!CaughtSignal(min + 3).is_ignored());
        assert!(!CaughtSignal(libc::SIGTERM).is_ignored());
    }
}
