//! The daemon's memory bound against its cgroup's limit, checked once at start (off the RT
//! thread).
//!
//! The bound is what the code guarantees ([`crate::CLIENT_MEMORY_BOUND_BYTES`] per client,
//! the telemetry ring, the daemon at rest; `docs/daemon.md`, "Memory"). The unit's
//! `MemoryMax` must lie above it: below, a load the daemon is built to take would have the
//! kernel OOM-kill it (no ramp; `ExecStopPost` writes 0 V). A daemon whose `max_clients` or
//! `ring_frames` was raised without raising `MemoryMax` warns at start, naming both numbers.

use std::path::Path;

/// The daemon at rest without its telemetry ring: code, libraries, the recorder's buffers,
/// the RT and logger threads' stacks. Measured (VmHWM) 16 MB in the release build, 25 MB in
/// the debug build, recording with a `watch` and a `scope` subscriber; counted with room.
pub const REST_BYTES: u64 = 40 << 20;

/// The most memory the daemon can hold with `max_clients` clients and a ring of
/// `ring_frames` frames, bytes.
pub fn bound_bytes(max_clients: usize, ring_frames: usize) -> u64 {
    let frame = std::mem::size_of::<selfsense_telemetry::Frame>() as u64;
    REST_BYTES + ring_frames as u64 * frame + max_clients as u64 * crate::CLIENT_MEMORY_BOUND_BYTES
}

/// The `memory.max` of the cgroup (v2) named in `proc_self_cgroup` (the text of
/// `/proc/self/cgroup`), read under `cgroup_root` (`/sys/fs/cgroup`). `None`: no cgroup v2
/// line, no limit (`max`), or nothing readable.
pub fn cgroup_memory_max(proc_self_cgroup: &str, cgroup_root: &Path) -> Option<u64> {
    let path = proc_self_cgroup
        .lines()
        .find_map(|l| l.strip_prefix("0::"))?
        .trim()
        .trim_start_matches('/');
    let text = std::fs::read_to_string(cgroup_root.join(path).join("memory.max")).ok()?;
    text.trim().parse().ok()
}

/// The start-up line: the bound, and whether the cgroup's limit leaves room for it
/// (`Err`: a warning).
pub fn check(bound: u64, memory_max: Option<u64>) -> Result<String, String> {
    let mib = |b: u64| b as f64 / f64::from(1 << 20);
    match memory_max {
        None => Ok(format!(
            "memory: bounded at {:.0} MiB by the code; no cgroup memory.max",
            mib(bound)
        )),
        Some(max) if max >= bound => Ok(format!(
            "memory: bounded at {:.0} MiB by the code, under the cgroup's memory.max {:.0} MiB",
            mib(bound),
            mib(max)
        )),
        Some(max) => Err(format!(
            "memory: the cgroup's memory.max ({:.0} MiB) is below what the daemon may hold \
             ({:.0} MiB with daemon.max_clients and daemon.ring_frames as configured): a \
             worst-case load would have the kernel kill it; raise MemoryMax in a drop-in \
             (systemctl edit selfsensed) or lower max_clients",
            mib(max),
            mib(bound)
        )),
    }
}

/// [`check`] for this process (its own `/proc/self/cgroup`).
pub fn check_own(max_clients: usize, ring_frames: usize) -> Result<String, String> {
    let max = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|c| cgroup_memory_max(&c, Path::new("/sys/fs/cgroup")));
    check(bound_bytes(max_clients, ring_frames), max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped defaults (32 clients, 65536 frames) fit the unit's `MemoryMax=512M`; 64
    /// clients do not, and the warning names both numbers and the remedy.
    #[test]
    fn the_default_bound_fits_the_units_memory_max_and_a_raised_max_clients_warns() {
        let max = Some(512 << 20);
        let ok = check(bound_bytes(32, 65536), max).unwrap();
        assert!(ok.contains("under the cgroup's memory.max 512 MiB"), "{ok}");
        let w = check(bound_bytes(64, 65536), max).unwrap_err();
        assert!(
            w.contains("memory.max (512 MiB)") && w.contains("MemoryMax") && w.contains("691 MiB"),
            "{w}"
        );
        assert!(check(bound_bytes(64, 65536), None).is_ok());
    }

    /// The cgroup v2 line of `/proc/self/cgroup` names the directory whose `memory.max` is
    /// read; `max` (no limit), a v1-only file or a missing file give none.
    #[test]
    fn memory_max_is_read_from_the_processs_own_cgroup() {
        let root = tempfile::tempdir().unwrap();
        let unit = root.path().join("system.slice/selfsensed.service");
        std::fs::create_dir_all(&unit).unwrap();
        std::fs::write(unit.join("memory.max"), "536870912\n").unwrap();
        let own = "0::/system.slice/selfsensed.service\n";
        assert_eq!(cgroup_memory_max(own, root.path()), Some(512 << 20));
        std::fs::write(unit.join("memory.max"), "max\n").unwrap();
        assert_eq!(cgroup_memory_max(own, root.path()), None);
        assert_eq!(
            cgroup_memory_max("12:memory:/system.slice/x\n", root.path()),
            None
        );
        assert_eq!(cgroup_memory_max("0::/elsewhere\n", root.path()), None);
    }
}
