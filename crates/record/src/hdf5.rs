//! HDF5 recordings (cargo feature `hdf5`, needs the system's libhdf5: Debian `libhdf5-dev`).
//!
//! `<name>.h5` holds one chunked, resizable 1-D dataset per telemetry column, named as in the
//! CSV (`tick` u64, `t_s` f64, `channel` u8, `mode` u8 with the mode names in its attribute
//! `names`, the nine float columns f64, `dropped` and `events` u32), and on the root group the
//! attributes of the CSV sidecar ([`crate::RecordingMeta`]): `format` (= [`FORMAT_HDF5`]),
//! `columns`, `experiment`, `software_version`, `recorder_version`, `start_time_utc`,
//! `sample_rate_hz`, `channels`, `config`; at close also `end_time_utc`, `complete` (0/1),
//! `frames`, `ticks`, `dropped_frames`, `ring_dropped_frames`, `writer_dropped_frames`,
//! `error`.
//!
//! Rows are buffered per column and appended (resize + hyperslab write, then `H5Fflush`) when
//! [`CHUNK_ROWS`] rows are buffered or the flush interval has passed. HDF5 without SWMR is not
//! crash-safe the way the append-only CSV is: a `kill -9` between flushes can leave the file
//! unreadable. The daemon therefore always writes the CSV and HDF5 only in addition.

use std::fs;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::{Instant, SystemTime};

use h5::types::VarLenUnicode;
use hdf5_metno as h5;
use selfsense_telemetry::{Frame, COLUMNS};

use crate::format::utc_rfc3339;
use crate::meta::RecordingInfo;
use crate::writer::{is_valid_name, RecorderOptions, Tally};

/// The value of the root attribute `format`.
pub const FORMAT_HDF5: &str = "selfsense-hdf5-1";

/// Rows per chunk, and the rows buffered before an append.
pub const CHUNK_ROWS: usize = 8192;

/// Errors of the HDF5 writer (and of [`read_text_attr`]).
#[derive(Debug, thiserror::Error)]
pub enum Hdf5Error {
    /// An HDF5 call failed.
    #[error("{path}: {op}: {source}")]
    H5 {
        /// The file.
        path: PathBuf,
        /// What was being done.
        op: String,
        /// The library's error.
        source: h5::Error,
    },
    /// The recording name is empty or contains a path separator.
    #[error("invalid recording name {0:?}")]
    BadName(String),
    /// A text attribute contains a NUL byte.
    #[error("attribute '{0}': text contains a NUL byte")]
    Nul(&'static str),
    /// The recorder stopped after an earlier error; the frame was counted as dropped.
    #[error("HDF5 recorder stopped after an earlier error; frame dropped")]
    Stopped,
    /// The atomic rename at the end failed, or an earlier error left the file incomplete.
    #[error("{path}: recording incomplete: {message}")]
    Incomplete {
        /// The file.
        path: PathBuf,
        /// What happened.
        message: String,
    },
}

#[derive(Debug, Default)]
struct Columns {
    tick: Vec<u64>,
    t_s: Vec<f64>,
    channel: Vec<u8>,
    mode: Vec<u8>,
    floats: [Vec<f64>; 9],
    dropped: Vec<u32>,
    events: Vec<u32>,
}

impl Columns {
    fn push(&mut self, f: &Frame) {
        self.tick.push(f.tick);
        self.t_s.push(f.t_s);
        self.channel.push(f.channel);
        self.mode.push(f.mode as u8);
        for (v, x) in self.floats.iter_mut().zip(f.float_columns()) {
            v.push(x);
        }
        self.dropped.push(f.dropped);
        self.events.push(f.events);
    }

    fn len(&self) -> usize {
        self.tick.len()
    }

    fn clear(&mut self) {
        self.tick.clear();
        self.t_s.clear();
        self.channel.clear();
        self.mode.clear();
        self.floats.iter_mut().for_each(Vec::clear);
        self.dropped.clear();
        self.events.clear();
    }
}

/// Writes [`Frame`]s to an HDF5 file, same counters and options as [`crate::CsvRecorder`].
#[derive(Debug)]
pub struct Hdf5Recorder {
    opts: RecorderOptions,
    path: PathBuf,
    write_path: PathBuf,
    file: Option<h5::File>,
    datasets: Vec<h5::Dataset>,
    buf: Columns,
    rows: usize,
    last_flush: Instant,
    tally: Tally,
    error: Option<String>,
    done: bool,
}

fn text_attr(loc: &h5::Location, name: &'static str, text: &str) -> Result<(), Hdf5Error> {
    let v = VarLenUnicode::from_str(text).map_err(|_| Hdf5Error::Nul(name))?;
    scalar_attr(loc, name, v)
}

/// Reads back a text attribute of a recording (one that [`Hdf5Recorder`] writes on the root
/// group: `format`, `columns`, `experiment`, `config`, `error`, ...).
///
/// # Errors
/// [`Hdf5Error::H5`] if `loc` has no attribute `name` or it is not a scalar text.
pub fn read_text_attr(loc: &h5::Location, name: &str) -> Result<String, Hdf5Error> {
    loc.attr(name)
        .and_then(|a| a.read_scalar::<VarLenUnicode>())
        .map(|v| v.as_str().to_owned())
        .map_err(|source| h5_err(loc, &format!("attribute {name}"), source))
}

fn scalar_attr<T: h5::H5Type>(
    loc: &h5::Location,
    name: &'static str,
    x: T,
) -> Result<(), Hdf5Error> {
    let a = loc
        .new_attr::<T>()
        .shape(())
        .create(name)
        .map_err(|source| h5_err(loc, &format!("attribute {name}"), source))?;
    a.as_writer()
        .write_scalar(&x)
        .map_err(|source| h5_err(loc, &format!("attribute {name}"), source))
}

fn h5_err(loc: &h5::Location, op: &str, source: h5::Error) -> Hdf5Error {
    Hdf5Error::H5 {
        path: PathBuf::from(loc.filename()),
        op: op.to_owned(),
        source,
    }
}

impl Hdf5Recorder {
    /// Starts `dir/<name>.h5` (atomic mode: `dir/.<name>.h5.partial`, renamed at the end).
    pub fn create(
        dir: &Path,
        name: &str,
        info: &RecordingInfo,
        opts: RecorderOptions,
    ) -> Result<Self, Hdf5Error> {
        if !is_valid_name(name) {
            return Err(Hdf5Error::BadName(name.to_owned()));
        }
        let path = dir.join(format!("{name}.h5"));
        let write_path = if opts.atomic {
            dir.join(format!(".{name}.h5.partial"))
        } else {
            path.clone()
        };
        let wrap = |op: &str| {
            let p = write_path.clone();
            let op = op.to_owned();
            move |source| Hdf5Error::H5 {
                path: p,
                op,
                source,
            }
        };
        let file = if opts.atomic {
            h5::File::create(&write_path)
        } else {
            h5::File::create_excl(&write_path)
        }
        .map_err(wrap("create"))?;
        let root: &h5::Location = &file;
        text_attr(root, "format", super::hdf5::FORMAT_HDF5)?;
        text_attr(root, "columns", &COLUMNS.join(","))?;
        // The event bits by name, as "name=bit,..." (the sidecar's `events`).
        let names: Vec<String> = selfsense_telemetry::events::NAMES
            .iter()
            .map(|(n, b)| format!("{n}={b}"))
            .collect();
        text_attr(root, "events", &names.join(","))?;
        text_attr(root, "experiment", &info.experiment)?;
        text_attr(root, "software_version", &info.software_version)?;
        text_attr(root, "recorder_version", env!("CARGO_PKG_VERSION"))?;
        text_attr(root, "start_time_utc", &utc_rfc3339(SystemTime::now()))?;
        text_attr(root, "config", &info.config)?;
        scalar_attr(root, "sample_rate_hz", info.sample_rate_hz)?;
        file.new_attr_builder()
            .with_data(info.channels.as_slice())
            .create("channels")
            .map_err(wrap("attribute channels"))?;
        let mut datasets = Vec::with_capacity(COLUMNS.len());
        for (i, c) in COLUMNS.iter().enumerate() {
            let b = file.new_dataset_builder();
            let shape = h5::Extent::resizable(0);
            let ds = match i {
                0 => b.empty::<u64>().chunk(CHUNK_ROWS).shape(shape).create(*c),
                2 | 3 => b.empty::<u8>().chunk(CHUNK_ROWS).shape(shape).create(*c),
                13 | 14 => b.empty::<u32>().chunk(CHUNK_ROWS).shape(shape).create(*c),
                _ => b.empty::<f64>().chunk(CHUNK_ROWS).shape(shape).create(*c),
            }
            .map_err(wrap("create dataset"))?;
            if i == 3 {
                let modes: Vec<&str> = selfsense_telemetry::Mode::ALL
                    .iter()
                    .map(|m| m.as_str())
                    .collect();
                text_attr(&ds, "names", &modes.join(","))?;
            }
            datasets.push(ds);
        }
        file.flush().map_err(wrap("flush"))?;
        Ok(Hdf5Recorder {
            opts,
            path,
            write_path,
            file: Some(file),
            datasets,
            buf: Columns::default(),
            rows: 0,
            last_flush: Instant::now(),
            tally: Tally::default(),
            error: None,
            done: false,
        })
    }

    /// The final path (`dir/<name>.h5`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows appended to the file so far.
    pub fn frames_written(&self) -> u64 {
        self.rows as u64
    }

    /// The first error, if any.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// Buffers one frame; appends the buffer when it holds [`CHUNK_ROWS`] rows or the flush
    /// interval has passed. After an error every frame returns [`Hdf5Error::Stopped`] and is
    /// counted as dropped.
    pub fn write_frame(&mut self, f: &Frame) -> Result<(), Hdf5Error> {
        if self.tally.count(f, self.error.is_some()) {
            return Err(Hdf5Error::Stopped);
        }
        self.buf.push(f);
        if self.buf.len() >= CHUNK_ROWS || self.last_flush.elapsed() >= self.opts.flush_interval {
            self.flush()
        } else {
            Ok(())
        }
    }

    /// Appends the buffered rows and flushes the file.
    pub fn flush(&mut self) -> Result<(), Hdf5Error> {
        self.last_flush = Instant::now();
        if self.error.is_some() {
            return Err(Hdf5Error::Stopped);
        }
        let n = self.buf.len();
        if n == 0 {
            return Ok(());
        }
        let r = self.append();
        self.buf.clear();
        match r {
            Ok(()) => {
                self.rows += n;
                Ok(())
            }
            Err(e) => {
                self.tally.writer_dropped += n as u64;
                self.error = Some(e.to_string());
                Err(e)
            }
        }
    }

    fn append(&self) -> Result<(), Hdf5Error> {
        let (a, n) = (self.rows, self.buf.len());
        let sel = a..a + n;
        for (i, ds) in self.datasets.iter().enumerate() {
            let err = |source| h5_err(ds, &format!("append to {}", COLUMNS[i]), source);
            ds.resize(a + n).map_err(err)?;
            let b = &self.buf;
            match i {
                0 => ds.write_slice(b.tick.as_slice(), sel.clone()),
                1 => ds.write_slice(b.t_s.as_slice(), sel.clone()),
                2 => ds.write_slice(b.channel.as_slice(), sel.clone()),
                3 => ds.write_slice(b.mode.as_slice(), sel.clone()),
                13 => ds.write_slice(b.dropped.as_slice(), sel.clone()),
                14 => ds.write_slice(b.events.as_slice(), sel.clone()),
                k => ds.write_slice(b.floats[k - 4].as_slice(), sel.clone()),
            }
            .map_err(|source| h5_err(ds, &format!("append to {}", COLUMNS[i]), source))?;
        }
        if let Some(f) = &self.file {
            f.flush().map_err(|source| h5_err(f, "flush", source))?;
        }
        Ok(())
    }

    /// Appends what is buffered, writes the closing attributes, closes the file and (atomic
    /// mode) renames it to its final name. Atomic mode: on error the partial file is removed.
    pub fn finish(mut self) -> Result<PathBuf, Hdf5Error> {
        self.done = true;
        let r = self.close();
        if r.is_err() && self.opts.atomic {
            let _ = fs::remove_file(&self.write_path);
        }
        r
    }

    fn close(&mut self) -> Result<PathBuf, Hdf5Error> {
        if self.error.is_none() {
            let _ = self.flush();
        }
        let Some(file) = self.file.take() else {
            return Err(Hdf5Error::Stopped);
        };
        let root: &h5::Location = &file;
        let ticks = self.tally.ticks();
        text_attr(root, "end_time_utc", &utc_rfc3339(SystemTime::now()))?;
        scalar_attr(root, "complete", u8::from(self.error.is_none()))?;
        scalar_attr(root, "frames", self.rows as u64)?;
        scalar_attr(root, "ticks", ticks)?;
        scalar_attr(
            root,
            "dropped_frames",
            self.tally.ring_dropped + self.tally.writer_dropped,
        )?;
        scalar_attr(root, "ring_dropped_frames", self.tally.ring_dropped)?;
        scalar_attr(root, "writer_dropped_frames", self.tally.writer_dropped)?;
        text_attr(root, "error", self.error.as_deref().unwrap_or(""))?;
        self.datasets.clear();
        file.close().map_err(|source| Hdf5Error::H5 {
            path: self.write_path.clone(),
            op: "close".into(),
            source,
        })?;
        if let Some(e) = &self.error {
            return Err(Hdf5Error::Incomplete {
                path: self.write_path.clone(),
                message: e.clone(),
            });
        }
        if self.opts.atomic {
            fs::rename(&self.write_path, &self.path).map_err(|e| Hdf5Error::Incomplete {
                path: self.write_path.clone(),
                message: format!("rename: {e}"),
            })?;
        }
        Ok(self.path.clone())
    }
}

impl Drop for Hdf5Recorder {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        if self.opts.atomic {
            self.datasets.clear();
            self.file = None;
            let _ = fs::remove_file(&self.write_path);
        } else {
            let _ = self.flush();
        }
    }
}
