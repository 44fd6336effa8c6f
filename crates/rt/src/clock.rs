//! Time sources for the loop: the real monotonic clock, and a virtual clock for the offline
//! simulator. The same loop code runs on both through the [`Clock`] trait.

use nix::errno::Errno;
use nix::sys::time::TimeSpec;
use nix::time::{clock_gettime, clock_nanosleep, ClockId, ClockNanosleepFlags};

/// A clock failed (the sleep or the read returned an error other than EINTR).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{op} failed: errno {errno}")]
pub struct ClockError {
    /// Which call: "clock_nanosleep" or "clock_gettime".
    pub op: &'static str,
    /// The errno.
    pub errno: i32,
}

/// A time line in nanoseconds, with absolute sleeps.
///
/// For implementers: both methods are called every tick and must be RT-safe (no allocation,
/// no lock; the only syscalls allowed are the clock's own).
pub trait Clock {
    /// The current time, ns. RT-safe: yes.
    fn now_ns(&mut self) -> u64;

    /// Return once `now_ns() >= deadline_ns` (at once if already past). RT-safe: yes.
    fn sleep_until_ns(&mut self, deadline_ns: u64) -> Result<(), ClockError>;
}

impl<C: Clock + ?Sized> Clock for &mut C {
    fn now_ns(&mut self) -> u64 {
        (**self).now_ns()
    }

    fn sleep_until_ns(&mut self, deadline_ns: u64) -> Result<(), ClockError> {
        (**self).sleep_until_ns(deadline_ns)
    }
}

/// `CLOCK_MONOTONIC`, read with `clock_gettime` (vDSO, no syscall) and slept on with
/// `clock_nanosleep(TIMER_ABSTIME)`, so that sleeps never accumulate drift.
#[derive(Debug, Default, Clone)]
pub struct MonotonicClock {
    last_ns: u64,
}

impl MonotonicClock {
    /// The clock.
    pub fn new() -> Self {
        Self::default()
    }
}

fn to_ns(t: TimeSpec) -> u64 {
    (t.tv_sec() as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(t.tv_nsec() as u64)
}

impl Clock for MonotonicClock {
    /// RT-safe: yes. `CLOCK_MONOTONIC` cannot fail on Linux; if it ever did, the last value
    /// read is returned.
    fn now_ns(&mut self) -> u64 {
        if let Ok(t) = clock_gettime(ClockId::CLOCK_MONOTONIC) {
            self.last_ns = to_ns(t);
        }
        self.last_ns
    }

    /// RT-safe: yes (one `clock_nanosleep`, retried on EINTR).
    fn sleep_until_ns(&mut self, deadline_ns: u64) -> Result<(), ClockError> {
        let ts = TimeSpec::new(
            (deadline_ns / 1_000_000_000) as _,
            (deadline_ns % 1_000_000_000) as _,
        );
        loop {
            match clock_nanosleep(
                ClockId::CLOCK_MONOTONIC,
                ClockNanosleepFlags::TIMER_ABSTIME,
                &ts,
            ) {
                Ok(_) => return Ok(()),
                Err(Errno::EINTR) => continue,
                Err(e) => {
                    return Err(ClockError {
                        op: "clock_nanosleep",
                        errno: e as i32,
                    })
                }
            }
        }
    }
}

/// A clock that never sleeps: a sleep jumps the time to the deadline. The loop then runs as
/// fast as the CPU allows, and time advances by exactly one period per tick (offline
/// simulation, tests). [`VirtualClock::advance_ns`] simulates time spent computing.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct VirtualClock {
    now_ns: u64,
}

impl VirtualClock {
    /// A clock at time `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self { now_ns: start_ns }
    }

    /// Let `ns` pass (a tick that computes for `ns`). RT-safe: yes.
    pub fn advance_ns(&mut self, ns: u64) {
        self.now_ns = self.now_ns.saturating_add(ns);
    }
}

impl Clock for VirtualClock {
    /// RT-safe: yes.
    fn now_ns(&mut self) -> u64 {
        self.now_ns
    }

    /// RT-safe: yes (no sleep).
    fn sleep_until_ns(&mut self, deadline_ns: u64) -> Result<(), ClockError> {
        self.now_ns = self.now_ns.max(deadline_ns);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_sleep_jumps_forward_never_back() {
        let mut c = VirtualClock::new(100);
        c.sleep_until_ns(50).unwrap();
        assert_eq!(c.now_ns(), 100);
        c.sleep_until_ns(250).unwrap();
        assert_eq!(c.now_ns(), 250);
        c.advance_ns(7);
        assert_eq!(c.now_ns(), 257);
    }

    #[test]
    fn monotonic_sleep_returns_after_the_deadline() {
        let mut c = MonotonicClock::new();
        let t0 = c.now_ns();
        assert!(t0 > 0);
        let deadline = t0 + 200_000;
        c.sleep_until_ns(deadline).unwrap();
        // An absolute sleep never returns early: this is ordering, not timing.
        assert!(c.now_ns() >= deadline);
        // A deadline in the past returns at once without error.
        c.sleep_until_ns(t0).unwrap();
    }
}
