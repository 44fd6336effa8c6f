//! The loop: pace, tick, record, repeat; on any exit put the outputs in their safe state.
//!
//! [`run_loop`] runs on the calling thread (the offline simulator calls it with a
//! [`VirtualClock`](crate::clock::VirtualClock)); [`spawn_loop`] starts a thread, applies the
//! [`RtConfig`], and runs the same loop there on the real clock.
//!
//! Each tick: [`Pacer::wait`], then [`Task::tick`] inside `catch_unwind`, then the timing is
//! recorded and the heartbeat advanced. If the tick panics, [`Task::safe_state`] is called
//! first, then the loop ends with [`LoopExit::Panicked`] carrying the message to the non-RT
//! side. `safe_state` is called exactly once whenever the loop ends, whatever the reason.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;

use selfsense_telemetry::timing::LoopTiming;

use crate::clock::{Clock, ClockError};
use crate::pacer::{Pacer, TickInfo, ZeroPeriod};
use crate::setup::{setup_current_thread, RtConfig, SetupReport};
use crate::stats::{loop_stats, StatsReader, StatsRecorder};

/// What the tick wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickControl {
    /// Run the next tick.
    Continue,
    /// End the loop (after `safe_state`).
    Stop,
}

/// The work of the loop.
///
/// For implementers: `tick` runs on the RT thread every period and must be RT-safe: no
/// allocation or deallocation, no lock, no logging or printing, no sleep, no syscall except
/// HAL I/O and the clock. `safe_state` runs once when the loop ends, also after `tick`
/// panicked halfway: it must not rely on invariants that `tick` may have left broken (write
/// 0 V at the outputs through the HAL, nothing more).
pub trait Task {
    /// One tick. RT-safe: must be.
    fn tick(&mut self, info: &TickInfo) -> TickControl;

    /// Put every output in its safe state (0 V at the piezo). RT-safe: should be.
    fn safe_state(&mut self);
}

impl<T: Task + ?Sized> Task for &mut T {
    fn tick(&mut self, info: &TickInfo) -> TickControl {
        (**self).tick(info)
    }

    fn safe_state(&mut self) {
        (**self).safe_state()
    }
}

/// A [`Task`] from a state and two closures on it.
///
/// ```
/// use selfsense_rt::runner::{FnTask, TickControl};
/// let task = FnTask::new(
///     0u32, // the state: here a tick counter; in the daemon, the HAL and the controller
///     |n: &mut u32, _info: &selfsense_rt::pacer::TickInfo| {
///         *n += 1;
///         if *n == 10 { TickControl::Stop } else { TickControl::Continue }
///     },
///     |_n: &mut u32| { /* write 0 V */ },
/// );
/// # let _ = task;
/// ```
pub struct FnTask<S, T, Z> {
    /// The state both closures work on.
    pub state: S,
    tick: T,
    safe: Z,
}

impl<S, T, Z> FnTask<S, T, Z>
where
    T: FnMut(&mut S, &TickInfo) -> TickControl,
    Z: FnMut(&mut S),
{
    /// A task.
    pub fn new(state: S, tick: T, safe_state: Z) -> Self {
        Self {
            state,
            tick,
            safe: safe_state,
        }
    }
}

impl<S, T, Z> Task for FnTask<S, T, Z>
where
    T: FnMut(&mut S, &TickInfo) -> TickControl,
    Z: FnMut(&mut S),
{
    fn tick(&mut self, info: &TickInfo) -> TickControl {
        (self.tick)(&mut self.state, info)
    }

    fn safe_state(&mut self) {
        (self.safe)(&mut self.state)
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LoopExit {
    /// The tick returned [`TickControl::Stop`].
    Stopped,
    /// [`LoopControl::request_stop`] was called.
    StopRequested,
    /// The tick panicked; the outputs were put in their safe state.
    Panicked {
        /// The panic message.
        message: String,
        /// `safe_state` panicked too (the outputs may not be safe).
        safe_state_panicked: bool,
    },
    /// The clock failed; the outputs were put in their safe state.
    ClockFailed(ClockError),
}

const STATE_STARTING: u8 = 0;
const STATE_RUNNING: u8 = 1;
const STATE_ENDED: u8 = 2;
const STATE_PANICKED: u8 = 3;

/// Where the loop is, as seen from outside.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopPhase {
    /// Thread started, not ticking yet.
    Starting,
    /// Ticking.
    Running,
    /// Ended normally (stopped, or the clock failed).
    Ended,
    /// Ended after a panic in the tick.
    Panicked,
}

struct Shared {
    heartbeat: AtomicU64,
    stop: AtomicBool,
    phase: AtomicU8,
}

/// Shared between the loop and the non-RT side: heartbeat, stop request, phase. `Clone`.
#[derive(Clone)]
pub struct LoopControl {
    s: Arc<Shared>,
}

impl Default for LoopControl {
    fn default() -> Self {
        Self::new()
    }
}

impl LoopControl {
    /// A fresh control block. Allocates once. RT-safe: no.
    pub fn new() -> Self {
        Self {
            s: Arc::new(Shared {
                heartbeat: AtomicU64::new(0),
                stop: AtomicBool::new(false),
                phase: AtomicU8::new(STATE_STARTING),
            }),
        }
    }

    /// Ticks completed; a watchdog pings systemd only while this advances. RT-safe: yes.
    pub fn heartbeat(&self) -> u64 {
        self.s.heartbeat.load(Ordering::Acquire)
    }

    /// Ask the loop to end before its next tick. RT-safe: yes.
    pub fn request_stop(&self) {
        self.s.stop.store(true, Ordering::Release);
    }

    /// Where the loop is. RT-safe: yes.
    pub fn phase(&self) -> LoopPhase {
        match self.s.phase.load(Ordering::Acquire) {
            STATE_STARTING => LoopPhase::Starting,
            STATE_RUNNING => LoopPhase::Running,
            STATE_PANICKED => LoopPhase::Panicked,
            _ => LoopPhase::Ended,
        }
    }

    fn set_phase(&self, p: u8) {
        self.s.phase.store(p, Ordering::Release);
    }
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        String::from("panic with a non-string payload")
    }
}

fn end_safely<T: Task>(task: &mut T) -> bool {
    catch_unwind(AssertUnwindSafe(|| task.safe_state())).is_err()
}

/// Run the loop on this thread until the task stops, a stop is requested, the clock fails
/// or the tick panics. RT-safe: yes while ticking (no allocation, lock or syscall besides
/// the clock's; a panic allocates, but the loop is over then).
pub fn run_loop<C: Clock, T: Task>(
    pacer: &mut Pacer<C>,
    task: &mut T,
    stats: &mut StatsRecorder,
    control: &LoopControl,
) -> LoopExit {
    control.set_phase(STATE_RUNNING);
    let exit = loop {
        if control.s.stop.load(Ordering::Acquire) {
            end_safely(task);
            break LoopExit::StopRequested;
        }
        let info = match pacer.wait() {
            Ok(i) => i,
            Err(e) => {
                end_safely(task);
                break LoopExit::ClockFailed(e);
            }
        };
        let result = catch_unwind(AssertUnwindSafe(|| task.tick(&info)));
        let end = pacer.now_ns();
        stats.record_tick(&info, end.saturating_sub(info.woke_ns));
        control.s.heartbeat.store(info.ticks, Ordering::Release);
        match result {
            Ok(TickControl::Continue) => {}
            Ok(TickControl::Stop) => {
                end_safely(task);
                break LoopExit::Stopped;
            }
            Err(payload) => {
                // Outputs first, then words.
                let safe_state_panicked = end_safely(task);
                break LoopExit::Panicked {
                    message: panic_message(&*payload),
                    safe_state_panicked,
                };
            }
        }
    };
    control.set_phase(if matches!(exit, LoopExit::Panicked { .. }) {
        STATE_PANICKED
    } else {
        STATE_ENDED
    });
    exit
}

/// Whether a loop may run without everything it asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtPolicy {
    /// Refuse to run unless every request was granted and the kernel is PREEMPT_RT.
    Require,
    /// Run with whatever was granted (`--allow-non-rt`, simulation).
    BestEffort,
}

/// How to start the loop thread.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// The tick period, ns.
    pub period_ns: u64,
    /// What to ask of the OS.
    pub rt: RtConfig,
    /// Whether refusals stop the start.
    pub policy: RtPolicy,
    /// Thread name (at most 15 bytes show in `ps`).
    pub thread_name: String,
    /// A gap between two wake-ups longer than this is counted as a stall, ns (0: never;
    /// [`crate::stats::DEFAULT_STALL_NS`] by default).
    pub stall_ns: u64,
}

impl Default for LoopConfig {
    /// 20 kHz, [`RtConfig::default`], [`RtPolicy::Require`], thread `selfsense-rt`.
    fn default() -> Self {
        Self {
            period_ns: crate::pacer::DEFAULT_PERIOD_NS,
            rt: RtConfig::default(),
            policy: RtPolicy::Require,
            thread_name: String::from("selfsense-rt"),
            stall_ns: crate::stats::DEFAULT_STALL_NS,
        }
    }
}

/// Why the loop could not start.
#[derive(Debug, thiserror::Error)]
pub enum SpawnError {
    /// The period is 0.
    #[error(transparent)]
    Period(#[from] ZeroPeriod),
    /// The thread could not be created.
    #[error("cannot start the RT thread: {0}")]
    Thread(#[from] std::io::Error),
    /// Real-time was required and not obtained; the loop did not run.
    #[error("real-time setup refused: {}", .report.non_rt_reasons().join("; "))]
    NotRealtime {
        /// What was granted and refused.
        report: Box<SetupReport>,
    },
    /// The thread ended before reporting its setup.
    #[error("the RT thread died during setup")]
    Died,
}

/// A running loop.
pub struct LoopHandle<T> {
    join: JoinHandle<(LoopExit, T)>,
    control: LoopControl,
    stats: StatsReader,
    setup: SetupReport,
}

impl<T> LoopHandle<T> {
    /// What the thread was granted.
    pub fn setup_report(&self) -> &SetupReport {
        &self.setup
    }

    /// Heartbeat, stop, phase.
    pub fn control(&self) -> &LoopControl {
        &self.control
    }

    /// A reader of the timing statistics.
    pub fn stats(&self) -> &StatsReader {
        &self.stats
    }

    /// A live timing snapshot.
    pub fn timing(&self) -> LoopTiming {
        self.stats.snapshot()
    }

    /// The thread has ended.
    pub fn is_finished(&self) -> bool {
        self.join.is_finished()
    }

    /// Wait for the loop to end; returns why, and the task (with the HAL) back.
    /// `None` if the thread died outside the loop's panic guard (not expected).
    pub fn join(self) -> Option<(LoopExit, T)> {
        self.join.join().ok()
    }

    /// Request a stop and wait.
    pub fn stop(self) -> Option<(LoopExit, T)> {
        self.control.request_stop();
        self.join()
    }
}

/// Start the loop on a new thread: apply `config.rt` there (stack sized for the pre-fault),
/// report it, and, unless the policy refuses, run [`run_loop`] on `clock` with `task`.
/// Returns once the setup is known. RT-safe: no.
pub fn spawn_loop<C, T>(config: LoopConfig, clock: C, task: T) -> Result<LoopHandle<T>, SpawnError>
where
    C: Clock + Send + 'static,
    T: Task + Send + 'static,
{
    let mut pacer = Pacer::new(clock, config.period_ns)?;
    let (mut recorder, reader) = loop_stats(config.period_ns);
    recorder.set_stall_threshold_ns(config.stall_ns);
    let control = LoopControl::new();
    let thread_control = control.clone();
    let (report_tx, report_rx) = mpsc::sync_channel::<(SetupReport, bool)>(1);
    let stack = (config.rt.prefault_stack_kib + 512) * 1024;
    let rt = config.rt.clone();
    let policy = config.policy;
    let join = std::thread::Builder::new()
        .name(config.thread_name.clone())
        .stack_size(stack.max(2 << 20))
        .spawn(move || {
            let mut task = task;
            let report = setup_current_thread(&rt);
            let run = policy == RtPolicy::BestEffort || report.non_rt_reasons().is_empty();
            let _ = report_tx.send((report, run));
            drop(report_tx);
            if !run {
                task.safe_state();
                return (LoopExit::StopRequested, task);
            }
            let exit = run_loop(&mut pacer, &mut task, &mut recorder, &thread_control);
            (exit, task)
        })?;
    match report_rx.recv() {
        Ok((report, true)) => Ok(LoopHandle {
            join,
            control,
            stats: reader,
            setup: report,
        }),
        Ok((report, false)) => {
            let _ = join.join();
            Err(SpawnError::NotRealtime {
                report: Box::new(report),
            })
        }
        Err(_) => {
            let _ = join.join();
            Err(SpawnError::Died)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{MonotonicClock, VirtualClock};

    #[derive(Default)]
    struct Probe {
        ticks: u64,
        safe_calls: u32,
        panic_at: Option<u64>,
        stop_at: Option<u64>,
        last: TickInfo,
    }

    impl Task for Probe {
        fn tick(&mut self, info: &TickInfo) -> TickControl {
            self.ticks += 1;
            self.last = *info;
            if Some(self.ticks) == self.panic_at {
                panic!("tick {} exploded", self.ticks);
            }
            if Some(self.ticks) == self.stop_at {
                TickControl::Stop
            } else {
                TickControl::Continue
            }
        }

        fn safe_state(&mut self) {
            self.safe_calls += 1;
        }
    }

    fn virtual_run(task: &mut Probe) -> (LoopExit, LoopControl, StatsReader) {
        let mut pacer = Pacer::new(VirtualClock::new(0), 50_000).unwrap();
        let (mut rec, rd) = loop_stats(50_000);
        let control = LoopControl::new();
        let exit = run_loop(&mut pacer, task, &mut rec, &control);
        (exit, control, rd)
    }

    #[test]
    fn stop_from_the_tick_calls_safe_state_once() {
        let mut t = Probe {
            stop_at: Some(1_000),
            ..Probe::default()
        };
        let (exit, control, stats) = virtual_run(&mut t);
        assert_eq!(exit, LoopExit::Stopped);
        assert_eq!((t.ticks, t.safe_calls), (1_000, 1));
        assert_eq!(control.heartbeat(), 1_000);
        assert_eq!(control.phase(), LoopPhase::Ended);
        let s = stats.snapshot();
        assert_eq!((s.ticks, s.overruns), (1_000, 0));
        // Virtual time: no lateness, no compute time.
        assert_eq!((s.wake_lateness.max_ns, s.compute.max_ns), (0, 0));
        assert_eq!(t.last.index, 999);
    }

    #[test]
    fn panic_in_tick_goes_safe_then_reports() {
        let mut t = Probe {
            panic_at: Some(7),
            ..Probe::default()
        };
        let (exit, control, _) = virtual_run(&mut t);
        assert_eq!(
            exit,
            LoopExit::Panicked {
                message: "tick 7 exploded".into(),
                safe_state_panicked: false
            }
        );
        assert_eq!(t.safe_calls, 1);
        assert_eq!(control.phase(), LoopPhase::Panicked);
        assert_eq!(control.heartbeat(), 7);
    }

    #[test]
    fn spawned_loop_runs_on_the_real_clock_and_stops_on_request() {
        let config = LoopConfig {
            period_ns: 100_000,
            rt: RtConfig::none(),
            policy: RtPolicy::BestEffort,
            thread_name: "rt-test".into(),
            ..LoopConfig::default()
        };
        let h = spawn_loop(config, MonotonicClock::new(), Probe::default()).unwrap();
        assert!(h.setup_report().all_granted());
        // Bounded wait (not a timing assertion): a loop that never ticks fails below.
        for _ in 0..10_000 {
            if h.control().heartbeat() >= 20 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert_eq!(h.control().phase(), LoopPhase::Running);
        let timing = h.timing();
        assert!(timing.ticks >= 20);
        let (exit, task) = h.stop().unwrap();
        assert_eq!(exit, LoopExit::StopRequested);
        assert_eq!(task.safe_calls, 1);
        assert!(task.ticks >= 20);
    }

    #[test]
    fn panic_on_the_rt_thread_reaches_the_joiner_with_outputs_safe() {
        let config = LoopConfig {
            period_ns: 50_000,
            rt: RtConfig::none(),
            policy: RtPolicy::BestEffort,
            thread_name: "rt-test".into(),
            ..LoopConfig::default()
        };
        let probe = Probe {
            panic_at: Some(3),
            ..Probe::default()
        };
        let h = spawn_loop(config, VirtualClock::new(0), probe).unwrap();
        let control = h.control().clone();
        let (exit, task) = h.join().unwrap();
        assert!(
            matches!(exit, LoopExit::Panicked { ref message, safe_state_panicked: false }
                if message == "tick 3 exploded"),
            "{exit:?}"
        );
        assert_eq!(task.safe_calls, 1);
        assert_eq!(control.phase(), LoopPhase::Panicked);
        assert_eq!(control.heartbeat(), 3);
    }

    #[test]
    fn required_realtime_refused_does_not_run() {
        let config = LoopConfig {
            period_ns: 100_000,
            rt: RtConfig {
                fifo_priority: Some(0), // always refused: out of range
                ..RtConfig::none()
            },
            policy: RtPolicy::Require,
            thread_name: "rt-test".into(),
            ..LoopConfig::default()
        };
        match spawn_loop(config, VirtualClock::new(0), Probe::default()) {
            Err(SpawnError::NotRealtime { report }) => {
                assert!(!report.all_granted());
            }
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("the loop must not start"),
        }
    }

    #[test]
    fn zero_period_is_an_error() {
        let config = LoopConfig {
            period_ns: 0,
            ..LoopConfig::default()
        };
        assert!(matches!(
            spawn_loop(config, VirtualClock::new(0), Probe::default()),
            Err(SpawnError::Period(_))
        ));
    }
}
