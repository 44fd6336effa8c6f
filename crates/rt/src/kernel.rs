//! Is this kernel PREEMPT_RT?

/// What the running kernel says about itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KernelInfo {
    /// `uname -r`.
    pub release: String,
    /// `uname -v` (contains `PREEMPT_RT` on a real-time kernel).
    pub version: String,
    /// Content of `/sys/kernel/realtime` (`1` on PREEMPT_RT), `None` when absent.
    pub sys_kernel_realtime: Option<bool>,
    /// The verdict: `/sys/kernel/realtime` is 1, or `uname -v` names PREEMPT_RT.
    pub preempt_rt: bool,
}

impl KernelInfo {
    /// Decide from the raw sources (pure; used by [`detect_kernel`] and tests).
    pub fn from_sources(release: &str, version: &str, sys_kernel_realtime: Option<&str>) -> Self {
        let realtime = sys_kernel_realtime.map(|s| s.trim() == "1");
        // Current kernels print "PREEMPT_RT"; older RT patches printed "PREEMPT RT".
        let named = version.contains("PREEMPT_RT") || version.contains("PREEMPT RT");
        Self {
            release: release.to_string(),
            version: version.to_string(),
            sys_kernel_realtime: realtime,
            preempt_rt: realtime == Some(true) || named,
        }
    }

    /// One line for logs: "PREEMPT_RT kernel 6.6.0-rt (...)" or "not a PREEMPT_RT kernel: ...".
    pub fn describe(&self) -> String {
        if self.preempt_rt {
            format!("PREEMPT_RT kernel {} ({})", self.release, self.version)
        } else {
            format!(
                "not a PREEMPT_RT kernel: {} ({}), /sys/kernel/realtime {}",
                self.release,
                self.version,
                match self.sys_kernel_realtime {
                    None => "absent",
                    Some(true) => "1",
                    Some(false) => "0",
                }
            )
        }
    }
}

/// Read `uname` and `/sys/kernel/realtime`. RT-safe: no (syscalls, file I/O, allocation).
pub fn detect_kernel() -> KernelInfo {
    let (release, version) = match nix::sys::utsname::uname() {
        Ok(u) => (
            u.release().to_string_lossy().into_owned(),
            u.version().to_string_lossy().into_owned(),
        ),
        Err(e) => (String::from("unknown"), format!("uname failed: {e}")),
    };
    let realtime = std::fs::read_to_string("/sys/kernel/realtime").ok();
    KernelInfo::from_sources(&release, &version, realtime.as_deref())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verdicts() {
        let rt = KernelInfo::from_sources(
            "6.6.30-rt30",
            "#1 SMP PREEMPT_RT Thu May 2 2024",
            Some("1\n"),
        );
        assert!(rt.preempt_rt);
        assert_eq!(rt.sys_kernel_realtime, Some(true));
        let named_only = KernelInfo::from_sources("6.6", "#1 SMP PREEMPT_RT", None);
        assert!(named_only.preempt_rt);
        let old = KernelInfo::from_sources("4.19", "#1 SMP PREEMPT RT Mon", None);
        assert!(old.preempt_rt);
        let plain =
            KernelInfo::from_sources("6.1.0-18-amd64", "#1 SMP PREEMPT_DYNAMIC Debian", None);
        assert!(!plain.preempt_rt);
        assert!(plain.describe().starts_with("not a PREEMPT_RT kernel"));
        let zero = KernelInfo::from_sources("6.6", "#1 SMP", Some("0"));
        assert!(!zero.preempt_rt);
        assert_eq!(zero.sys_kernel_realtime, Some(false));
    }

    #[test]
    fn detect_reads_this_machine() {
        let k = detect_kernel();
        assert!(!k.release.is_empty());
        // The verdict must agree with the sources it was built from.
        let again = KernelInfo::from_sources(
            &k.release,
            &k.version,
            k.sys_kernel_realtime.map(|b| if b { "1" } else { "0" }),
        );
        assert_eq!(again, k);
    }
}
