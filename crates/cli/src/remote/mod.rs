//! The subcommands that talk to `selfsensed` over its control socket: each builds one typed
//! request of `selfsense-proto` (which alone encodes the wire format), sends it and prints
//! the typed answer, or the daemon's precise error (exit code 1).
//!
//! - [`commands`]: each subcommand's clap arguments and the typed request it sends (the
//!   dispatcher).
//! - [`conn`]: the connection ([`conn::Conn`]: `--socket`, else `$SELFSENSE_SOCKET`, else
//!   `/run/selfsense/selfsensed.sock`).
//! - [`views`]: the status, timing and limits as text.
//! - [`sim`]: the simulated plant's fault tables and the debug switches' durations.

pub mod commands;
pub mod conn;
pub mod grasp;
pub mod sim;
pub mod views;

pub use commands::{run, DaemonCmd};
pub use conn::{Client, Conn};
