//! The live scope's buckets, made on the logger thread (normal priority, never the RT
//! thread): every frame the loop pushed into the telemetry ring goes through
//! [`ScopeSubscriber::feed`], which keeps, per channel and bucket of `bucket_ticks` ticks,
//! the minimum and the maximum of each signal, the last mode and the OR of the events. About
//! every [`BATCH_SECONDS`] of loop time the batch is offered to the subscriber's client
//! thread through a bounded queue ([`QUEUE_BATCHES`]); when that queue is full the batch is
//! dropped and counted (`batches_dropped` of the next batch). The logger never waits on a
//! subscriber, so a slow scope cannot make the loop drop telemetry.
//!
//! Memory is bounded: a batch holds at most [`MAX_BATCH_BUCKETS`] buckets, a queue at most
//! [`QUEUE_BATCHES`] batches, and there is at most one subscription per client
//! (`daemon.max_clients`).

use std::io::Write;
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};

use selfsense_proto::status::WatchFrame;
use selfsense_proto::ServerMessage;

use selfsense_proto::scope::{
    MinMax, ScopeBatch, ScopeChannel, BATCH_SECONDS, MAX_BATCH_BUCKETS, QUEUE_BATCHES,
};
use selfsense_telemetry::{Frame, Mode};

/// One signal's extrema in the open bucket.
#[derive(Debug, Clone, Copy)]
struct Extrema {
    min: f64,
    max: f64,
}

impl Extrema {
    const EMPTY: Extrema = Extrema {
        min: f64::NAN,
        max: f64::NAN,
    };

    /// Takes `v` in; NaN (no reference, no truth) is skipped.
    fn take(&mut self, v: f64) {
        if v.is_nan() {
            return;
        }
        // f64::min/max return the other operand when one is NaN: the first value sets both.
        self.min = self.min.min(v);
        self.max = self.max.max(v);
    }

    fn close_into(self, m: &mut MinMax) {
        m.push(self.min, self.max);
    }
}

/// One channel's open bucket.
#[derive(Debug, Clone, Copy)]
struct Open {
    seen: bool,
    mode: Mode,
    events: u32,
    signals: [Extrema; 7],
}

impl Open {
    const EMPTY: Open = Open {
        seen: false,
        mode: Mode::Off,
        events: 0,
        signals: [Extrema::EMPTY; 7],
    };

    fn take(&mut self, f: &Frame) {
        self.seen = true;
        self.mode = f.mode;
        self.events |= f.events;
        // Each reference only in the mode that follows it.
        let y_ref = if f.mode == Mode::Control {
            f.y_ref_m
        } else {
            f64::NAN
        };
        let f_ref = if f.mode == Mode::Force {
            f.f_ref_n
        } else {
            f64::NAN
        };
        for (s, v) in self.signals.iter_mut().zip([
            y_ref, f_ref, f.y_hat_m, f.f_hat_n, f.u_v, f.y_true_m, f.f_true_n,
        ]) {
            s.take(v);
        }
    }
}

/// A `scope` subscriber: its open bucket, its batch under construction and its queue.
pub struct ScopeSubscriber {
    bucket_ticks: u64,
    period_s: f64,
    /// Buckets per batch: [`BATCH_SECONDS`] of loop time, at most [`MAX_BATCH_BUCKETS`].
    per_batch: u32,
    tx: SyncSender<ScopeBatch>,
    /// The open bucket's index (`tick / bucket_ticks`), `None` before the first frame.
    bucket: Option<u64>,
    open: Vec<Open>,
    batch: Option<ScopeBatch>,
    frames_dropped: u64,
    batches_dropped: u64,
}

impl ScopeSubscriber {
    /// The queue length a subscriber's channel must have (`sync_channel(QUEUE)`).
    pub const QUEUE: usize = QUEUE_BATCHES;

    /// A subscriber of `channels` channels, buckets of `bucket_ticks` (>= 1) ticks of
    /// `period_s` each, batches to `tx`.
    pub fn new(
        channels: usize,
        bucket_ticks: u32,
        period_s: f64,
        tx: SyncSender<ScopeBatch>,
    ) -> Self {
        let bucket_ticks = u64::from(bucket_ticks.max(1));
        let bucket_s = bucket_ticks as f64 * period_s;
        let per_batch = if bucket_s > 0.0 {
            (BATCH_SECONDS / bucket_s * (1.0 - 1e-9))
                .ceil()
                .clamp(1.0, MAX_BATCH_BUCKETS as f64) as u32
        } else {
            1
        };
        Self {
            bucket_ticks,
            period_s,
            per_batch,
            tx,
            bucket: None,
            open: vec![Open::EMPTY; channels],
            batch: None,
            frames_dropped: 0,
            batches_dropped: 0,
        }
    }

    /// Takes one frame in (frames come tick by tick, channel by channel, as the loop pushed
    /// them). Returns false once the subscriber has gone (its receiver dropped): the logger
    /// then forgets it.
    pub fn feed(&mut self, f: &Frame) -> bool {
        let index = f.tick / self.bucket_ticks;
        let mut alive = true;
        match self.bucket {
            Some(b) if b == index => {}
            Some(b) => {
                self.close_bucket(b);
                // A batch holds consecutive buckets only: a gap (ticks the loop skipped or
                // dropped) or a full batch sends it.
                let full = self
                    .batch
                    .as_ref()
                    .is_some_and(|x| x.buckets >= self.per_batch);
                if index != b + 1 || full {
                    alive = self.send();
                }
                self.bucket = Some(index);
            }
            // The first bucket starts with the first frame of a bucket's first tick: a
            // subscriber never sees a bucket it joined half-way.
            None if index * self.bucket_ticks == f.tick && f.channel == 0 => {
                self.bucket = Some(index)
            }
            None => return true,
        }
        self.frames_dropped += u64::from(f.dropped);
        if let Some(o) = self.open.get_mut(usize::from(f.channel)) {
            o.take(f);
        }
        alive
    }

    /// Closes bucket `b` into the batch.
    fn close_bucket(&mut self, b: u64) {
        let first_tick = b * self.bucket_ticks;
        let bucket_ticks = self.bucket_ticks as u32;
        let t0_s = first_tick as f64 * self.period_s;
        let channels = self.open.len();
        let batch = self.batch.get_or_insert_with(|| ScopeBatch {
            first_tick,
            bucket_ticks,
            t0_s,
            buckets: 0,
            channels: (0..channels).map(|c| ScopeChannel::new(c as u8)).collect(),
            frames_dropped: 0,
            batches_dropped: 0,
        });
        for (o, ch) in self.open.iter_mut().zip(batch.channels.iter_mut()) {
            ch.push_bucket(o.mode, o.events);
            let [r, fr, y, fh, u, yt, ft] = o.signals;
            r.close_into(&mut ch.y_ref_m);
            fr.close_into(&mut ch.f_ref_n);
            y.close_into(&mut ch.y_hat_m);
            fh.close_into(&mut ch.f_hat_n);
            u.close_into(&mut ch.u_v);
            yt.close_into(&mut ch.y_true_m);
            ft.close_into(&mut ch.f_true_n);
            // A channel with no frame in a bucket (dropped) keeps its last mode.
            let mode = o.mode;
            *o = Open::EMPTY;
            o.mode = mode;
        }
        batch.buckets += 1;
    }

    /// Offers the batch to the client thread (never waits); false when the subscriber has
    /// gone.
    fn send(&mut self) -> bool {
        let Some(mut batch) = self.batch.take() else {
            return true;
        };
        batch.frames_dropped = std::mem::take(&mut self.frames_dropped);
        batch.batches_dropped = self.batches_dropped;
        match self.tx.try_send(batch) {
            Ok(()) => {
                self.batches_dropped = 0;
                true
            }
            Err(TrySendError::Full(_)) => {
                self.batches_dropped += 1;
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }
}

/// A client's stream subscription: `watch` frames or `scope` batches (one at a time; a new
/// one replaces the old, `rate_hz` or `bucket_ticks` 0 ends it).
pub enum Subscription {
    /// Decimated frames (`watch`).
    Watch(Receiver<WatchFrame>),
    /// Buckets of every tick's extrema (`scope`).
    Scope(Receiver<ScopeBatch>),
}

impl Subscription {
    /// Writes every queued message to `out` as lines: `Ok(true)` while the subscription lasts,
    /// `Ok(false)` once the logger has ended it, `Err` when writing failed (the client is
    /// gone or does not read).
    pub fn drain(&self, out: &mut impl Write) -> std::io::Result<bool> {
        fn each<T>(
            rx: &Receiver<T>,
            out: &mut impl Write,
            wrap: impl Fn(T) -> ServerMessage,
        ) -> std::io::Result<bool> {
            loop {
                match rx.try_recv() {
                    Ok(m) => out.write_all(wrap(m).encode_line().as_bytes())?,
                    Err(mpsc::TryRecvError::Empty) => return Ok(true),
                    Err(mpsc::TryRecvError::Disconnected) => return Ok(false),
                }
            }
        }
        match self {
            Subscription::Watch(rx) => each(rx, out, ServerMessage::Frame),
            Subscription::Scope(rx) => each(rx, out, |b| ServerMessage::Scope(Box::new(b))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    fn frame(tick: u64, channel: u8, y: f64) -> Frame {
        Frame {
            tick,
            t_s: tick as f64 * 50e-6,
            channel,
            mode: Mode::Observe,
            y_hat_m: y,
            ..Frame::EMPTY
        }
    }

    #[test]
    fn every_ticks_extrema_reach_the_bucket_and_batches_are_consecutive() {
        let (tx, rx) = mpsc::sync_channel(QUEUE_BATCHES);
        let mut s = ScopeSubscriber::new(2, 20, 50e-6, tx);
        // 581 Hz at 20 kHz: the extremes fall on single ticks.
        for tick in 0..4000u64 {
            let y = (2.0 * std::f64::consts::PI * 581.0 * tick as f64 * 50e-6).sin();
            assert!(s.feed(&frame(tick, 0, y)));
            assert!(s.feed(&frame(tick, 1, -y)));
        }
        let batches: Vec<ScopeBatch> = rx.try_iter().collect();
        // 20 ms of 1 ms buckets per batch: 199 buckets closed, 9 full batches sent.
        assert_eq!(batches.len(), 9);
        let mut next = 0;
        for b in &batches {
            assert_eq!(b.first_tick, next);
            assert_eq!(b.buckets, 20);
            assert!(b.channels.iter().all(|c| c.is_consistent(20)));
            assert!((b.t0_s - b.first_tick as f64 * 50e-6).abs() < 1e-12);
            next += 20 * 20;
            for (i, mx) in b.channels[0].y_hat_m.max.iter().enumerate() {
                let t0 = b.first_tick + i as u64 * 20;
                let want = (t0..t0 + 20)
                    .map(|k| (2.0 * std::f64::consts::PI * 581.0 * k as f64 * 50e-6).sin())
                    .fold(f64::NEG_INFINITY, f64::max);
                assert_eq!(*mx, want);
                assert_eq!(b.channels[1].y_hat_m.min[i], -want);
            }
            // Observe mode: no displacement reference; the EMPTY frame has no truth.
            assert!(b.channels[0].y_ref_m.min.iter().all(|v| v.is_nan()));
            assert!(b.channels[0].y_true_m.max.iter().all(|v| v.is_nan()));
        }
    }

    #[test]
    fn a_full_queue_drops_batches_and_counts_them_never_blocks() {
        let (tx, rx) = mpsc::sync_channel(2);
        let mut s = ScopeSubscriber::new(1, 20, 50e-6, tx);
        // 5 batches' worth with nobody reading: 2 queued, the others dropped and counted.
        for tick in 0..(5 * 400 + 20) {
            assert!(s.feed(&frame(tick, 0, 0.0)));
        }
        assert_eq!(rx.try_iter().count(), 2);
        for tick in (5 * 400 + 20)..(7 * 400 + 40) {
            s.feed(&frame(tick, 0, 0.0));
        }
        let b: Vec<ScopeBatch> = rx.try_iter().collect();
        assert_eq!(b[0].batches_dropped, 3);
        drop(rx);
        let alive = (7 * 400 + 40..9 * 400 + 40).all(|tick| s.feed(&frame(tick, 0, 0.0)));
        assert!(!alive, "a subscriber whose receiver is gone is forgotten");
    }

    #[test]
    fn a_gap_starts_a_new_batch_and_dropped_frames_are_counted() {
        let (tx, rx) = mpsc::sync_channel(QUEUE_BATCHES);
        let mut s = ScopeSubscriber::new(1, 10, 50e-6, tx);
        // Joined half-way through a bucket: that bucket is skipped.
        for tick in 5..35 {
            s.feed(&frame(tick, 0, 1.0));
        }
        let mut f = frame(100, 0, 2.0);
        f.dropped = 65;
        s.feed(&f);
        let b: Vec<ScopeBatch> = rx.try_iter().collect();
        assert_eq!(b.len(), 1);
        assert_eq!((b[0].first_tick, b[0].buckets), (10, 3));
        assert_eq!(b[0].frames_dropped, 0);
        for tick in 101..600 {
            s.feed(&frame(tick, 0, 2.0));
        }
        let b: Vec<ScopeBatch> = rx.try_iter().collect();
        assert_eq!(b[0].first_tick, 100);
        assert_eq!(b[0].frames_dropped, 65);
    }
}
