//! Error codes and the error a request decoder returns.

use serde::{Deserialize, Serialize};

/// What kind of error a response carries. A client reacts to the code; the message is for
/// the person.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorCode {
    /// The line is longer than the limit; the connection is closed after this error.
    LineTooLong,
    /// The line is not UTF-8 or not JSON, or not a JSON object.
    BadJson,
    /// `v` is missing or not a version this side speaks.
    BadVersion,
    /// `cmd` names no known command.
    UnknownCommand,
    /// A required field is absent.
    MissingField,
    /// A field is present but has the wrong JSON type.
    BadField,
    /// A field that this command does not take.
    UnknownField,
    /// A field has the right type but a value that is not allowed (unit, dimension, range).
    BadValue,
    /// The request is valid but not permitted (e.g. would exceed a limit).
    NotPermitted,
    /// The request is valid but not in the current state (e.g. `record stop` when not
    /// recording).
    BadState,
    /// The loop is in fault.
    Fault,
    /// The daemon failed internally.
    Internal,
    /// A code from a newer peer that this side does not know.
    #[serde(other)]
    Unknown,
}

impl ErrorCode {
    /// The wire name, e.g. `bad-value`.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::LineTooLong => "line-too-long",
            ErrorCode::BadJson => "bad-json",
            ErrorCode::BadVersion => "bad-version",
            ErrorCode::UnknownCommand => "unknown-command",
            ErrorCode::MissingField => "missing-field",
            ErrorCode::BadField => "bad-field",
            ErrorCode::UnknownField => "unknown-field",
            ErrorCode::BadValue => "bad-value",
            ErrorCode::NotPermitted => "not-permitted",
            ErrorCode::BadState => "bad-state",
            ErrorCode::Fault => "fault",
            ErrorCode::Internal => "internal",
            ErrorCode::Unknown => "unknown",
        }
    }
}

/// The error body of a response: `{"code": "bad-value", "message": "..."}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[error("{}: {message}", .code.as_str())]
pub struct ErrorBody {
    /// What kind of error.
    pub code: ErrorCode,
    /// What exactly was wrong: which field, which value, what is allowed.
    pub message: String,
}

impl ErrorBody {
    /// An error body.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }
}

/// A line that could not be decoded into a message. Carries the request `id` when it could be
/// read, so the error response can echo it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {}", .error.code.as_str(), .error.message)]
pub struct DecodeError {
    /// The request's `id`, when it was readable.
    pub id: Option<u64>,
    /// Code and message for the error response.
    pub error: ErrorBody,
}

impl DecodeError {
    pub(crate) fn new(id: Option<u64>, code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            id,
            error: ErrorBody::new(code, message),
        }
    }

    /// `line` as text; a `bad-json` error naming the first invalid byte otherwise (`what`:
    /// "request" or "message").
    pub(crate) fn utf8<'a>(line: &'a [u8], what: &str) -> Result<&'a str, DecodeError> {
        std::str::from_utf8(line).map_err(|e| {
            DecodeError::new(
                None,
                ErrorCode::BadJson,
                format!("{what} is not UTF-8 (invalid byte at {})", e.valid_up_to()),
            )
        })
    }
}
