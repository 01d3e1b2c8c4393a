//! `bench-server doctor`: the host's real-time fitness, as a report and in every run's metadata.

use hil_runtime::rt;

/// What the host offers a 1 kHz real-time loop.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct Doctor {
    /// `uname -r`.
    pub kernel_release: String,
    /// The kernel is PREEMPT_RT (`/sys/kernel/realtime` or PREEMPT_RT in the version string).
    pub preempt_rt: bool,
    /// `/sys/devices/system/cpu/isolated` ("" when none).
    pub isolated_cpus: String,
    /// RLIMIT_RTPRIO soft limit (u64::MAX: unlimited).
    pub rtprio_limit: Option<u64>,
    /// RLIMIT_MEMLOCK soft limit, bytes (u64::MAX: unlimited).
    pub memlock_limit_bytes: Option<u64>,
    /// Running as root (which bypasses both limits).
    pub root: bool,
    /// Current clocksource.
    pub clocksource: String,
    /// CPU frequency governor of cpu0 ("" when the host exposes none, e.g. a VM).
    pub cpu_governor: String,
    /// Online CPUs.
    pub cpus: usize,
    /// The cpuidle driver (`haltpoll` in a KVM guest, `intel_idle`...; "" when none).
    pub cpuidle_driver: String,
    /// `/dev/cpu_dma_latency` can be held at 0 by the run (keeps CPUs out of slow idle states).
    pub cpu_dma_latency_writable: bool,
    /// Free space of /dev/shm, bytes.
    pub dev_shm_free_bytes: Option<u64>,
    /// The kernel's unbound workers (`kworker/u*`, which move tty bytes) run SCHED_FIFO: a
    /// realtime run on a tty bus holds them so and puts them back after; outside a run, a
    /// `bench-server` killed by SIGKILL left them so (`chrt -o -p 0 TID` each).
    pub tty_workers_realtime: bool,
    /// PREEMPT_RT, and SCHED_FIFO and mlockall allowed, and at least two CPUs.
    pub realtime_capable: bool,
    /// Why not, when not.
    pub findings: Vec<String>,
}

fn read(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

/// Inspects this host.
pub fn inspect() -> Doctor {
    let release = read("/proc/sys/kernel/osrelease");
    let version = read("/proc/sys/kernel/version");
    let preempt_rt = read("/sys/kernel/realtime") == "1" || version.contains("PREEMPT_RT");
    let rtprio = rt::rlimit(nix::sys::resource::Resource::RLIMIT_RTPRIO).map(|l| l.0);
    let memlock = rt::rlimit(nix::sys::resource::Resource::RLIMIT_MEMLOCK).map(|l| l.0);
    let root = rt::euid() == 0;
    let cpus = rt::cpu_count();
    let mut findings = Vec::new();
    if !preempt_rt {
        findings.push(format!(
            "kernel {release} is not PREEMPT_RT: expect wake-up tails in the milliseconds"
        ));
    }
    let fifo_ok = root || rtprio.is_some_and(|p| p > 0);
    if !fifo_ok {
        findings.push("SCHED_FIFO not permitted (RLIMIT_RTPRIO is 0 and not root)".into());
    }
    let lock_ok = root || memlock.is_some_and(|m| m == u64::MAX || m >= 512 << 20);
    if !lock_ok {
        findings.push(
            "mlockall of the run will fail (RLIMIT_MEMLOCK below 512 MiB and not root)".into(),
        );
    }
    if cpus < 2 {
        findings.push("fewer than two CPUs: plant and controller cannot have a core each".into());
    }
    let isolated = read("/sys/devices/system/cpu/isolated");
    if isolated.is_empty() {
        findings
            .push("no isolated CPUs (isolcpus=): the loop shares its cores with the system".into());
    }
    let governor = read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor");
    if !governor.is_empty() && governor != "performance" {
        findings.push(format!("CPU governor {governor}, not performance"));
    }
    let dma = rt::hold_cpu_dma_latency(0);
    if let Err(e) = &dma {
        findings.push(format!(
            "cannot hold cpu_dma_latency at 0 ({e}): wake-ups pay the idle-exit latency"
        ));
    }
    Doctor {
        cpuidle_driver: read("/sys/devices/system/cpu/cpuidle/current_driver"),
        cpu_dma_latency_writable: dma.is_ok(),
        kernel_release: release,
        preempt_rt,
        isolated_cpus: isolated,
        rtprio_limit: rtprio,
        memlock_limit_bytes: memlock,
        root,
        clocksource: read("/sys/devices/system/clocksource/clocksource0/current_clocksource"),
        cpu_governor: governor,
        cpus,
        dev_shm_free_bytes: rt::free_bytes("/dev/shm"),
        tty_workers_realtime: rt::tty_workers_realtime(),
        realtime_capable: preempt_rt && fifo_ok && lock_ok && cpus >= 2,
        findings,
    }
}
