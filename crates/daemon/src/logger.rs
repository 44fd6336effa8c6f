//! The logger thread (normal priority): drains the telemetry ring, keeps the latest frame of
//! each channel for `status`, writes the recording, feeds `watch` subscribers and the live
//! scope's buckets (`crate::scope`), and frees the waveforms the loop handed back.
//!
//! It never blocks the loop: the loop only ever pushes into the ring. A slow disk makes the
//! ring fill, and the loop counts the frames it could not push (`Frame::dropped`, the
//! recording's `dropped` column and sidecar); a failing disk stops the recording with an
//! error shown in `status`.
//!
//! A debug switch ([`LoggerMsg::DebugStall`], the socket's `debug-logger-stall` behind
//! `daemon.debug_commands`) makes this thread sleep after every batch it writes: a stalled
//! logger, for tests of the drop accounting.
//!
//! With the cargo feature `hdf5`, `record start --format hdf5` writes, on this same thread,
//! `<name>.h5` (`selfsense_record::Hdf5Recorder`, the same frames) next to the CSV, which is
//! written as always. An HDF5 error stops only the HDF5 file (reported in `status` as
//! `recording_error`); the CSV goes on.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;
#[cfg(feature = "hdf5")]
use std::time::Instant;

use selfsense_engine::Garbage;
use selfsense_proto::request::RecordFormat;
use selfsense_proto::status::{
    ChannelSignals, ContactState, WatchCalibration, WatchChannel, WatchFrame,
};
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo};
use selfsense_rt::ring::{CommandReceiver, TelemetryConsumer};
use selfsense_rt::stats::StatsReader;
use selfsense_telemetry::{events, Frame};

/// The latest telemetry, as the logger saw it.
#[derive(Debug, Clone)]
pub struct Latest {
    /// The last frame of each channel (`None` before the first tick).
    pub frames: Vec<Option<Frame>>,
    /// Frames popped from the ring.
    pub frames_seen: u64,
    /// Frames the loop dropped (ring full), as the frames that got through counted them.
    pub dropped_total: u64,
}

/// The recorder as `status` reports it.
#[derive(Debug, Clone, Default)]
pub struct RecorderState {
    /// The file being written.
    pub active: Option<(PathBuf, RecordFormat)>,
    /// The last recorder error (disk full ...), kept until the next start.
    pub error: Option<String>,
    /// The last recording closed.
    pub last: Option<PathBuf>,
    /// The HDF5 file written next to the active CSV (format `hdf5`).
    pub hdf5: Option<PathBuf>,
}

/// State shared between the logger and the socket server.
pub struct LoggerShared {
    /// Latest frames.
    pub latest: Mutex<Latest>,
    /// Recorder state.
    pub recorder: Mutex<RecorderState>,
    /// The debug stall per batch now, ms (0: none).
    pub stall_ms: AtomicU64,
}

impl LoggerShared {
    /// For `channels` channels.
    pub fn new(channels: usize) -> Self {
        Self {
            latest: Mutex::new(Latest {
                frames: vec![None; channels],
                frames_seen: 0,
                dropped_total: 0,
            }),
            recorder: Mutex::new(RecorderState::default()),
            stall_ms: AtomicU64::new(0),
        }
    }

    /// The latest frames (a copy).
    pub fn latest(&self) -> Latest {
        match self.latest.lock() {
            Ok(l) => l.clone(),
            Err(p) => p.into_inner().clone(),
        }
    }

    /// The recorder state (a copy).
    pub fn recorder(&self) -> RecorderState {
        match self.recorder.lock() {
            Ok(r) => r.clone(),
            Err(p) => p.into_inner().clone(),
        }
    }

    fn set_latest(&self, f: &Frame) {
        let mut l = match self.latest.lock() {
            Ok(l) => l,
            Err(p) => p.into_inner(),
        };
        if let Some(slot) = l.frames.get_mut(f.channel as usize) {
            *slot = Some(*f);
        }
        l.frames_seen += 1;
        l.dropped_total += u64::from(f.dropped);
    }

    fn with_recorder(&self, f: impl FnOnce(&mut RecorderState)) {
        match self.recorder.lock() {
            Ok(mut r) => f(&mut r),
            Err(p) => f(&mut p.into_inner()),
        }
    }
}

/// A request to the logger.
pub enum LoggerMsg {
    /// Start recording to `dir/name.csv` (and, format `hdf5`, `dir/name.h5`).
    Start {
        /// Directory.
        dir: PathBuf,
        /// File stem.
        name: String,
        /// Metadata.
        info: RecordingInfo,
        /// CSV alone, or CSV plus HDF5.
        format: RecordFormat,
        /// Where the answer goes.
        reply: mpsc::Sender<Result<PathBuf, String>>,
    },
    /// Stop recording.
    Stop {
        /// The closed CSV and the recording's format, or why not.
        reply: mpsc::Sender<Result<(PathBuf, RecordFormat), String>>,
    },
    /// Add a watch subscriber: one frame every `every_ticks` ticks.
    Watch {
        /// Ticks between frames.
        every_ticks: u64,
        /// The subscriber's queue (frames are dropped when it is full).
        tx: SyncSender<WatchFrame>,
    },
    /// Add a `scope` subscriber (buckets of every tick's extrema: `crate::scope`).
    Scope(Box<crate::scope::ScopeSubscriber>),
    /// Sleep this long after every batch of frames popped from the ring (a stalled logger,
    /// for tests; zero ends it). The stall ends with [`LoggerMsg::Finish`].
    DebugStall {
        /// The sleep per batch.
        per_batch: Duration,
    },
    /// Drain the ring to the end, close the recording and end the thread.
    Finish,
}

/// The longest sleep per batch `DebugStall` takes.
pub const MAX_STALL: Duration = Duration::from_millis(selfsense_proto::request::MAX_DEBUG_STALL_MS);

struct Subscriber {
    every: u64,
    next_tick: u64,
    tx: SyncSender<WatchFrame>,
    dropped: u64,
}

struct Recording {
    rec: CsvRecorder,
    format: RecordFormat,
    #[cfg(feature = "hdf5")]
    h5: Option<Hdf5Part>,
}

/// The HDF5 file of a `hdf5` recording.
#[cfg(feature = "hdf5")]
struct Hdf5Part {
    rec: selfsense_record::Hdf5Recorder,
    /// When the idle logger last flushed it.
    last_flush: Instant,
}

impl Recording {
    /// Writes one frame to the CSV and (format `hdf5`) to the HDF5 file. Errors other than
    /// "stopped after an earlier error" are reported once, in `status`.
    fn write_frame(&mut self, f: &Frame, shared: &LoggerShared) {
        if let Err(e) = self.rec.write_frame(f) {
            if !matches!(e, selfsense_record::RecordError::Stopped) {
                // The writer logs its I/O errors itself (error level).
                let msg = format!("recording stopped: {e}");
                if !matches!(e, selfsense_record::RecordError::Io { .. }) {
                    tracing::error!(target: crate::LOG_TARGET, "{msg}");
                }
                shared.with_recorder(|s| s.error = Some(msg));
            }
        }
        #[cfg(feature = "hdf5")]
        if let Some(h) = self.h5.as_mut() {
            if let Err(e) = h.rec.write_frame(f) {
                hdf5_error(&e, shared);
            }
        }
    }

    /// The idle logger's flush: the CSV when due, the HDF5 file at most once a second.
    fn flush_if_due(&mut self, shared: &LoggerShared) {
        if let Err(e) = self.rec.flush_if_due() {
            if !matches!(e, selfsense_record::RecordError::Stopped) {
                let msg = format!("recording stopped: {e}");
                shared.with_recorder(|s| s.error = Some(msg));
            }
        }
        #[cfg(feature = "hdf5")]
        if let Some(h) = self.h5.as_mut() {
            if h.last_flush.elapsed() >= Duration::from_secs(1) {
                h.last_flush = Instant::now();
                if let Err(e) = h.rec.flush() {
                    hdf5_error(&e, shared);
                }
            }
        }
    }
}

/// Reports an HDF5 error (not the repeats after it) in `status`; the CSV goes on.
#[cfg(feature = "hdf5")]
fn hdf5_error(e: &selfsense_record::Hdf5Error, shared: &LoggerShared) {
    if !matches!(e, selfsense_record::Hdf5Error::Stopped) {
        let msg = format!("HDF5 recording stopped (the CSV continues): {e}");
        tracing::error!(target: crate::LOG_TARGET, "{msg}");
        shared.with_recorder(|s| s.error = Some(msg));
    }
}

/// What the logger thread owns.
pub struct Logger {
    /// The ring's consumer.
    pub telemetry: TelemetryConsumer<Frame>,
    /// Waveforms to free.
    pub garbage: CommandReceiver<Garbage>,
    /// Requests.
    pub rx: Receiver<LoggerMsg>,
    /// Shared state.
    pub shared: Arc<LoggerShared>,
    /// Channel count.
    pub channels: usize,
    /// Loop timing, written next to each recording when it closes.
    pub stats: Option<StatsReader>,
    /// What the loop publishes besides the frames: the watch frames carry each channel's
    /// self-calibration from its board (`None`: no calibration in the frames).
    pub rt: Option<Arc<crate::task::RtShared>>,
}

/// Channel `ch`'s self-calibration as the loop last published it, for a watch frame.
fn watch_calibration(rt: &crate::task::RtShared, ch: usize) -> Option<WatchCalibration> {
    let p = rt.calibration.read(ch)?;
    let s = &p.state;
    Some(WatchCalibration {
        enabled: p.enabled,
        updates: s.updates,
        excited_s: s.excited_s,
        applied: s.applied,
        values: s.theta[..s.n].to_vec(),
        sd: s.sd[..s.n].to_vec(),
    })
}

fn watch_channel(f: &Frame, rt: Option<&crate::task::RtShared>) -> WatchChannel {
    WatchChannel {
        channel: f.channel,
        signals: ChannelSignals::of(f),
        contact: if f.events & events::CONTACT != 0 {
            ContactState::Contact
        } else {
            ContactState::Free
        },
        calibration: rt.and_then(|rt| watch_calibration(rt, usize::from(f.channel))),
    }
}

impl Logger {
    /// Runs until [`LoggerMsg::Finish`] (or every sender is gone) and the ring is drained.
    pub fn run(mut self) {
        let mut recording: Option<Recording> = None;
        let mut subs: Vec<Subscriber> = Vec::new();
        let mut scopes: Vec<Box<crate::scope::ScopeSubscriber>> = Vec::new();
        let mut tick_frames: Vec<Frame> = Vec::with_capacity(self.channels);
        let mut finishing = false;
        let mut stall = Duration::ZERO;
        loop {
            loop {
                match self.rx.try_recv() {
                    Ok(LoggerMsg::DebugStall { per_batch }) => {
                        stall = per_batch.min(MAX_STALL);
                        self.shared
                            .stall_ms
                            .store(stall.as_millis() as u64, Ordering::Release);
                    }
                    Ok(LoggerMsg::Scope(s)) => scopes.push(s),
                    Ok(m) => self.message(m, &mut recording, &mut subs, &mut finishing),
                    Err(mpsc::TryRecvError::Empty) => break,
                    Err(mpsc::TryRecvError::Disconnected) => {
                        finishing = true;
                        break;
                    }
                }
            }
            let mut n = 0;
            while n < 8192 {
                let Some(f) = self.telemetry.pop() else { break };
                n += 1;
                self.shared.set_latest(&f);
                if let Some(r) = recording.as_mut() {
                    r.write_frame(&f, &self.shared);
                }
                if !scopes.is_empty() {
                    scopes.retain_mut(|s| s.feed(&f));
                }
                if !subs.is_empty() {
                    tick_frames.push(f);
                    if f.channel as usize + 1 >= self.channels {
                        Self::feed(&mut subs, &tick_frames, self.rt.as_deref());
                        tick_frames.clear();
                    }
                    if tick_frames.len() > self.channels {
                        tick_frames.clear();
                    }
                }
            }
            while self.garbage.try_recv().is_some() {}
            if finishing && !stall.is_zero() {
                stall = Duration::ZERO;
                self.shared.stall_ms.store(0, Ordering::Release);
            }
            if n > 0 && !stall.is_zero() {
                std::thread::sleep(stall);
            }
            if n == 0 {
                if let Some(r) = recording.as_mut() {
                    r.flush_if_due(&self.shared);
                }
                if finishing {
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        if let Some(r) = recording.take() {
            let _ = self.close(r);
        }
    }

    fn feed(subs: &mut Vec<Subscriber>, frames: &[Frame], rt: Option<&crate::task::RtShared>) {
        let Some(first) = frames.first() else { return };
        let tick = first.tick;
        let dropped: u64 = frames.iter().map(|f| u64::from(f.dropped)).sum();
        subs.retain_mut(|s| {
            s.dropped += dropped;
            if tick < s.next_tick {
                return true;
            }
            s.next_tick = tick + s.every;
            let wf = WatchFrame {
                tick,
                t_s: first.t_s,
                channels: frames.iter().map(|f| watch_channel(f, rt)).collect(),
                dropped: s.dropped,
            };
            match s.tx.try_send(wf) {
                Ok(()) => {
                    s.dropped = 0;
                    true
                }
                Err(TrySendError::Full(_)) => true,
                Err(TrySendError::Disconnected(_)) => false,
            }
        });
    }

    fn close(&self, r: Recording) -> Result<PathBuf, String> {
        let path = r.rec.csv_path().to_owned();
        let result = r.rec.finish();
        #[cfg(feature = "hdf5")]
        if let Some(h) = r.h5 {
            let h5_path = h.rec.path().to_owned();
            if let Err(e) = h.rec.finish() {
                let msg = format!("closing the HDF5 file {}: {e}", h5_path.display());
                tracing::error!(target: crate::LOG_TARGET, "{msg}");
                self.shared.with_recorder(|s| s.error = Some(msg));
            }
        }
        self.shared.with_recorder(|s| {
            s.active = None;
            s.hdf5 = None;
            s.last = Some(path.clone());
        });
        if let Some(stats) = &self.stats {
            let timing = stats.snapshot();
            let tpath = timing_path_for(&path);
            if let Ok(text) = serde_json::to_string_pretty(&timing) {
                // Atomic: a full disk leaves no 0-byte or temporary file.
                if let Err(e) =
                    selfsense_record::write_file_atomic(&tpath, (text + "\n").as_bytes())
                {
                    tracing::error!(target: crate::LOG_TARGET, "{}: {e}", tpath.display());
                }
            }
        }
        match result {
            Ok(done) => Ok(done.csv_path),
            Err(e) => {
                let msg = format!("closing {}: {e}", path.display());
                self.shared.with_recorder(|s| s.error = Some(msg.clone()));
                Err(msg)
            }
        }
    }

    /// Opens the files of a new recording: the HDF5 file first (it refuses to overwrite), then
    /// the CSV; if the CSV cannot be created the new HDF5 file is removed again.
    fn start(
        &self,
        dir: &Path,
        name: &str,
        info: &RecordingInfo,
        format: RecordFormat,
        recording: &mut Option<Recording>,
    ) -> Result<PathBuf, String> {
        // Nothing of the set may exist: a recording never overwrites a file (the CSV's and the
        // sidecar's creation check again, without a race).
        if let Some(p) = selfsense_record::recording_files(dir, name)
            .iter()
            .find(|p| std::fs::symlink_metadata(p).is_ok())
        {
            return Err(format!(
                "cannot start the recording: {} exists already: a recording never overwrites a \
                 file (choose another name)",
                p.display()
            ));
        }
        #[cfg(feature = "hdf5")]
        let h5 = match format {
            RecordFormat::Csv => None,
            RecordFormat::Hdf5 => {
                let rec = selfsense_record::Hdf5Recorder::create(
                    dir,
                    name,
                    info,
                    RecorderOptions::APPEND,
                )
                .map_err(|e| format!("cannot start the HDF5 recording: {e}"))?;
                Some(Hdf5Part {
                    rec,
                    last_flush: Instant::now(),
                })
            }
        };
        #[cfg(not(feature = "hdf5"))]
        if format == RecordFormat::Hdf5 {
            return Err(NO_HDF5.into());
        }
        let rec = match CsvRecorder::create(dir, name, info, RecorderOptions::APPEND) {
            Ok(rec) => rec,
            Err(e) => {
                #[cfg(feature = "hdf5")]
                if let Some(h) = h5 {
                    let p = h.rec.path().to_owned();
                    drop(h);
                    let _ = std::fs::remove_file(p);
                }
                return Err(format!("cannot start the recording: {e}"));
            }
        };
        let path = rec.csv_path().to_owned();
        #[cfg(feature = "hdf5")]
        let h5_path = h5.as_ref().map(|h| h.rec.path().to_owned());
        #[cfg(not(feature = "hdf5"))]
        let h5_path: Option<PathBuf> = None;
        self.shared.with_recorder(|s| {
            s.active = Some((path.clone(), format));
            s.hdf5 = h5_path;
            s.error = None;
        });
        *recording = Some(Recording {
            rec,
            format,
            #[cfg(feature = "hdf5")]
            h5,
        });
        Ok(path)
    }

    fn message(
        &mut self,
        m: LoggerMsg,
        recording: &mut Option<Recording>,
        subs: &mut Vec<Subscriber>,
        finishing: &mut bool,
    ) {
        match m {
            LoggerMsg::Start {
                dir,
                name,
                info,
                format,
                reply,
            } => {
                if let Some(r) = recording.as_ref() {
                    let _ = reply.send(Err(format!(
                        "already recording to {}: stop it first (record stop)",
                        r.rec.csv_path().display()
                    )));
                    return;
                }
                let _ = reply.send(self.start(&dir, &name, &info, format, recording));
            }
            LoggerMsg::Stop { reply } => match recording.take() {
                Some(r) => {
                    let format = r.format;
                    let _ = reply.send(self.close(r).map(|p| (p, format)));
                }
                None => {
                    let _ = reply.send(Err("not recording: nothing to stop".into()));
                }
            },
            LoggerMsg::Watch { every_ticks, tx } => subs.push(Subscriber {
                every: every_ticks.max(1),
                next_tick: 0,
                tx,
                dropped: 0,
            }),
            LoggerMsg::Finish => *finishing = true,
            // Taken in `run`.
            LoggerMsg::DebugStall { .. } | LoggerMsg::Scope(_) => {}
        }
    }
}

/// The answer to `record start --format hdf5` of a daemon built without the feature.
pub const NO_HDF5: &str = "this selfsensed was built without HDF5 support: record with format \
     csv (the default), or rebuild the daemon with `cargo build -p selfsense-daemon --features \
     hdf5` (needs the system's libhdf5: Debian libhdf5-dev)";

/// `dir/name.csv` -> `dir/name.timing.json`: the loop's timing when the recording closed.
pub fn timing_path_for(csv: &Path) -> PathBuf {
    let stem = csv
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".into());
    csv.with_file_name(format!("{stem}.timing.json"))
}
