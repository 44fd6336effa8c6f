//! The logger thread (normal priority): drains the telemetry ring, keeps the latest frame of
//! each channel for `status`, writes the recording, feeds `watch` subscribers, and frees the
//! waveforms the loop handed back.
//!
//! It never blocks the loop: the loop only ever pushes into the ring. A slow disk makes the
//! ring fill, and the loop counts the frames it could not push (`Frame::dropped`, the
//! recording's `dropped` column and sidecar); a failing disk stops the recording with an
//! error shown in `status`.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use selfsense_engine::Garbage;
use selfsense_proto::request::RecordFormat;
use selfsense_proto::status::{ContactState, WatchChannel, WatchFrame};
use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo};
use selfsense_rt::ring::{CommandReceiver, TelemetryConsumer};
use selfsense_rt::stats::StatsReader;
use selfsense_telemetry::{events, Frame, Mode};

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
}

/// State shared between the logger and the socket server.
pub struct LoggerShared {
    /// Latest frames.
    pub latest: Mutex<Latest>,
    /// Recorder state.
    pub recorder: Mutex<RecorderState>,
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
    /// Start recording to `dir/name.csv`.
    Start {
        /// Directory.
        dir: PathBuf,
        /// File stem.
        name: String,
        /// Metadata.
        info: RecordingInfo,
        /// Where the answer goes.
        reply: mpsc::Sender<Result<PathBuf, String>>,
    },
    /// Stop recording.
    Stop {
        /// The closed file, or why not.
        reply: mpsc::Sender<Result<PathBuf, String>>,
    },
    /// Add a watch subscriber: one frame every `every_ticks` ticks.
    Watch {
        /// Ticks between frames.
        every_ticks: u64,
        /// The subscriber's queue (frames are dropped when it is full).
        tx: SyncSender<WatchFrame>,
    },
    /// Drain the ring to the end, close the recording and end the thread.
    Finish,
}

struct Subscriber {
    every: u64,
    next_tick: u64,
    tx: SyncSender<WatchFrame>,
    dropped: u64,
}

struct Recording {
    rec: CsvRecorder,
    format: RecordFormat,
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
}

fn watch_channel(f: &Frame) -> WatchChannel {
    WatchChannel {
        channel: f.channel,
        y_ref_m: (f.mode == Mode::Control && f.y_ref_m.is_finite()).then_some(f.y_ref_m),
        y_hat_m: f.y_hat_m,
        f_hat_n: f.f_hat_n,
        u_v: f.u_v,
        uo_v: f.uo_v,
        contact: if f.events & events::CONTACT != 0 {
            ContactState::Contact
        } else {
            ContactState::Free
        },
    }
}

impl Logger {
    /// Runs until [`LoggerMsg::Finish`] (or every sender is gone) and the ring is drained.
    pub fn run(mut self) {
        let mut recording: Option<Recording> = None;
        let mut subs: Vec<Subscriber> = Vec::new();
        let mut tick_frames: Vec<Frame> = Vec::with_capacity(self.channels);
        let mut finishing = false;
        loop {
            loop {
                match self.rx.try_recv() {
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
                    if let Err(e) = r.rec.write_frame(&f) {
                        if !matches!(e, selfsense_record::RecordError::Stopped) {
                            let msg = format!("recording stopped: {e}");
                            eprintln!("selfsensed: {msg}");
                            self.shared.with_recorder(|s| s.error = Some(msg));
                        }
                    }
                }
                if !subs.is_empty() {
                    tick_frames.push(f);
                    if f.channel as usize + 1 >= self.channels {
                        Self::feed(&mut subs, &tick_frames);
                        tick_frames.clear();
                    }
                    if tick_frames.len() > self.channels {
                        tick_frames.clear();
                    }
                }
            }
            while self.garbage.try_recv().is_some() {}
            if n == 0 {
                if let Some(r) = recording.as_mut() {
                    if let Err(e) = r.rec.flush_if_due() {
                        if !matches!(e, selfsense_record::RecordError::Stopped) {
                            let msg = format!("recording stopped: {e}");
                            self.shared.with_recorder(|s| s.error = Some(msg));
                        }
                    }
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

    fn feed(subs: &mut Vec<Subscriber>, frames: &[Frame]) {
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
                channels: frames.iter().map(watch_channel).collect(),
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
        self.shared.with_recorder(|s| {
            s.active = None;
            s.last = Some(path.clone());
        });
        if let Some(stats) = &self.stats {
            let timing = stats.snapshot();
            let tpath = timing_path_for(&path);
            if let Ok(text) = serde_json::to_string_pretty(&timing) {
                let _ = std::fs::write(&tpath, text + "\n");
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
                reply,
            } => {
                if let Some(r) = recording.as_ref() {
                    let _ = reply.send(Err(format!(
                        "already recording to {}: stop it first (record stop)",
                        r.rec.csv_path().display()
                    )));
                    return;
                }
                match CsvRecorder::create(&dir, &name, &info, RecorderOptions::APPEND) {
                    Ok(rec) => {
                        let path = rec.csv_path().to_owned();
                        self.shared.with_recorder(|s| {
                            s.active = Some((path.clone(), RecordFormat::Csv));
                            s.error = None;
                        });
                        *recording = Some(Recording {
                            rec,
                            format: RecordFormat::Csv,
                        });
                        let _ = reply.send(Ok(path));
                    }
                    Err(e) => {
                        let _ = reply.send(Err(format!("cannot start the recording: {e}")));
                    }
                }
            }
            LoggerMsg::Stop { reply } => match recording.take() {
                Some(r) => {
                    let _ = r.format;
                    let _ = reply.send(self.close(r));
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
        }
    }
}

/// `dir/name.csv` -> `dir/name.timing.json`: the loop's timing when the recording closed.
pub fn timing_path_for(csv: &Path) -> PathBuf {
    let stem = csv
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".into());
    csv.with_file_name(format!("{stem}.timing.json"))
}
