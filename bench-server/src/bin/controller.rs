//! `controller`: the controller process of a HIL run. It answers every plant state it receives
//! over iceoryx2 with a torque command: the drivability controller (`--controller on`) or the
//! uncontrolled input path (`off`). Started by `bench-server run`.
//!
//! In `realtime` it runs SCHED_FIFO with locked memory (when permitted) and sleeps to an absolute
//! wake-up just before the next state is due (the plant's publish time + one period - `--lead-us`)
//! instead of spinning the whole period, so a real-time priority never starves its core. It
//! records the plant-to-controller one-way latency and its own compute time.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result, bail};
use clap::Parser;
use serde_json::json;

use bench_server::latency::Hop;
use bench_server::offline::{self, DT_S, StepView};
use bench_server::rt;
use bench_server::shm::{Backoff, Link};
use hil_samples::{FLAG_END, TorqueCommand};
use plant::{Mode, Sample, Topology};

/// Counts allocations, so the summary can say how many the steady-state loop made (zero).
#[global_allocator]
static ALLOC: rt::CountingAlloc = rt::CountingAlloc;

#[derive(Parser)]
#[command(
    name = "controller",
    about = "Controller process of a HIL run (started by bench-server run)"
)]
struct Args {
    /// Run id that scopes the shared-memory services.
    #[arg(long)]
    run_id: String,
    /// Operating mode.
    #[arg(long)]
    mode: String,
    /// `on`: drivability controller; `off`: uncontrolled input path.
    #[arg(long, default_value = "on")]
    controller: String,
    /// Parameter TOML the controller is designed on (default: embedded).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Controller TOML (default: embedded).
    #[arg(long)]
    controller_config: Option<PathBuf>,
    /// Give up when no plant state arrives for this long, ms.
    #[arg(long, default_value_t = 10_000)]
    timeout_ms: u64,
    /// Pin the process to this core (index in the OS's list).
    #[arg(long)]
    core: Option<usize>,
    /// `lockstep` or `realtime`.
    #[arg(long, default_value = "lockstep")]
    timing: String,
    /// SCHED_FIFO priority in realtime (when permitted).
    #[arg(long, default_value_t = 79)]
    rt_priority: i32,
    /// Realtime: wake this long before the next state is due, µs.
    #[arg(long, default_value_t = 150)]
    lead_us: u64,
    /// Output directory for the latency files (realtime).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Steps of the run (sizes the latency intervals).
    #[arg(long, default_value_t = 10_000)]
    steps: u64,
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("controller: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let mode: Mode = args.mode.parse()?;
    let params = bench_server::files::params(args.params.as_deref())?;
    let on = match args.controller.as_str() {
        "on" => true,
        "off" => false,
        other => bail!("--controller must be on or off (got {other:?})"),
    };
    let realtime = match args.timing.as_str() {
        "lockstep" => false,
        "realtime" => true,
        other => bail!("--timing must be lockstep or realtime (got {other:?})"),
    };
    let cfg = bench_server::files::controller(args.controller_config.as_deref())?;
    let mut ctl = if on {
        Some(controller::Controller::new(&params, mode, &cfg, DT_S)?)
    } else {
        None
    };
    let topo = Topology::new(&params, mode);
    let pinned = args.core.map(bench_server::bench::pin_to_core);
    let mut degraded = Vec::new();
    // Held (file open) until the process ends.
    let mut _dma_latency = None;
    if realtime {
        match rt::hold_cpu_dma_latency(0) {
            Ok(f) => _dma_latency = Some(f),
            Err(e) => degraded.push(e),
        }
        if let Err(e) = rt::lock_memory() {
            degraded.push(e);
        }
        if let Err(e) = rt::set_fifo(args.rt_priority) {
            degraded.push(e);
        }
    }
    let link = Link::open(&args.run_id)?;
    let mut ports = link.controller_ports()?;
    link.wait_for_peer(false, Duration::from_secs(10))?;
    let start_wall = SystemTime::now();
    let mut p2c = Hop::new("plant_to_controller", args.steps + 1, 1000);
    let mut compute = Hop::new("controller_compute", args.steps + 1, 1000);
    let period_ns = (DT_S * 1e9).round() as u64;
    let lead_ns = args.lead_us * 1000;
    let timeout = Duration::from_millis(args.timeout_ms);
    let mut states = 0u64;
    let mut alloc_warm: Option<(u64, u64, u64)> = None;
    let mut alloc_last = (0u64, 0u64, 0u64);
    let mut last = Instant::now();
    let mut next_due: Option<u64> = None;
    // Realtime: spin (at real-time priority) until this time, then poll with short sleeps.
    let mut spin_until = 0u64;
    let mut backoff = Backoff::default();
    let mut stopped_by_signal = false;
    loop {
        if let Some(due) = next_due.take() {
            // Realtime: sleep to just before the next state, then spin for it until half a
            // period after it was due.
            rt::sleep_until_ns(due.saturating_sub(lead_ns));
            spin_until = due + period_ns / 2;
        }
        let Some(s) = ports.try_receive()? else {
            if last.elapsed() > timeout {
                bail!(
                    "no plant state for {} ms: the plant stopped",
                    timeout.as_millis()
                );
            }
            if rt::stop_requested() && last.elapsed() > Duration::from_secs(1) {
                // The plant ends the run on the same signal; if it is gone, stop too.
                stopped_by_signal = true;
                break;
            }
            if realtime {
                let now = rt::monotonic_ns();
                if now > spin_until {
                    // A late state: do not spin at real-time priority; re-poll every 20 µs.
                    rt::sleep_until_ns(now + 20_000);
                } else {
                    std::hint::spin_loop();
                }
            } else {
                backoff.snooze();
            }
            continue;
        };
        let received = if realtime { rt::monotonic_ns() } else { 0 };
        backoff.reset();
        last = Instant::now();
        if s.flags & FLAG_END != 0 {
            break;
        }
        alloc_last = (
            states,
            rt::allocations(),
            bench_server::shm::ipc_allocations(),
        );
        if states == 1000.min(args.steps / 2) {
            alloc_warm = Some(alloc_last);
        }
        let view = StepView {
            k: s.k,
            pedal_pct: s.pedal_pct,
            wheel_torque_req_nm: (!s.wheel_torque_req_nm.is_nan()).then_some(s.wheel_torque_req_nm),
            sample: Sample {
                k: s.k,
                accel_mps2: s.accel_mps2,
                speed_mps: s.speed_mps,
                machine_speed_rad_s: s.machine_speed_rad_s,
                wheel_speed_rad_s: s.wheel_speed_rad_s,
                ..Default::default()
            },
        };
        let cmd = match ctl.as_mut() {
            Some(c) => offline::controlled_command(c, &view),
            None => offline::uncontrolled_command(&topo, &params, &view),
        };
        let sent = if realtime { rt::monotonic_ns() } else { 0 };
        ports.send(TorqueCommand {
            k: s.k,
            t_ns: sent,
            torque_nm: cmd.torque.to_array(),
            wheel_torque_req_nm: cmd.wheel_torque_req_nm,
            parts: cmd.parts,
            ..Default::default()
        })?;
        if realtime {
            if s.t_ns > 0 {
                p2c.record(states, received.saturating_sub(s.t_ns));
                next_due = Some(s.t_ns + period_ns);
            }
            compute.record(states, sent.saturating_sub(received));
        }
        states += 1;
    }
    let mut latency = json!({});
    if realtime {
        if let Some(dir) = &args.out {
            let lat_dir = dir.join("latency");
            for h in [&p2c, &compute] {
                h.write_files(&lat_dir, start_wall, Duration::from_nanos(period_ns))
                    .with_context(|| format!("writing {}", lat_dir.display()))?;
            }
        }
        latency["plant_to_controller"] = serde_json::to_value(p2c.percentiles())?;
        latency["controller_compute"] = serde_json::to_value(compute.percentiles())?;
    }
    let steady = alloc_warm.map(|(k0, a0, i0)| {
        let n = (alloc_last.0 - k0).max(1) as f64;
        let (all, ipc) = (alloc_last.1 - a0, alloc_last.2 - i0);
        json!({
            "from_state": k0,
            "to_state": alloc_last.0,
            "allocations": all,
            "allocations_per_step": all as f64 / n,
            "in_iceoryx2_loan_per_step": ipc as f64 / n,
            "own_allocations_per_step": (all - ipc) as f64 / n,
        })
    });
    println!(
        "{}",
        json!({
            "states": states,
            "samples_lost": ports.lost(),
            "pinned": pinned,
            "degraded_reasons": degraded,
            "latency_ns": latency,
            "stopped_by_signal": stopped_by_signal,
            "memory": { "peak_rss_kib": rt::peak_rss_kib(), "steady_state": steady },
        })
    );
    Ok(())
}
