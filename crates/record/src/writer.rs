//! [`CsvRecorder`]: the crash-tolerant CSV writer.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use selfsense_telemetry::{events, Frame, Mode, COLUMNS};

use crate::format::{push_f64, push_u64, utc_rfc3339};
use crate::meta::{RecordingInfo, RecordingMeta, FORMAT_CSV};

/// How a [`CsvRecorder`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderOptions {
    /// `true` (offline runner): write `.<name>.csv.partial`, rename to `<name>.csv` in
    /// [`CsvRecorder::finish`]; a failed or dropped recorder removes its partial files, so a
    /// failed run leaves nothing under the final names. `false` (daemon): append directly to
    /// `<name>.csv`, which must not exist yet; after a crash the file is readable up to the last
    /// flush.
    pub atomic: bool,
    /// The longest time rows stay in the buffer (checked on every write). At most 1 s for the
    /// daemon, so that a `kill -9` loses at most the last second.
    pub flush_interval: Duration,
    /// Buffer size: rows are written to the file when this much is buffered, or when the flush
    /// interval has passed.
    pub buffer_bytes: usize,
}

impl RecorderOptions {
    /// The daemon's mode: append, flush every second, 256 KiB buffer.
    pub const APPEND: RecorderOptions = RecorderOptions {
        atomic: false,
        flush_interval: Duration::from_secs(1),
        buffer_bytes: 256 * 1024,
    };
    /// The offline runner's mode: like [`Self::APPEND`] but atomic.
    pub const ATOMIC: RecorderOptions = RecorderOptions {
        atomic: true,
        ..Self::APPEND
    };
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self::APPEND
    }
}

/// Errors of the writer. The I/O variant says which file and which operation.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// An I/O operation failed.
    #[error("{path}: {op}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was being done ("create", "write", "fsync", "rename", ...).
        op: &'static str,
        /// The cause.
        source: io::Error,
    },
    /// A file of the recording's set already exists (append mode never overwrites one).
    #[error("{0}: exists already: a recording never overwrites a file (choose another name)")]
    Exists(PathBuf),
    /// The recording name is empty or contains a path separator.
    #[error("invalid recording name {0:?}: must be a plain file name without extension")]
    BadName(String),
    /// The recorder stopped after an earlier I/O error; the frame was counted as dropped.
    /// (Returned for every frame after the first error; allocation-free.)
    #[error("recorder stopped after an earlier I/O error; frame dropped")]
    Stopped,
    /// [`CsvRecorder::finish`] in append mode after an I/O error: the files were closed and the
    /// sidecar records the error, but frames were lost.
    #[error("recording incomplete: {dropped} frames dropped after: {first}")]
    Incomplete {
        /// The first error.
        first: String,
        /// Frames the writer dropped.
        dropped: u64,
    },
}

fn io_err<'a>(path: &'a Path, op: &'static str) -> impl FnOnce(io::Error) -> RecordError + 'a {
    move |source| RecordError::Io {
        path: path.to_owned(),
        op,
        source,
    }
}

/// A snapshot of the recorder's counters, for the daemon's status.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecorderStatus {
    /// Rows written to the file (flushed).
    pub frames_written: u64,
    /// Rows formatted and waiting in the buffer.
    pub frames_buffered: u64,
    /// Frames the ring dropped (sum of `Frame::dropped`).
    pub ring_dropped_frames: u64,
    /// Frames the writer dropped after an I/O error.
    pub writer_dropped_frames: u64,
    /// The first I/O error, if any: the recorder is stopped.
    pub error: Option<String>,
}

/// What [`CsvRecorder::finish`] leaves behind.
#[derive(Debug, Clone, PartialEq)]
pub struct FinishedRecording {
    /// The CSV.
    pub csv_path: PathBuf,
    /// Its sidecar.
    pub meta_path: PathBuf,
    /// The final sidecar.
    pub meta: RecordingMeta,
}

/// Writes [`Frame`]s as CSV rows (header = telemetry [`COLUMNS`]) plus a JSON sidecar.
///
/// # Format
/// One row per frame, `\n`-terminated, `,`-separated, no quoting (no cell contains a comma).
/// Integers in decimal; `mode` by name (`off`, `observe`, `control`, `fault`); floats in the
/// shortest form that parses back to the same `f64` (Ryu: `5.123e-6`, `0.5`, `-0.0`), non-finite
/// as `nan`, `inf`, `-inf`.
///
/// # Durability
/// Rows go to an in-memory buffer; the buffer is written to the file (one `write(2)` of whole
/// lines) when it holds [`RecorderOptions::buffer_bytes`] or when
/// [`RecorderOptions::flush_interval`] has passed, checked on every [`write_frame`] and
/// [`flush_if_due`] call. Written rows survive a crash of the process (`kill -9`); [`finish`]
/// also `fsync`s the file and the directory. A crash can leave a final partial line, which
/// [`crate::RecordingReader`] skips with a warning.
///
/// # Use from the daemon's logger thread (never blocking the loop)
/// The real-time loop pushes frames into a wait-free ring and counts what does not fit in
/// `Frame::dropped`. A non-real-time logger thread owns the ring's consumer and this recorder:
/// it pops frames and calls [`write_frame`], and calls [`flush_if_due`] when the ring is empty.
/// The recorder therefore never touches the loop; the longest a call can take is one buffered
/// `write(2)`. If the disk is slow the ring fills and the loop counts dropped frames; if a write
/// fails (disk full), the recorder stops: the error is kept in [`status`], every later frame
/// returns [`RecordError::Stopped`] and is counted as dropped, and [`finish`] records the error
/// and the counts in the sidecar.
///
/// [`write_frame`]: CsvRecorder::write_frame
/// [`flush_if_due`]: CsvRecorder::flush_if_due
/// [`finish`]: CsvRecorder::finish
/// [`status`]: CsvRecorder::status
#[derive(Debug)]
pub struct CsvRecorder {
    opts: RecorderOptions,
    dir: PathBuf,
    csv_path: PathBuf,
    meta_path: PathBuf,
    /// Where rows go: `csv_path`, or the partial file in atomic mode.
    write_path: PathBuf,
    /// Start sidecar in atomic mode (removed at the end).
    partial_meta_path: Option<PathBuf>,
    file: Option<File>,
    buf: Vec<u8>,
    buffered_frames: u64,
    /// The header is in `buf` (not a frame).
    header_buffered: bool,
    last_flush: Instant,
    meta: RecordingMeta,
    frames_written: u64,
    tally: Tally,
    error: Option<String>,
    done: bool,
}

/// What a recorder counts of the frames handed to it: the sidecar's and the HDF5 file's
/// counters (both recorders count the same way).
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Tally {
    /// Frames the telemetry ring dropped before they reached the recorder.
    pub(crate) ring_dropped: u64,
    /// Frames the recorder dropped (after an error).
    pub(crate) writer_dropped: u64,
    first_tick: Option<u64>,
    last_tick: u64,
}

impl Tally {
    /// Counts a frame handed to the recorder: the ring's drops it reports, then one more
    /// frame dropped by the writer if it has `stopped` (after an error), else its tick.
    /// Returns `stopped`.
    pub(crate) fn count(&mut self, f: &Frame, stopped: bool) -> bool {
        self.ring_dropped += u64::from(f.dropped);
        if stopped {
            self.writer_dropped += 1;
        } else {
            if self.first_tick.is_none() {
                self.first_tick = Some(f.tick);
            }
            self.last_tick = self.last_tick.max(f.tick);
        }
        stopped
    }

    /// Ticks covered: last tick - first tick + 1 (0 before the first frame).
    pub(crate) fn ticks(&self) -> u64 {
        self.first_tick
            .map_or(0, |t0| (self.last_tick - t0).saturating_add(1))
    }
}

impl CsvRecorder {
    /// Starts a recording `dir/<name>.csv` with its sidecar `dir/<name>.meta.json`: writes the
    /// header and the start sidecar. In append mode the CSV must not exist yet.
    pub fn create(
        dir: &Path,
        name: &str,
        info: &RecordingInfo,
        opts: RecorderOptions,
    ) -> Result<Self, RecordError> {
        if !is_valid_name(name) {
            return Err(RecordError::BadName(name.to_owned()));
        }
        let csv_path = dir.join(format!("{name}.csv"));
        let meta_path = dir.join(format!("{name}.meta.json"));
        let (write_path, partial_meta_path) = if opts.atomic {
            (
                dir.join(format!(".{name}.csv.partial")),
                Some(dir.join(format!(".{name}.meta.json.partial"))),
            )
        } else {
            (csv_path.clone(), None)
        };
        if !opts.atomic && fs::symlink_metadata(&meta_path).is_ok() {
            return Err(RecordError::Exists(meta_path));
        }
        let mut oo = OpenOptions::new();
        if opts.atomic {
            // A partial file left by a killed run is ours to overwrite.
            oo.write(true).create(true).truncate(true);
        } else {
            oo.append(true).create_new(true);
        }
        let file = oo.open(&write_path).map_err(|source| {
            if source.kind() == io::ErrorKind::AlreadyExists {
                RecordError::Exists(write_path.clone())
            } else {
                RecordError::Io {
                    path: write_path.clone(),
                    op: "create",
                    source,
                }
            }
        })?;
        let meta = RecordingMeta {
            format: FORMAT_CSV.to_owned(),
            columns: COLUMNS.iter().map(|c| (*c).to_owned()).collect(),
            modes: Mode::ALL.iter().map(|m| m.as_str().to_owned()).collect(),
            events: events::NAMES
                .iter()
                .map(|(n, b)| ((*n).to_owned(), *b))
                .collect(),
            experiment: info.experiment.clone(),
            software_version: info.software_version.clone(),
            recorder_version: env!("CARGO_PKG_VERSION").to_owned(),
            start_time_utc: utc_rfc3339(SystemTime::now()),
            end_time_utc: None,
            sample_rate_hz: info.sample_rate_hz,
            channels: info.channels.clone(),
            config: info.config.clone(),
            complete: false,
            frames: 0,
            ticks: 0,
            dropped_frames: 0,
            ring_dropped_frames: 0,
            writer_dropped_frames: 0,
            error: None,
        };
        let mut rec = CsvRecorder {
            opts,
            dir: dir.to_owned(),
            csv_path,
            meta_path,
            write_path,
            partial_meta_path,
            file: Some(file),
            buf: Vec::with_capacity(opts.buffer_bytes + 512),
            buffered_frames: 0,
            header_buffered: true,
            last_flush: Instant::now(),
            meta,
            frames_written: 0,
            tally: Tally::default(),
            error: None,
            done: false,
        };
        let start_meta = rec
            .partial_meta_path
            .clone()
            .unwrap_or(rec.meta_path.clone());
        let started = rec
            .meta
            .write_atomic(&start_meta)
            .map_err(io_err(&start_meta, "write sidecar"))
            .and_then(|()| {
                for (i, c) in COLUMNS.iter().enumerate() {
                    if i > 0 {
                        rec.buf.push(b',');
                    }
                    rec.buf.extend_from_slice(c.as_bytes());
                }
                rec.buf.push(b'\n');
                rec.write_out()
            });
        if let Err(e) = started {
            // No room for the start (a full disk): leave nothing behind, not even an empty
            // CSV or a sidecar without its CSV.
            rec.done = true;
            rec.file = None;
            let _ = fs::remove_file(&rec.write_path);
            let _ = fs::remove_file(&start_meta);
            return Err(e);
        }
        Ok(rec)
    }

    /// The final CSV path (`dir/<name>.csv`).
    pub fn csv_path(&self) -> &Path {
        &self.csv_path
    }

    /// Appends one frame. Writes the buffer out when it is full or the flush interval has
    /// passed. After an I/O error: returns it once, then [`RecordError::Stopped`] for every
    /// frame, counting each as dropped.
    pub fn write_frame(&mut self, f: &Frame) -> Result<(), RecordError> {
        if self.tally.count(f, self.error.is_some()) {
            return Err(RecordError::Stopped);
        }
        format_frame(&mut self.buf, f);
        self.buffered_frames += 1;
        if self.buf.len() >= self.opts.buffer_bytes {
            self.write_out()
        } else {
            self.flush_if_due()
        }
    }

    /// Appends frames in order; returns the first error (frames after it are counted as
    /// dropped).
    pub fn write_frames(&mut self, frames: &[Frame]) -> Result<(), RecordError> {
        let mut first = Ok(());
        for f in frames {
            let r = self.write_frame(f);
            if first.is_ok() {
                first = r;
            }
        }
        first
    }

    /// Writes the buffer out if the flush interval has passed since the last write-out. Call it
    /// when there is nothing to write, so that rows never wait longer than the interval.
    pub fn flush_if_due(&mut self) -> Result<(), RecordError> {
        if self.error.is_none()
            && !self.buf.is_empty()
            && self.last_flush.elapsed() >= self.opts.flush_interval
        {
            self.write_out()
        } else {
            Ok(())
        }
    }

    /// Writes the buffer out now (no `fsync`).
    pub fn flush(&mut self) -> Result<(), RecordError> {
        if self.error.is_some() {
            return Err(RecordError::Stopped);
        }
        self.write_out()
    }

    /// The counters and the first error.
    pub fn status(&self) -> RecorderStatus {
        RecorderStatus {
            frames_written: self.frames_written,
            frames_buffered: self.buffered_frames,
            ring_dropped_frames: self.tally.ring_dropped,
            writer_dropped_frames: self.tally.writer_dropped,
            error: self.error.clone(),
        }
    }

    fn write_out(&mut self) -> Result<(), RecordError> {
        self.last_flush = Instant::now();
        if self.buf.is_empty() {
            return Ok(());
        }
        // write_all by hand, to know how much reached the file if a write fails.
        let mut done = 0;
        let mut result = Ok(());
        match self.file.as_mut() {
            Some(f) => {
                while done < self.buf.len() {
                    match f.write(&self.buf[done..]) {
                        Ok(0) => {
                            result = Err(io::Error::from(io::ErrorKind::WriteZero));
                            break;
                        }
                        Ok(n) => done += n,
                        Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                        Err(e) => {
                            result = Err(e);
                            break;
                        }
                    }
                }
            }
            None => result = Err(io::Error::other("file closed")),
        }
        let n = std::mem::take(&mut self.buffered_frames);
        let header = std::mem::take(&mut self.header_buffered);
        let outcome = match result {
            Ok(()) => {
                self.frames_written += n;
                Ok(())
            }
            Err(source) => {
                // Complete rows that reached the file count as written, the rest as dropped.
                let lines = self.buf[..done].iter().filter(|&&b| b == b'\n').count() as u64;
                let rows = lines.saturating_sub(u64::from(header)).min(n);
                self.frames_written += rows;
                self.tally.writer_dropped += n - rows;
                let e = RecordError::Io {
                    path: self.write_path.clone(),
                    op: "write",
                    source,
                };
                tracing::error!("recording stopped: {e}");
                self.error = Some(e.to_string());
                Err(e)
            }
        };
        self.buf.clear();
        outcome
    }

    fn final_meta(&self) -> RecordingMeta {
        let mut m = self.meta.clone();
        m.end_time_utc = Some(utc_rfc3339(SystemTime::now()));
        m.complete = self.error.is_none();
        m.frames = self.frames_written;
        m.ticks = self.tally.ticks();
        m.ring_dropped_frames = self.tally.ring_dropped;
        m.writer_dropped_frames = self.tally.writer_dropped;
        m.dropped_frames = self.tally.ring_dropped + self.tally.writer_dropped;
        m.error = self.error.clone();
        m
    }

    fn remove_partials(&mut self) {
        self.file = None;
        if self.opts.atomic {
            let _ = fs::remove_file(&self.write_path);
            if let Some(p) = &self.partial_meta_path {
                let _ = fs::remove_file(p);
            }
        }
    }

    /// Closes the recording: writes the buffer out, `fsync`s, (atomic mode) renames the
    /// partial CSV to its final name, rewrites the sidecar atomically with the final counts,
    /// and `fsync`s the directory.
    ///
    /// Atomic mode: on any error, nothing is left under the final names. Append mode: after an
    /// earlier I/O error the files are still closed and the sidecar records the error, and
    /// [`RecordError::Incomplete`] is returned.
    pub fn finish(mut self) -> Result<FinishedRecording, RecordError> {
        self.done = true;
        let r = self.close();
        if r.is_err() {
            self.remove_partials();
        }
        r
    }

    /// Abandons the recording. Atomic mode: removes the partial files. Append mode: same as
    /// dropping (what was written stays, the sidecar is rewritten with the counts).
    pub fn abort(self) {
        drop(self)
    }

    fn close(&mut self) -> Result<FinishedRecording, RecordError> {
        if self.error.is_none() {
            let _ = self.write_out();
        }
        if let Some(f) = self.file.take() {
            if let Err(e) = f.sync_all() {
                if self.error.is_none() {
                    self.error = Some(format!("{}: fsync: {e}", self.write_path.display()));
                }
            }
        }
        if self.opts.atomic {
            if let Some(e) = &self.error {
                return Err(RecordError::Incomplete {
                    first: e.clone(),
                    dropped: self.tally.writer_dropped,
                });
            }
        }
        let meta = self.final_meta();
        meta.write_atomic(&self.meta_path)
            .map_err(io_err(&self.meta_path, "write sidecar"))?;
        if self.opts.atomic {
            fs::rename(&self.write_path, &self.csv_path).map_err(|source| {
                let _ = fs::remove_file(&self.meta_path);
                RecordError::Io {
                    path: self.write_path.clone(),
                    op: "rename",
                    source,
                }
            })?;
            if let Some(p) = &self.partial_meta_path {
                let _ = fs::remove_file(p);
            }
        }
        if let Ok(d) = File::open(&self.dir) {
            let _ = d.sync_all();
        }
        if let Some(e) = &self.error {
            return Err(RecordError::Incomplete {
                first: e.clone(),
                dropped: self.tally.writer_dropped,
            });
        }
        Ok(FinishedRecording {
            csv_path: self.csv_path.clone(),
            meta_path: self.meta_path.clone(),
            meta,
        })
    }
}

impl Drop for CsvRecorder {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        if self.opts.atomic {
            self.remove_partials();
        } else {
            // Best effort: keep what we have and record the counts (complete stays false).
            if self.error.is_none() {
                let _ = self.write_out();
            }
            self.file = None;
            let mut meta = self.final_meta();
            meta.complete = false;
            let _ = meta.write_atomic(&self.meta_path);
        }
    }
}

/// Whether `name` may name a recording's files: not empty, no path separator, not hidden.
pub(crate) fn is_valid_name(name: &str) -> bool {
    !(name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.'))
}

/// Appends one frame as a CSV row (with its `\n`) in [`COLUMNS`] order.
pub(crate) fn format_frame(out: &mut Vec<u8>, f: &Frame) {
    push_u64(out, f.tick);
    out.push(b',');
    push_f64(out, f.t_s);
    out.push(b',');
    push_u64(out, u64::from(f.channel));
    out.push(b',');
    out.extend_from_slice(f.mode.as_str().as_bytes());
    for x in f.float_columns() {
        out.push(b',');
        push_f64(out, x);
    }
    out.push(b',');
    push_u64(out, u64::from(f.dropped));
    out.push(b',');
    push_u64(out, u64::from(f.events));
    out.push(b'\n');
}
