//! What the daemon sends back: one JSON object per line.
//!
//! ```text
//! {"v":1,"id":4,"result":{"kind":"status", ...}}
//! {"v":1,"id":4,"error":{"code":"bad-value","message":"reference '5' has no unit: write e.g. 5um"}}
//! {"v":1,"frame":{"tick":20000,"t_s":1.0,"channels":[...],"dropped":0}}
//! ```
//!
//! A response carries `result` or `error` and the request's `id` (if it had one); a frame,
//! streamed after `watch`, carries `frame` and no id; a batch of buckets, streamed after
//! `scope`, carries `scope` ([`crate::scope::ScopeBatch`]) and no id.

use serde::{Deserialize, Serialize};

use crate::error::{DecodeError, ErrorBody, ErrorCode};
use crate::scope::ScopeBatch;
use crate::status::{
    CalibrationReport, LatencyHistograms, Limits, RecordingInfo, StatusReport, WatchFrame,
};
use crate::PROTOCOL_VERSION;

/// The result of a successful request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Payload {
    /// Done; nothing to report (mode, ref, reset, shutdown).
    Ack,
    /// Answer to `status`.
    Status(Box<StatusReport>),
    /// Answer to `limits`.
    Limits(Limits),
    /// Answer to `record-start`: where the recording goes.
    Recording(RecordingInfo),
    /// Answer to `watch`: frames follow at this rate (0: stopped).
    Watching {
        /// Frame rate, Hz.
        rate_hz: f64,
    },
    /// Answer to `scope`: batches of buckets follow (`bucket_ticks` 0: stopped).
    Scoping {
        /// Ticks per bucket.
        bucket_ticks: u32,
        /// The loop's rate, Hz (a bucket lasts `bucket_ticks / sample_rate_hz`).
        sample_rate_hz: f64,
        /// Channels in every batch.
        channels: u8,
    },
    /// Answer to `latency-histograms`.
    LatencyHistograms(LatencyHistograms),
    /// Answer to `calibration show`.
    Calibration(CalibrationReport),
    /// Answer to `version`.
    Version {
        /// The daemon's version (its package version).
        daemon: String,
        /// The protocol version it speaks.
        protocol: u32,
        /// Its backend (`sim`, `comedi`).
        backend: String,
    },
}

/// One line from the daemon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Wire", into = "Wire")]
pub enum ServerMessage {
    /// The answer to one request.
    Response {
        /// The request's id.
        id: Option<u64>,
        /// Result or error.
        outcome: Result<Payload, ErrorBody>,
    },
    /// A watch frame.
    Frame(WatchFrame),
    /// A batch of scope buckets (after `scope`).
    Scope(Box<ScopeBatch>),
}

impl ServerMessage {
    /// A successful response.
    pub fn ok(id: Option<u64>, payload: Payload) -> Self {
        ServerMessage::Response {
            id,
            outcome: Ok(payload),
        }
    }

    /// An error response.
    pub fn error(id: Option<u64>, code: ErrorCode, message: impl Into<String>) -> Self {
        ServerMessage::Response {
            id,
            outcome: Err(ErrorBody::new(code, message)),
        }
    }

    /// The error response for a request that could not be decoded.
    pub fn from_decode_error(e: DecodeError) -> Self {
        ServerMessage::Response {
            id: e.id,
            outcome: Err(e.error),
        }
    }

    /// One line of JSON ending in `\n`.
    pub fn encode_line(&self) -> String {
        // Serializing these types cannot fail: no maps with non-string keys, floats map to
        // numbers or null.
        let mut s = serde_json::to_string(self).unwrap_or_else(|e| {
            format!(
                "{{\"v\":{PROTOCOL_VERSION},\"error\":{{\"code\":\"internal\",\"message\":\"cannot encode: {}\"}}}}",
                e.to_string().replace('"', "'")
            )
        });
        s.push('\n');
        s
    }

    /// Decode one line from the daemon (the client side).
    pub fn decode(line: &[u8]) -> Result<ServerMessage, DecodeError> {
        let text = DecodeError::utf8(line, "message")?;
        serde_json::from_str(text).map_err(|e| {
            let code = if e.to_string().contains("protocol version") {
                ErrorCode::BadVersion
            } else {
                ErrorCode::BadJson
            };
            DecodeError::new(None, code, format!("malformed message: {e}"))
        })
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Wire {
    v: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    id: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    result: Option<Payload>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    error: Option<ErrorBody>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    frame: Option<WatchFrame>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    scope: Option<Box<ScopeBatch>>,
}

impl From<ServerMessage> for Wire {
    fn from(m: ServerMessage) -> Wire {
        let mut w = Wire {
            v: PROTOCOL_VERSION,
            id: None,
            result: None,
            error: None,
            frame: None,
            scope: None,
        };
        match m {
            ServerMessage::Response { id, outcome } => {
                w.id = id;
                match outcome {
                    Ok(p) => w.result = Some(p),
                    Err(e) => w.error = Some(e),
                }
            }
            ServerMessage::Frame(f) => w.frame = Some(f),
            ServerMessage::Scope(b) => w.scope = Some(b),
        }
        w
    }
}

impl TryFrom<Wire> for ServerMessage {
    type Error = String;

    fn try_from(w: Wire) -> Result<Self, String> {
        if w.v != PROTOCOL_VERSION {
            return Err(format!(
                "protocol version {} is not supported: this client speaks v {PROTOCOL_VERSION}",
                w.v
            ));
        }
        match (w.result, w.error, w.frame, w.scope) {
            (Some(p), None, None, None) => Ok(ServerMessage::Response {
                id: w.id,
                outcome: Ok(p),
            }),
            (None, Some(e), None, None) => Ok(ServerMessage::Response {
                id: w.id,
                outcome: Err(e),
            }),
            (None, None, Some(f), None) if w.id.is_none() => Ok(ServerMessage::Frame(f)),
            (None, None, None, Some(b)) if w.id.is_none() => Ok(ServerMessage::Scope(b)),
            _ => Err(
                "a message carries exactly one of result, error, frame, scope (a frame or a \
                 scope batch has no id)"
                    .into(),
            ),
        }
    }
}
