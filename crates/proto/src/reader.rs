//! Reading lines with a length limit, so a peer cannot make the daemon buffer unbounded data.
//!
//! [`read_line_limited`] never holds more than `max_bytes` of a line plus what the `BufRead`
//! already buffered. [`RequestReader`] wraps it for the daemon: each line becomes a request
//! or a precise error; an oversize line is fatal (reply with the error, then close).
//!
//! ```
//! use selfsense_proto::reader::{Incoming, RequestReader};
//! let input = b"{\"v\":1,\"cmd\":\"status\"}\n{\"v\":1,\"cmd\":\"nope\"}\n";
//! let mut r = RequestReader::new(&input[..]);
//! assert!(matches!(r.next_request().unwrap(), Incoming::Request(_)));
//! assert!(matches!(r.next_request().unwrap(), Incoming::Invalid(_)));
//! assert!(matches!(r.next_request().unwrap(), Incoming::Closed));
//! ```

use std::io::{self, BufRead};

use crate::error::{DecodeError, ErrorCode};
use crate::request::Request;
use crate::MAX_LINE_BYTES;

/// Why a line could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LineError {
    /// The line exceeds the limit; the rest of it was not read.
    #[error("line longer than {max_bytes} bytes")]
    TooLong {
        /// The limit.
        max_bytes: usize,
    },
    /// The underlying reader failed.
    #[error("read failed: {0}")]
    Io(#[from] io::Error),
}

/// Read one line into `buf` (cleared first), without the `\n` (and a `\r` before it).
/// Returns `Ok(false)` at end of input with nothing read; a last line without `\n` counts as
/// a line. Fails with [`LineError::TooLong`] as soon as more than `max_bytes` have been seen
/// without a newline, leaving the rest unread.
pub fn read_line_limited<R: BufRead + ?Sized>(
    reader: &mut R,
    buf: &mut Vec<u8>,
    max_bytes: usize,
) -> Result<bool, LineError> {
    buf.clear();
    loop {
        let available = match reader.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(LineError::Io(e)),
        };
        if available.is_empty() {
            if buf.last() == Some(&b'\r') {
                buf.pop();
            }
            return Ok(!buf.is_empty());
        }
        match available.iter().position(|&b| b == b'\n') {
            Some(i) => {
                let cr = if i > 0 {
                    available[i - 1] == b'\r'
                } else {
                    buf.last() == Some(&b'\r')
                };
                if buf.len() + i - usize::from(cr) > max_bytes {
                    return Err(LineError::TooLong { max_bytes });
                }
                buf.extend_from_slice(&available[..i]);
                reader.consume(i + 1);
                if buf.last() == Some(&b'\r') {
                    buf.pop();
                }
                return Ok(true);
            }
            None => {
                let n = available.len();
                // One byte of slack for a `\r` that may precede the newline.
                if buf.len() + n > max_bytes + 1 {
                    return Err(LineError::TooLong { max_bytes });
                }
                buf.extend_from_slice(available);
                reader.consume(n);
            }
        }
    }
}

/// What the next line brought.
#[derive(Debug)]
pub enum Incoming {
    /// A valid request.
    Request(Request),
    /// A line that is not a valid request: reply with the error and keep reading.
    Invalid(DecodeError),
    /// The peer closed the connection (or a fatal error was already returned).
    Closed,
}

/// A fatal read error.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The line was too long: send `error` (code `line-too-long`), then close the connection.
    #[error("{error}")]
    LineTooLong {
        /// The error response to send.
        error: DecodeError,
    },
    /// The connection failed.
    #[error("read failed: {0}")]
    Io(#[from] io::Error),
}

/// Reads requests, one per line, with [`MAX_LINE_BYTES`] (or a chosen) limit. Blank lines are
/// skipped.
pub struct RequestReader<R> {
    inner: R,
    buf: Vec<u8>,
    max_bytes: usize,
    done: bool,
}

impl<R: BufRead> RequestReader<R> {
    /// A reader with the default limit [`MAX_LINE_BYTES`].
    pub fn new(inner: R) -> Self {
        Self::with_limit(inner, MAX_LINE_BYTES)
    }

    /// A reader with a chosen line limit, bytes.
    pub fn with_limit(inner: R, max_bytes: usize) -> Self {
        Self {
            inner,
            buf: Vec::new(),
            max_bytes,
            done: false,
        }
    }

    /// The next request. After an error, [`Incoming::Closed`] forever.
    pub fn next_request(&mut self) -> Result<Incoming, ReadError> {
        loop {
            if self.done {
                return Ok(Incoming::Closed);
            }
            match read_line_limited(&mut self.inner, &mut self.buf, self.max_bytes) {
                Ok(false) => {
                    self.done = true;
                    return Ok(Incoming::Closed);
                }
                Ok(true) => {
                    if self.buf.iter().all(|b| b.is_ascii_whitespace()) {
                        continue;
                    }
                    return Ok(match Request::decode(&self.buf) {
                        Ok(r) => Incoming::Request(r),
                        Err(e) => Incoming::Invalid(e),
                    });
                }
                Err(LineError::TooLong { max_bytes }) => {
                    self.done = true;
                    return Err(ReadError::LineTooLong {
                        error: DecodeError::new(
                            None,
                            ErrorCode::LineTooLong,
                            format!(
                                "request line longer than {max_bytes} bytes: the connection is closed"
                            ),
                        ),
                    });
                }
                Err(LineError::Io(e)) => {
                    self.done = true;
                    return Err(ReadError::Io(e));
                }
            }
        }
    }

    /// The inner reader.
    pub fn into_inner(self) -> R {
        self.inner
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufReader, Read};

    /// A reader that yields `total` bytes of `b'a'` and counts what was pulled from it.
    struct Endless {
        pulled: usize,
    }

    impl Read for Endless {
        fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
            out.fill(b'a');
            self.pulled += out.len();
            Ok(out.len())
        }
    }

    #[test]
    fn oversize_line_stops_without_reading_everything() {
        let mut r = BufReader::with_capacity(4096, Endless { pulled: 0 });
        let mut buf = Vec::new();
        let e = read_line_limited(&mut r, &mut buf, 64 * 1024).unwrap_err();
        assert!(matches!(e, LineError::TooLong { max_bytes: 65536 }));
        // At most the limit plus one buffer fill was read from an endless stream.
        assert!(
            r.get_ref().pulled <= 64 * 1024 + 2 * 4096,
            "{}",
            r.get_ref().pulled
        );
        assert!(buf.len() <= 64 * 1024 + 1);
    }

    #[test]
    fn lines_at_the_limit_pass_and_one_more_byte_fails() {
        let mut ok = vec![b'x'; 100];
        ok.extend_from_slice(b"\r\n");
        ok.extend(vec![b'y'; 101]);
        ok.push(b'\n');
        let mut r = &ok[..];
        let mut buf = Vec::new();
        assert!(read_line_limited(&mut r, &mut buf, 100).unwrap());
        assert_eq!(buf, vec![b'x'; 100]);
        assert!(matches!(
            read_line_limited(&mut r, &mut buf, 100),
            Err(LineError::TooLong { .. })
        ));
    }

    #[test]
    fn last_line_without_newline_and_eof() {
        let mut r = &b"a\nbc"[..];
        let mut buf = Vec::new();
        assert!(read_line_limited(&mut r, &mut buf, 10).unwrap());
        assert_eq!(buf, b"a");
        assert!(read_line_limited(&mut r, &mut buf, 10).unwrap());
        assert_eq!(buf, b"bc");
        assert!(!read_line_limited(&mut r, &mut buf, 10).unwrap());
    }

    #[test]
    fn request_reader_reports_and_closes_on_oversize() {
        let mut input = b"{\"v\":1,\"cmd\":\"status\"}\n\n".to_vec();
        input.extend(vec![b' '; 200]);
        input.extend_from_slice(b"\n{\"v\":1,\"cmd\":\"status\"}\n");
        let mut r = RequestReader::with_limit(&input[..], 100);
        assert!(matches!(r.next_request().unwrap(), Incoming::Request(_)));
        match r.next_request() {
            Err(ReadError::LineTooLong { error }) => {
                assert_eq!(error.error.code, ErrorCode::LineTooLong)
            }
            other => panic!("expected LineTooLong, got {other:?}"),
        }
        assert!(matches!(r.next_request().unwrap(), Incoming::Closed));
    }
}
