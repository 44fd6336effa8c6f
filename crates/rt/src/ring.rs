//! Wait-free queues between the RT thread and the rest, built on `rtrb`.
//!
//! - Telemetry, RT -> non-RT: [`telemetry_ring`] for `T: Copy` frames. When the ring is full
//!   the RT side drops the frame and counts it; the count of frames dropped since the last
//!   successful push is there to stamp into the next frame, so the reader knows where the
//!   gaps are.
//! - Commands, non-RT -> RT: [`command_mailbox`], drained without blocking inside the tick.
//!
//! Both allocate their buffer once, at creation; every other call returns at once, with no
//! allocation, lock or syscall. Each half is `Send` and not `Sync`.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::Arc;

use rtrb::{Consumer, Producer, PushError, RingBuffer};

/// The telemetry ring was full: the frame was dropped and counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("telemetry ring full: frame dropped")]
pub struct Full;

/// The RT side of a telemetry ring.
pub struct TelemetryProducer<T> {
    tx: Producer<T>,
    pending_dropped: u64,
    total_dropped: Arc<AtomicU64>,
}

/// The non-RT side of a telemetry ring.
pub struct TelemetryConsumer<T> {
    rx: Consumer<T>,
    total_dropped: Arc<AtomicU64>,
}

/// A telemetry ring of `capacity` frames. Allocates once. RT-safe: no.
pub fn telemetry_ring<T: Copy>(capacity: usize) -> (TelemetryProducer<T>, TelemetryConsumer<T>) {
    let (tx, rx) = RingBuffer::new(capacity);
    let total = Arc::new(AtomicU64::new(0));
    (
        TelemetryProducer {
            tx,
            pending_dropped: 0,
            total_dropped: total.clone(),
        },
        TelemetryConsumer {
            rx,
            total_dropped: total,
        },
    )
}

/// A telemetry ring of `capacity` frames whose every slot has been written once with `fill`
/// (and read back), so that its pages are resident before the loop starts: without locked
/// memory the RT thread would otherwise take a page fault on each new page during the first
/// lap of the ring (13 s for 262,144 frames at 20 kHz) and the process's RSS would climb
/// over that lap. Returns the ring empty. Allocates once. RT-safe: no.
pub fn telemetry_ring_prefaulted<T: Copy>(
    capacity: usize,
    fill: T,
) -> (TelemetryProducer<T>, TelemetryConsumer<T>) {
    let (mut tx, mut rx) = telemetry_ring(capacity);
    for _ in 0..capacity {
        if tx.tx.push(fill).is_err() {
            break;
        }
    }
    while rx.rx.pop().is_ok() {}
    (tx, rx)
}

impl<T: Copy> TelemetryProducer<T> {
    /// Push a frame. When the ring is full, drop it, count it, and return [`Full`].
    /// On success the pending drop count returns to 0. RT-safe: yes (wait-free).
    pub fn push(&mut self, frame: T) -> Result<(), Full> {
        match self.tx.push(frame) {
            Ok(()) => {
                self.pending_dropped = 0;
                Ok(())
            }
            Err(PushError::Full(_)) => {
                self.count_drop();
                Err(Full)
            }
        }
    }

    /// Build a frame with the pending drop count and push it; when the ring is full the
    /// frame is not even built (the drop is counted). RT-safe: yes if `make` is.
    ///
    /// ```
    /// # use selfsense_rt::ring::telemetry_ring;
    /// #[derive(Clone, Copy)]
    /// struct Frame { tick: u64, dropped_before: u64 }
    /// let (mut tx, mut rx) = telemetry_ring::<Frame>(1);
    /// tx.push_stamped(|d| Frame { tick: 0, dropped_before: d }).unwrap();
    /// assert!(tx.push_stamped(|d| Frame { tick: 1, dropped_before: d }).is_err());
    /// rx.pop().unwrap();
    /// tx.push_stamped(|d| Frame { tick: 2, dropped_before: d }).unwrap();
    /// assert_eq!(rx.pop().unwrap().dropped_before, 1); // frame 1 was lost
    /// ```
    pub fn push_stamped(&mut self, make: impl FnOnce(u64) -> T) -> Result<(), Full> {
        if self.tx.is_full() {
            self.count_drop();
            return Err(Full);
        }
        self.push(make(self.pending_dropped))
    }

    fn count_drop(&mut self) {
        self.pending_dropped += 1;
        self.total_dropped
            .store(self.total_dropped.load(Relaxed) + 1, Relaxed);
    }

    /// Frames dropped since the last successful push: stamp it into the next frame.
    /// RT-safe: yes.
    pub fn dropped_since_last_push(&self) -> u64 {
        self.pending_dropped
    }

    /// Frames dropped since creation. RT-safe: yes.
    pub fn total_dropped(&self) -> u64 {
        self.total_dropped.load(Relaxed)
    }

    /// Free slots right now. RT-safe: yes.
    pub fn slots(&self) -> usize {
        self.tx.slots()
    }

    /// The consumer is gone. RT-safe: yes.
    pub fn is_abandoned(&self) -> bool {
        self.tx.is_abandoned()
    }
}

impl<T: Copy> TelemetryConsumer<T> {
    /// The oldest frame, if any. Wait-free.
    pub fn pop(&mut self) -> Option<T> {
        self.rx.pop().ok()
    }

    /// Frames waiting.
    pub fn len(&self) -> usize {
        self.rx.slots()
    }

    /// No frame waiting.
    pub fn is_empty(&self) -> bool {
        self.rx.is_empty()
    }

    /// Frames the producer dropped since creation.
    pub fn total_dropped(&self) -> u64 {
        self.total_dropped.load(Relaxed)
    }

    /// The producer is gone (the loop ended).
    pub fn is_abandoned(&self) -> bool {
        self.rx.is_abandoned()
    }
}

/// The mailbox was full; the command is handed back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("command mailbox full")]
pub struct MailboxFull<T>(pub T);

/// The non-RT side of a command mailbox.
pub struct CommandSender<T> {
    tx: Producer<T>,
}

/// The RT side of a command mailbox.
pub struct CommandReceiver<T> {
    rx: Consumer<T>,
}

/// A mailbox for `capacity` commands, non-RT -> RT. Allocates once. RT-safe: no.
///
/// A command that owns heap memory is freed where it is dropped: if the tick drops it, that
/// is a deallocation on the RT thread. Prefer `Copy` commands, or hand heap-owning values
/// (a waveform table) back to the non-RT side for disposal.
pub fn command_mailbox<T: Send>(capacity: usize) -> (CommandSender<T>, CommandReceiver<T>) {
    let (tx, rx) = RingBuffer::new(capacity);
    (CommandSender { tx }, CommandReceiver { rx })
}

impl<T> CommandSender<T> {
    /// Post a command; never blocks. Wait-free.
    pub fn send(&mut self, command: T) -> Result<(), MailboxFull<T>> {
        self.tx
            .push(command)
            .map_err(|PushError::Full(c)| MailboxFull(c))
    }

    /// Free slots.
    pub fn slots(&self) -> usize {
        self.tx.slots()
    }

    /// The receiver is gone (the loop ended).
    pub fn is_abandoned(&self) -> bool {
        self.tx.is_abandoned()
    }
}

impl<T> CommandReceiver<T> {
    /// The oldest command, if any. RT-safe: yes (wait-free).
    pub fn try_recv(&mut self) -> Option<T> {
        self.rx.pop().ok()
    }

    /// Hand at most `max` waiting commands to `f`, oldest first; returns how many. Bounding
    /// `max` bounds the tick's time. RT-safe: yes if `f` is.
    pub fn drain(&mut self, max: usize, mut f: impl FnMut(T)) -> usize {
        let mut n = 0;
        while n < max {
            match self.rx.pop() {
                Ok(c) => {
                    f(c);
                    n += 1;
                }
                Err(_) => break,
            }
        }
        n
    }

    /// Commands waiting. RT-safe: yes.
    pub fn len(&self) -> usize {
        self.rx.slots()
    }

    /// No command waiting. RT-safe: yes.
    pub fn is_empty(&self) -> bool {
        self.rx.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_are_counted_and_reported_to_the_next_frame() {
        let (mut tx, mut rx) = telemetry_ring::<(u64, u64)>(2);
        for tick in 0..5u64 {
            let d = tx.dropped_since_last_push();
            let _ = tx.push((tick, d));
        }
        // Ticks 0 and 1 fit; 2, 3, 4 were dropped.
        assert_eq!(tx.dropped_since_last_push(), 3);
        assert_eq!(rx.total_dropped(), 3);
        assert_eq!(rx.pop(), Some((0, 0)));
        let d = tx.dropped_since_last_push();
        tx.push((5, d)).unwrap();
        assert_eq!(tx.dropped_since_last_push(), 0);
        assert_eq!(rx.pop(), Some((1, 0)));
        assert_eq!(rx.pop(), Some((5, 3)));
        assert_eq!(rx.pop(), None);
        assert_eq!(tx.total_dropped(), 3);
    }

    #[test]
    fn push_stamped_does_not_build_when_full() {
        let (mut tx, _rx) = telemetry_ring::<u64>(1);
        tx.push_stamped(|d| d).unwrap();
        let mut built = false;
        assert_eq!(
            tx.push_stamped(|d| {
                built = true;
                d
            }),
            Err(Full)
        );
        assert!(!built);
        assert_eq!(tx.dropped_since_last_push(), 1);
    }

    #[test]
    fn mailbox_hands_back_when_full_and_drains_in_order_with_a_bound() {
        let (mut tx, mut rx) = command_mailbox::<String>(3);
        tx.send("a".into()).unwrap();
        tx.send("b".into()).unwrap();
        tx.send("c".into()).unwrap();
        assert_eq!(tx.send("d".into()), Err(MailboxFull("d".to_string())));
        let mut got = Vec::new();
        assert_eq!(rx.drain(2, |c| got.push(c)), 2);
        assert_eq!(got, ["a", "b"]);
        assert_eq!(rx.len(), 1);
        assert_eq!(rx.try_recv().as_deref(), Some("c"));
        assert!(rx.try_recv().is_none());
        drop(rx);
        assert!(tx.is_abandoned());
    }
}
