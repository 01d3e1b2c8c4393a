//! The POSIX real-time calls the bench needs, over `nix`, `signal-hook`, `thread-priority` and
//! `core_affinity`: the monotonic clock, sleeping until an absolute deadline
//! (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), `mlockall`, `SCHED_FIFO`, the PM QoS
//! request, nice and timer slack, pinning, a SIGINT/SIGTERM flag for a clean stop, peak RSS, and a
//! counting allocator that proves a loop allocates nothing.
//!
//! Every call that can be refused returns a message saying what failed: the callers mark a run
//! degraded instead of aborting it (an unprivileged user still gets a run, and its report says
//! why its timing is not real-time).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

/// CLOCK_MONOTONIC, ns.
#[inline]
pub fn monotonic_ns() -> u64 {
    // CLOCK_MONOTONIC always exists on Linux: a failure is impossible, 0 keeps the loop going.
    clock_gettime(ClockId::CLOCK_MONOTONIC)
        .map(|t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
        .unwrap_or(0)
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (returns at once if it passed).
/// Interrupted sleeps are resumed.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = TimeSpec::new(
        (deadline_ns / 1_000_000_000) as _,
        (deadline_ns % 1_000_000_000) as _,
    );
    while let Err(nix::errno::Errno::EINTR) = clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &ts,
    ) {}
}

/// Locks all current and future pages in memory (no page faults in the loop).
pub fn lock_memory() -> Result<(), String> {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
        .map_err(|e| format!("mlockall: {}", e.desc()))
}

/// Switches the calling thread to SCHED_FIFO at `priority` (1-99).
pub fn set_fifo(priority: u8) -> Result<(), String> {
    use thread_priority::unix::{
        RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    let p = thread_priority::ThreadPriority::from_posix(thread_priority::ScheduleParams {
        sched_priority: priority as i32,
    });
    set_thread_priority_and_policy(
        thread_native_id(),
        p,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("SCHED_FIFO priority {priority}: {e:?}"))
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
    nix::sys::prctl::set_timerslack(ns).map_err(|e| format!("PR_SET_TIMERSLACK: {}", e.desc()))
}

/// Lowers the calling process's priority to `nice` (0-19; SCHED_OTHER): for the recorder, which
/// must never take a core from the loop.
pub fn set_nice(nice: i32) -> Result<(), String> {
    // nix has no setpriority; `nice(2)` adds to the current value, which is 0 for a fresh child.
    let now = nix::errno::Errno::result(nix_nice(0)).map_err(|e| e.desc().to_string())?;
    nix::errno::Errno::result(nix_nice(nice - now))
        .map(|_| ())
        .map_err(|e| format!("nice({nice}): {}", e.desc()))
}

#[allow(unsafe_code)]
fn nix_nice(inc: i32) -> i32 {
    // SAFETY: nice(2) takes an integer and touches no memory of ours.
    unsafe { nix::libc::nice(inc) }
}

/// A resource limit `(soft, hard)`; `u64::MAX` for unlimited.
pub fn rlimit(resource: nix::sys::resource::Resource) -> Option<(u64, u64)> {
    nix::sys::resource::getrlimit(resource).ok()
}

/// Free bytes of the filesystem at `path`.
pub fn free_bytes(path: &str) -> Option<u64> {
    let st = nix::sys::statvfs::statvfs(path).ok()?;
    Some(st.blocks_available() as u64 * st.fragment_size() as u64)
}

/// Effective user id.
pub fn euid() -> u32 {
    nix::unistd::geteuid().as_raw()
}

/// What a real-time loop holds while it runs: the PM QoS request (released when dropped), and
/// why its setup is short of real time (each refused call, said in words).
#[derive(Debug, Default)]
pub struct RealtimeSetup {
    _dma_latency: Option<std::fs::File>,
    /// Why the setup is degraded (empty: SCHED_FIFO, locked memory, no slow idle states).
    pub degraded: Vec<String>,
}

impl RealtimeSetup {
    /// Enters real time for the calling thread: `cpu_dma_latency` held at 0, memory locked,
    /// SCHED_FIFO at `priority`. Nothing is fatal: a refused call is a reason in `degraded`.
    pub fn enter(priority: u8) -> RealtimeSetup {
        let mut degraded = Vec::new();
        let dma = hold_cpu_dma_latency(0).map_err(|e| degraded.push(e)).ok();
        degraded.extend(lock_memory().err());
        degraded.extend(set_fifo(priority).err());
        RealtimeSetup {
            _dma_latency: dma,
            degraded,
        }
    }
}

/// Makes the calling process die with its supervisor: SIGTERM when the thread that started it
/// exits (`PR_SET_PDEATHSIG`; the loops then finish their step, flush and exit), and an exit now
/// when `supervisor_pid` is already gone (it died before the request was in place).
pub fn die_with_parent(supervisor_pid: u32) -> Result<(), String> {
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
        .map_err(|e| format!("PR_SET_PDEATHSIG: {}", e.desc()))?;
    if nix::unistd::getppid().as_raw() as u32 != supervisor_pid {
        return Err(format!(
            "the supervisor (pid {supervisor_pid}) is gone: not starting"
        ));
    }
    Ok(())
}

/// Restores the default action of SIGPIPE (Rust ignores it, so a write to a closed pipe is an
/// error and `println!` panics): a command whose reader went away (`bench-server model --json |
/// head -1`) then ends quietly, as `cat` does.
pub fn quiet_on_closed_stdout() {
    // SAFETY: SIG_DFL installs no handler of ours; nothing runs in signal context.
    #[allow(unsafe_code)]
    let _ = unsafe {
        nix::sys::signal::signal(
            nix::sys::signal::Signal::SIGPIPE,
            nix::sys::signal::SigHandler::SigDfl,
        )
    };
}

/// Pins the calling thread to CPU `index`; returns whether it worked. (By CPU number, not by
/// position in the inherited affinity mask: a child of a pinned parent can still move.)
pub fn pin_to_core(index: usize) -> bool {
    core_affinity::set_for_current(core_affinity::CoreId { id: index })
}

/// Number of CPUs of the machine (not of the inherited affinity mask).
pub fn cpu_count() -> usize {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .ok()
        .and_then(|s| {
            s.trim()
                .split(',')
                .map(|r| match r.split_once('-') {
                    Some((a, b)) => Some(b.parse::<usize>().ok()? - a.parse::<usize>().ok()? + 1),
                    None => r.parse::<usize>().ok().map(|_| 1),
                })
                .sum::<Option<usize>>()
        })
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The stop flag: 0, or the number of the signal (SIGINT or SIGTERM) that asked for the stop
/// (signal-hook's handler only stores it: async-signal-safe). One atomic, because the loops read
/// it on every idle poll.
static STOP: std::sync::OnceLock<Arc<AtomicUsize>> = std::sync::OnceLock::new();

/// Installs SIGINT and SIGTERM handlers that only raise a flag ([`stop_requested`]): the loops
/// finish their step, flush their files and exit instead of dying mid-write.
pub fn install_stop_handler() -> Result<(), String> {
    let flag = STOP.get_or_init(|| Arc::new(AtomicUsize::new(0)));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_usize(sig, Arc::clone(flag), sig as usize)
            .map_err(|e| format!("installing the handler of signal {sig}: {e}"))?;
    }
    Ok(())
}

/// Whether SIGINT or SIGTERM arrived since [`install_stop_handler`].
#[inline]
pub fn stop_requested() -> bool {
    stop_signal() != 0
}

/// The signal that requested the stop (0: none).
#[inline]
pub fn stop_signal() -> i32 {
    STOP.get().map_or(0, |f| f.load(Ordering::Relaxed) as i32)
}

/// Sends `sig` to process `pid` (forwarding a stop to child processes); false if it is gone.
pub fn send_signal(pid: u32, sig: nix::sys::signal::Signal) -> bool {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig).is_ok()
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
#[allow(unsafe_code)]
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
#[inline]
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Steady-state allocation bookkeeping of a loop: marks the count at a warm-up step and at the
/// top of every step after it, so a summary can say how many allocations per step the loop made
/// (its own, and inside iceoryx2's loans, counted apart).
#[derive(Debug, Clone, Copy, Default)]
pub struct AllocProbe {
    warm_at: u64,
    warm: Option<(u64, u64, u64)>,
    last: (u64, u64, u64),
}

impl AllocProbe {
    /// A probe that starts counting at step `warm_at`.
    pub fn new(warm_at: u64) -> AllocProbe {
        AllocProbe {
            warm_at,
            ..Default::default()
        }
    }

    /// Call at the top of step `k` (no allocation, two atomic loads).
    #[inline]
    pub fn mark(&mut self, k: u64) {
        self.last = (k, allocations(), crate::shm::ipc_allocations());
        if k == self.warm_at {
            self.warm = Some(self.last);
        }
    }

    /// The steady-state figures (None when the loop never reached the warm-up step).
    pub fn report(&self) -> Option<crate::summary::SteadyState> {
        let (k0, a0, i0) = self.warm?;
        let (k1, a1, i1) = self.last;
        let n = (k1 - k0).max(1) as f64;
        let (all, ipc) = (a1 - a0, i1 - i0);
        Some(crate::summary::SteadyState {
            from_step: k0,
            to_step: k1,
            allocations: all,
            allocations_per_step: all as f64 / n,
            in_iceoryx2_loan_per_step: ipc as f64 / n,
            own_allocations_per_step: (all - ipc) as f64 / n,
        })
    }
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
        assert!(send_signal(
            std::process::id(),
            nix::sys::signal::Signal::SIGTERM
        ));
        let t = std::time::Instant::now();
        while !stop_requested() && t.elapsed() < std::time::Duration::from_secs(5) {
            std::thread::yield_now();
        }
        assert!(stop_requested());
        assert_eq!(stop_signal(), signal_hook::consts::SIGTERM);
    }
}

/// The kernel's unbound workqueue threads (`kworker/u*`) at SCHED_FIFO for the length of a run.
///
/// Every byte through a tty (an SLCAN adapter on USB-ACM or a serial port, the bench's own
/// `slcan-pty:`) is handed from writer to reader by the tty's flip-buffer work, which the
/// kernel runs on its unbound workqueue: SCHED_OTHER threads that compete with every other
/// SCHED_OTHER task. Beside `stress-ng --cpu 2` on this 2-core VM they wait milliseconds, and an
/// ECU over a pty answers 25-100 % of its steps late whatever the bridge's priority; with them
/// at SCHED_FIFO ([`crate::plan::TTY_WORKERS_PRIORITY`]) under 0.1 %. Real-time
/// setups on PREEMPT_RT raise the threads of the devices in the loop the same way (irq threads).
/// Workers the kernel creates later are caught by [`TtyWorkers::rescan`]; those this boosted
/// are put back to SCHED_OTHER (their nice value is kept) when it is dropped. A thread some
/// other tool set real-time is left alone.
#[derive(Debug)]
pub struct TtyWorkers {
    priority: u8,
    boosted: Vec<i32>,
    /// The first refusal (not root, no CAP_SYS_NICE), said in words.
    pub error: Option<String>,
}

fn kernel_workers() -> Vec<i32> {
    // kthreadd's children are the kernel's threads; without that file, every process.
    let listed = std::fs::read_to_string("/proc/2/task/2/children")
        .ok()
        .map(|s| {
            s.split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect::<Vec<i32>>()
        });
    let all = listed.unwrap_or_else(|| {
        std::fs::read_dir("/proc")
            .map(|d| {
                d.filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
                    .collect()
            })
            .unwrap_or_default()
    });
    all.into_iter()
        .filter(|tid| {
            std::fs::read_to_string(format!("/proc/{tid}/comm"))
                .is_ok_and(|c| c.starts_with("kworker/u"))
        })
        .collect()
}

#[allow(unsafe_code)]
fn set_policy(tid: i32, policy: i32, priority: i32) -> Result<(), std::io::Error> {
    let p = nix::libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: a plain syscall on a thread id with a valid sched_param.
    match unsafe { nix::libc::sched_setscheduler(tid, policy, &p) } {
        0 => Ok(()),
        _ => Err(std::io::Error::last_os_error()),
    }
}

#[allow(unsafe_code)]
fn policy_of(tid: i32) -> i32 {
    // SAFETY: a plain syscall; -1 for a thread that is gone.
    unsafe { nix::libc::sched_getscheduler(tid) }
}

impl TtyWorkers {
    /// Raises the unbound workers now at SCHED_OTHER to SCHED_FIFO `priority`.
    pub fn boost(priority: u8) -> TtyWorkers {
        let mut w = TtyWorkers {
            priority,
            boosted: Vec::new(),
            error: None,
        };
        w.rescan();
        w
    }

    /// Raises the workers the kernel created since (call now and then, off the real-time path).
    pub fn rescan(&mut self) {
        if self.error.is_some() {
            return;
        }
        for tid in kernel_workers() {
            if self.boosted.contains(&tid) || policy_of(tid) != nix::libc::SCHED_OTHER {
                continue;
            }
            match set_policy(tid, nix::libc::SCHED_FIFO, self.priority as i32) {
                Ok(()) => self.boosted.push(tid),
                Err(e) => {
                    self.error = Some(format!(
                        "the tty's kernel workers stay SCHED_OTHER (SCHED_FIFO {} for kworker {tid}: {e}); a tty bus is then slow under load",
                        self.priority
                    ));
                    return;
                }
            }
        }
    }

    /// The SCHED_FIFO priority given.
    pub fn priority(&self) -> u8 {
        self.priority
    }

    /// How many threads this raised.
    pub fn boosted(&self) -> usize {
        self.boosted.len()
    }
}

impl Drop for TtyWorkers {
    fn drop(&mut self) {
        for &tid in &self.boosted {
            // Still a worker, still ours (an exited id may be reused).
            let ours = std::fs::read_to_string(format!("/proc/{tid}/comm"))
                .is_ok_and(|c| c.starts_with("kworker/u"))
                && policy_of(tid) == nix::libc::SCHED_FIFO;
            if ours {
                let _ = set_policy(tid, nix::libc::SCHED_OTHER, 0);
            }
        }
    }
}

/// Whether the kernel's unbound workers all run SCHED_FIFO (a run's [`TtyWorkers`] holds them):
/// then a real-time process on a tty bus is not starving them.
pub fn tty_workers_realtime() -> bool {
    let w = kernel_workers();
    !w.is_empty() && w.iter().all(|t| policy_of(*t) == nix::libc::SCHED_FIFO)
}

/// [`TtyWorkers`] held by a thread of their own for as long as this lives: raised now, workers
/// the kernel starts later raised within 250 ms, all put back when it is dropped or finished.
/// Start it before the calling thread turns SCHED_FIFO (the holder stays SCHED_OTHER, off the
/// real-time path). The io-bridge holds them: it is the process with the tty, and it ends
/// cleanly (SIGTERM) even when `bench-server` is killed, so the workers are put back then too.
pub struct TtyWorkersHold {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<crate::summary::TtyWorkersSummary>>,
}

impl TtyWorkersHold {
    /// Raises them to SCHED_FIFO `priority` and keeps them there.
    pub fn start(priority: u8) -> TtyWorkersHold {
        use std::sync::atomic::Ordering;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("tty-workers".into())
            .spawn(move || {
                let mut w = TtyWorkers::boost(priority);
                let _ = ready_tx.send(());
                let mut ticks = 0u32;
                while !flag.load(Ordering::Relaxed) {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                    ticks += 1;
                    if ticks.is_multiple_of(25) {
                        w.rescan();
                    }
                }
                crate::summary::TtyWorkersSummary {
                    fifo_priority: w.priority(),
                    threads: w.boosted(),
                    error: w.error.clone(),
                }
                // `w` dropped here: the workers are put back.
            })
            .ok();
        // Raised before the caller opens its tty.
        let _ = ready_rx.recv_timeout(std::time::Duration::from_secs(2));
        TtyWorkersHold { stop, thread }
    }

    /// Puts them back; what was done.
    pub fn finish(mut self) -> crate::summary::TtyWorkersSummary {
        self.stop_thread()
            .unwrap_or(crate::summary::TtyWorkersSummary {
                fifo_priority: 0,
                threads: 0,
                error: Some("the thread holding the tty workers could not start".into()),
            })
    }

    fn stop_thread(&mut self) -> Option<crate::summary::TtyWorkersSummary> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.take()?.join().ok()
    }
}

impl Drop for TtyWorkersHold {
    fn drop(&mut self) {
        let _ = self.stop_thread();
    }
}
