//! `doctor`: the host's real-time fitness.

use anyhow::Result;

pub fn run(json: bool) -> Result<()> {
    let d = bench_server::doctor::inspect();
    if json {
        print!("{}", super::pretty(&d)?);
        return Ok(());
    }
    let dash = |s: &str| {
        if s.is_empty() {
            "-".to_string()
        } else {
            s.to_string()
        }
    };
    println!(
        "kernel {} (PREEMPT_RT: {}), {} CPUs, isolated [{}], clocksource {}, governor {}",
        d.kernel_release,
        d.preempt_rt,
        d.cpus,
        d.isolated_cpus,
        d.clocksource,
        dash(&d.cpu_governor)
    );
    println!(
        "root {}, RLIMIT_RTPRIO {:?}, RLIMIT_MEMLOCK {:?}, /dev/shm free {:?} B",
        d.root, d.rtprio_limit, d.memlock_limit_bytes, d.dev_shm_free_bytes
    );
    println!(
        "cpuidle driver {}, cpu_dma_latency can be held at 0: {}, tty workers SCHED_FIFO: {}",
        dash(&d.cpuidle_driver),
        d.cpu_dma_latency_writable,
        d.tty_workers_realtime
    );
    println!(
        "real-time capable: {}",
        if d.realtime_capable { "yes" } else { "NO" }
    );
    for f in &d.findings {
        println!("- {f}");
    }
    Ok(())
}
