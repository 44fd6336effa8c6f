//! The bodies of the fuzz targets under `fuzz/` (cargo-fuzz, libFuzzer), shared with the
//! normal test suite: `tests/fuzz_corpus.rs` replays every committed corpus and regression
//! input through them and feeds them random inputs with proptest. Each body panics only
//! when a parser breaks a promise (a panic inside a parser, or a property below).

use std::io::Cursor;
use std::path::Path;

use selfsense_proto::reader::{Incoming, ReadError, RequestReader};
use selfsense_proto::units::parse_quantity;
use selfsense_proto::Request;
use selfsense_record::reader::{ColumnReader, ColumnSpec, RecordingReader};

/// Lines read per input at most (an input of N bytes has at most N + 1 lines anyway).
const MAX_LINES: usize = 100_000;

/// Target `proto_request`: one request line decoded, the same bytes through a
/// [`RequestReader`] with a 256-byte limit, and every line as a quantity with units.
///
/// Properties: decoding never panics; a decoded request re-encodes to a line that decodes
/// to the same request; the reader never returns a line beyond its limit and, after a
/// fatal error, only `Closed`.
pub fn proto_request(data: &[u8]) {
    if let Ok(r) = Request::decode(data) {
        let line = r.encode_line();
        let again = Request::decode(line.trim_end().as_bytes());
        assert_eq!(
            again.as_ref().ok(),
            Some(&r),
            "re-encoded as {line:?}: {again:?}"
        );
    }
    let mut reader = RequestReader::with_limit(Cursor::new(data), 256);
    let mut fatal = false;
    for _ in 0..MAX_LINES {
        match reader.next_request() {
            Ok(Incoming::Closed) => break,
            Ok(_) => assert!(!fatal, "a request after a fatal error"),
            Err(ReadError::LineTooLong { .. }) | Err(ReadError::Io(_)) => fatal = true,
        }
    }
    if let Ok(text) = std::str::from_utf8(data) {
        for line in text.lines().take(64) {
            if let Ok(q) = parse_quantity("fuzz", line) {
                let _ = q;
            }
        }
    }
}

/// Target `config_actuator`: the input as an actuator model file. The first line, if it
/// starts with `#set `, is a `--set` override.
///
/// Property: never panics; an accepted model has a finite, positive sample period and
/// positive finite output limits (what the loop relies on).
pub fn config_actuator(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let overrides: Vec<String> = text
        .lines()
        .next()
        .and_then(|l| l.strip_prefix("#set "))
        .map(|o| vec![o.to_owned()])
        .unwrap_or_default();
    if let Ok(plan) = selfsense_config::parse_actuator(Path::new("fuzz.toml"), text, &overrides) {
        assert!(plan.ts_s.is_finite() && plan.ts_s > 0.0);
        let o = plan.output;
        for v in [o.u_max_v, o.slew_v_per_s, o.ramp_down_v_per_s] {
            assert!(v.is_finite() && v > 0.0);
        }
        assert!(o.u_max_v <= 250.0);
    }
}

/// Target `record_reader`: the input as a CSV recording, read with [`RecordingReader`]
/// and with a [`ColumnReader`] on three of its columns.
///
/// Properties: never panics; `tick` never decreases across the frames returned; after an
/// error the reader is not asked again.
pub fn record_reader(data: &[u8]) {
    if let Ok(mut r) = RecordingReader::from_reader(Cursor::new(data), "fuzz.csv") {
        let mut last_tick = None;
        for _ in 0..MAX_LINES {
            match r.read_frame() {
                Ok(Some(f)) => {
                    if let Some(t) = last_tick {
                        assert!(f.tick >= t, "tick {} after {t}", f.tick);
                    }
                    last_tick = Some(f.tick);
                }
                Ok(None) | Err(_) => break,
            }
        }
    }
    let specs = vec![
        ColumnSpec::required("t_s").increasing(),
        ColumnSpec::required("u_v"),
        ColumnSpec::optional("y_true_m").allow_non_finite(),
    ];
    if let Ok(mut r) = ColumnReader::from_reader(Cursor::new(data), "fuzz.csv", specs) {
        let mut row = [0.0; 3];
        for _ in 0..MAX_LINES {
            match r.read_row(&mut row) {
                Ok(true) => {}
                Ok(false) | Err(_) => break,
            }
        }
    }
}
