//! `selfsensed --config FILE`: the selfsense real-time daemon. Exit codes:
//! [`selfsense_daemon::EXIT_CODES`] (a usage error is [`selfsense_daemon::EXIT_USAGE`]).

use std::process::ExitCode;

fn main() -> ExitCode {
    match selfsense_manual::parse::<selfsense_daemon::Args>() {
        Ok(args) => {
            let logging = selfsense_daemon::init_logging(args.log);
            selfsense_daemon::run(args, &logging)
        }
        Err(code) => code,
    }
}
