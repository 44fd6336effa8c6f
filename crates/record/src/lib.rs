//! Recording I/O of selfsense: the crash-tolerant CSV writer with its JSON sidecar
//! ([`CsvRecorder`]), streaming readers with located errors ([`RecordingReader`],
//! [`ColumnReader`]) and, with feature `hdf5`, the HDF5 writer. The daemon's logger thread
//! links this crate, never the RT thread; it depends on `selfsense-telemetry` alone in the
//! workspace. What is computed from a recording (metrics, summaries, plots) is
//! `selfsense-analysis`, which the daemon does not link.
//!
//! # Recording format
//! `<name>.csv`: header line = the telemetry `COLUMNS`
//! (`tick,t_s,channel,mode,y_ref_m,f_ref_n,u_v,uo_v,y_hat_m,f_hat_n,y_hat_qs_m,y_true_m,f_true_n,dropped,events`),
//! then one `\n`-terminated row per frame (per tick and channel), SI units. Integers in decimal,
//! `mode` by name, floats in the shortest form that reads back bit-exactly (`5.123e-6`),
//! non-finite as `nan`/`inf`/`-inf`. `<name>.meta.json`: [`RecordingMeta`], written at the
//! start and rewritten atomically at the close with the final counts.
//!
//! - Offline runner: [`RecorderOptions::ATOMIC`] writes hidden partial files and renames them
//!   in [`CsvRecorder::finish`]; a failed run leaves nothing under the final names.
//! - Daemon: [`RecorderOptions::APPEND`], rows written out at least once a second; a
//!   `kill -9` loses at most the rows of the last second, and the reader skips a cut last line
//!   with a warning. The logger thread owns the ring's consumer and the recorder; see
//!   [`CsvRecorder`] for why that never blocks the loop and how a full disk is reported.
//! - Feature `hdf5`: `Hdf5Recorder`, the same frames as chunked HDF5 datasets.
//! - Feature `test-support` (the readers' tests, through their `[dev-dependencies]`):
//!   `testing`, recordings to read.
//!
//! ```
//! use selfsense_record::{CsvRecorder, RecorderOptions, RecordingInfo, RecordingReader};
//! use selfsense_telemetry::Frame;
//!
//! let dir = tempfile::tempdir().unwrap();
//! let info = RecordingInfo {
//!     experiment: "doc".into(),
//!     software_version: "0.1.0".into(),
//!     sample_rate_hz: 20_000.0,
//!     channels: vec![0],
//!     config: String::new(),
//! };
//! let mut rec = CsvRecorder::create(dir.path(), "recording", &info, RecorderOptions::ATOMIC).unwrap();
//! let frame = Frame { tick: 1, t_s: 5e-5, y_hat_m: 1.234e-6, ..Frame::EMPTY };
//! rec.write_frame(&frame).unwrap();
//! let done = rec.finish().unwrap();
//! let back: Vec<Frame> = RecordingReader::open(&done.csv_path).unwrap()
//!     .collect::<Result<_, _>>().unwrap();
//! assert_eq!(back[0].y_hat_m.to_bits(), frame.y_hat_m.to_bits());
//! ```
#![forbid(unsafe_code)]

pub mod format;
#[cfg(feature = "hdf5")]
pub mod hdf5;
pub mod meta;
pub mod reader;
#[cfg(feature = "test-support")]
pub mod testing;
pub mod writer;

#[cfg(feature = "hdf5")]
pub use hdf5::{Hdf5Error, Hdf5Recorder, FORMAT_HDF5};
pub use meta::{
    meta_path_for, recording_files, write_file_atomic, MetaError, RecordingInfo, RecordingMeta,
    FORMAT_CSV,
};
pub use reader::{
    Anomalies, ColumnReader, ColumnSpec, ReadError, RecordingReader, ESTIMATE_COLUMNS, NAN_COLUMNS,
    TRUNCATED_WARNING,
};
pub use writer::{CsvRecorder, FinishedRecording, RecordError, RecorderOptions, RecorderStatus};
