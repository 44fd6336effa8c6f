//! `selfsensed --config FILE`: the selfsense real-time daemon. Exit codes: see the library.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    selfsense_daemon::init_logging();
    selfsense_daemon::run(selfsense_daemon::Args::parse())
}
