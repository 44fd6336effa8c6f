//! Streaming readers: [`RecordingReader`] for recordings, [`ColumnReader`] for any CSV with
//! named columns (the replay's and the identification's inputs).
//!
//! Both read one line at a time into a reused buffer (lines longer than [`MAX_LINE`]
//! bytes are an error), so memory stays bounded whatever the file's length. Errors name the
//! file, the line (1-based, the header is line 1) and the column.

use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::path::Path;

use selfsense_telemetry::{events, Frame, Mode, COLUMNS, F_REF_COLUMN};

use crate::format::parse_f64;

/// The longest line accepted, bytes.
pub const MAX_LINE: usize = 64 * 1024;

/// The warning for a final line without its `\n` (the writer always ends lines).
pub const TRUNCATED_WARNING: &str = "last line truncated (crash?)";

/// A displacement beyond this is not physical (a cantilever's tip moves by micrometres), m.
pub const MAX_PHYSICAL_M: f64 = 1.0;
/// A voltage beyond this is not physical (no config allows more than 250 V), V.
pub const MAX_PHYSICAL_V: f64 = 1e4;
/// A force beyond this is not physical (the tip's forces are millinewtons), N.
pub const MAX_PHYSICAL_N: f64 = 1e3;
/// The anomalies described one by one in [`RecordingReader::warnings`]; the rest are counted.
pub const MAX_DETAILED_ANOMALIES: u64 = 20;

/// What a recording's rows show that a whole, consistent recording would not. Every one is
/// also a warning ([`RecordingReader::warnings`], the first [`MAX_DETAILED_ANOMALIES`] of
/// each kind by line) and a `tracing` warning, and the summaries carry the counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Anomalies {
    /// A last line without its newline (a crash or a full disk mid-write), skipped.
    pub cut_lines: u64,
    /// Frames missing between two rows beyond what the `dropped` column counts (a gap in the
    /// ticks that nothing explains).
    pub missing_frames: u64,
    /// Places where such frames are missing.
    pub gaps: u64,
    /// Rows repeating a (tick, channel) already read, or going back within a tick.
    pub duplicated_rows: u64,
    /// Rows of a channel the sidecar does not list.
    pub unknown_channel_rows: u64,
    /// Rows with a non-physical value: |U| or |U_o| above [`MAX_PHYSICAL_V`], a displacement
    /// above [`MAX_PHYSICAL_M`], a force above [`MAX_PHYSICAL_N`].
    pub non_physical_rows: u64,
}

impl Anomalies {
    /// The total count.
    pub fn total(&self) -> u64 {
        self.cut_lines
            + self.gaps
            + self.duplicated_rows
            + self.unknown_channel_rows
            + self.non_physical_rows
    }

    /// One line: `cut last line 1, 100 frames missing in 1 gap, ...` (empty when none).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.cut_lines > 0 {
            parts.push(format!("{} cut line(s) skipped", self.cut_lines));
        }
        if self.gaps > 0 {
            parts.push(format!(
                "{} frame(s) missing in {} gap(s) not counted as dropped",
                self.missing_frames, self.gaps
            ));
        }
        if self.duplicated_rows > 0 {
            parts.push(format!(
                "{} duplicated or out-of-order row(s)",
                self.duplicated_rows
            ));
        }
        if self.unknown_channel_rows > 0 {
            parts.push(format!(
                "{} row(s) of a channel the sidecar does not list",
                self.unknown_channel_rows
            ));
        }
        if self.non_physical_rows > 0 {
            parts.push(format!(
                "{} row(s) with a non-physical value",
                self.non_physical_rows
            ));
        }
        parts.join(", ")
    }
}

/// The recording columns that may hold NaN (no reference outside control, no truth on the
/// bench). Every other float column must be finite, except [`ESTIMATE_COLUMNS`] on a row
/// whose `events` has [`events::NON_FINITE`] (the observer diverged: that row records it).
pub const NAN_COLUMNS: [&str; 4] = ["y_ref_m", "f_ref_n", "y_true_m", "f_true_n"];

/// The observer's outputs, non-finite only on rows flagged [`events::NON_FINITE`].
pub const ESTIMATE_COLUMNS: [&str; 3] = ["y_hat_m", "f_hat_n", "y_hat_qs_m"];

/// What went wrong reading a CSV, and where.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read.
    #[error("{path}: line {line}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The line being read (0: opening).
        line: u64,
        /// The cause.
        source: io::Error,
    },
    /// The file has no complete header line.
    #[error("{path}: no header line (empty file?)")]
    NoHeader {
        /// The file.
        path: String,
    },
    /// A line exceeds [`MAX_LINE`].
    #[error("{path}: line {line}: longer than {max} bytes (not a CSV recording?)")]
    LineTooLong {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// The limit.
        max: usize,
    },
    /// A line is not UTF-8.
    #[error("{path}: line {line}: not valid UTF-8")]
    InvalidUtf8 {
        /// The file.
        path: String,
        /// The line.
        line: u64,
    },
    /// A required column is not in the header.
    #[error("{path}: line 1: missing column '{column}'{hint}")]
    MissingColumn {
        /// The file.
        path: String,
        /// The missing column.
        column: String,
        /// A hint such as "; found 'u' without a unit suffix", or empty.
        hint: String,
    },
    /// A column name appears twice.
    #[error("{path}: line 1: column '{column}' appears twice")]
    DuplicateColumn {
        /// The file.
        path: String,
        /// The column.
        column: String,
    },
    /// A recording's header differs from the telemetry columns.
    #[error("{path}: line 1: header column {index} is '{found}', expected '{expected}'")]
    HeaderMismatch {
        /// The file.
        path: String,
        /// 1-based position.
        index: usize,
        /// What the header has there (empty if it is too short).
        found: String,
        /// What it should have (empty if it is too long).
        expected: String,
    },
    /// A row has the wrong number of cells.
    #[error("{path}: line {line}: {found} cells, the header has {expected}")]
    FieldCount {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// Cells in the row.
        found: usize,
        /// Columns in the header.
        expected: usize,
    },
    /// A cell is empty.
    #[error("{path}: line {line}, column '{column}': empty cell")]
    EmptyCell {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
    },
    /// A cell does not parse.
    #[error("{path}: line {line}, column '{column}': cannot read '{text}' as {expected}")]
    Unparsable {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
        /// The cell.
        text: String,
        /// What was expected ("a number", "an unsigned integer", "a mode: ...").
        expected: &'static str,
    },
    /// NaN or infinity in a column that must be finite.
    #[error(
        "{path}: line {line}, column '{column}': '{text}' is not allowed here (must be finite)"
    )]
    NotFinite {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
        /// The cell.
        text: String,
    },
    /// Time (or tick) does not increase.
    #[error("{path}: line {line}, column '{column}': {value} does not come after the previous row's {prev}{hint}")]
    NonMonotonic {
        /// The file.
        path: String,
        /// The line.
        line: u64,
        /// The column.
        column: String,
        /// The previous row's value.
        prev: f64,
        /// This row's value.
        value: f64,
        /// A hint, or empty.
        hint: String,
    },
}

/// Line splitter shared by the readers: a reused line buffer and cell spans.
#[derive(Debug)]
struct Lines<R> {
    r: R,
    path: String,
    buf: Vec<u8>,
    spans: Vec<(usize, usize)>,
    line: u64,
    warnings: Vec<String>,
    cut_lines: u64,
}

impl<R: BufRead> Lines<R> {
    fn new(r: R, path: String) -> Self {
        Lines {
            r,
            path,
            buf: Vec::with_capacity(512),
            spans: Vec::with_capacity(16),
            line: 0,
            warnings: Vec::new(),
            cut_lines: 0,
        }
    }

    /// Reads the next non-blank complete line and splits it. `false` at the end.
    fn next_line(&mut self) -> Result<bool, ReadError> {
        loop {
            self.buf.clear();
            let n = (&mut self.r)
                .take(MAX_LINE as u64 + 1)
                .read_until(b'\n', &mut self.buf)
                .map_err(|source| ReadError::Io {
                    path: self.path.clone(),
                    line: self.line + 1,
                    source,
                })?;
            if n == 0 {
                return Ok(false);
            }
            self.line += 1;
            if self.buf.last() == Some(&b'\n') {
                self.buf.pop();
                if self.buf.last() == Some(&b'\r') {
                    self.buf.pop();
                }
            } else if self.buf.len() > MAX_LINE {
                return Err(ReadError::LineTooLong {
                    path: self.path.clone(),
                    line: self.line,
                    max: MAX_LINE,
                });
            } else {
                let w = format!("{}: line {}: {TRUNCATED_WARNING}", self.path, self.line);
                tracing::warn!("{w}");
                self.warnings.push(w);
                self.cut_lines += 1;
                return Ok(false);
            }
            if self.line == 1 && self.buf.starts_with(b"\xEF\xBB\xBF") {
                self.buf.drain(..3);
            }
            if self.buf.iter().all(|b| b.is_ascii_whitespace()) {
                continue;
            }
            if std::str::from_utf8(&self.buf).is_err() {
                return Err(ReadError::InvalidUtf8 {
                    path: self.path.clone(),
                    line: self.line,
                });
            }
            self.spans.clear();
            let mut start = 0;
            for (i, &b) in self.buf.iter().enumerate() {
                if b == b',' {
                    self.spans.push((start, i));
                    start = i + 1;
                }
            }
            self.spans.push((start, self.buf.len()));
            return Ok(true);
        }
    }

    fn cells(&self) -> usize {
        self.spans.len()
    }

    /// Cell `i` of the current line, trimmed. (UTF-8 was checked; splitting at an ASCII comma
    /// keeps it valid.)
    fn cell(&self, i: usize) -> &str {
        let (a, b) = self.spans[i];
        std::str::from_utf8(&self.buf[a..b]).unwrap_or("").trim()
    }

    fn header(&mut self) -> Result<Vec<String>, ReadError> {
        if !self.next_line()? {
            return Err(ReadError::NoHeader {
                path: self.path.clone(),
            });
        }
        let h: Vec<String> = (0..self.cells()).map(|i| self.cell(i).to_owned()).collect();
        for (i, c) in h.iter().enumerate() {
            if h[..i].contains(c) {
                return Err(ReadError::DuplicateColumn {
                    path: self.path.clone(),
                    column: c.clone(),
                });
            }
        }
        Ok(h)
    }

    fn field_count(&self, expected: usize) -> Result<(), ReadError> {
        if self.cells() != expected {
            return Err(ReadError::FieldCount {
                path: self.path.clone(),
                line: self.line,
                found: self.cells(),
                expected,
            });
        }
        Ok(())
    }

    fn float(&self, i: usize, column: &str, allow_non_finite: bool) -> Result<f64, ReadError> {
        let text = self.cell(i);
        if text.is_empty() {
            return Err(self.empty(column));
        }
        match parse_f64(text) {
            Some(x) if x.is_finite() || allow_non_finite => Ok(x),
            Some(_) => Err(ReadError::NotFinite {
                path: self.path.clone(),
                line: self.line,
                column: column.to_owned(),
                text: text.to_owned(),
            }),
            None => Err(self.unparsable(column, text, "a number")),
        }
    }

    fn uint(&self, i: usize, column: &str, max: u64) -> Result<u64, ReadError> {
        let text = self.cell(i);
        if text.is_empty() {
            return Err(self.empty(column));
        }
        match text.parse::<u64>() {
            Ok(x) if x <= max => Ok(x),
            _ => Err(self.unparsable(column, text, "an unsigned integer in range")),
        }
    }

    fn empty(&self, column: &str) -> ReadError {
        ReadError::EmptyCell {
            path: self.path.clone(),
            line: self.line,
            column: column.to_owned(),
        }
    }

    fn unparsable(&self, column: &str, text: &str, expected: &'static str) -> ReadError {
        ReadError::Unparsable {
            path: self.path.clone(),
            line: self.line,
            column: column.to_owned(),
            text: text.to_owned(),
            expected,
        }
    }

    fn non_monotonic(&self, column: &str, prev: f64, value: f64, hint: &str) -> ReadError {
        ReadError::NonMonotonic {
            path: self.path.clone(),
            line: self.line,
            column: column.to_owned(),
            prev,
            value,
            hint: hint.to_owned(),
        }
    }
}

fn open_file(path: &Path) -> Result<BufReader<File>, ReadError> {
    File::open(path)
        .map(|f| BufReader::with_capacity(256 * 1024, f))
        .map_err(|source| ReadError::Io {
            path: path.display().to_string(),
            line: 0,
            source,
        })
}

/// Unit suffixes recognised in column names (for hints only).
const UNITS: [&str; 16] = [
    "m", "mm", "um", "nm", "v", "mv", "kv", "n", "mn", "un", "s", "ms", "us", "hz", "c", "nc",
];

/// Explains why `wanted` is missing from `header`: a name without its unit suffix, another
/// unit, or another case.
fn missing_hint(wanted: &str, header: &[String]) -> String {
    let base = match wanted.rsplit_once('_') {
        Some((b, u)) if UNITS.contains(&u) => b,
        _ => wanted,
    };
    for h in header {
        let hl = h.to_ascii_lowercase();
        if hl == wanted {
            return format!("; found '{h}': column names are lower case");
        }
        if hl == base {
            return format!(
                "; found '{h}' without a unit suffix: SI units are required, name it '{wanted}'"
            );
        }
        if let Some((b, u)) = hl.rsplit_once('_') {
            if b == base && UNITS.contains(&u) && base != wanted {
                return format!(
                    "; found '{h}' in other units: convert to SI and name it '{wanted}'"
                );
            }
        }
    }
    String::new()
}

/// Streams the [`Frame`]s of a recording (header exactly the telemetry [`COLUMNS`], or those
/// without [`F_REF_COLUMN`] of recordings made before force control, read with `f_ref_n` NaN).
///
/// Checks every cell: integers in range, a known mode, floats that parse, finite except in
/// [`NAN_COLUMNS`] (and [`ESTIMATE_COLUMNS`] on `NON_FINITE` rows), non-decreasing `tick` and
/// `t_s`. A final line without `\n` (a crash in
/// the middle of a write) is skipped with the warning [`TRUNCATED_WARNING`]. The iterator
/// stops after the first error.
///
/// It also watches for [`Anomalies`]: rows missing beyond the `dropped` count, duplicated rows,
/// channels the sidecar does not list, non-physical values. These do not stop the reading
/// (the frames are returned as they are), but each is a warning, on stderr through `tracing`
/// and in [`RecordingReader::warnings`], and [`RecordingReader::anomalies`] counts them; a
/// last summary warning comes at the end of the file.
#[derive(Debug)]
pub struct RecordingReader<R> {
    lines: Lines<R>,
    prev: Option<(u64, f64)>,
    failed: bool,
    /// The channels the sidecar lists (None: no sidecar; every channel is accepted and the
    /// channel count is the largest channel seen plus one).
    channels: Option<Vec<u8>>,
    seen_channels: usize,
    /// The last row's position in the frame sequence (tick * channels + channel index).
    last_seq: Option<u64>,
    anomalies: Anomalies,
    detailed: [u64; 4],
    ended: bool,
    /// The file's columns: [`COLUMNS`], or those without [`F_REF_COLUMN`].
    layout: Vec<&'static str>,
}

impl RecordingReader<BufReader<File>> {
    /// Opens a recording and checks its header; the sidecar next to it, if readable, gives
    /// the channels.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let mut r = Self::from_reader(open_file(path)?, &path.display().to_string())?;
        if let Ok(meta) = crate::meta::RecordingMeta::read(&crate::meta::meta_path_for(path)) {
            if !meta.channels.is_empty() {
                r.channels = Some(meta.channels);
            }
        }
        Ok(r)
    }
}

impl<R: BufRead> RecordingReader<R> {
    /// Reads a recording from any buffered reader; `name` appears in the errors.
    pub fn from_reader(r: R, name: &str) -> Result<Self, ReadError> {
        let mut lines = Lines::new(r, name.to_owned());
        let h = lines.header()?;
        let before_force = || COLUMNS.iter().copied().filter(|c| *c != F_REF_COLUMN);
        let v1 = h.iter().map(String::as_str).eq(before_force());
        for i in 0..COLUMNS.len().max(h.len()) {
            if v1 {
                break;
            }
            let found = h.get(i).map(String::as_str).unwrap_or("");
            let expected = COLUMNS.get(i).copied().unwrap_or("");
            if found == expected {
                continue;
            }
            if !expected.is_empty() && !h.iter().any(|c| c == expected) {
                return Err(ReadError::MissingColumn {
                    path: name.to_owned(),
                    column: expected.to_owned(),
                    hint: missing_hint(expected, &h),
                });
            }
            return Err(ReadError::HeaderMismatch {
                path: name.to_owned(),
                index: i + 1,
                found: found.to_owned(),
                expected: expected.to_owned(),
            });
        }
        Ok(RecordingReader {
            lines,
            prev: None,
            failed: false,
            channels: None,
            seen_channels: 0,
            last_seq: None,
            anomalies: Anomalies::default(),
            detailed: [0; 4],
            ended: false,
            layout: if v1 {
                before_force().collect()
            } else {
                COLUMNS.to_vec()
            },
        })
    }

    /// The channels the rows must belong to (the sidecar's, which [`RecordingReader::open`]
    /// reads itself).
    pub fn with_channels(mut self, channels: Vec<u8>) -> Self {
        self.channels = Some(channels);
        self
    }

    /// Warnings so far (a truncated last line, every anomaly up to
    /// [`MAX_DETAILED_ANOMALIES`] of each kind, the summary at the end).
    pub fn warnings(&self) -> &[String] {
        &self.lines.warnings
    }

    /// The anomalies found so far.
    pub fn anomalies(&self) -> Anomalies {
        Anomalies {
            cut_lines: self.lines.cut_lines,
            ..self.anomalies
        }
    }

    fn anomaly(&mut self, kind: usize, text: String) {
        self.detailed[kind] += 1;
        if self.detailed[kind] <= MAX_DETAILED_ANOMALIES {
            let w = format!("{}: line {}: {text}", self.lines.path, self.lines.line);
            tracing::warn!("{w}");
            self.lines.warnings.push(w);
        } else if self.detailed[kind] == MAX_DETAILED_ANOMALIES + 1 {
            let w = format!(
                "{}: more anomalies of this kind after line {} are counted, not listed",
                self.lines.path, self.lines.line
            );
            tracing::warn!("{w}");
            self.lines.warnings.push(w);
        }
    }

    fn check(&mut self, f: &Frame) {
        // Non-physical values.
        let big = |x: f64, max: f64| x.is_finite() && x.abs() > max;
        let bad = [
            ("u_v", f.u_v, MAX_PHYSICAL_V, "V"),
            ("uo_v", f.uo_v, MAX_PHYSICAL_V, "V"),
            ("y_ref_m", f.y_ref_m, MAX_PHYSICAL_M, "m"),
            ("y_hat_m", f.y_hat_m, MAX_PHYSICAL_M, "m"),
            ("y_hat_qs_m", f.y_hat_qs_m, MAX_PHYSICAL_M, "m"),
            ("y_true_m", f.y_true_m, MAX_PHYSICAL_M, "m"),
            ("f_hat_n", f.f_hat_n, MAX_PHYSICAL_N, "N"),
            ("f_ref_n", f.f_ref_n, MAX_PHYSICAL_N, "N"),
            ("f_true_n", f.f_true_n, MAX_PHYSICAL_N, "N"),
        ]
        .into_iter()
        .find(|(_, x, max, _)| big(*x, *max));
        if let Some((col, x, max, unit)) = bad {
            self.anomalies.non_physical_rows += 1;
            self.anomaly(
                0,
                format!("column '{col}': {x:e} {unit} is not physical (beyond {max:e} {unit})"),
            );
        }
        // The channel, and the row's place in the frame sequence.
        let index = match &self.channels {
            Some(list) => match list.iter().position(|c| *c == f.channel) {
                Some(i) => Some((i, list.len())),
                None => {
                    self.anomalies.unknown_channel_rows += 1;
                    let listed = format!("{list:?}");
                    self.anomaly(
                        1,
                        format!(
                            "channel {} is not one of the sidecar's channels {listed}",
                            f.channel
                        ),
                    );
                    None
                }
            },
            None => {
                self.seen_channels = self.seen_channels.max(usize::from(f.channel) + 1);
                Some((usize::from(f.channel), self.seen_channels))
            }
        };
        let Some((i, n)) = index else { return };
        let seq = f.tick.saturating_mul(n as u64).saturating_add(i as u64);
        if let Some(last) = self.last_seq {
            if seq <= last {
                self.anomalies.duplicated_rows += 1;
                self.anomaly(
                    2,
                    format!(
                        "tick {} channel {} repeats or comes before a row already read",
                        f.tick, f.channel
                    ),
                );
                return;
            }
            let expected = last + 1 + u64::from(f.dropped);
            if seq > expected {
                let missing = seq - expected;
                self.anomalies.gaps += 1;
                self.anomalies.missing_frames += missing;
                self.anomaly(
                    3,
                    format!(
                        "{missing} frame(s) missing before tick {} channel {} (the dropped \
                         column counts {})",
                        f.tick, f.channel, f.dropped
                    ),
                );
            }
        }
        self.last_seq = Some(seq);
    }

    fn end(&mut self) {
        if self.ended {
            return;
        }
        self.ended = true;
        let a = self.anomalies();
        if a.total() > 0 {
            let w = format!("{}: ANOMALIES: {}", self.lines.path, a.describe());
            tracing::warn!("{w}");
            self.lines.warnings.push(w);
        }
    }

    /// The number of the last line read.
    pub fn line(&self) -> u64 {
        self.lines.line
    }

    /// Reads the next frame; `Ok(None)` at the end.
    pub fn read_frame(&mut self) -> Result<Option<Frame>, ReadError> {
        if !self.lines.next_line()? {
            self.end();
            return Ok(None);
        }
        let l = &self.lines;
        let layout = self.layout.as_slice();
        let n = layout.len();
        l.field_count(n)?;
        let tick = l.uint(0, layout[0], u64::MAX)?;
        let t_s = l.float(1, layout[1], false)?;
        let channel = l.uint(2, layout[2], u64::from(u8::MAX))? as u8;
        let mode_text = l.cell(3);
        if mode_text.is_empty() {
            return Err(l.empty(layout[3]));
        }
        let mode = Mode::parse(mode_text).ok_or_else(|| {
            l.unparsable(
                layout[3],
                mode_text,
                "a mode (off, observe, control, fault, force)",
            )
        })?;
        let dropped = l.uint(n - 2, layout[n - 2], u64::from(u32::MAX))? as u32;
        let events = l.uint(n - 1, layout[n - 1], u64::from(u32::MAX))? as u32;
        let fault_row = events & events::NON_FINITE != 0;
        // The float columns by name, in COLUMNS order; a v1 file has no f_ref_n.
        let mut v = [f64::NAN; 9];
        for (k, x) in v.iter_mut().enumerate() {
            let col = COLUMNS[4 + k];
            let Some(at) = layout.iter().position(|c| *c == col) else {
                continue;
            };
            let allow =
                NAN_COLUMNS.contains(&col) || (fault_row && ESTIMATE_COLUMNS.contains(&col));
            *x = l.float(at, col, allow)?;
        }
        if let Some((pt, ps)) = self.prev {
            if tick < pt {
                return Err(l.non_monotonic(layout[0], pt as f64, tick as f64, ""));
            }
            if t_s < ps {
                return Err(l.non_monotonic(layout[1], ps, t_s, ""));
            }
        }
        self.prev = Some((tick, t_s));
        let frame = Frame {
            tick,
            t_s,
            channel,
            mode,
            y_ref_m: v[0],
            f_ref_n: v[1],
            u_v: v[2],
            uo_v: v[3],
            y_hat_m: v[4],
            f_hat_n: v[5],
            y_hat_qs_m: v[6],
            y_true_m: v[7],
            f_true_n: v[8],
            dropped,
            events,
        };
        self.check(&frame);
        Ok(Some(frame))
    }
}

impl<R: BufRead> Iterator for RecordingReader<R> {
    type Item = Result<Frame, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let r = self.read_frame();
        self.failed = r.is_err();
        r.transpose()
    }
}

/// One column a [`ColumnReader`] should read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColumnSpec {
    /// The header name, with its unit suffix (`u_v`).
    pub name: String,
    /// Missing from the header: error if required, NaN in every row if optional.
    pub required: bool,
    /// Whether NaN and infinities are accepted in the cells.
    pub allow_non_finite: bool,
    /// Whether the values must strictly increase from row to row (time).
    pub increasing: bool,
}

impl ColumnSpec {
    /// A required, finite column.
    pub fn required(name: &str) -> Self {
        ColumnSpec {
            name: name.to_owned(),
            required: true,
            allow_non_finite: false,
            increasing: false,
        }
    }

    /// An optional, finite column.
    pub fn optional(name: &str) -> Self {
        ColumnSpec {
            required: false,
            ..Self::required(name)
        }
    }

    /// Also accept NaN and infinities.
    pub fn allow_non_finite(mut self) -> Self {
        self.allow_non_finite = true;
        self
    }

    /// Require strictly increasing values.
    pub fn increasing(mut self) -> Self {
        self.increasing = true;
        self
    }
}

/// Streams chosen numeric columns of a CSV, by name, as `f64` rows in the order of the specs.
///
/// The header is line 1; other columns may exist (their cells are not parsed, but each row
/// must have as many cells as the header). Errors carry line and column, see [`ReadError`].
#[derive(Debug)]
pub struct ColumnReader<R> {
    lines: Lines<R>,
    header: Vec<String>,
    specs: Vec<ColumnSpec>,
    index: Vec<Option<usize>>,
    prev: Vec<f64>,
    failed: bool,
}

impl ColumnReader<BufReader<File>> {
    /// Opens a CSV and maps the specs to its header.
    pub fn open(path: &Path, specs: Vec<ColumnSpec>) -> Result<Self, ReadError> {
        Self::from_reader(open_file(path)?, &path.display().to_string(), specs)
    }
}

impl<R: BufRead> ColumnReader<R> {
    /// Reads from any buffered reader; `name` appears in the errors.
    pub fn from_reader(r: R, name: &str, specs: Vec<ColumnSpec>) -> Result<Self, ReadError> {
        let mut lines = Lines::new(r, name.to_owned());
        let header = lines.header()?;
        let mut index = Vec::with_capacity(specs.len());
        for s in &specs {
            let i = header.iter().position(|h| *h == s.name);
            if i.is_none() && s.required {
                return Err(ReadError::MissingColumn {
                    path: name.to_owned(),
                    column: s.name.clone(),
                    hint: missing_hint(&s.name, &header),
                });
            }
            index.push(i);
        }
        Ok(ColumnReader {
            lines,
            header,
            prev: vec![f64::NEG_INFINITY; specs.len()],
            specs,
            index,
            failed: false,
        })
    }

    /// The header's column names.
    pub fn header(&self) -> &[String] {
        &self.header
    }

    /// Whether spec `k`'s column is in the file.
    pub fn has(&self, k: usize) -> bool {
        self.index.get(k).is_some_and(Option::is_some)
    }

    /// The number of the last line read.
    pub fn line(&self) -> u64 {
        self.lines.line
    }

    /// Warnings so far (a truncated last line).
    pub fn warnings(&self) -> &[String] {
        &self.lines.warnings
    }

    /// The error for a non-increasing value of spec `k` on the current line, for callers that
    /// check monotonicity themselves (e.g. after filtering rows).
    pub fn non_monotonic(&self, k: usize, prev: f64, value: f64, hint: &str) -> ReadError {
        self.lines
            .non_monotonic(&self.specs[k].name, prev, value, hint)
    }

    /// Reads the next row into `out` (one value per spec; NaN for absent optional columns).
    /// `Ok(false)` at the end. `out` must have one slot per spec.
    pub fn read_row(&mut self, out: &mut [f64]) -> Result<bool, ReadError> {
        if !self.lines.next_line()? {
            return Ok(false);
        }
        self.lines.field_count(self.header.len())?;
        for (k, s) in self.specs.iter().enumerate() {
            let x = match self.index[k] {
                Some(i) => self.lines.float(i, &s.name, s.allow_non_finite)?,
                None => f64::NAN,
            };
            if s.increasing && self.index[k].is_some() {
                if x <= self.prev[k] {
                    return Err(self.lines.non_monotonic(&s.name, self.prev[k], x, ""));
                }
                self.prev[k] = x;
            }
            if let Some(o) = out.get_mut(k) {
                *o = x;
            }
        }
        Ok(true)
    }
}

impl<R: BufRead> Iterator for ColumnReader<R> {
    type Item = Result<Vec<f64>, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let mut row = vec![0.0; self.specs.len()];
        match self.read_row(&mut row) {
            Ok(true) => Some(Ok(row)),
            Ok(false) => None,
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}
