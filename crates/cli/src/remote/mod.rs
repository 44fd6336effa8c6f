//! The subcommands that talk to `selfsensed` over its control socket: each builds one typed
//! request of `selfsense-proto` (which alone encodes the wire format), sends it and prints
//! the typed answer, or the daemon's precise error (exit code 1).
//!
//! - [`args`]: the clap arguments.
//! - [`conn`]: the connection ([`conn::Conn`]: `--socket`, else `$SELFSENSE_SOCKET`, else
//!   `/run/selfsense/selfsensed.sock`).
//! - [`run`](mod@run): the dispatcher.
//! - [`views`]: the status, timing and limits as text.
//! - [`sim`]: the simulated plant's fault tables and the debug switches' durations.

pub mod args;
pub mod conn;
pub mod run;
pub mod sim;
pub mod views;

pub use args::DaemonCmd;
pub use conn::{Client, Conn};
pub use run::run;
