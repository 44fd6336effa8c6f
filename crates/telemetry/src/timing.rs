//! The real-time loop's timing statistics and grants, as the loop measures them
//! (`selfsense-rt`), the daemon reports them (`status`) and every tool prints them: one
//! type each and one text form ([`fmt::Display`]).

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::nan_as_null;

/// Summary of one latency histogram, nanoseconds. Percentiles are the upper edge of their
/// histogram bucket (relative resolution better than 1 %), never above `max_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample (0 when `count` is 0).
    pub min_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// 99.99th percentile.
    pub p9999_ns: u64,
    /// Largest sample.
    pub max_ns: u64,
    /// Mean.
    #[serde(with = "nan_as_null")]
    pub mean_ns: f64,
}

/// Timing of the real-time loop, as `selfsense status` and the end-of-run report show it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopTiming {
    /// The tick period, ns.
    pub period_ns: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that ended after the next deadline.
    pub overruns: u64,
    /// Periods skipped because of overruns (never caught up).
    pub skipped_periods: u64,
    /// Overruns in a row right now.
    pub consecutive_overruns: u64,
    /// The longest run of consecutive overruns seen.
    pub max_consecutive_overruns: u64,
    /// A gap between two wake-ups of the loop longer than this is a stall, ns (0: not
    /// counted).
    #[serde(default)]
    pub stall_threshold_ns: u64,
    /// Stalls: gaps between two wake-ups longer than `stall_threshold_ns` (the thread was
    /// stopped, SIGSTOP, or starved of CPU).
    #[serde(default)]
    pub stalls: u64,
    /// The longest stall's gap, ns.
    #[serde(default)]
    pub longest_stall_ns: u64,
    /// The last stall's gap, ns.
    #[serde(default)]
    pub last_stall_ns: u64,
    /// The tick that ended the last stall.
    #[serde(default)]
    pub last_stall_tick: u64,
    /// Wake-up lateness: actual wake time minus deadline.
    pub wake_lateness: LatencySummary,
    /// Compute time of a tick: end of the tick minus wake time.
    pub compute: LatencySummary,
}

/// What the real-time thread was granted at start-up.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RealtimeGrant {
    /// The kernel is PREEMPT_RT.
    pub preempt_rt: bool,
    /// SCHED_FIFO priority granted, if any.
    pub sched_fifo_priority: Option<u8>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` succeeded.
    pub memory_locked: bool,
    /// CPUs the thread is pinned to, if pinned.
    pub cpus: Option<Vec<usize>>,
    /// KiB of stack pre-faulted.
    pub stack_prefaulted_kib: usize,
    /// One sentence per thing asked for and refused.
    pub refusals: Vec<String>,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

impl fmt::Display for LatencySummary {
    /// `min 1.20  p50 2.10  p99 6.00  p99.9 12.00  p99.99 30.00  max 61.00 us`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "min {:>8.2}  p50 {:>8.2}  p99 {:>8.2}  p99.9 {:>8.2}  p99.99 {:>8.2}  max {:>9.2} us",
            us(self.min_ns),
            us(self.p50_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.p9999_ns),
            us(self.max_ns)
        )
    }
}

impl fmt::Display for LoopTiming {
    /// Three lines (four with stalls): counts, the stalls if any, then the wake-up lateness
    /// and the compute time.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "loop: {} ticks, period {} us, {} overruns, {} periods skipped, {} in a row now (max {})",
            self.ticks,
            self.period_ns as f64 / 1000.0,
            self.overruns,
            self.skipped_periods,
            self.consecutive_overruns,
            self.max_consecutive_overruns,
        )?;
        if self.stalls > 0 {
            write!(
                f,
                "\nSTALLS: {} (no tick for more than {} ms), the longest {:.3} s, the last {:.3} s \
                 up to tick {}",
                self.stalls,
                self.stall_threshold_ns as f64 * 1e-6,
                self.longest_stall_ns as f64 * 1e-9,
                self.last_stall_ns as f64 * 1e-9,
                self.last_stall_tick
            )?;
        }
        write!(
            f,
            "\n  {:<17} {}\n  {:<17} {}",
            "wake-up lateness", self.wake_lateness, "tick compute", self.compute
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_text_form_is_in_microseconds() {
        let s = LatencySummary {
            count: 3,
            min_ns: 1_200,
            p50_ns: 2_100,
            p99_ns: 6_000,
            p999_ns: 12_000,
            p9999_ns: 30_000,
            max_ns: 61_000,
            mean_ns: f64::NAN,
        };
        assert_eq!(
            s.to_string(),
            "min     1.20  p50     2.10  p99     6.00  p99.9    12.00  p99.99    30.00  max     61.00 us"
        );
        let t = LoopTiming {
            period_ns: 50_000,
            ticks: 7,
            wake_lateness: s,
            ..LoopTiming::default()
        };
        let text = t.to_string();
        assert!(
            text.starts_with("loop: 7 ticks, period 50 us, 0 overruns"),
            "{text}"
        );
        assert_eq!(text.lines().count(), 3);
        let stalled = LoopTiming {
            stalls: 1,
            stall_threshold_ns: 10_000_000,
            longest_stall_ns: 2_000_000_000,
            last_stall_ns: 2_000_000_000,
            last_stall_tick: 9,
            ..t
        };
        let text = stalled.to_string();
        assert!(
            text.contains("STALLS: 1 (no tick for more than 10 ms), the longest 2.000 s"),
            "{text}"
        );
        assert_eq!(text.lines().count(), 4);
    }
}
