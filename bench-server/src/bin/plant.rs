//! `plant`: the plant process of a HIL run. It integrates the driveline at the bench's fixed step,
//! publishes each step's measurement over iceoryx2, applies the torque command that answers it,
//! and publishes each trace row for the recorder; it prints a JSON summary. Started by
//! `bench-server run`.
//!
//! Timing: `lockstep` (deterministic: step k waits for the command of step k, so the trace equals
//! `bench-server simulate` bit for bit) or `realtime` (1 kHz on absolute CLOCK_MONOTONIC
//! deadlines). In realtime a command not back within half a period is replaced by the last one
//! and counted; a period whose deadline passed before the loop got to it is an overrun, handled by
//! the `--overrun` policy (skip it, catch up, or halt after N) and logged with its step and the
//! stage that caused it. Executed steps + skipped periods = duration x 1 kHz.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use serde_json::json;

use bench_server::latency::Hop;
use bench_server::offline::{self, Command, DriveError};
use bench_server::rt;
use bench_server::shm::{Backoff, Link, TraceDelivery};
use hil_samples::{FLAG_ABORTED, FLAG_END, PlantState, TRACE_MAX_COLUMNS, TraceRow};
use plant::{MachineTorques, Mode};

/// Counts allocations, so the summary can say how many the steady-state loop made (zero).
#[global_allocator]
static ALLOC: rt::CountingAlloc = rt::CountingAlloc;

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
    /// Run this long instead of the scenario's duration_s, s (the inputs hold their last value).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Scenario TOML (default: embedded).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Output directory (latency files, overrun log).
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
    /// Realtime overrun policy: `skip` (missed periods are not executed, only counted),
    /// `catch-up` (missed periods are executed back to back until on time again), `halt:N` (stop
    /// the run with an error at the N-th overrun).
    #[arg(long, default_value = "skip")]
    overrun: String,
    /// Take the pedal and brake from a live driver-input publisher (io-bridge with a pedal bus)
    /// instead of the scenario, from its first sample on.
    #[arg(long)]
    live_driver: bool,
    /// Realtime: wake this many µs before each deadline and spin to it (0: sleep to the deadline).
    #[arg(long, default_value_t = 0)]
    spin_us: u64,
}

/// What to do when a period's deadline passed before the loop reached it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Overrun {
    Skip,
    CatchUp,
    Halt(u64),
}

impl std::str::FromStr for Overrun {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Overrun> {
        match s {
            "skip" => Ok(Overrun::Skip),
            "catch-up" => Ok(Overrun::CatchUp),
            _ => match s.strip_prefix("halt:").map(str::parse::<u64>) {
                Some(Ok(n)) if n >= 1 => Ok(Overrun::Halt(n)),
                _ => bail!("--overrun must be skip, catch-up or halt:N with N >= 1 (got {s:?})"),
            },
        }
    }
}

impl Overrun {
    fn as_string(self) -> String {
        match self {
            Overrun::Skip => "skip".into(),
            Overrun::CatchUp => "catch-up".into(),
            Overrun::Halt(n) => format!("halt:{n}"),
        }
    }
}

/// One logged overrun or late command.
#[derive(Debug, Clone, Copy)]
struct OverrunEvent {
    k: u64,
    kind: &'static str,
    /// How late, ns: the loop behind its deadline, or the command behind the answer time.
    late_ns: u64,
    /// Periods not executed (skip policy).
    periods_skipped: u64,
    /// The stage that took the time.
    stage: &'static str,
}

/// Most overruns kept in the log (the counters go on beyond).
const OVERRUN_LOG: usize = 100_000;

/// Steps before the steady-state allocation count starts.
const WARMUP_STEPS: u64 = 1000;

/// The realtime loop's state (allocated before the loop).
struct RtState {
    wake_up: Hop,
    period_jitter: Hop,
    round_trip: Hop,
    plant_compute: Hop,
    controller_to_plant: Hop,
    deadline_misses: u64,
    overruns: u64,
    late_commands: u64,
    consecutive_late: u64,
    safe_state_steps: u64,
    /// The step the current safe-state episode began at.
    safe_since: Option<u64>,
    periods: u64,
    log: Vec<OverrunEvent>,
    log_dropped: u64,
    degraded: Vec<String>,
    // The previous step's stages, for attributing an overrun.
    prev_wake_ns: u64,
    prev_answer_ns: u64,
    prev_compute_ns: u64,
}

impl RtState {
    fn log(&mut self, e: OverrunEvent) {
        if self.log.len() < self.log.capacity() {
            self.log.push(e);
        } else {
            self.log_dropped += 1;
        }
    }

    /// The stage of the previous step that took the most time: where an overrun came from.
    fn guilty_stage(&self) -> &'static str {
        let s = [
            (self.prev_wake_ns, "wake-up"),
            (self.prev_answer_ns, "controller"),
            (self.prev_compute_ns, "plant-compute"),
        ];
        s.iter().max_by_key(|x| x.0).map_or("wake-up", |x| x.1)
    }

    fn hops(&self) -> [&Hop; 5] {
        [
            &self.wake_up,
            &self.period_jitter,
            &self.round_trip,
            &self.plant_compute,
            &self.controller_to_plant,
        ]
    }
}

/// Why the realtime loop ended without a failure.
#[derive(Debug)]
enum Ended {
    /// The run's duration elapsed.
    Duration,
    /// SIGINT/SIGTERM.
    Signal,
}

impl std::fmt::Display for Ended {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "end of run: {self:?}")
    }
}

impl std::error::Error for Ended {}

/// The sample published for step `v`.
fn state_of(v: &offline::StepView, t_ns: u64) -> PlantState {
    PlantState {
        k: v.k,
        t_ns,
        pedal_pct: v.pedal_pct,
        wheel_torque_req_nm: v.wheel_torque_req_nm.unwrap_or(f64::NAN),
        accel_mps2: v.sample.accel_mps2,
        speed_mps: v.sample.speed_mps,
        machine_speed_rad_s: v.sample.machine_speed_rad_s,
        wheel_speed_rad_s: v.sample.wheel_speed_rad_s,
        ..Default::default()
    }
}

fn command_of(c: &hil_samples::TorqueCommand) -> Command {
    Command {
        wheel_torque_req_nm: c.wheel_torque_req_nm,
        torque: MachineTorques::from_array(c.torque_nm),
        parts: c.parts,
    }
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("plant: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn write_overruns(path: &Path, log: &[OverrunEvent]) -> Result<()> {
    use std::fmt::Write;
    let mut s = String::from("k,t_s,kind,late_ns,periods_skipped,stage\n");
    for e in log {
        let _ = writeln!(
            s,
            "{},{:.3},{},{},{},{}",
            e.k,
            e.k as f64 * offline::DT_S,
            e.kind,
            e.late_ns,
            e.periods_skipped,
            e.stage
        );
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

fn run(args: Args) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let mode: Mode = args.mode.parse()?;
    let policy: Overrun = args.overrun.parse()?;
    let params = bench_server::files::params(args.params.as_deref())?;
    let mut scenario = bench_server::files::scenario(args.scenario.as_deref())?;
    if let Some(d) = args.duration_s {
        scenario.duration_s = d;
    }
    let realtime = match args.timing.as_str() {
        "lockstep" => false,
        "realtime" => true,
        other => bail!("--timing must be lockstep or realtime (got {other:?})"),
    };
    let n_cols = offline::trace_columns(&plant::Topology::new(&params, mode)).len();
    if n_cols > TRACE_MAX_COLUMNS {
        bail!(
            "the trace has {n_cols} columns, more than a trace sample carries ({TRACE_MAX_COLUMNS})"
        );
    }
    let pinned = args.core.map(bench_server::bench::pin_to_core);
    let mut link = Link::open(&args.run_id)?;
    let mut ports = link.plant_ports()?;
    let mut trace_out = link.trace_outbox(if realtime {
        TraceDelivery::NeverBlock
    } else {
        TraceDelivery::Lossless
    })?;
    let mut driver_in = if args.live_driver {
        Some(link.driver_inbox()?)
    } else {
        None
    };
    let mut live_driver: Option<hil_samples::DriverInput> = None;
    link.wait_for_peer(true, Duration::from_secs(10))?;
    link.wait_for_recorder(Duration::from_secs(10))?;
    let timeout = Duration::from_millis(args.timeout_ms);
    let mut stale = 0u64;
    let period_ns = (offline::DT_S * 1e9).round() as u64;
    let total_periods = offline::scenario_steps(&scenario);
    let spin_ns = args.spin_us * 1000;
    let hop = |name| Hop::new(name, total_periods, 1000);
    let mut rt = RtState {
        wake_up: hop("wake_up"),
        period_jitter: hop("period_jitter"),
        round_trip: hop("round_trip"),
        plant_compute: hop("plant_compute"),
        controller_to_plant: hop("controller_to_plant"),
        deadline_misses: 0,
        overruns: 0,
        late_commands: 0,
        consecutive_late: 0,
        safe_state_steps: 0,
        safe_since: None,
        periods: 0,
        log: Vec::with_capacity(if realtime { OVERRUN_LOG } else { 0 }),
        log_dropped: 0,
        degraded: Vec::new(),
        prev_wake_ns: 0,
        prev_answer_ns: 0,
        prev_compute_ns: 0,
    };
    // Held (file open) until the process ends.
    let mut _dma_latency = None;
    if realtime {
        match rt::hold_cpu_dma_latency(0) {
            Ok(f) => _dma_latency = Some(f),
            Err(e) => rt.degraded.push(e),
        }
        if let Err(e) = rt::lock_memory() {
            rt.degraded.push(e);
        }
        if let Err(e) = rt::set_fifo(args.rt_priority) {
            rt.degraded.push(e);
        }
        if pinned != Some(true) {
            rt.degraded.push("not pinned to a core".into());
        }
    }
    let start_wall = SystemTime::now();
    let mut deadline = rt::monotonic_ns() + 10 * period_ns;
    let mut prev_wake: Option<u64> = None;
    let mut returned_at: Option<u64> = None;
    let mut last_cmd = Command {
        wheel_torque_req_nm: 0.0,
        torque: MachineTorques::default(),
        parts: [0.0; hil_samples::PARTS],
    };
    let mut row_sample = TraceRow {
        n_values: n_cols as u32,
        ..Default::default()
    };
    // Allocation counts: at the warm-up step and at the top of the latest step.
    let mut alloc_warm: Option<(u64, u64, u64)> = None;
    let mut alloc_last = (0u64, 0u64, 0u64);
    // The loop's time: from the first state sent to the last command received (the trace's CSV
    // formatting and hashing afterwards are not part of it).
    let mut first_send: Option<Instant> = None;
    let mut last_answer = Instant::now();
    let result = offline::drive_loop(
        &params,
        mode,
        &scenario,
        |_k, d| {
            // A live pedal (io-bridge): the latest sample replaces the scenario's input.
            if let Some(inbox) = driver_in.as_mut() {
                while let Ok(Some(x)) = inbox.try_receive() {
                    live_driver = Some(x);
                }
                if let Some(x) = live_driver {
                    d.pedal_pct = x.pedal_pct;
                    d.brake_torque_nm = x.brake_torque_nm;
                }
            }
        },
        |v| -> Result<Command> {
            let allocs = (rt::allocations(), bench_server::shm::ipc_allocations());
            alloc_last = (v.k, allocs.0, allocs.1);
            if v.k == WARMUP_STEPS.min(total_periods / 2) {
                alloc_warm = Some(alloc_last);
            }
            if rt::stop_requested() {
                return Err(anyhow!(Ended::Signal));
            }
            if !realtime {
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
                            return Ok(command_of(&c));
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
            }
            let now = rt::monotonic_ns();
            if let Some(r) = returned_at {
                rt.prev_compute_ns = now.saturating_sub(r);
                rt.plant_compute.record(rt.periods, rt.prev_compute_ns);
            }
            if v.k > 0 {
                deadline += period_ns;
            }
            if now > deadline + period_ns / 2 {
                // Less than half a period left for this step's answer: an overrun.
                rt.overruns += 1;
                let late_ns = now - deadline;
                let stage = rt.guilty_stage();
                let skipped = match policy {
                    Overrun::Skip => {
                        // Skip to the first period that still has its answer window ahead.
                        let missed = (late_ns - period_ns / 2) / period_ns + 1;
                        deadline += missed * period_ns;
                        rt.periods += missed;
                        rt.deadline_misses += missed;
                        missed
                    }
                    Overrun::CatchUp | Overrun::Halt(_) => {
                        rt.deadline_misses += 1;
                        0
                    }
                };
                rt.log(OverrunEvent {
                    k: v.k,
                    kind: "deadline-miss",
                    late_ns,
                    periods_skipped: skipped,
                    stage,
                });
                if let Overrun::Halt(n) = policy
                    && rt.overruns >= n
                {
                    return Err(anyhow!(
                        "overrun policy halt:{n}: overrun {} at step {} ({} µs late, stage {stage})",
                        rt.overruns,
                        v.k,
                        late_ns / 1000
                    ));
                }
            }
            if rt.periods >= total_periods {
                return Err(anyhow!(Ended::Duration));
            }
            if spin_ns > 0 {
                rt::sleep_until_ns(deadline.saturating_sub(spin_ns));
                while rt::monotonic_ns() < deadline {
                    std::hint::spin_loop();
                }
            } else {
                rt::sleep_until_ns(deadline);
            }
            let woke = rt::monotonic_ns();
            rt.prev_wake_ns = woke.saturating_sub(deadline);
            rt.wake_up.record(rt.periods, rt.prev_wake_ns);
            if let Some(p) = prev_wake {
                let jitter = ((woke - p) as i64 - period_ns as i64).unsigned_abs();
                rt.period_jitter.record(rt.periods, jitter);
            }
            prev_wake = Some(woke);
            let period = rt.periods;
            rt.periods += 1;
            ports.send(state_of(v, rt::monotonic_ns()))?;
            // Catching up, the answer time runs from the late wake-up, not the passed deadline.
            let answer_by = match policy {
                Overrun::CatchUp => woke.max(deadline),
                _ => deadline,
            } + period_ns / 2;
            let mut backoff = Backoff::default();
            loop {
                if let Some(c) = ports.try_receive()? {
                    if c.k == v.k {
                        let t = rt::monotonic_ns();
                        rt.prev_answer_ns = t.saturating_sub(woke);
                        rt.round_trip.record(period, rt.prev_answer_ns);
                        if c.t_ns > 0 {
                            rt.controller_to_plant
                                .record(period, t.saturating_sub(c.t_ns));
                        }
                        last_cmd = command_of(&c);
                        returned_at = Some(t);
                        rt.consecutive_late = 0;
                        rt.safe_since = None;
                        return Ok(last_cmd);
                    }
                    stale += 1;
                    continue;
                }
                let t = rt::monotonic_ns();
                if t > answer_by {
                    // Late: hold the last command for this step, and count it; after
                    // `safe_after` late steps in a row, request zero torque (safe state).
                    rt.prev_answer_ns = t.saturating_sub(woke);
                    rt.late_commands += 1;
                    rt.consecutive_late += 1;
                    rt.log(OverrunEvent {
                        k: v.k,
                        kind: "late-command",
                        late_ns: t - answer_by,
                        periods_skipped: 0,
                        stage: "controller",
                    });
                    if Duration::from_nanos(rt.consecutive_late * period_ns) > timeout {
                        return Err(anyhow!(
                            "watchdog: the controller did not answer step {} within {} ms (safe state since step {})",
                            v.k,
                            timeout.as_millis(),
                            rt.safe_since.unwrap_or(v.k)
                        ));
                    }
                    if rt.consecutive_late >= args.safe_after {
                        rt.safe_since.get_or_insert(v.k);
                        last_cmd.torque = MachineTorques::default();
                        last_cmd.wheel_torque_req_nm = 0.0;
                        last_cmd.parts = [0.0; hil_samples::PARTS];
                        rt.safe_state_steps += 1;
                    }
                    returned_at = Some(t);
                    return Ok(last_cmd);
                }
                backoff.snooze();
            }
        },
        |row| -> Result<()> {
            row_sample.k = (row[0] / offline::DT_S).round() as u64;
            row_sample.t_ns = if realtime { rt::monotonic_ns() } else { 0 };
            row_sample.values[..row.len()].copy_from_slice(row);
            trace_out.send(row_sample)?;
            Ok(())
        },
    );
    let loop_s = first_send.map_or(0.0, |t| last_answer.duration_since(t).as_secs_f64());
    let (end, failure, ended) = match result {
        Ok(end) => (end, None, None),
        Err(DriveError::Model(e)) => return Err(e.into()),
        Err(DriveError::Stopped(e, end)) => match e.downcast::<Ended>() {
            Ok(why) => (end, None, Some(why)),
            Err(e) => (end, Some(e), None),
        },
    };
    // Tell the controller and the recorder the run is over, whatever happened.
    let end_flags = FLAG_END | if failure.is_some() { FLAG_ABORTED } else { 0 };
    let _ = ports.send(PlantState {
        flags: end_flags,
        ..Default::default()
    });
    let _ = trace_out.send(TraceRow {
        flags: end_flags,
        ..Default::default()
    });
    let steady = alloc_warm.map(|(k0, a0, i0)| {
        let n = (alloc_last.0 - k0).max(1) as f64;
        let (all, ipc) = (alloc_last.1 - a0, alloc_last.2 - i0);
        json!({
            "from_step": k0,
            "to_step": alloc_last.0,
            "allocations": all,
            "allocations_per_step": all as f64 / n,
            "in_iceoryx2_loan_per_step": ipc as f64 / n,
            "own_allocations_per_step": (all - ipc) as f64 / n,
        })
    });
    let mut timing = json!({ "mode": if realtime { "realtime" } else { "lockstep" } });
    let mut latency = json!({});
    if realtime {
        let lat_dir = args.out.join("latency");
        // Period 0 started 10 periods after `start_wall` was read.
        let start = start_wall + Duration::from_nanos(10 * period_ns);
        for h in rt.hops() {
            h.write_files(&lat_dir, start, Duration::from_nanos(period_ns))
                .with_context(|| format!("writing {}", lat_dir.display()))?;
            latency[h.name()] = serde_json::to_value(h.percentiles())?;
        }
        write_overruns(&args.out.join("overruns.csv"), &rt.log)?;
        timing = json!({
            "mode": "realtime",
            "periods": total_periods,
            "executed_periods": end.rows,
            "deadline_misses": rt.deadline_misses,
            "overruns": rt.overruns,
            "overrun_policy": policy.as_string(),
            "overruns_logged": rt.log.len(),
            "overruns_not_logged": rt.log_dropped,
            "late_commands": rt.late_commands,
            "safe_state_steps": rt.safe_state_steps,
            "degraded": !rt.degraded.is_empty(),
            "degraded_reasons": rt.degraded,
        });
    }
    let summary = json!({
        "rows": end.rows,
        "steps": end.steps,
        "substepped_steps": end.substepped_steps,
        "rows_sent": trace_out.sent().saturating_sub(1),
        "samples_lost": ports.lost() + driver_in.as_ref().map_or(0, |d| d.lost()),
        "stale_commands": stale,
        "loop_s": loop_s,
        "pinned": pinned,
        "interrupted": matches!(ended, Some(Ended::Signal)),
        "stop_signal": rt::stop_signal(),
        "timing": timing,
        "latency_ns": latency,
        "memory": {
            "peak_rss_kib": rt::peak_rss_kib(),
            "steady_state": steady,
        },
        "error": failure.as_ref().map(|e| format!("{e:#}")),
    });
    println!("{summary}");
    match failure {
        None => Ok(()),
        Some(e) => Err(e.context(format!(
            "run stopped after {} complete steps; the recorder holds the trace up to there",
            end.rows
        ))),
    }
}
