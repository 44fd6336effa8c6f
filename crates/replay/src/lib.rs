//! selfsense replay: the daemon's complete observer run offline, tick by tick, over recorded
//! `U` and `U_o`, to see what it would have estimated with other parameters (a new
//! identification, the paper's literal observer against the corrected one), or to check the
//! observer against data this project did not produce.
//! Workspace crates it depends on: `config`, `observer`, `record`, `telemetry` (`experiment`
//! in tests). Never on the RT thread: an offline tool.
//!
//! - Inputs ([`InputFormat`]): the project's own recording (its `y_true_m`/`f_true_n` serve as
//!   the external sensors, and the `events` bits [`RESETTING_EVENTS`] drive the observer's
//!   `resetting` input exactly as the engine did), or any CSV with a time column (or ticks and
//!   a period), `U` and `U_o`, optionally `y_ref`, external sensors `y_ext`/`f_ext` and the
//!   reset relay `reset`, with units in the headers (`u_v`, `U [V]`, `y_ext_um`; see
//!   [`columns`]).
//! - The rows go on the config's tick grid ([`GridOptions`]): a sample period that differs
//!   beyond a tolerance, non-increasing time, missing samples, NaN or empty cells are errors
//!   naming the line and the column, unless the input is resampled explicitly.
//! - Each tick calls [`selfsense_observer::CompleteObserver::step`] with the same arguments as
//!   the engine (`u_v` = the voltage held over the interval that ended at the sample); the
//!   frame is filled as the engine fills it ([`Replayer`]). So replaying a `selfsense simulate`
//!   recording with its config reproduces its `y_hat`, `F_hat` and `y_hat_qs` exactly.
//! - [`replay_to_dir`] streams (bounded memory, any length) into `DIR/recording.csv` (the
//!   recording format) and `DIR/summary.json` ([`ReplaySummary`]: the errors of `y_hat`,
//!   `y_hat_qs` and `F_hat` against the external sensors per window, and for a recording
//!   input the difference from the recorded estimates). Nothing appears in `DIR` unless the
//!   replay completes.
//!
//! What a replay cannot know (documented in `docs/replay.md`): contact-mode commands sent to
//! the daemon while it recorded (the config's initial mode is used throughout), and the
//! observer's history before a recording's first row (a recording that does not start at tick
//! 0 is replayed from rest, with a warning).
//!
//! ```no_run
//! use selfsense_replay::{replay_to_dir, ReplayOptions};
//! use std::path::Path;
//! let opts = ReplayOptions {
//!     overrides: vec!["observer.force_correction=paper".into()],
//!     ..ReplayOptions::default()
//! };
//! let out = replay_to_dir(
//!     Path::new("bench.csv"),
//!     Path::new("config/paper-actuator.toml"),
//!     Path::new("replay-paper"),
//!     &opts,
//!     &mut |_read, _size| {},
//! )?;
//! println!("{:?}", out.summary.channels[0].error_windows[0].y_error_m);
//! # Ok::<(), selfsense_replay::ReplayError>(())
//! ```
#![forbid(unsafe_code)]

use std::path::PathBuf;

pub mod columns;
mod grid;
mod input;
mod replayer;
mod run;
pub mod summary;

pub use columns::{ColumnMap, Role};
pub use grid::{GapPolicy, GridOptions, UTiming};
pub use input::{InputFormat, RESETTING_EVENTS};
pub use replayer::{Replayer, TickInput, OBSERVER_EVENTS};
pub use run::{
    contact_override, parse_window, replay_frames, replay_to_dir, variant_override, ReplayOptions,
    ReplayOutcome, ReplayStats, DEFAULT_PERIOD_TOLERANCE,
};
pub use summary::ReplaySummary;

/// The observer variant, re-exported for `--variant`.
pub use selfsense_observer::ForceCorrection;

/// Why a replay failed. Input errors name the file, the line (the header is line 1) and the
/// column.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The config (or an override) is invalid.
    #[error("config: {0}")]
    Config(#[from] selfsense_config::ConfigError),
    /// The observer could not be built from the config.
    #[error("observer: {0}")]
    Observer(String),
    /// The input could not be read or a cell is invalid (missing column, NaN, empty cell,
    /// unparsable number, ...).
    #[error("{0}")]
    Read(#[from] selfsense_record::ReadError),
    /// The input's content does not fit the replay (units, sample period, time order, gaps).
    #[error("{path}: line {line}, column '{column}': {message}")]
    Input {
        /// The input file.
        path: String,
        /// 1-based line (1: the header).
        line: u64,
        /// The column's header.
        column: String,
        /// What is wrong and what to do.
        message: String,
    },
    /// The input has no row for the channel.
    #[error("{path}: no rows for channel {channel} ({seen})")]
    NoRows {
        /// The input file.
        path: String,
        /// The channel asked for.
        channel: u8,
        /// What the file has.
        seen: String,
    },
    /// A command-line option is invalid.
    #[error("{option}: {message}")]
    Option {
        /// The option.
        option: &'static str,
        /// What is wrong.
        message: String,
    },
    /// Writing the output failed.
    #[error("{path}: {op}: {source}")]
    Output {
        /// The file or directory.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// The recorder failed.
    #[error("recording: {0}")]
    Record(#[from] selfsense_record::RecordError),
}

impl ReplayError {
    /// An [`ReplayError::Input`]: what is wrong at `line` of `path`, in `column`.
    pub(crate) fn input(path: &str, line: u64, column: &str, message: impl Into<String>) -> Self {
        ReplayError::Input {
            path: path.to_owned(),
            line,
            column: column.to_owned(),
            message: message.into(),
        }
    }
}
