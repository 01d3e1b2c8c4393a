//! Benchmarks of the runtime: the IPC floor (a raw iceoryx2 ping-pong of the bench's own sample
//! types between two processes pinned to two cores) and the lockstep closed loop through the real
//! `plant` and `controller` processes, measured in the same invocation so their ratio means
//! something on a noisy machine.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use hil_samples::{FLAG_END, PlantState, TorqueCommand};

use crate::shm::{Backoff, Link, ShmError};

/// Percentiles of a latency histogram, ns.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    /// Samples recorded.
    pub count: u64,
    /// ns.
    pub min: u64,
    /// ns.
    pub p50: u64,
    /// ns.
    pub p90: u64,
    /// ns.
    pub p99: u64,
    /// ns.
    pub p999: u64,
    /// ns.
    pub max: u64,
}

impl Percentiles {
    /// From a histogram.
    pub fn of(h: &Histogram<u64>) -> Percentiles {
        Percentiles {
            count: h.len(),
            min: h.min(),
            p50: h.value_at_quantile(0.50),
            p90: h.value_at_quantile(0.90),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
        }
    }
}

/// A latency histogram for 1 ns .. 10 s at 3 significant digits, allocated up front.
pub fn latency_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}

/// The histogram as HdrHistogram's percentile-distribution text (`.hgrm`, as written by
/// `outputPercentileDistribution` and read by its plotter), values divided by `scale` (1000 for
/// microseconds from nanoseconds), five ticks per half distance.
pub fn hgrm(h: &Histogram<u64>, scale: f64) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    let mut total = 0u64;
    for v in h.iter_quantiles(5) {
        total += v.count_since_last_iteration();
        let q = v.quantile_iterated_to();
        let inv = if q < 1.0 {
            format!("{:14.2}", 1.0 / (1.0 - q))
        } else {
            format!("{:>14}", "inf")
        };
        let _ = writeln!(
            s,
            "{:12.3} {:2.12} {:10} {}",
            h.highest_equivalent(v.value_iterated_to()) as f64 / scale,
            q,
            total,
            inv
        );
    }
    let _ = writeln!(
        s,
        "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]",
        h.mean() / scale,
        h.stdev() / scale
    );
    let _ = writeln!(
        s,
        "#[Max     = {:12.3}, Total count    = {:12}]",
        h.max() as f64 / scale,
        h.len()
    );
    // Sub-buckets per bucket: the power of two that holds 2 x 10^sigfig (2048 at 3 digits).
    let sub_buckets = (2.0 * 10f64.powi(h.sigfig() as i32)).log2().ceil().exp2() as u64;
    let _ = writeln!(
        s,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        sub_buckets
    );
    s
}

/// Result of the IPC floor benchmark.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hgrm_has_the_standard_layout_and_totals() {
        let mut h = latency_histogram();
        for v in 1..=1000u64 {
            h.record(v * 1000).unwrap(); // 1..1000 us in ns
        }
        let text = hgrm(&h, 1000.0);
        let mut lines = text.lines();
        let header = lines.next().unwrap();
        assert!(
            header.contains("Value")
                && header.contains("Percentile")
                && header.contains("TotalCount")
        );
        let rows: Vec<Vec<&str>> = text
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#') && !l.contains("Value"))
            .map(|l| l.split_whitespace().collect())
            .collect();
        let last = rows.last().unwrap();
        assert_eq!(last[2], "1000", "the last row counts every sample");
        assert_eq!(last[3], "inf");
        let median = rows
            .iter()
            .find(|r| r[1].parse::<f64>().unwrap() >= 0.5)
            .unwrap();
        let v: f64 = median[0].parse().unwrap();
        assert!((v - 500.0).abs() < 1.0, "median {v} us");
        assert!(text.contains("#[Max     =") && text.contains("Total count    =         1000"));
        assert!(text.contains("SubBuckets     =         2048"), "{text}");
    }
}
