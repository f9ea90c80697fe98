//! Making the current thread real-time, in order: CPU affinity, `mlockall` with a
//! prefaulted stack, then SCHED_FIFO. A missing privilege is a warning that says how to
//! grant it, or an error with `--require-rt`.

use nix::sched::{CpuSet, sched_setaffinity};
use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::unistd::Pid;

/// Stack the RT thread touches up front so its first deep call does not page-fault.
const PREFAULT_STACK_BYTES: usize = 256 * 1024;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtSettings {
    pub cpu: Option<usize>,
    pub priority: i32,
    pub require_rt: bool,
}

/// What the thread got; `warnings` says what is missing and how to grant it.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtReport {
    pub pinned_cpu: Option<usize>,
    pub memory_locked: bool,
    pub fifo_priority: Option<i32>,
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RtSetupError {
    #[error("cannot pin the RT thread to CPU {cpu}: {reason}")]
    Affinity { cpu: usize, reason: String },
    #[error("real-time setup required (--require-rt) but: {0}")]
    Required(String),
}

const HOW_TO_GRANT: &str = "grant it with systemd LimitRTPRIO=99 and LimitMEMLOCK=infinity (see tools/intersync.service), CAP_SYS_NICE and CAP_IPC_LOCK, or `@realtime - rtprio 99` and `@realtime - memlock unlimited` in /etc/security/limits.conf";

/// Applies `settings` to the calling thread. Call it on the RT thread before its loop.
pub fn make_current_thread_realtime(settings: &RtSettings) -> Result<RtReport, RtSetupError> {
    let mut report = RtReport::default();
    if let Some(cpu) = settings.cpu {
        let mut set = CpuSet::new();
        set.set(cpu)
            .and_then(|()| sched_setaffinity(Pid::from_raw(0), &set))
            .map_err(|e| RtSetupError::Affinity {
                cpu,
                reason: e.desc().to_string(),
            })?;
        report.pinned_cpu = Some(cpu);
    }
    match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
        Ok(()) => {
            prefault_stack();
            report.memory_locked = true;
        }
        Err(e) => report.warnings.push(format!(
            "mlockall failed ({}): memory may page out under load; {HOW_TO_GRANT}",
            e.desc()
        )),
    }
    // SAFETY: sched_param is plain data; pid 0 is the calling thread.
    let param = libc::sched_param {
        sched_priority: settings.priority,
    };
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        report.fifo_priority = Some(settings.priority);
    } else {
        let e = nix::errno::Errno::last();
        report.warnings.push(format!(
            "SCHED_FIFO priority {} refused ({}): running at normal priority; {HOW_TO_GRANT}",
            settings.priority,
            e.desc()
        ));
    }
    if settings.require_rt && !report.warnings.is_empty() {
        return Err(RtSetupError::Required(report.warnings.join("; ")));
    }
    Ok(report)
}

/// Moves the calling thread off `rt_cpu`, where other CPUs exist; threads it spawns later
/// inherit that. The platform's caller does it before it starts the CAN link, so the CAN
/// monitor (and the simulated drives it runs), the slcan reader and writer, the candump
/// writer and the loop's monitor never run on the RT CPU (issue 13 §8); the RT thread pins
/// itself to `rt_cpu` afterwards. Best effort: on failure they merely share the CPU at a
/// lower priority.
pub fn keep_current_thread_off_cpu(rt_cpu: usize) {
    let online = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut others = CpuSet::new();
    for cpu in (0..online).filter(|&c| c != rt_cpu) {
        let _ = others.set(cpu);
    }
    if online > 1 {
        let _ = sched_setaffinity(Pid::from_raw(0), &others);
    }
}

#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; PREFAULT_STACK_BYTES];
    for chunk in buf.chunks_mut(4096) {
        chunk[0] = 1;
    }
    std::hint::black_box(&buf);
}

/// Holds `/dev/cpu_dma_latency` at 0 µs while alive, keeping the CPUs out of deep C-states
/// (what cyclictest does by default). Dropping it restores the previous policy.
#[derive(Debug)]
pub struct DmaLatencyGuard {
    _file: std::fs::File,
}

impl DmaLatencyGuard {
    /// Fails (with the reason) where the file is missing or not writable.
    pub fn request_zero() -> Result<DmaLatencyGuard, String> {
        use std::io::Write;
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        file.write_all(&0i32.to_ne_bytes())
            .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
        Ok(DmaLatencyGuard { _file: file })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threads_spawned_after_keeping_off_the_rt_cpu_never_run_on_it() {
        let online = std::thread::available_parallelism().map_or(1, |n| n.get());
        let child_set = std::thread::spawn(|| {
            keep_current_thread_off_cpu(0);
            std::thread::spawn(|| nix::sched::sched_getaffinity(Pid::from_raw(0)).unwrap())
                .join()
                .unwrap()
        })
        .join()
        .unwrap();
        // with one CPU there is nowhere else to go: the set stays as it was
        assert_eq!(child_set.is_set(0).unwrap(), online == 1);
        if online > 1 {
            assert!(child_set.is_set(1).unwrap());
        }
    }
}
