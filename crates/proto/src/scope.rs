//! The `scope` stream: every tick's extrema, per channel, in buckets of a few ticks.
//!
//! After `{"v":1,"cmd":"scope","bucket_ticks":20}` the daemon answers
//! `{"kind":"scoping",...}` and then streams, about every [`BATCH_SECONDS`] of loop time, a
//! line `{"v":1,"scope":{...}}` holding a [`ScopeBatch`]: consecutive buckets of
//! `bucket_ticks` ticks each, and for each channel and bucket the minimum and the maximum of
//! every signal (y_ref, F_ref, y_hat, F_hat, U, the truth) over **every** tick of the bucket (a 581 Hz ringing shows as its envelope at
//! any zoom), the bucket's last mode and the OR of its event bits. Arrays are columnar (one
//! array per signal), so a batch of 20 one-millisecond buckets of two channels is about
//! 10 kB of JSON.
//!
//! Nothing is lost silently: `frames_dropped` counts the telemetry frames the loop itself
//! could not push in these buckets (the same count as the recording's `dropped` column), and
//! `batches_dropped` the batches this subscriber's bounded queue had no room for since its
//! previous batch (a slow reader loses its own buckets; the loop's telemetry is never
//! touched).
//!
//! ```
//! use selfsense_proto::scope::{ScopeBatch, ScopeChannel};
//! let mut ch = ScopeChannel::new(0);
//! ch.push_bucket(selfsense_telemetry::Mode::Control, 0);
//! ch.y_hat_m.push(1e-6, 2e-6);
//! let b = ScopeBatch { first_tick: 0, bucket_ticks: 20, t0_s: 0.0, buckets: 1,
//!     channels: vec![ch], frames_dropped: 0, batches_dropped: 0 };
//! let json = serde_json::to_string(&b).unwrap();
//! assert!(json.contains(r#""y_hat_m":{"min":[1e-6],"max":[2e-6]}"#));
//! ```

use selfsense_telemetry::Mode;
use serde::{Deserialize, Serialize};

/// The fewest ticks per bucket (0.5 ms at 20 kHz): bounds the stream's rate.
pub const MIN_BUCKET_TICKS: u32 = 10;
/// The most ticks per bucket (1 s at 20 kHz).
pub const MAX_BUCKET_TICKS: u32 = 20_000;
/// The loop time a batch spans before it is sent, s (50 batches a second).
pub const BATCH_SECONDS: f64 = 0.02;
/// The most buckets in one batch (bounds a batch's size whatever the loop rate).
pub const MAX_BATCH_BUCKETS: usize = 64;
/// The batches a subscriber's queue holds in the daemon; when it is full the next batch is
/// dropped and counted in `batches_dropped` (never the loop's telemetry).
pub const QUEUE_BATCHES: usize = 16;

/// The minimum and the maximum of one signal in each bucket (non-finite as JSON `null`:
/// no displacement reference outside control, no truth on a bench).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MinMax {
    /// Each bucket's minimum.
    #[serde(with = "nan_vec")]
    pub min: Vec<f64>,
    /// Each bucket's maximum.
    #[serde(with = "nan_vec")]
    pub max: Vec<f64>,
}

impl MinMax {
    /// Appends one bucket's extrema.
    pub fn push(&mut self, min: f64, max: f64) {
        self.min.push(min);
        self.max.push(max);
    }

    /// Buckets held.
    pub fn len(&self) -> usize {
        self.min.len()
    }

    /// No bucket held.
    pub fn is_empty(&self) -> bool {
        self.min.is_empty()
    }
}

/// One channel's buckets in a batch; every array has [`ScopeBatch::buckets`] entries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScopeChannel {
    /// Channel index.
    pub channel: u8,
    /// The mode at each bucket's last tick (`fault` included).
    pub mode: Vec<Mode>,
    /// The OR of the event bits of each bucket's ticks (`selfsense_telemetry::events`).
    pub events: Vec<u32>,
    /// Displacement reference, m (null outside control).
    pub y_ref_m: MinMax,
    /// Force reference, N (null outside force control).
    pub f_ref_n: MinMax,
    /// Estimated displacement, m.
    pub y_hat_m: MinMax,
    /// Estimated force, N.
    pub f_hat_n: MinMax,
    /// Voltage on the piezo, V.
    pub u_v: MinMax,
    /// True displacement (simulated plant; null on a bench), m.
    pub y_true_m: MinMax,
    /// True force (simulated plant; null on a bench), N.
    pub f_true_n: MinMax,
}

impl ScopeChannel {
    /// No bucket yet.
    pub fn new(channel: u8) -> Self {
        Self {
            channel,
            mode: Vec::new(),
            events: Vec::new(),
            y_ref_m: MinMax::default(),
            f_ref_n: MinMax::default(),
            y_hat_m: MinMax::default(),
            f_hat_n: MinMax::default(),
            u_v: MinMax::default(),
            y_true_m: MinMax::default(),
            f_true_n: MinMax::default(),
        }
    }

    /// Appends a bucket's mode and events (the extrema are pushed signal by signal).
    pub fn push_bucket(&mut self, mode: Mode, events: u32) {
        self.mode.push(mode);
        self.events.push(events);
    }

    /// Whether every array has `n` entries.
    pub fn is_consistent(&self, n: usize) -> bool {
        self.mode.len() == n
            && self.events.len() == n
            && [
                &self.y_ref_m,
                &self.f_ref_n,
                &self.y_hat_m,
                &self.f_hat_n,
                &self.u_v,
                &self.y_true_m,
                &self.f_true_n,
            ]
            .iter()
            .all(|m| m.min.len() == n && m.max.len() == n)
    }
}

/// Consecutive buckets of every channel, streamed after `scope`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScopeBatch {
    /// The first tick of the first bucket (a multiple of `bucket_ticks`).
    pub first_tick: u64,
    /// Ticks per bucket.
    pub bucket_ticks: u32,
    /// Loop time of `first_tick`, s.
    #[serde(with = "crate::status::nan_as_null")]
    pub t0_s: f64,
    /// Buckets in this batch (consecutive: bucket i starts at `first_tick + i * bucket_ticks`).
    pub buckets: u32,
    /// One entry per channel.
    pub channels: Vec<ScopeChannel>,
    /// Telemetry frames the loop dropped (ring full) within these buckets.
    pub frames_dropped: u64,
    /// Batches this subscriber's queue dropped since its previous batch (a slow reader).
    pub batches_dropped: u64,
}

/// Serde for `Vec<f64>` with non-finite values as `null` (read back as NaN).
pub mod nan_vec {
    use serde::ser::SerializeSeq;
    use serde::{Deserialize, Deserializer, Serializer};

    /// Finite: the number; otherwise `null`.
    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(v.len()))?;
        for x in v {
            if x.is_finite() {
                seq.serialize_element(x)?;
            } else {
                seq.serialize_element(&Option::<f64>::None)?;
            }
        }
        seq.end()
    }

    /// Numbers, NaN for `null`.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?
            .into_iter()
            .map(|x| x.unwrap_or(f64::NAN))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_round_trips_with_nan_as_null() {
        let mut ch = ScopeChannel::new(1);
        ch.push_bucket(Mode::Fault, 0x90);
        for m in [
            &mut ch.y_ref_m,
            &mut ch.f_ref_n,
            &mut ch.y_hat_m,
            &mut ch.f_hat_n,
            &mut ch.u_v,
            &mut ch.y_true_m,
        ] {
            m.push(-1.5, 2.5);
        }
        ch.f_true_n.push(f64::NAN, f64::NAN);
        assert!(ch.is_consistent(1));
        let b = ScopeBatch {
            first_tick: 40,
            bucket_ticks: 20,
            t0_s: 0.002,
            buckets: 1,
            channels: vec![ch],
            frames_dropped: 3,
            batches_dropped: 1,
        };
        let s = serde_json::to_string(&b).unwrap();
        assert!(
            s.contains(r#""f_true_n":{"min":[null],"max":[null]}"#),
            "{s}"
        );
        assert!(s.contains(r#""mode":["fault"]"#), "{s}");
        let back: ScopeBatch = serde_json::from_str(&s).unwrap();
        assert!(back.channels[0].f_true_n.min[0].is_nan());
        assert_eq!(back.channels[0].u_v, b.channels[0].u_v);
        assert_eq!(back.frames_dropped, 3);
    }
}
