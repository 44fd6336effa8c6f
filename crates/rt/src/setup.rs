//! Real-time thread setup: SCHED_FIFO, CPU affinity, locked memory, pre-faulted stack.
//!
//! [`setup_current_thread`] asks for each thing in the [`RtConfig`] and reports, for each,
//! whether it was granted, refused (with the errno and what to do about it) or not asked for.
//! It never fails as a whole: the daemon reads the [`SetupReport`] and decides (refuse the
//! hardware unless `--allow-non-rt`).
//!
//! RT-safe: no. Call it once, at the start of the RT thread, before the loop.

use nix::errno::Errno;
use nix::sched::{sched_setaffinity, CpuSet};
use nix::sys::mman::{mlockall, MlockAllFlags};
use nix::unistd::Pid;
use selfsense_telemetry::timing::RealtimeGrant;
use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadPriorityValue, ThreadSchedulePolicy,
};

use crate::kernel::{detect_kernel, KernelInfo};

/// What to ask for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtConfig {
    /// SCHED_FIFO priority, 1 to 99; `None` keeps the normal scheduler.
    pub fifo_priority: Option<u8>,
    /// CPUs to pin the thread to; empty: no pinning.
    pub cpus: Vec<usize>,
    /// Call `mlockall(MCL_CURRENT | MCL_FUTURE)` (process-wide).
    pub lock_memory: bool,
    /// KiB of stack to touch so that the loop takes no page fault on it.
    pub prefault_stack_kib: usize,
}

impl Default for RtConfig {
    /// Priority 80, no pinning, memory locked, 256 KiB of stack pre-faulted.
    fn default() -> Self {
        Self {
            fifo_priority: Some(80),
            cpus: Vec::new(),
            lock_memory: true,
            prefault_stack_kib: 256,
        }
    }
}

impl RtConfig {
    /// Ask for nothing (a test or the offline simulator).
    pub fn none() -> Self {
        Self {
            fifo_priority: None,
            cpus: Vec::new(),
            lock_memory: false,
            prefault_stack_kib: 0,
        }
    }
}

/// Something asked for and refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The priority is not 1 to 99.
    #[error("SCHED_FIFO priority {priority} is out of range: use 1 to 99")]
    PriorityOutOfRange {
        /// The priority asked for.
        priority: u8,
    },
    /// The kernel refused SCHED_FIFO.
    #[error(
        "SCHED_FIFO not permitted at priority {priority}: {cause}; grant CAP_SYS_NICE or \
         raise RLIMIT_RTPRIO (systemd: LimitRTPRIO=99, or /etc/security/limits.conf rtprio)"
    )]
    SchedFifo {
        /// The priority asked for.
        priority: u8,
        /// errno, when the OS gave one.
        errno: Option<i32>,
        /// "EPERM (Operation not permitted)".
        cause: String,
    },
    /// The CPU set is invalid or refused.
    #[error("CPU affinity {cpus:?} refused: {cause}")]
    Affinity {
        /// The CPUs asked for.
        cpus: Vec<usize>,
        /// errno, when the OS gave one.
        errno: Option<i32>,
        /// Why.
        cause: String,
    },
    /// `mlockall` refused.
    #[error(
        "mlockall(MCL_CURRENT|MCL_FUTURE) refused: {cause}; grant CAP_IPC_LOCK or raise \
         RLIMIT_MEMLOCK (systemd: LimitMEMLOCK=infinity)"
    )]
    MemoryLock {
        /// errno.
        errno: i32,
        /// "ENOMEM (Cannot allocate memory)".
        cause: String,
    },
}

/// The outcome of one request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Grant<T> {
    /// Not asked for.
    NotRequested,
    /// Granted.
    Granted(T),
    /// Asked for and refused.
    Refused(Refusal),
}

impl<T> Grant<T> {
    /// Granted?
    pub fn is_granted(&self) -> bool {
        matches!(self, Grant::Granted(_))
    }

    /// The refusal, if refused.
    pub fn refusal(&self) -> Option<&Refusal> {
        match self {
            Grant::Refused(r) => Some(r),
            _ => None,
        }
    }
}

/// What [`setup_current_thread`] obtained.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SetupReport {
    /// The kernel.
    pub kernel: KernelInfo,
    /// SCHED_FIFO at this priority.
    pub sched_fifo: Grant<u8>,
    /// Pinned to these CPUs.
    pub affinity: Grant<Vec<usize>>,
    /// Memory locked.
    pub memory_lock: Grant<()>,
    /// KiB of stack touched.
    pub stack_prefaulted_kib: usize,
}

impl SetupReport {
    /// Every refusal, in the order asked.
    pub fn refusals(&self) -> Vec<&Refusal> {
        [
            self.sched_fifo.refusal(),
            self.affinity.refusal(),
            self.memory_lock.refusal(),
        ]
        .into_iter()
        .flatten()
        .collect()
    }

    /// Why this thread is not fully real-time, one sentence each: every refusal, and a
    /// kernel that is not PREEMPT_RT. Empty: real-time as asked.
    pub fn non_rt_reasons(&self) -> Vec<String> {
        let mut v: Vec<String> = self.refusals().iter().map(|r| r.to_string()).collect();
        if !self.kernel.preempt_rt {
            v.push(self.kernel.describe());
        }
        v
    }

    /// Everything asked for was granted (the kernel is judged separately).
    pub fn all_granted(&self) -> bool {
        self.refusals().is_empty()
    }

    /// The summary the status report carries.
    pub fn grant(&self) -> RealtimeGrant {
        RealtimeGrant {
            preempt_rt: self.kernel.preempt_rt,
            sched_fifo_priority: match self.sched_fifo {
                Grant::Granted(p) => Some(p),
                _ => None,
            },
            memory_locked: self.memory_lock.is_granted(),
            cpus: match &self.affinity {
                Grant::Granted(c) => Some(c.clone()),
                _ => None,
            },
            stack_prefaulted_kib: self.stack_prefaulted_kib,
            refusals: self.non_rt_reasons(),
        }
    }
}

fn errno_text(e: Errno) -> String {
    format!("{e:?} ({})", e.desc())
}

/// Set SCHED_FIFO at `priority` for the calling thread.
pub fn set_fifo_priority(priority: u8) -> Result<(), Refusal> {
    if !(1..=99).contains(&priority) {
        return Err(Refusal::PriorityOutOfRange { priority });
    }
    let value = ThreadPriorityValue::try_from(priority)
        .map_err(|_| Refusal::PriorityOutOfRange { priority })?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| {
        let (errno, cause) = match e {
            thread_priority::Error::OS(n) => (Some(n), errno_text(Errno::from_raw(n))),
            other => (None, other.to_string()),
        };
        Refusal::SchedFifo {
            priority,
            errno,
            cause,
        }
    })
}

/// Pin the calling thread to `cpus`.
pub fn set_affinity(cpus: &[usize]) -> Result<(), Refusal> {
    let refuse = |errno: Option<i32>, cause: String| Refusal::Affinity {
        cpus: cpus.to_vec(),
        errno,
        cause,
    };
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c).map_err(|_| {
            refuse(
                Some(Errno::EINVAL as i32),
                format!(
                    "CPU {c} is beyond the largest CPU set ({})",
                    CpuSet::count()
                ),
            )
        })?;
    }
    sched_setaffinity(Pid::from_raw(0), &set).map_err(|e| refuse(Some(e as i32), errno_text(e)))
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`: process-wide.
pub fn lock_memory() -> Result<(), Refusal> {
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).map_err(|e| {
        Refusal::MemoryLock {
            errno: e as i32,
            cause: errno_text(e),
        }
    })
}

/// Touch `kib` KiB of the calling thread's stack so that its pages are resident (and, after
/// `mlockall`, locked). The thread's stack must be larger than `kib` plus a margin.
pub fn prefault_stack(kib: usize) -> usize {
    const CHUNK_KIB: usize = 4;
    #[inline(never)]
    fn touch(chunks_left: usize) -> u8 {
        let mut chunk = [0u8; CHUNK_KIB * 1024];
        // Write every page of this frame; black_box keeps the writes.
        for i in (0..chunk.len()).step_by(512) {
            chunk[i] = i as u8;
        }
        let chunk = std::hint::black_box(chunk);
        let deeper = if chunks_left > 1 {
            touch(chunks_left - 1)
        } else {
            0
        };
        // Using the frame after the recursive call prevents tail-call reuse of the frame.
        deeper ^ chunk[chunks_left % chunk.len()]
    }
    let chunks = kib.div_ceil(CHUNK_KIB);
    if chunks > 0 {
        std::hint::black_box(touch(chunks));
    }
    chunks * CHUNK_KIB
}

/// Apply `config` to the calling thread, in this order: memory lock, affinity, stack
/// pre-fault, SCHED_FIFO (last, so the setup itself does not run at RT priority).
/// RT-safe: no.
pub fn setup_current_thread(config: &RtConfig) -> SetupReport {
    let memory_lock = if config.lock_memory {
        match lock_memory() {
            Ok(()) => Grant::Granted(()),
            Err(r) => Grant::Refused(r),
        }
    } else {
        Grant::NotRequested
    };
    let affinity = if config.cpus.is_empty() {
        Grant::NotRequested
    } else {
        match set_affinity(&config.cpus) {
            Ok(()) => Grant::Granted(config.cpus.clone()),
            Err(r) => Grant::Refused(r),
        }
    };
    let stack_prefaulted_kib = prefault_stack(config.prefault_stack_kib);
    let sched_fifo = match config.fifo_priority {
        None => Grant::NotRequested,
        Some(p) => match set_fifo_priority(p) {
            Ok(()) => Grant::Granted(p),
            Err(r) => Grant::Refused(r),
        },
    };
    SetupReport {
        kernel: detect_kernel(),
        sched_fifo,
        affinity,
        memory_lock,
        stack_prefaulted_kib,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn asking_for_nothing_grants_nothing_and_refuses_nothing() {
        let r = setup_current_thread(&RtConfig::none());
        assert_eq!(r.sched_fifo, Grant::NotRequested);
        assert_eq!(r.affinity, Grant::NotRequested);
        assert_eq!(r.memory_lock, Grant::NotRequested);
        assert_eq!(r.stack_prefaulted_kib, 0);
        assert!(r.all_granted());
        assert_eq!(r.grant().refusals.len(), usize::from(!r.kernel.preempt_rt));
    }

    #[test]
    fn out_of_range_priorities_are_refused_before_any_syscall() {
        for p in [0u8, 100, 255] {
            let e = set_fifo_priority(p).unwrap_err();
            assert_eq!(e, Refusal::PriorityOutOfRange { priority: p });
        }
        let r = std::thread::spawn(|| {
            setup_current_thread(&RtConfig {
                fifo_priority: Some(0),
                ..RtConfig::none()
            })
        })
        .join()
        .unwrap();
        assert!(!r.all_granted());
        assert_eq!(
            r.non_rt_reasons()[0],
            "SCHED_FIFO priority 0 is out of range: use 1 to 99"
        );
    }

    #[test]
    fn impossible_cpu_is_refused_with_the_reason() {
        let e = set_affinity(&[100_000]).unwrap_err();
        let Refusal::Affinity { cpus, cause, .. } = e else {
            panic!("wrong refusal {e:?}")
        };
        assert_eq!(cpus, vec![100_000]);
        assert!(cause.contains("CPU 100000"), "{cause}");
    }

    #[test]
    fn stack_prefault_rounds_up_to_whole_chunks() {
        let got = std::thread::Builder::new()
            .stack_size(1 << 20)
            .spawn(|| (prefault_stack(1), prefault_stack(9), prefault_stack(256)))
            .unwrap()
            .join()
            .unwrap();
        assert_eq!(got, (4, 12, 256));
    }

    #[test]
    fn refusal_messages_say_what_to_do() {
        let e = Refusal::SchedFifo {
            priority: 80,
            errno: Some(1),
            cause: errno_text(Errno::EPERM),
        };
        assert_eq!(
            e.to_string(),
            "SCHED_FIFO not permitted at priority 80: EPERM (Operation not permitted); grant \
             CAP_SYS_NICE or raise RLIMIT_RTPRIO (systemd: LimitRTPRIO=99, or \
             /etc/security/limits.conf rtprio)"
        );
    }
}
