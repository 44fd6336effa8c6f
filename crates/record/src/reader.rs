//! Streaming readers: [`RecordingReader`] for recordings, [`ColumnReader`] for any CSV with
//! named columns (the replay's and the identification's inputs).
//!
//! Both read one line at a time into a reused buffer (lines longer than [`MAX_LINE`]
//! bytes are an error), so memory stays bounded whatever the file's length. Errors name the
//! file, the line (1-based, the header is line 1) and the column.

use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::path::Path;

use selfsense_telemetry::{events, Frame, Mode, COLUMNS};

use crate::format::parse_f64;

/// The longest line accepted, bytes.
pub const MAX_LINE: usize = 64 * 1024;

/// The warning for a final line without its `\n` (the writer always ends lines).
pub const TRUNCATED_WARNING: &str = "last line truncated (crash?)";

/// The recording columns that may hold NaN (no reference outside control, no truth on the
/// bench). Every other float column must be finite, except [`ESTIMATE_COLUMNS`] on a row
/// whose `events` has [`events::NON_FINITE`] (the observer diverged: that row records it).
pub const NAN_COLUMNS: [&str; 3] = ["y_ref_m", "y_true_m", "f_true_n"];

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

/// Streams the [`Frame`]s of a recording (header exactly the telemetry [`COLUMNS`]).
///
/// Checks every cell: integers in range, a known mode, floats that parse, finite except in
/// [`NAN_COLUMNS`] (and [`ESTIMATE_COLUMNS`] on `NON_FINITE` rows), non-decreasing `tick` and
/// `t_s`. A final line without `\n` (a crash in
/// the middle of a write) is skipped with the warning [`TRUNCATED_WARNING`]. The iterator
/// stops after the first error.
#[derive(Debug)]
pub struct RecordingReader<R> {
    lines: Lines<R>,
    prev: Option<(u64, f64)>,
    failed: bool,
}

impl RecordingReader<BufReader<File>> {
    /// Opens a recording and checks its header.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        Self::from_reader(open_file(path)?, &path.display().to_string())
    }
}

impl<R: BufRead> RecordingReader<R> {
    /// Reads a recording from any buffered reader; `name` appears in the errors.
    pub fn from_reader(r: R, name: &str) -> Result<Self, ReadError> {
        let mut lines = Lines::new(r, name.to_owned());
        let h = lines.header()?;
        for i in 0..COLUMNS.len().max(h.len()) {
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
        })
    }

    /// Warnings so far (a truncated last line).
    pub fn warnings(&self) -> &[String] {
        &self.lines.warnings
    }

    /// The number of the last line read.
    pub fn line(&self) -> u64 {
        self.lines.line
    }

    /// Reads the next frame; `Ok(None)` at the end.
    pub fn read_frame(&mut self) -> Result<Option<Frame>, ReadError> {
        if !self.lines.next_line()? {
            return Ok(None);
        }
        let l = &self.lines;
        l.field_count(COLUMNS.len())?;
        let tick = l.uint(0, COLUMNS[0], u64::MAX)?;
        let t_s = l.float(1, COLUMNS[1], false)?;
        let channel = l.uint(2, COLUMNS[2], u64::from(u8::MAX))? as u8;
        let mode_text = l.cell(3);
        if mode_text.is_empty() {
            return Err(l.empty(COLUMNS[3]));
        }
        let mode = Mode::parse(mode_text).ok_or_else(|| {
            l.unparsable(
                COLUMNS[3],
                mode_text,
                "a mode (off, observe, control, fault)",
            )
        })?;
        let dropped = l.uint(12, COLUMNS[12], u64::from(u32::MAX))? as u32;
        let events = l.uint(13, COLUMNS[13], u64::from(u32::MAX))? as u32;
        let fault_row = events & events::NON_FINITE != 0;
        let mut v = [0.0; 8];
        for (k, x) in v.iter_mut().enumerate() {
            let col = COLUMNS[4 + k];
            let allow =
                NAN_COLUMNS.contains(&col) || (fault_row && ESTIMATE_COLUMNS.contains(&col));
            *x = l.float(4 + k, col, allow)?;
        }
        if let Some((pt, ps)) = self.prev {
            if tick < pt {
                return Err(l.non_monotonic(COLUMNS[0], pt as f64, tick as f64, ""));
            }
            if t_s < ps {
                return Err(l.non_monotonic(COLUMNS[1], ps, t_s, ""));
            }
        }
        self.prev = Some((tick, t_s));
        Ok(Some(Frame {
            tick,
            t_s,
            channel,
            mode,
            y_ref_m: v[0],
            u_v: v[1],
            uo_v: v[2],
            y_hat_m: v[3],
            f_hat_n: v[4],
            y_hat_qs_m: v[5],
            y_true_m: v[6],
            f_true_n: v[7],
            dropped,
            events,
        }))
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
