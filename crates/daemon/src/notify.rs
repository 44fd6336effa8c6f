//! systemd notification (`sd_notify(3)`) through the `sd-notify` crate.
//!
//! `READY=1` once the loop runs, `WATCHDOG=1` from the main thread only while the RT loop's
//! heartbeat advances, `STOPPING=1` on shutdown, `STATUS=...` for `systemctl status`.
//! `$NOTIFY_SOCKET` must be a path, as systemd's own (`/run/systemd/notify`) is: the crate
//! does not take abstract addresses (`@name`, which some container managers give), and the
//! daemon says so at start ([`unsupported_socket`]) rather than notify nobody in silence.

use std::time::Duration;

pub use sd_notify::NotifyState;

/// Sends `states` to systemd if the daemon runs under it; false otherwise (or on error).
pub fn notify(states: &[NotifyState]) -> bool {
    std::env::var_os("NOTIFY_SOCKET").is_some() && sd_notify::notify(states).is_ok()
}

/// The watchdog interval systemd asked for (`WatchdogSec=`), if it is meant for this process
/// (`$WATCHDOG_PID` is this process or unset, as `sd_watchdog_enabled(3)` reads it).
pub fn watchdog_interval() -> Option<Duration> {
    sd_notify::watchdog_enabled().filter(|d| !d.is_zero())
}

/// `$NOTIFY_SOCKET` when it is an abstract address, which cannot be notified.
pub fn unsupported_socket() -> Option<String> {
    let v = std::env::var_os("NOTIFY_SOCKET")?;
    let v = v.to_string_lossy();
    v.starts_with('@').then(|| v.into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::net::UnixDatagram;

    #[test]
    fn ready_and_status_reach_a_notify_socket() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let rx = UnixDatagram::bind(&path).unwrap();
        // Environment variables are process-wide: this is the only test that sets it.
        std::env::set_var("NOTIFY_SOCKET", &path);
        assert!(notify(&[
            NotifyState::Ready,
            NotifyState::Status("running")
        ]));
        assert_eq!(unsupported_socket(), None);
        std::env::set_var("NOTIFY_SOCKET", "@selfsense-test");
        assert_eq!(unsupported_socket().as_deref(), Some("@selfsense-test"));
        std::env::remove_var("NOTIFY_SOCKET");
        let mut buf = [0u8; 64];
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"READY=1\nSTATUS=running\n");
        assert!(!notify(&[NotifyState::Ready]));
    }
}
