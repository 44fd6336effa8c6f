//! The backend's errors: [`OpenError`] off the loop, [`ComediError`] in the tick.

use std::path::PathBuf;

use selfsense_hal::ErrorKind;

use crate::config::ConfigError;

/// Why the device could not be opened or does not fit the config. Every variant that comes
/// from a config value names its key and says what the card offers.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OpenError {
    /// This build has no Comedi support.
    #[error(
        "built without Comedi support: rebuild with the cargo feature `comedi` of selfsensed \
         (`hardware` of selfsense-comedi; needs libcomedi-dev)"
    )]
    Unsupported,
    /// A config value is wrong for this card (or wrong on its own).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The device node does not exist.
    #[error("{key}: {path} does not exist; {present}", path = path.display())]
    DeviceMissing {
        /// The config key holding the path.
        key: String,
        /// The missing path.
        path: PathBuf,
        /// The Comedi device nodes present, or advice if there are none.
        present: String,
    },
    /// The device node exists but may not be opened by this user.
    #[error(
        "{key}: permission denied opening {path} ({mode}); run as a member of the device's \
         group: install systemd/99-selfsense-comedi.rules and add the service user to group \
         `selfsense` (see docs/comedi.md)",
        path = path.display()
    )]
    PermissionDenied {
        /// The config key holding the path.
        key: String,
        /// The device node.
        path: PathBuf,
        /// Its owner, group and mode, as `ls -l` would say.
        mode: String,
    },
    /// The node exists but no board is attached to it.
    #[error(
        "{key}: {path} has no board attached ({detail}); attach one with comedi_config or \
         load the board's driver",
        path = path.display()
    )]
    NotAttached {
        /// The config key holding the path.
        key: String,
        /// The device node.
        path: PathBuf,
        /// comedilib's message.
        detail: String,
    },
    /// A comedilib call failed.
    #[error("{call} on {path}: {detail}", path = path.display())]
    Comedi {
        /// The function that failed.
        call: &'static str,
        /// The device node.
        path: PathBuf,
        /// comedilib's message.
        detail: String,
    },
}

/// An I/O error of one tick. `Copy`, no allocation: it can travel in a telemetry frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ComediError {
    /// What failed, for generic handling.
    pub kind: ErrorKind,
    /// The errno comedilib reported.
    pub errno: i32,
    /// Failed ticks in a row, this one included.
    pub consecutive: u32,
    /// The configured `io_error_limit`.
    pub limit: u32,
}

impl ComediError {
    /// Whether `consecutive` has reached `io_error_limit`: the loop must go to fault (the
    /// backend has already tried to write the safe outputs).
    pub fn is_fatal(&self) -> bool {
        self.consecutive >= self.limit
    }
}

impl core::fmt::Display for ComediError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "comedi_do_insnlist failed ({:?}): {} (errno {}), {} of {} tolerated failed ticks in a row",
            self.kind,
            std::io::Error::from_raw_os_error(self.errno),
            self.errno,
            self.consecutive,
            self.limit
        )
    }
}

impl std::error::Error for ComediError {}

impl selfsense_hal::Error for ComediError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }

    /// Never: `comedi_do_insnlist` stops at the failing instruction, and the reads come
    /// before the writes, so a failed read leaves every output at its last code too (and a
    /// failed write may have left some of them there).
    fn outputs_written(&self) -> bool {
        false
    }
}

/// Counts failed ticks in a row and classifies them. RT-safe: yes.
#[derive(Debug, Clone, Copy)]
pub struct ErrorCounter {
    limit: u32,
    consecutive: u32,
    total: u64,
}

impl ErrorCounter {
    /// A counter for `io_error_limit` (at least 1).
    pub fn new(limit: u32) -> Self {
        Self {
            limit: limit.max(1),
            consecutive: 0,
            total: 0,
        }
    }

    /// A tick succeeded.
    #[inline]
    pub fn success(&mut self) {
        self.consecutive = 0;
    }

    /// A tick failed. `done` is what `comedi_do_insnlist` returned (-1, or how many
    /// instructions ran before it stopped), `n_reads` how many leading reads the list has.
    #[inline]
    pub fn failure(&mut self, done: i32, n_reads: usize, errno: i32) -> ComediError {
        self.consecutive = self.consecutive.saturating_add(1);
        self.total = self.total.saturating_add(1);
        let kind = match errno {
            libc_errno::ENODEV | libc_errno::ENXIO | libc_errno::EBADF => ErrorKind::Disconnected,
            _ if done >= 0 && done as usize >= n_reads => ErrorKind::Write,
            _ => ErrorKind::Read,
        };
        ComediError {
            kind,
            errno,
            consecutive: self.consecutive,
            limit: self.limit,
        }
    }

    /// Failed ticks since open.
    pub fn total(&self) -> u64 {
        self.total
    }
}

/// The few errno values the classification needs (Linux, all architectures).
mod libc_errno {
    pub const ENXIO: i32 = 6;
    pub const EBADF: i32 = 9;
    pub const ENODEV: i32 = 19;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errno_values_are_linuxs() {
        assert_eq!(
            std::io::Error::from_raw_os_error(libc_errno::EBADF).to_string(),
            "Bad file descriptor (os error 9)"
        );
        assert_eq!(
            std::io::Error::from_raw_os_error(libc_errno::ENODEV).to_string(),
            "No such device (os error 19)"
        );
        assert_eq!(
            std::io::Error::from_raw_os_error(libc_errno::ENXIO).to_string(),
            "No such device or address (os error 6)"
        );
    }

    #[test]
    fn limit_counts_failures_in_a_row() {
        let mut c = ErrorCounter::new(3);
        assert!(!c.failure(-1, 2, 5).is_fatal());
        assert!(!c.failure(-1, 2, 5).is_fatal());
        c.success();
        let e = c.failure(-1, 2, 5);
        assert_eq!(e.consecutive, 1);
        assert!(!e.is_fatal());
        assert!(!c.failure(-1, 2, 5).is_fatal());
        let e = c.failure(-1, 2, 5);
        assert_eq!(e.consecutive, 3);
        assert!(e.is_fatal());
        assert_eq!(c.total(), 5);
    }

    #[test]
    fn failures_are_classified() {
        let mut c = ErrorCounter::new(10);
        assert_eq!(c.failure(-1, 2, 5).kind, ErrorKind::Read); // EIO, position unknown
        assert_eq!(c.failure(1, 2, 5).kind, ErrorKind::Read); // stopped in the reads
        assert_eq!(c.failure(2, 2, 5).kind, ErrorKind::Write); // stopped in the writes
        assert_eq!(c.failure(-1, 2, 19).kind, ErrorKind::Disconnected); // ENODEV
                                                                        // Whatever stopped the list, its writes did not all happen.
        use selfsense_hal::Error as _;
        for (done, errno) in [(-1, 5), (1, 5), (2, 5), (-1, 19)] {
            assert!(!c.failure(done, 2, errno).outputs_written());
        }
        let e = c.failure(-1, 2, 5);
        assert!(e.to_string().contains("errno 5"), "{e}");
        assert!(e.to_string().contains("Input/output error"), "{e}");
    }
}
