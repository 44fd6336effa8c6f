//! The control-socket protocol of selfsense.
//! No workspace dependencies. Not on the RT thread: the CLI and the daemon's client threads
//! encode and decode (`selfsense-rt` only reports its statistics in the status types).
//!
//! Line-delimited JSON over a Unix socket: each message is one JSON object on one line, and
//! every message carries `"v": 1` ([`PROTOCOL_VERSION`]). The CLI sends [`request::Request`]s,
//! the daemon answers each with a [`response::ServerMessage::Response`] and, after `watch`,
//! streams [`response::ServerMessage::Frame`]s.
//!
//! - [`units`]: values as users type them (`"5um"`, `"100 ms"`), to SI with the expected
//!   dimension. The CLI and the daemon share it.
//! - [`request`]: commands and their decoder, whose errors name the field, the value and what
//!   is allowed.
//! - [`response`], [`status`]: results, errors and the status payload.
//! - [`scope`]: the live scope's stream (every tick's extrema in buckets, after `scope`).
//! - [`reader`]: a line reader with a length limit ([`MAX_LINE_BYTES`]) for untrusted peers.
//! - [`table`]: reference tables (the file format the CLI reads, the inline table it sends).
//! - [`strict`]: the JSON parser of every message: an object that repeats a key is refused.
//!
//! There is no request that changes a limit: the hard voltage limit is set by the config file
//! alone.
//!
//! ```
//! use selfsense_proto::{request::{Command, Request}, response::{Payload, ServerMessage}};
//! let line = Request::new(Command::Status).with_id(1).encode_line();
//! assert_eq!(line, "{\"v\":1,\"id\":1,\"cmd\":\"status\"}\n");
//! let req = Request::decode(line.trim_end().as_bytes()).unwrap();
//! let reply = ServerMessage::ok(req.id, Payload::Ack).encode_line();
//! assert_eq!(reply, "{\"v\":1,\"id\":1,\"result\":{\"kind\":\"ack\"}}\n");
//! ```
#![forbid(unsafe_code)]

pub mod error;
pub mod reader;
pub mod request;
pub mod response;
pub mod scope;
pub mod status;
pub mod strict;
pub mod table;
pub mod units;

pub use error::{DecodeError, ErrorBody, ErrorCode};
pub use request::{Command, Request};
pub use response::{Payload, ServerMessage};

/// The control socket of an installed daemon (the daemon's `daemon.socket` default and the
/// CLI's when neither `--socket` nor `$SELFSENSE_SOCKET` is given).
pub const DEFAULT_SOCKET: &str = "/run/selfsense/selfsensed.sock";

/// The protocol version this crate speaks, sent as `"v"` in every message.
pub const PROTOCOL_VERSION: u32 = 1;

/// The longest line accepted from a peer, bytes (1 MiB: room for an inline reference table
/// of [`table::MAX_INLINE_TABLE_POINTS`] points). A longer line is answered with
/// `line-too-long` and the connection is closed. A daemon holds at most this (and its parse)
/// per client: `max_clients` times it bounds what requests can make it allocate.
pub const MAX_LINE_BYTES: usize = 1 << 20;
