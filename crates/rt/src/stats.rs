//! Latency statistics that the RT thread records without allocating or locking, and that a
//! non-RT thread reads live.
//!
//! A [`Histogram`] has fixed log-linear buckets: exact below 256 ns, then 128 buckets per
//! power of two, so a bucket is at most 1/128 (0.78 %) of its values wide, up to 2^27 ns
//! (134 ms); longer samples go to one overflow bucket (the maximum stays exact). The counters
//! are atomics written by exactly one writer (the type system enforces it: the writer half
//! is not `Clone` and records through `&mut self`), so a record is a handful of plain loads
//! and stores, and any number of readers take snapshots without locks.
//!
//! A snapshot taken while the writer records may straddle a few samples; each counter in it
//! is a value the counter really had.

use std::sync::atomic::{
    AtomicU64,
    Ordering::{Acquire, Relaxed, Release},
};
use std::sync::Arc;

use selfsense_telemetry::timing::{LatencySummary, LoopTiming};

use crate::pacer::TickInfo;

const SUB_BITS: u32 = 7;
const SUB: usize = 1 << SUB_BITS; // 128 sub-buckets per power of two
const LINEAR: usize = 2 * SUB; // 0..256 ns exact
const TOP_EXP: u32 = 27; // buckets end at 2^27 ns
/// Number of buckets, the overflow bucket included.
pub const BUCKETS: usize = LINEAR + (TOP_EXP as usize - (SUB_BITS as usize + 1)) * SUB + 1;
const OVERFLOW: usize = BUCKETS - 1;

/// The bucket holding `v` ns.
pub fn bucket_of(v: u64) -> usize {
    if v < LINEAR as u64 {
        return v as usize;
    }
    let e = 63 - v.leading_zeros(); // v in [2^e, 2^(e+1)), e >= 8
    if e >= TOP_EXP {
        return OVERFLOW;
    }
    let sub = ((v >> (e - SUB_BITS)) as usize) & (SUB - 1);
    LINEAR + (e - (SUB_BITS + 1)) as usize * SUB + sub
}

/// The smallest and largest value of a bucket, ns (inclusive). The overflow bucket reports
/// `[2^27, u64::MAX]`.
pub fn bucket_range(i: usize) -> (u64, u64) {
    if i < LINEAR {
        return (i as u64, i as u64);
    }
    if i >= OVERFLOW {
        return (1 << TOP_EXP, u64::MAX);
    }
    let j = i - LINEAR;
    let e = (j / SUB) as u32 + SUB_BITS + 1;
    let sub = (j % SUB) as u64;
    let width = 1u64 << (e - SUB_BITS);
    let lo = (SUB as u64 + sub) * width;
    (lo, lo + width - 1)
}

/// Fixed-size histogram of nanosecond samples (about 21 KiB).
pub struct Histogram {
    buckets: Box<[AtomicU64]>,
    count: AtomicU64,
    sum: AtomicU64,
    min: AtomicU64,
    max: AtomicU64,
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Histogram")
            .field("summary", &self.summary())
            .finish()
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// An empty histogram. Allocates once. RT-safe: no.
    pub fn new() -> Self {
        Self {
            buckets: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum: AtomicU64::new(0),
            min: AtomicU64::new(u64::MAX),
            max: AtomicU64::new(0),
        }
    }

    /// Record one sample. Only one thread may call this (see [`HistogramWriter`]).
    fn record_single_writer(&self, v: u64) {
        let b = &self.buckets[bucket_of(v)];
        b.store(b.load(Relaxed) + 1, Relaxed);
        self.count.store(self.count.load(Relaxed) + 1, Relaxed);
        self.sum
            .store(self.sum.load(Relaxed).saturating_add(v), Relaxed);
        if v < self.min.load(Relaxed) {
            self.min.store(v, Relaxed);
        }
        if v > self.max.load(Relaxed) {
            self.max.store(v, Relaxed);
        }
    }

    /// Count in bucket `i`.
    pub fn bucket_count(&self, i: usize) -> u64 {
        self.buckets.get(i).map_or(0, |b| b.load(Relaxed))
    }

    /// The non-empty buckets as `[lowest ns, highest ns, count]`, in increasing order (the
    /// overflow bucket's highest is `u64::MAX`). Two snapshots taken apart give, bucket by
    /// bucket, the distribution of the samples recorded between them: how `scripts/soak.sh`
    /// compares the lateness during a client flood with the lateness outside it.
    /// Allocates: for the non-RT side only.
    pub fn nonzero_buckets(&self) -> Vec<[u64; 3]> {
        self.buckets
            .iter()
            .enumerate()
            .filter_map(|(i, b)| {
                let n = b.load(Relaxed);
                (n > 0).then(|| {
                    let (lo, hi) = bucket_range(i);
                    [lo, hi, n]
                })
            })
            .collect()
    }

    /// Min, percentiles, max, mean. Reads every bucket once (no allocation).
    /// RT-safe: yes, but it reads 2.7 k counters: meant for the non-RT side.
    pub fn summary(&self) -> LatencySummary {
        let max = self.max.load(Relaxed);
        let min = self.min.load(Relaxed);
        let sum = self.sum.load(Relaxed);
        let mut total = 0u64;
        for b in self.buckets.iter() {
            total += b.load(Relaxed);
        }
        if total == 0 {
            return LatencySummary::default();
        }
        let ranks =
            [0.5, 0.99, 0.999, 0.9999].map(|q: f64| ((q * total as f64).ceil() as u64).max(1));
        let mut out = [0u64; 4];
        let mut next = 0;
        let mut cum = 0u64;
        for (i, b) in self.buckets.iter().enumerate() {
            cum += b.load(Relaxed);
            while next < 4 && cum >= ranks[next] {
                out[next] = bucket_range(i).1.min(max);
                next += 1;
            }
            if next == 4 {
                break;
            }
        }
        // A writer racing the reader may leave the last ranks unreached: use the maximum.
        for o in out.iter_mut().skip(next) {
            *o = max;
        }
        LatencySummary {
            count: total,
            min_ns: if min == u64::MAX { 0 } else { min },
            p50_ns: out[0],
            p99_ns: out[1],
            p999_ns: out[2],
            p9999_ns: out[3],
            max_ns: max,
            mean_ns: sum as f64 / self.count.load(Relaxed).max(1) as f64,
        }
    }
}

/// The one writer of a histogram. `Send`, not `Clone`. RT-safe: every method.
pub struct HistogramWriter {
    h: Arc<Histogram>,
}

/// A reader of a histogram: `Clone`, any thread.
#[derive(Clone)]
pub struct HistogramReader {
    h: Arc<Histogram>,
}

/// A histogram split into its writer and a reader. Allocates once. RT-safe: no.
pub fn histogram() -> (HistogramWriter, HistogramReader) {
    let h = Arc::new(Histogram::new());
    (HistogramWriter { h: h.clone() }, HistogramReader { h })
}

impl HistogramWriter {
    /// Record one sample, ns. RT-safe: yes (a few relaxed loads and stores).
    pub fn record(&mut self, ns: u64) {
        self.h.record_single_writer(ns);
    }
}

impl HistogramReader {
    /// A live summary. RT-safe: yes, but meant for the non-RT side.
    pub fn summary(&self) -> LatencySummary {
        self.h.summary()
    }

    /// The histogram, to read bucket counts.
    pub fn histogram(&self) -> &Histogram {
        &self.h
    }
}

struct Shared {
    period_ns: u64,
    lateness: Histogram,
    compute: Histogram,
    ticks: AtomicU64,
    overruns: AtomicU64,
    skipped: AtomicU64,
    consecutive: AtomicU64,
    max_consecutive: AtomicU64,
    stall_ns: AtomicU64,
    stalls: AtomicU64,
    longest_stall_ns: AtomicU64,
    last_stall_ns: AtomicU64,
    last_stall_tick: AtomicU64,
}

/// A gap between two wake-ups longer than this is a stall by default, ns (10 ms: 200
/// periods at 20 kHz; the soak's worst wake-up on a loaded non-RT machine was 34 ms late).
pub const DEFAULT_STALL_NS: u64 = 10_000_000;

/// The stalls of a loop: gaps between two wake-ups longer than the threshold (the thread
/// was stopped, SIGSTOP, or starved).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Stalls {
    /// Stalls since the start.
    pub count: u64,
    /// The last one's gap, ns.
    pub last_ns: u64,
    /// The tick that ended it (its `ticks` count).
    pub last_tick: u64,
    /// The longest gap, ns.
    pub longest_ns: u64,
}

/// Records the loop's timing. One per loop, on the RT thread. RT-safe: every method.
pub struct StatsRecorder {
    s: Arc<Shared>,
}

/// Reads the loop's timing from any thread. `Clone`.
#[derive(Clone)]
pub struct StatsReader {
    s: Arc<Shared>,
}

/// The recorder and a reader of one loop's timing. Allocates once. RT-safe: no.
pub fn loop_stats(period_ns: u64) -> (StatsRecorder, StatsReader) {
    let s = Arc::new(Shared {
        period_ns,
        lateness: Histogram::new(),
        compute: Histogram::new(),
        ticks: AtomicU64::new(0),
        overruns: AtomicU64::new(0),
        skipped: AtomicU64::new(0),
        consecutive: AtomicU64::new(0),
        max_consecutive: AtomicU64::new(0),
        stall_ns: AtomicU64::new(DEFAULT_STALL_NS),
        stalls: AtomicU64::new(0),
        longest_stall_ns: AtomicU64::new(0),
        last_stall_ns: AtomicU64::new(0),
        last_stall_tick: AtomicU64::new(0),
    });
    (StatsRecorder { s: s.clone() }, StatsReader { s })
}

impl StatsRecorder {
    /// Record one tick: its wake-up lateness, its compute time, and the pacer's overrun
    /// counters. RT-safe: yes.
    pub fn record_tick(&mut self, info: &TickInfo, compute_ns: u64) {
        let s = &*self.s;
        s.lateness.record_single_writer(info.lateness_ns);
        s.compute.record_single_writer(compute_ns);
        s.ticks.store(info.ticks, Relaxed);
        s.overruns.store(info.overruns_total, Relaxed);
        s.skipped.store(info.skipped_total, Relaxed);
        s.consecutive.store(info.consecutive_overruns, Relaxed);
        if info.consecutive_overruns > s.max_consecutive.load(Relaxed) {
            s.max_consecutive.store(info.consecutive_overruns, Relaxed);
        }
        let limit = s.stall_ns.load(Relaxed);
        if limit > 0 && info.gap_ns > limit {
            s.last_stall_ns.store(info.gap_ns, Relaxed);
            s.last_stall_tick.store(info.ticks, Relaxed);
            if info.gap_ns > s.longest_stall_ns.load(Relaxed) {
                s.longest_stall_ns.store(info.gap_ns, Relaxed);
            }
            // Last: a reader that sees the count sees the values above.
            s.stalls.fetch_add(1, Release);
        }
    }

    /// A gap between two wake-ups longer than `ns` counts as a stall (0: never). RT-safe:
    /// yes; meant to be set before the loop starts.
    pub fn set_stall_threshold_ns(&mut self, ns: u64) {
        self.s.stall_ns.store(ns, Relaxed);
    }
}

impl StatsReader {
    /// A live snapshot, for `selfsense status` and the end-of-run report.
    /// RT-safe: yes, but meant for the non-RT side (reads 5.4 k counters).
    pub fn snapshot(&self) -> LoopTiming {
        let s = &*self.s;
        LoopTiming {
            period_ns: s.period_ns,
            ticks: s.ticks.load(Relaxed),
            overruns: s.overruns.load(Relaxed),
            skipped_periods: s.skipped.load(Relaxed),
            consecutive_overruns: s.consecutive.load(Relaxed),
            max_consecutive_overruns: s.max_consecutive.load(Relaxed),
            stall_threshold_ns: s.stall_ns.load(Relaxed),
            stalls: s.stalls.load(Acquire),
            longest_stall_ns: s.longest_stall_ns.load(Relaxed),
            last_stall_ns: s.last_stall_ns.load(Relaxed),
            last_stall_tick: s.last_stall_tick.load(Relaxed),
            wake_lateness: s.lateness.summary(),
            compute: s.compute.summary(),
        }
    }

    /// The stalls so far (four loads: cheap enough to poll).
    pub fn stalls(&self) -> Stalls {
        let s = &*self.s;
        Stalls {
            count: s.stalls.load(Acquire),
            last_ns: s.last_stall_ns.load(Relaxed),
            last_tick: s.last_stall_tick.load(Relaxed),
            longest_ns: s.longest_stall_ns.load(Relaxed),
        }
    }

    /// Ticks recorded so far.
    pub fn ticks(&self) -> u64 {
        self.s.ticks.load(Relaxed)
    }

    /// The wake-up lateness histogram (bucket counts: [`Histogram::nonzero_buckets`]).
    pub fn lateness(&self) -> &Histogram {
        &self.s.lateness
    }

    /// The compute-time histogram.
    pub fn compute(&self) -> &Histogram {
        &self.s.compute
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_tile_the_range_with_under_one_percent_width() {
        let mut expected_lo = 0u64;
        for i in 0..OVERFLOW {
            let (lo, hi) = bucket_range(i);
            assert_eq!(
                lo, expected_lo,
                "bucket {i} does not follow its predecessor"
            );
            assert!(hi >= lo);
            if lo >= LINEAR as u64 {
                let width = (hi - lo + 1) as f64;
                assert!(width / lo as f64 <= 1.0 / 128.0 + 1e-12, "bucket {i}");
            }
            assert_eq!(bucket_of(lo), i);
            assert_eq!(bucket_of(hi), i);
            expected_lo = hi + 1;
        }
        assert_eq!(expected_lo, 1 << TOP_EXP);
        assert!(expected_lo > 100_000_000, "must cover 100 ms");
        assert_eq!(bucket_of(1 << TOP_EXP), OVERFLOW);
        assert_eq!(bucket_of(u64::MAX), OVERFLOW);
    }

    /// Exact percentile by sorting: the independent reference.
    fn exact(sorted: &[u64], q: f64) -> u64 {
        let rank = ((q * sorted.len() as f64).ceil() as usize).max(1);
        sorted[rank - 1]
    }

    #[test]
    fn percentiles_match_sorting_within_bucket_width() {
        // A skewed, deterministic distribution: most ticks ~2 us, a tail to 5 ms.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut samples = Vec::new();
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let u = (x >> 11) as f64 / (1u64 << 53) as f64;
            let v = (1_500.0 + 1_000.0 * u.powi(3) + 5e6 * u.powi(400)) as u64;
            samples.push(v);
        }
        let (mut w, r) = histogram();
        for &s in &samples {
            w.record(s);
        }
        samples.sort_unstable();
        let sum = r.summary();
        assert_eq!(sum.count, samples.len() as u64);
        assert_eq!(sum.min_ns, samples[0]);
        assert_eq!(sum.max_ns, *samples.last().unwrap());
        for (got, q) in [
            (sum.p50_ns, 0.5),
            (sum.p99_ns, 0.99),
            (sum.p999_ns, 0.999),
            (sum.p9999_ns, 0.9999),
        ] {
            let e = exact(&samples, q);
            // Reported value is the bucket's upper edge: never below, at most 1/128 above.
            assert!(got >= e, "q {q}: {got} < exact {e}");
            assert!(
                (got - e) as f64 <= e as f64 / 128.0 + 1.0,
                "q {q}: {got} vs {e}"
            );
        }
        let mean = samples.iter().sum::<u64>() as f64 / samples.len() as f64;
        assert!((sum.mean_ns - mean).abs() < 1e-6 * mean);
    }

    #[test]
    fn empty_and_single_sample() {
        let (mut w, r) = histogram();
        assert_eq!(r.summary(), LatencySummary::default());
        w.record(123_456);
        let s = r.summary();
        assert_eq!((s.count, s.min_ns, s.max_ns), (1, 123_456, 123_456));
        // Clamped to the max, not the bucket edge.
        assert_eq!((s.p50_ns, s.p9999_ns), (123_456, 123_456));
        w.record(u64::MAX / 2);
        assert_eq!(r.histogram().bucket_count(OVERFLOW), 1);
        assert_eq!(r.summary().max_ns, u64::MAX / 2);
    }

    #[test]
    fn nonzero_buckets_difference_is_the_distribution_between_snapshots() {
        let (mut w, r) = histogram();
        for v in [10, 10, 300, 5_000] {
            w.record(v);
        }
        let before = r.histogram().nonzero_buckets();
        assert_eq!(before.len(), 3);
        assert_eq!(before[0], [10, 10, 1 + 1]);
        // 300 ns lies in a 2 ns wide bucket above the exact range, 5 us in a 32 ns one.
        assert_eq!(before[1], [300, 301, 1]);
        assert_eq!(before[2], [4_992, 5_023, 1]);
        w.record(5_010);
        w.record(u64::MAX);
        let after = r.histogram().nonzero_buckets();
        assert_eq!(after[2], [4_992, 5_023, 2]);
        assert_eq!(after[3], [1 << TOP_EXP, u64::MAX, 1]);
        let total: u64 = after.iter().map(|b| b[2]).sum();
        assert_eq!(total, r.summary().count);
    }

    #[test]
    fn loop_stats_carry_the_pacer_counters() {
        let (mut rec, rd) = loop_stats(50_000);
        let mut info = TickInfo {
            lateness_ns: 3_000,
            ticks: 1,
            ..TickInfo::default()
        };
        rec.record_tick(&info, 12_000);
        info.ticks = 2;
        info.overruns_total = 1;
        info.skipped_total = 4;
        info.consecutive_overruns = 1;
        rec.record_tick(&info, 80_000);
        info.ticks = 3;
        info.consecutive_overruns = 0;
        rec.record_tick(&info, 10_000);
        let s = rd.snapshot();
        assert_eq!(s.period_ns, 50_000);
        assert_eq!((s.ticks, s.overruns, s.skipped_periods), (3, 1, 4));
        assert_eq!((s.consecutive_overruns, s.max_consecutive_overruns), (0, 1));
        assert_eq!(s.compute.max_ns, 80_000);
        assert_eq!(s.compute.min_ns, 10_000);
        assert_eq!(s.wake_lateness.count, 3);
        assert_eq!(s.stalls, 0);
    }

    #[test]
    fn a_gap_beyond_the_threshold_is_a_stall_with_its_duration() {
        let (mut rec, rd) = loop_stats(50_000);
        rec.set_stall_threshold_ns(10_000_000);
        let mut info = TickInfo {
            ticks: 1,
            gap_ns: 50_000,
            ..TickInfo::default()
        };
        rec.record_tick(&info, 1_000);
        info.ticks = 2;
        info.gap_ns = 10_000_000; // at the threshold: not a stall
        rec.record_tick(&info, 1_000);
        assert_eq!(rd.stalls(), Stalls::default());
        info.ticks = 3;
        info.gap_ns = 2_000_000_000;
        rec.record_tick(&info, 1_000);
        info.ticks = 4;
        info.gap_ns = 20_000_000;
        rec.record_tick(&info, 1_000);
        let st = rd.stalls();
        assert_eq!(
            (st.count, st.last_ns, st.last_tick, st.longest_ns),
            (2, 20_000_000, 4, 2_000_000_000)
        );
        let s = rd.snapshot();
        assert_eq!(
            (s.stalls, s.longest_stall_ns, s.last_stall_tick),
            (2, 2_000_000_000, 4)
        );
        assert_eq!(s.stall_threshold_ns, 10_000_000);
    }
}
