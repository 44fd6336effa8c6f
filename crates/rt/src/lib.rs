//! The real-time loop machinery of selfsense: generic, no maths.
//! Workspace crates it depends on: `proto` only (status types). Runs on the RT thread:
//! [`runner::run_loop`] is the loop, with the pacer, the statistics and the rings' RT ends.
//!
//! - [`setup`]: SCHED_FIFO, CPU affinity, `mlockall`, pre-faulted stack, with a typed report
//!   of what was granted and refused; [`kernel`]: is this PREEMPT_RT?
//! - [`clock`], [`pacer`]: absolute-time pacing on `CLOCK_MONOTONIC` (or a virtual clock for
//!   the offline simulator), overruns counted and missed periods skipped.
//! - [`stats`]: lock-free, allocation-free latency histograms readable live.
//! - [`ring`]: the wait-free telemetry ring (RT -> non-RT, with drop counting) and command
//!   mailbox (non-RT -> RT).
//! - [`runner`]: the loop itself, with panic containment, safe state and heartbeat.
//!
//! # What is RT-safe
//! Every method documents `RT-safe: yes/no`. "Yes" means: no allocation or deallocation, no
//! lock, no syscall except the clock's (`clock_gettime` through the vDSO, and
//! `clock_nanosleep`). Everything the tick path calls ([`pacer::Pacer::wait`],
//! [`stats::StatsRecorder::record_tick`], [`ring::TelemetryProducer::push`],
//! [`ring::CommandReceiver::try_recv`], [`runner::run_loop`]) is RT-safe; a test binary with
//! a counting allocator checks it over 100 000 ticks. Constructors allocate once and are not.
//!
//! # Example: the daemon's wiring
//! ```
//! use selfsense_rt::{clock::VirtualClock, pacer::{Pacer, TickInfo}, ring, runner, stats};
//! use selfsense_rt::runner::{run_loop, FnTask, LoopControl, TickControl};
//!
//! #[derive(Clone, Copy)]
//! struct Frame { tick: u64, dropped_before: u64 }
//! enum Cmd { Stop }
//!
//! let (mut telemetry, mut frames) = ring::telemetry_ring::<Frame>(1024);
//! let (mut commands, mut mailbox) = ring::command_mailbox::<Cmd>(16);
//! let task = FnTask::new(
//!     (telemetry, mailbox),
//!     |(telemetry, mailbox), info: &TickInfo| {
//!         let mut stop = false;
//!         mailbox.drain(4, |c| match c { Cmd::Stop => stop = true });
//!         // ... HAL exchange, observer, controller ...
//!         let _ = telemetry.push_stamped(|d| Frame { tick: info.index, dropped_before: d });
//!         if stop { TickControl::Stop } else { TickControl::Continue }
//!     },
//!     |_| { /* HAL safe_state: 0 V */ },
//! );
//! commands.send(Cmd::Stop).ok();
//! // The offline simulator runs the loop on a virtual clock, on this thread; the daemon
//! // calls `runner::spawn_loop(LoopConfig::default(), MonotonicClock::new(), task)`.
//! let mut pacer = Pacer::new(VirtualClock::new(0), 50_000).unwrap();
//! let (mut rec, timing) = stats::loop_stats(50_000);
//! let mut task = task;
//! let exit = run_loop(&mut pacer, &mut task, &mut rec, &LoopControl::new());
//! assert_eq!(exit, runner::LoopExit::Stopped);
//! assert_eq!(frames.pop().unwrap().tick, 0);
//! assert_eq!(timing.snapshot().ticks, 1);
//! ```
#![forbid(unsafe_code)]

pub mod clock;
pub mod kernel;
pub mod pacer;
pub mod ring;
pub mod runner;
pub mod setup;
pub mod stats;

pub use clock::{Clock, MonotonicClock, VirtualClock};
pub use pacer::{Pacer, TickInfo, DEFAULT_PERIOD_NS};
pub use runner::{spawn_loop, LoopConfig, LoopExit, RtPolicy, Task, TickControl};
pub use setup::{RtConfig, SetupReport};
