//! The few POSIX real-time calls the bench needs: the monotonic clock, sleeping until an absolute
//! deadline (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), `mlockall` and `SCHED_FIFO`,
//! a SIGINT/SIGTERM flag for clean shutdown, peak RSS, and a counting allocator that proves a
//! loop allocates nothing. Each wrapper says what failed; callers mark a run degraded instead of
//! aborting.
// These are thin, checked wrappers over libc: the only unsafe code of the bench.
#![allow(unsafe_code)]

/// CLOCK_MONOTONIC, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (returns at once if it passed).
/// Interrupted sleeps are resumed.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
        // TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// Locks all current and future pages in memory (no page faults in the loop).
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: plain syscall with flag arguments.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!("mlockall: {}", std::io::Error::last_os_error()))
    }
}

/// Switches the calling thread to SCHED_FIFO at `priority` (1-99).
pub fn set_fifo(priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "SCHED_FIFO priority {priority}: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Asks the kernel's PM QoS to keep every CPU out of idle states slower than `us` to leave
/// (`/dev/cpu_dma_latency`, as cyclictest does by default): the request holds while the returned
/// file stays open. Without it a sleeping loop pays the idle-exit latency at every wake-up (on
/// this VM: p50 wake-up 31 µs instead of 20 µs).
pub fn hold_cpu_dma_latency(us: i32) -> Result<std::fs::File, String> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
    f.write_all(&us.to_ne_bytes())
        .map_err(|e| format!("/dev/cpu_dma_latency: {e}"))?;
    Ok(f)
}

/// Sets the calling thread's timer slack (how late the kernel may fire its timers to batch
/// wake-ups; 50 µs by default for SCHED_OTHER): short polling sleeps need it small.
pub fn set_timer_slack_ns(ns: u64) -> Result<(), String> {
    // SAFETY: plain prctl with integer arguments.
    let r = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns as libc::c_ulong, 0, 0, 0) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "PR_SET_TIMERSLACK: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Lowers the calling process's priority to `nice` (0-19; SCHED_OTHER): for the recorder, which
/// must never take a core from the loop.
pub fn set_nice(nice: i32) -> Result<(), String> {
    // SAFETY: plain syscall; `who` 0 is the calling process.
    let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "setpriority({nice}): {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// A resource limit `(soft, hard)`; `u64::MAX` for unlimited.
pub fn rlimit(resource: libc::__rlimit_resource_t) -> Option<(u64, u64)> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `r` is a valid, writable rlimit.
    let ok = unsafe { libc::getrlimit(resource, &mut r) } == 0;
    ok.then_some((r.rlim_cur, r.rlim_max))
}

/// Free bytes of the filesystem at `path`.
pub fn free_bytes(path: &str) -> Option<u64> {
    let c = std::ffi::CString::new(path).ok()?;
    // SAFETY: zeroed statvfs is a valid out-parameter; `c` is a NUL-terminated path.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let ok = unsafe { libc::statvfs(c.as_ptr(), &mut st) } == 0;
    ok.then_some(st.f_bavail as u64 * st.f_frsize as u64)
}

/// Effective user id.
pub fn euid() -> u32 {
    // SAFETY: no arguments, always succeeds.
    unsafe { libc::geteuid() }
}

use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_stop_signal(sig: libc::c_int) {
    // Async-signal-safe: two atomic stores, nothing else.
    STOP_SIGNAL.store(sig, Ordering::Relaxed);
    STOP.store(true, Ordering::Release);
}

/// Installs a SIGINT and SIGTERM handler that only raises a flag ([`stop_requested`]): the loops
/// finish their step, flush their files and exit instead of dying mid-write.
pub fn install_stop_handler() -> Result<(), String> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction with a valid handler and an empty mask is well-formed; the
        // handler only touches atomics.
        let r = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_stop_signal as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = libc::SA_RESTART;
            libc::sigaction(sig, &sa, std::ptr::null_mut())
        };
        if r != 0 {
            return Err(format!(
                "sigaction({sig}): {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    Ok(())
}

/// Whether SIGINT or SIGTERM arrived since [`install_stop_handler`].
#[inline]
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Acquire)
}

/// The signal that requested the stop (0: none).
pub fn stop_signal() -> i32 {
    STOP_SIGNAL.load(Ordering::Relaxed)
}

/// Sends `sig` to process `pid` (forwarding a stop to child processes).
pub fn send_signal(pid: u32, sig: i32) -> bool {
    // SAFETY: plain syscall; a stale pid gives ESRCH, which is reported as false.
    unsafe { libc::kill(pid as libc::pid_t, sig) == 0 }
}

/// Peak resident set size of this process (`VmHWM`), KiB.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

/// The system allocator, counting allocations (install it with `#[global_allocator]` in a
/// binary; [`allocations`] reads the count). One relaxed atomic add per allocation.
pub struct CountingAlloc;

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's layout.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's layout.
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded; `ptr` came from this allocator with `layout`.
        unsafe { std::alloc::System.realloc(ptr, layout, new) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: forwarded; `ptr` came from this allocator with `layout`.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
}

/// Allocations (including reallocations) made so far through [`CountingAlloc`] (0 when it is
/// not the global allocator).
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_sleep_does_not_return_early() {
        let start = monotonic_ns();
        let deadline = start + 2_000_000;
        sleep_until_ns(deadline);
        assert!(monotonic_ns() >= deadline);
        // A past deadline returns at once (no assertion on how fast: no timed tests).
        sleep_until_ns(start);
    }

    #[test]
    fn peak_rss_is_read() {
        let kib = peak_rss_kib().expect("VmHWM in /proc/self/status");
        assert!(kib > 100, "{kib} KiB");
    }

    #[test]
    fn stop_flag_is_raised_by_sigterm() {
        install_stop_handler().unwrap();
        assert!(!stop_requested());
        assert!(send_signal(std::process::id(), libc::SIGTERM));
        // Delivery to this process is synchronous for a self-sent signal once unblocked.
        let t = std::time::Instant::now();
        while !stop_requested() && t.elapsed() < std::time::Duration::from_secs(5) {
            std::thread::yield_now();
        }
        assert!(stop_requested());
        assert_eq!(stop_signal(), libc::SIGTERM);
    }
}
