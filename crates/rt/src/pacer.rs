//! Absolute-time pacing: one tick per period, on period boundaries of a fixed origin.
//!
//! Tick `k` is due at `origin + k * period`. [`Pacer::wait`] sleeps until the next due
//! boundary and says how late the wake-up was. When a tick ends after the next boundary
//! (an overrun), the pacer counts it and skips every missed period: the next tick is at the
//! first boundary still in the future. It never runs missed ticks in a burst.

use crate::clock::{Clock, ClockError};

/// The 20 kHz default period, ns.
pub const DEFAULT_PERIOD_NS: u64 = 50_000;

/// What one tick is told about its timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickInfo {
    /// Period number since the origin (jumps when periods are skipped).
    pub index: u64,
    /// When this tick was due, ns.
    pub deadline_ns: u64,
    /// When the thread woke, ns.
    pub woke_ns: u64,
    /// `woke_ns - deadline_ns`.
    pub lateness_ns: u64,
    /// The period, ns.
    pub period_ns: u64,
    /// Periods skipped just before this tick (0 unless the previous tick overran).
    pub skipped_periods: u64,
    /// The previous tick overran (ended after this tick's original deadline).
    pub overran: bool,
    /// Overruns in a row, including the one just before this tick (0 after a tick in time).
    pub consecutive_overruns: u64,
    /// Overruns since the start.
    pub overruns_total: u64,
    /// Periods skipped since the start.
    pub skipped_total: u64,
    /// Ticks run, this one included.
    pub ticks: u64,
    /// Time since the previous tick woke, ns (0 on the first tick): about one period
    /// normally, far more after the thread was stopped (SIGSTOP) or starved of CPU, whether
    /// the stop fell in the sleep (a late wake-up) or in a tick (skipped periods).
    pub gap_ns: u64,
}

impl TickInfo {
    /// Loop time of this tick, s: `index * period`.
    pub fn time_s(&self) -> f64 {
        self.index as f64 * self.period_ns as f64 * 1e-9
    }
}

/// The period was 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the loop period must be above 0 ns")]
pub struct ZeroPeriod;

/// Sleeps from tick to tick. All bookkeeping is a few integer operations: RT-safe.
#[derive(Debug, Clone)]
pub struct Pacer<C> {
    clock: C,
    period_ns: u64,
    origin_ns: u64,
    next_index: u64,
    started: bool,
    ticks: u64,
    overruns: u64,
    skipped: u64,
    consecutive: u64,
    max_consecutive: u64,
    prev_woke_ns: u64,
}

impl<C: Clock> Pacer<C> {
    /// A pacer with this period. RT-safe: yes (nothing is read until the first tick).
    pub fn new(clock: C, period_ns: u64) -> Result<Self, ZeroPeriod> {
        if period_ns == 0 {
            return Err(ZeroPeriod);
        }
        Ok(Self {
            clock,
            period_ns,
            origin_ns: 0,
            next_index: 0,
            started: false,
            ticks: 0,
            overruns: 0,
            skipped: 0,
            consecutive: 0,
            max_consecutive: 0,
            prev_woke_ns: 0,
        })
    }

    /// Fix the origin: tick 0 is due one period from now. Called by the first
    /// [`Pacer::wait`] if not before. RT-safe: yes.
    pub fn start(&mut self) {
        self.origin_ns = self.clock.now_ns().saturating_add(self.period_ns);
        self.next_index = 0;
        self.started = true;
    }

    /// Sleep until the next tick is due and describe it. RT-safe: yes (one clock read, one
    /// absolute sleep, one clock read).
    pub fn wait(&mut self) -> Result<TickInfo, ClockError> {
        if !self.started {
            self.start();
        }
        let now = self.clock.now_ns();
        let mut deadline = self.deadline_of(self.next_index);
        let mut skipped_now = 0;
        let mut overran = false;
        if now > deadline {
            // First boundary strictly after `now`.
            let k = (now - self.origin_ns) / self.period_ns + 1;
            skipped_now = k - self.next_index;
            self.next_index = k;
            deadline = self.deadline_of(k);
            // Before the first tick there is no tick that overran: just realign.
            if self.ticks > 0 {
                overran = true;
                self.overruns += 1;
                self.skipped += skipped_now;
                self.consecutive += 1;
                self.max_consecutive = self.max_consecutive.max(self.consecutive);
            } else {
                skipped_now = 0;
            }
        } else {
            self.consecutive = 0;
        }
        self.clock.sleep_until_ns(deadline)?;
        let woke = self.clock.now_ns();
        let gap_ns = if self.ticks > 0 {
            woke.saturating_sub(self.prev_woke_ns)
        } else {
            0
        };
        self.prev_woke_ns = woke;
        let index = self.next_index;
        self.next_index += 1;
        self.ticks += 1;
        Ok(TickInfo {
            index,
            deadline_ns: deadline,
            woke_ns: woke,
            lateness_ns: woke.saturating_sub(deadline),
            period_ns: self.period_ns,
            skipped_periods: skipped_now,
            overran,
            consecutive_overruns: self.consecutive,
            overruns_total: self.overruns,
            skipped_total: self.skipped,
            ticks: self.ticks,
            gap_ns,
        })
    }

    fn deadline_of(&self, index: u64) -> u64 {
        self.origin_ns
            .saturating_add(index.saturating_mul(self.period_ns))
    }

    /// The current time on the pacer's clock. RT-safe: yes.
    pub fn now_ns(&mut self) -> u64 {
        self.clock.now_ns()
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Overruns since the start.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Periods skipped since the start.
    pub fn skipped_periods(&self) -> u64 {
        self.skipped
    }

    /// The longest run of consecutive overruns.
    pub fn max_consecutive_overruns(&self) -> u64 {
        self.max_consecutive
    }

    /// The clock (e.g. to advance a [`crate::clock::VirtualClock`]).
    pub fn clock_mut(&mut self) -> &mut C {
        &mut self.clock
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::VirtualClock;

    #[test]
    fn zero_period_is_refused() {
        assert_eq!(Pacer::new(VirtualClock::new(0), 0).unwrap_err(), ZeroPeriod);
    }

    #[test]
    fn ticks_land_on_period_boundaries() {
        let mut p = Pacer::new(VirtualClock::new(1_000), 50_000).unwrap();
        for k in 0..5u64 {
            // Compute for 10 us: well inside the period.
            let t = p.wait().unwrap();
            assert_eq!(t.index, k);
            assert_eq!(t.deadline_ns, 1_000 + 50_000 * (k + 1));
            assert_eq!(t.lateness_ns, 0);
            assert!(!t.overran);
            p.clock_mut().advance_ns(10_000);
        }
        assert_eq!(p.overruns(), 0);
    }

    #[test]
    fn overrun_skips_missed_periods_without_catching_up() {
        let mut p = Pacer::new(VirtualClock::new(0), 100).unwrap();
        let t0 = p.wait().unwrap(); // due at 100
        assert_eq!(t0.deadline_ns, 100);
        // Tick 0 computes for 250 ns: ends at 350, after the boundaries 200 and 300.
        p.clock_mut().advance_ns(250);
        let t = p.wait().unwrap();
        assert!(t.overran);
        assert_eq!(t.skipped_periods, 2); // 200 and 300 skipped
        assert_eq!(t.index, 3);
        assert_eq!(t.deadline_ns, 400); // first boundary after 350
        assert_eq!(t.consecutive_overruns, 1);
        // Another overrun: ends at 400 + 150 = 550 > 500.
        p.clock_mut().advance_ns(150);
        let t = p.wait().unwrap();
        assert!(t.overran);
        assert_eq!((t.index, t.deadline_ns, t.skipped_periods), (5, 600, 1));
        assert_eq!(t.consecutive_overruns, 2);
        // A tick in time resets the consecutive count, not the totals.
        p.clock_mut().advance_ns(10);
        let t = p.wait().unwrap();
        assert!(!t.overran);
        assert_eq!((t.index, t.deadline_ns), (6, 700));
        assert_eq!(t.consecutive_overruns, 0);
        assert_eq!((t.overruns_total, t.skipped_total), (2, 3));
        assert_eq!(p.max_consecutive_overruns(), 2);
        assert_eq!(t.ticks, 4);
    }

    /// Issue 13, defect 3: SIGSTOP for 2 s counted as 1 overrun and 40,000 skipped periods,
    /// with nothing saying how long the loop had stopped. The gap between wake-ups says it.
    #[test]
    fn a_stopped_loop_shows_its_gap_between_wake_ups() {
        let mut p = Pacer::new(VirtualClock::new(0), 50_000).unwrap();
        assert_eq!(p.wait().unwrap().gap_ns, 0);
        let t = p.wait().unwrap();
        assert_eq!(t.gap_ns, 50_000);
        // Stopped inside a tick for 2 s: the next wake-up is on a boundary 2 s later.
        p.clock_mut().advance_ns(2_000_000_000);
        let t = p.wait().unwrap();
        assert!(t.overran);
        assert_eq!(t.skipped_periods, 40_000);
        assert_eq!(t.gap_ns, 2_000_050_000);
        let t = p.wait().unwrap();
        assert_eq!(t.gap_ns, 50_000);
    }

    #[test]
    fn ending_exactly_on_the_boundary_is_not_an_overrun() {
        let mut p = Pacer::new(VirtualClock::new(0), 100).unwrap();
        p.wait().unwrap();
        p.clock_mut().advance_ns(100);
        let t = p.wait().unwrap();
        assert!(!t.overran);
        assert_eq!(t.index, 1);
    }

    #[test]
    fn late_start_realigns_without_counting_an_overrun() {
        let mut p = Pacer::new(VirtualClock::new(0), 100).unwrap();
        p.start(); // tick 0 due at 100
        p.clock_mut().advance_ns(1_050);
        let t = p.wait().unwrap();
        assert!(!t.overran);
        assert_eq!((t.index, t.deadline_ns, t.overruns_total), (10, 1_100, 0));
    }

    #[test]
    fn time_s_follows_the_index() {
        let mut p = Pacer::new(VirtualClock::new(0), DEFAULT_PERIOD_NS).unwrap();
        let mut last = TickInfo::default();
        for _ in 0..20_000 {
            last = p.wait().unwrap();
        }
        assert_eq!(last.index, 19_999);
        assert!((last.time_s() - 0.99995).abs() < 1e-12);
    }
}
