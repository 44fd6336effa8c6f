//! The JSON sidecar `<name>.meta.json` that describes a recording.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The value of [`RecordingMeta::format`] for the CSV recordings of this crate.
pub const FORMAT_CSV: &str = "selfsense-csv-1";

/// What the caller knows about a recording when it starts it.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingInfo {
    /// Experiment or session name; plots take their title from it.
    pub experiment: String,
    /// Version of the program that records (e.g. the daemon's `CARGO_PKG_VERSION` and git hash).
    pub software_version: String,
    /// Loop rate, ticks per second.
    pub sample_rate_hz: f64,
    /// The actuator channels that appear in the `channel` column.
    pub channels: Vec<u8>,
    /// The run's configuration, verbatim (TOML text).
    pub config: String,
}

/// The sidecar of a recording: written when the recording starts, rewritten atomically when it
/// closes. A sidecar with `complete: false` belongs to a recording that did not close (crash or
/// `kill -9`): its counts are those of the start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingMeta {
    /// Format tag, [`FORMAT_CSV`].
    pub format: String,
    /// The CSV's columns, in order (the telemetry `COLUMNS`).
    pub columns: Vec<String>,
    /// The `mode` column's names, by code (HDF5 stores the code).
    #[serde(default)]
    pub modes: Vec<String>,
    /// The `events` column's bits by name (`selfsense_telemetry::events::NAMES`).
    #[serde(default)]
    pub events: std::collections::BTreeMap<String, u32>,
    /// Experiment or session name.
    pub experiment: String,
    /// Version of the recording program.
    pub software_version: String,
    /// Version of this crate (the writer).
    pub recorder_version: String,
    /// Start time, RFC 3339 UTC.
    pub start_time_utc: String,
    /// End time, RFC 3339 UTC; `None` while recording or after a crash.
    pub end_time_utc: Option<String>,
    /// Loop rate, ticks per second.
    pub sample_rate_hz: f64,
    /// Actuator channels.
    pub channels: Vec<u8>,
    /// The run's configuration, verbatim.
    pub config: String,
    /// Whether the recording was closed normally.
    pub complete: bool,
    /// Rows written.
    pub frames: u64,
    /// Ticks covered: last tick - first tick + 1 (0 if no row).
    pub ticks: u64,
    /// All frames lost: dropped by the telemetry ring (the sum of the frames' `dropped`) plus
    /// frames the writer could not write after an I/O error.
    pub dropped_frames: u64,
    /// Of those, frames the ring dropped.
    pub ring_dropped_frames: u64,
    /// Of those, frames the writer dropped after an I/O error.
    pub writer_dropped_frames: u64,
    /// The first I/O error, if any.
    pub error: Option<String>,
}

/// The sidecar path of a CSV recording: `dir/name.csv` -> `dir/name.meta.json`.
pub fn meta_path_for(csv: &Path) -> PathBuf {
    let stem = csv
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    csv.with_file_name(format!("{stem}.meta.json"))
}

/// Errors of reading a sidecar.
#[derive(Debug, thiserror::Error)]
pub enum MetaError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The sidecar.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a valid sidecar.
    #[error("{path}: not a recording sidecar: {source}")]
    Json {
        /// The sidecar.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
}

impl RecordingMeta {
    /// Reads a sidecar.
    pub fn read(path: &Path) -> Result<Self, MetaError> {
        let text = fs::read_to_string(path).map_err(|source| MetaError::Io {
            path: path.to_owned(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| MetaError::Json {
            path: path.to_owned(),
            source,
        })
    }

    /// Writes the sidecar to `path` atomically ([`write_file_atomic`]).
    pub(crate) fn write_atomic(&self, path: &Path) -> std::io::Result<()> {
        let mut text = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
        text.push(b'\n');
        write_file_atomic(path, &text)
    }
}

/// Writes `bytes` to `path` atomically: to `path.tmp` (created anew), fsync, rename over
/// `path`. On any error the temporary file is removed and `path` is untouched: a full disk
/// leaves neither a `.tmp` file nor a 0-byte or half-written `path`.
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    // A temporary file left by a killed writer (or a link someone put there) is removed,
    // not followed.
    let _ = fs::remove_file(&tmp);
    let result = (|| {
        let mut f = File::options().write(true).create_new(true).open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// The files of the recording `dir/<name>`: the CSV, its sidecar, the daemon's loop timing
/// and the HDF5 file (`.csv`, `.meta.json`, `.timing.json`, `.h5`). A new recording must
/// find none of them: none is ever overwritten.
pub fn recording_files(dir: &Path, name: &str) -> [PathBuf; 4] {
    ["csv", "meta.json", "timing.json", "h5"].map(|ext| dir.join(format!("{name}.{ext}")))
}
