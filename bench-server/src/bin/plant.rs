//! `plant`: the plant process of a HIL run. It integrates the driveline at the bench's fixed step,
//! publishes each step's measurement over iceoryx2 and applies the torque command that answers
//! it; it writes the run's `trace.csv` and prints a JSON summary. Started by `bench-server run`.
//!
//! Timing: `lockstep` (deterministic: step k waits for the command of step k, so the trace equals
//! `bench-server simulate` bit for bit).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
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
    // The loop's time: from the first state sent to the last command received (the trace's CSV
    // formatting and hashing afterwards are not part of it).
    let mut first_send: Option<Instant> = None;
    let mut last_answer = Instant::now();
    let timeout = Duration::from_millis(args.timeout_ms);
    let mut stale = 0u64;
    let result = offline::run_loop(&params, mode, &scenario, |v| -> Result<Command> {
        if first_send.is_none() {
            first_send = Some(Instant::now());
        }
        ports.send(PlantState {
            k: v.k,
            pedal_pct: v.pedal_pct,
            wheel_torque_req_nm: v.wheel_torque_req_nm.unwrap_or(f64::NAN),
            accel_mps2: v.sample.accel_mps2,
            speed_mps: v.sample.speed_mps,
            machine_speed_rad_s: v.sample.machine_speed_rad_s,
            ..Default::default()
        })?;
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
