//! `plant`: the plant process of a HIL run. It integrates the driveline at the bench's fixed step,
//! publishes each step's measurement over iceoryx2 and applies the torque command that answers
//! it; it writes the run's `trace.csv` and prints a JSON summary. Started by `bench-server run`.
//!
//! Timing: `lockstep` (deterministic: step k waits for the command of step k, so the trace equals
//! `bench-server simulate` bit for bit) or `realtime` (1 kHz on absolute CLOCK_MONOTONIC
//! deadlines; a command not back within half a period is replaced by the last one and counted;
//! missed periods are skipped and counted, so executed steps + missed periods = duration x 1 kHz).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use serde_json::json;

use bench_server::offline::{self, Command, LoopError};
use bench_server::shm::{Backoff, Link};
use bench_server::{files, trace};
use hil_samples::{FLAG_END, PlantState};
use plant::{MachineTorques, Mode};

#[derive(Parser)]
#[command(
    name = "plant",
    about = "Plant process of a HIL run (started by bench-server run)"
)]
struct Args {
    /// Run id that scopes the shared-memory services.
    #[arg(long)]
    run_id: String,
    /// Operating mode.
    #[arg(long)]
    mode: String,
    /// Parameter TOML (default: embedded).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Scenario TOML (default: embedded).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Output directory for trace.csv.
    #[arg(long)]
    out: PathBuf,
    /// Watchdog: a command missing this long ends the run with an error, ms.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    /// Pin the process to this core (index in the OS's list).
    #[arg(long)]
    core: Option<usize>,
    /// `lockstep` or `realtime`.
    #[arg(long, default_value = "lockstep")]
    timing: String,
    /// SCHED_FIFO priority in realtime (when permitted).
    #[arg(long, default_value_t = 80)]
    rt_priority: i32,
    /// Realtime: after this many consecutive late commands the plant goes to the safe state (zero
    /// torque request) until the controller answers again.
    #[arg(long, default_value_t = 20)]
    safe_after: u64,
}

/// Latency histograms of a realtime run (allocated before the loop, recorded outside the plant
/// and controller computations).
struct RtStats {
    wake_up: hdrhistogram::Histogram<u64>,
    round_trip: hdrhistogram::Histogram<u64>,
    plant_compute: hdrhistogram::Histogram<u64>,
    period_jitter: hdrhistogram::Histogram<u64>,
    deadline_misses: u64,
    late_commands: u64,
    consecutive_late: u64,
    safe_state_steps: u64,
    periods: u64,
    degraded: Vec<String>,
}

/// The sample published for step `v` (`t_ns`: the wake-up time in realtime, 0 in lockstep).
fn state_of(v: &offline::StepView, t_ns: u64) -> PlantState {
    PlantState {
        k: v.k,
        t_ns,
        pedal_pct: v.pedal_pct,
        wheel_torque_req_nm: v.wheel_torque_req_nm.unwrap_or(f64::NAN),
        accel_mps2: v.sample.accel_mps2,
        speed_mps: v.sample.speed_mps,
        machine_speed_rad_s: v.sample.machine_speed_rad_s,
        ..Default::default()
    }
}

/// The realtime loop's wall-clock end (not an error).
#[derive(Debug)]
struct EndOfRun;

impl std::fmt::Display for EndOfRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("end of the realtime run")
    }
}

impl std::error::Error for EndOfRun {}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("plant: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn write_trace(out: &std::path::Path, r: &offline::Run) -> Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let p = out.join("trace.csv");
    std::fs::write(&p, &r.csv).with_context(|| format!("writing {}", p.display()))?;
    Ok(p)
}

fn run(args: Args) -> Result<()> {
    let mode: Mode = args.mode.parse()?;
    let params = files::params(args.params.as_deref())?;
    let scenario = files::scenario(args.scenario.as_deref())?;
    let pinned = args.core.map(bench_server::bench::pin_to_core);
    let link = Link::open(&args.run_id)?;
    let mut ports = link.plant_ports()?;
    link.wait_for_peer(true, Duration::from_secs(10))?;
    let timeout = Duration::from_millis(args.timeout_ms);
    let realtime = match args.timing.as_str() {
        "lockstep" => false,
        "realtime" => true,
        other => bail!("--timing must be lockstep or realtime (got {other:?})"),
    };
    let mut stale = 0u64;
    let period_ns = (offline::DT_S * 1e9).round() as u64;
    let total_periods = (scenario.duration_s / offline::DT_S).round() as u64;
    let new_hist = bench_server::bench::latency_histogram;
    let mut rt = RtStats {
        wake_up: new_hist(),
        round_trip: new_hist(),
        plant_compute: new_hist(),
        period_jitter: new_hist(),
        deadline_misses: 0,
        late_commands: 0,
        consecutive_late: 0,
        safe_state_steps: 0,
        periods: 0,
        degraded: Vec::new(),
    };
    if realtime {
        if let Err(e) = bench_server::rt::lock_memory() {
            rt.degraded.push(e);
        }
        if let Err(e) = bench_server::rt::set_fifo(args.rt_priority) {
            rt.degraded.push(e);
        }
        if pinned != Some(true) {
            rt.degraded.push("not pinned to a core".into());
        }
    }
    let mut deadline = bench_server::rt::monotonic_ns() + 10 * period_ns;
    let mut prev_wake: Option<u64> = None;
    let mut returned_at: Option<u64> = None;
    let mut last_cmd = Command {
        wheel_torque_req_nm: 0.0,
        torque: MachineTorques::default(),
        parts: [0.0; hil_samples::PARTS],
    };
    // The loop's time: from the first state sent to the last command received (the trace's CSV
    // formatting and hashing afterwards are not part of it).
    let mut first_send: Option<Instant> = None;
    let mut last_answer = Instant::now();
    let result = offline::run_loop(&params, mode, &scenario, |v| -> Result<Command> {
        if realtime {
            let now = bench_server::rt::monotonic_ns();
            if let Some(r) = returned_at {
                let _ = rt.plant_compute.record(now.saturating_sub(r).max(1));
            }
            if v.k > 0 {
                deadline += period_ns;
            }
            // Overrun policy "skip": periods already over are not executed, only counted.
            if now > deadline + period_ns {
                let missed = (now - deadline) / period_ns;
                rt.deadline_misses += missed;
                rt.periods += missed;
                deadline += missed * period_ns;
            }
            if rt.periods >= total_periods {
                return Err(anyhow!(EndOfRun));
            }
            bench_server::rt::sleep_until_ns(deadline);
            let woke = bench_server::rt::monotonic_ns();
            let _ = rt.wake_up.record(woke.saturating_sub(deadline).max(1));
            if let Some(p) = prev_wake {
                let _ = rt
                    .period_jitter
                    .record(((woke - p) as i64 - period_ns as i64).unsigned_abs().max(1));
            }
            prev_wake = Some(woke);
            rt.periods += 1;
            ports.send(state_of(v, woke))?;
            let answer_by = deadline + period_ns / 2;
            let mut backoff = Backoff::default();
            loop {
                if let Some(c) = ports.try_receive()? {
                    if c.k == v.k {
                        let t = bench_server::rt::monotonic_ns();
                        let _ = rt.round_trip.record(t.saturating_sub(woke).max(1));
                        last_cmd = Command {
                            wheel_torque_req_nm: c.wheel_torque_req_nm,
                            torque: MachineTorques::from_array(c.torque_nm),
                            parts: c.parts,
                        };
                        returned_at = Some(t);
                        rt.consecutive_late = 0;
                        return Ok(last_cmd);
                    }
                    stale += 1;
                    continue;
                }
                let t = bench_server::rt::monotonic_ns();
                if t > answer_by {
                    // Late: hold the last command for this step, and count it; after
                    // `safe_after` late steps in a row, request zero torque (safe state).
                    rt.late_commands += 1;
                    rt.consecutive_late += 1;
                    if rt.consecutive_late >= args.safe_after {
                        last_cmd.torque = MachineTorques::default();
                        last_cmd.wheel_torque_req_nm = 0.0;
                        last_cmd.parts = [0.0; hil_samples::PARTS];
                        rt.safe_state_steps += 1;
                    }
                    if Duration::from_nanos(rt.consecutive_late * period_ns) > timeout {
                        return Err(anyhow!(
                            "watchdog: the controller did not answer step {} within {} ms",
                            v.k,
                            timeout.as_millis()
                        ));
                    }
                    returned_at = Some(t);
                    return Ok(last_cmd);
                }
                backoff.snooze();
            }
        }
        if first_send.is_none() {
            first_send = Some(Instant::now());
        }
        ports.send(state_of(v, 0))?;
        let start = Instant::now();
        let mut backoff = Backoff::default();
        loop {
            if let Some(c) = ports.try_receive()? {
                if c.k == v.k {
                    last_answer = Instant::now();
                    return Ok(Command {
                        wheel_torque_req_nm: c.wheel_torque_req_nm,
                        torque: MachineTorques::from_array(c.torque_nm),
                        parts: c.parts,
                    });
                }
                stale += 1; // an answer to an earlier step: ignore, count
                continue;
            }
            if start.elapsed() > timeout {
                return Err(anyhow!(
                    "watchdog: the controller did not answer step {} within {} ms",
                    v.k,
                    timeout.as_millis()
                ));
            }
            backoff.snooze();
        }
    });
    let loop_s = first_send.map_or(0.0, |t| last_answer.duration_since(t).as_secs_f64());
    // Tell the controller the run is over, whatever happened.
    let _ = ports.send(PlantState {
        flags: FLAG_END,
        ..Default::default()
    });
    let result = match result {
        // Realtime runs end on the wall clock: the partial trace is the whole run.
        Err(LoopError::Decide(e, partial)) if e.is::<EndOfRun>() => Ok(*partial),
        other => other,
    };
    let latency = |h: &hdrhistogram::Histogram<u64>| {
        serde_json::to_value(bench_server::bench::Percentiles::of(h)).unwrap_or_default()
    };
    let timing = if realtime {
        json!({
            "mode": "realtime",
            "periods": total_periods,
            "deadline_misses": rt.deadline_misses,
            "late_commands": rt.late_commands,
            "safe_state_steps": rt.safe_state_steps,
            "degraded": !rt.degraded.is_empty(),
            "degraded_reasons": rt.degraded,
            "latency_ns": {
                "wake_up": latency(&rt.wake_up),
                "round_trip": latency(&rt.round_trip),
                "plant_compute": latency(&rt.plant_compute),
                "period_jitter": latency(&rt.period_jitter),
            },
        })
    } else {
        json!({ "mode": "lockstep" })
    };
    match result {
        Ok(r) => {
            let path = write_trace(&args.out, &r)?;
            let summary = json!({
                "trace_sha256": r.trace_sha256,
                "trace_csv": path.display().to_string(),
                "steps": r.steps,
                "substepped_steps": r.substepped_steps,
                "samples_lost": ports.lost(),
                "stale_commands": stale,
                "loop_s": loop_s,
                "pinned": pinned,
                "timing": timing,
                "tip_in": r.tip_in,
                "tip_out": r.tip_out,
            });
            println!("{summary}");
            Ok(())
        }
        Err(LoopError::Model(e)) => Err(e.into()),
        Err(LoopError::Decide(e, partial)) => {
            // The trace up to the last complete step is kept on disk.
            let path = write_trace(&args.out, &partial)?;
            Err(e.context(format!(
                "run stopped after {} complete steps; partial trace {} (sha256 {})",
                partial.trace.rows(),
                path.display(),
                trace::sha256_hex(partial.csv.as_bytes())
            )))
        }
    }
}
