//! Benchmarks of the runtime: the IPC floor (a raw iceoryx2 ping-pong of the bench's own sample
//! types between two processes pinned to two cores) and the lockstep closed loop through the real
//! `plant` and `controller` processes, measured in the same invocation so their ratio means
//! something on a noisy machine.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hil_runtime::latency::{Percentiles, hgrm, latency_histogram};
use hil_runtime::rt::{cpu_count, pin_to_core};
use hil_runtime::shm::{Backoff, Link, ShmError};
use hil_samples::{FLAG_END, PlantState, TorqueCommand};

/// Result of the IPC floor benchmark.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct IpcFloor {
    /// Sample size sent each way, bytes.
    pub sample_bytes: usize,
    /// Round trips timed (after warm-up).
    pub round_trips: u64,
    /// Round trips per second over the timed part.
    pub round_trips_per_s: f64,
    /// Round-trip time.
    pub rtt_ns: Percentiles,
    /// Cores the two sides were pinned to (None: pinning not possible).
    pub cores: Option<[usize; 2]>,
    /// The round-trip histogram in `.hgrm` form (microseconds).
    #[serde(skip)]
    pub rtt_hgrm: String,
}

/// The echo side of the IPC benchmark: answers every plant state with a command for the same k,
/// until the end flag. Runs in the child process `bench-server bench-pong`.
pub fn pong(run_id: &str, core: usize) -> Result<(), ShmError> {
    pin_to_core(core);
    let link = Link::open(run_id)?;
    let mut ports = link.controller_ports()?;
    link.wait_for_peer(false, Duration::from_secs(10))?;
    let mut last = Instant::now();
    let mut backoff = Backoff::default();
    loop {
        match ports.try_receive()? {
            Some(s) if s.flags & FLAG_END != 0 => return Ok(()),
            Some(s) => {
                ports.send(TorqueCommand {
                    k: s.k,
                    ..Default::default()
                })?;
                last = Instant::now();
                backoff.reset();
            }
            None => {
                if last.elapsed() > Duration::from_secs(10) {
                    return Err(ShmError("bench pong: no ping for 10 s".into()));
                }
                backoff.snooze();
            }
        }
    }
}

/// The ping side: spawns `exe bench-pong` on core 1, pins itself to core 0, times `n` round trips
/// after `n / 10` of warm-up.
pub fn ipc_floor(exe: &Path, n: u64) -> Result<IpcFloor, ShmError> {
    // The ping runs on its own thread so that pinning it leaves the caller's affinity alone.
    let exe = exe.to_path_buf();
    std::thread::spawn(move || ipc_ping(&exe, n))
        .join()
        .map_err(|_| ShmError("bench ping thread panicked".into()))?
}

fn ipc_ping(exe: &Path, n: u64) -> Result<IpcFloor, ShmError> {
    let run_id = format!("bench-ipc-{}", std::process::id());
    let cores_ok = cpu_count() >= 2;
    let mut child = Command::new(exe)
        .args(["bench-pong", "--run-id", &run_id, "--core", "1"])
        .stdout(Stdio::null())
        .spawn()
        .map_err(|e| ShmError(format!("starting {}: {e}", exe.display())))?;
    let pinned = pin_to_core(0) && cores_ok;
    let link = Link::open(&run_id)?;
    let mut ports = link.plant_ports()?;
    link.wait_for_peer(true, Duration::from_secs(10))?;
    let mut h = latency_histogram();
    let warm = n / 10;
    let mut timed_start = Instant::now();
    for k in 0..warm + n {
        if k == warm {
            timed_start = Instant::now();
        }
        let t0 = Instant::now();
        ports.send(PlantState {
            k,
            ..Default::default()
        })?;
        let deadline = t0 + Duration::from_secs(5);
        let mut backoff = Backoff::default();
        loop {
            if let Some(c) = ports.try_receive()? {
                if c.k == k {
                    break;
                }
                continue;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                return Err(ShmError(format!("bench ping: no pong for round trip {k}")));
            }
            backoff.snooze();
        }
        if k >= warm {
            let _ = h.record(t0.elapsed().as_nanos() as u64);
        }
    }
    let elapsed = timed_start.elapsed().as_secs_f64();
    let _ = ports.send(PlantState {
        flags: FLAG_END,
        ..Default::default()
    });
    let _ = child.wait();
    Ok(IpcFloor {
        sample_bytes: std::mem::size_of::<PlantState>(),
        round_trips: n,
        round_trips_per_s: n as f64 / elapsed,
        rtt_ns: Percentiles::of(&h),
        cores: pinned.then_some([0, 1]),
        rtt_hgrm: hgrm(&h, 1000.0),
    })
}

/// Wake-up latency percentiles from `cyclictest -h` histogram output (1 µs buckets), ns.
pub fn cyclictest_percentiles(text: &str) -> Option<Percentiles> {
    let mut h = latency_histogram();
    let mut overflows = 0u64;
    let mut max_us = 0u64;
    for l in text.lines() {
        if let Some(v) = l.strip_prefix("# Histogram Overflows:") {
            overflows = v.split_whitespace().next()?.parse().ok()?;
        } else if let Some(v) = l.strip_prefix("# Max Latencies:") {
            max_us = v.split_whitespace().next()?.parse().ok()?;
        } else if !l.starts_with('#') {
            let mut f = l.split_whitespace();
            let (Some(b), Some(c)) = (f.next(), f.next()) else {
                continue;
            };
            let (Ok(bucket), Ok(count)) = (b.parse::<u64>(), c.parse::<u64>()) else {
                continue;
            };
            if count > 0 {
                // The bucket is [us, us+1): record its middle.
                h.record_n(bucket * 1000 + 500, count).ok()?;
            }
        }
    }
    if overflows > 0 {
        h.record_n(max_us.max(1) * 1000, overflows).ok()?;
    }
    (!h.is_empty()).then(|| Percentiles::of(&h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclictest_histogram_gives_percentiles_with_overflows() {
        let text = "# /dev/cpu_dma_latency set to 0us\n000018 000000\n000019 000500\n000020 000490\n000030 000009\n# Total: 000001000\n# Min Latencies: 00019\n# Avg Latencies: 00020\n# Max Latencies: 05000\n# Histogram Overflows: 00001\n";
        let p = cyclictest_percentiles(text).unwrap();
        assert_eq!(p.count, 1000);
        assert!((19_000..20_100).contains(&p.p50), "{p:?}");
        assert!(p.max >= 4_990_000, "the overflow is the max: {p:?}");
        assert!(cyclictest_percentiles("# nothing\n").is_none());
    }
}
