//! `plant`: the plant process of a HIL run (started by `bench-server run --plan`). Each step:
//! pace, publish the state, await the command, apply it, publish the trace row. The timing
//! (lockstep or realtime) is the plan's [`Pacer`]; the physics is the runtime's [`Stepper`],
//! the same as `bench-server simulate`'s, so lockstep traces equal offline ones bit for bit.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result, bail};
use clap::Parser;

use hil_runtime::gate::Reply;
use hil_runtime::pacing::{Answer, Lockstep, Pacer, Realtime, Stop};
use hil_runtime::plan::{PLANT_PRIORITY, RunPlan};
use hil_runtime::shm::{Link, TraceDelivery, command_of, state_sample};
use hil_runtime::stepper::{DriverStep, Stepper};
use hil_runtime::summary::{Memory, PlantSummary, write_summary_reserved};
use hil_runtime::{files, rt};
use hil_samples::{FLAG_ABORTED, FLAG_END, PlantState, TRACE_MAX_COLUMNS, TraceRow};

/// Counts allocations, so the summary can say how many the steady-state loop made (zero).
#[global_allocator]
static ALLOC: rt::CountingAlloc = rt::CountingAlloc;

#[derive(Parser)]
#[command(
    name = "plant",
    about = "Plant process of a HIL run (started by bench-server run)"
)]
struct Args {
    /// The run plan (`plan.json` in the run directory).
    #[arg(long)]
    plan: PathBuf,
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

fn run(args: Args) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let plan = RunPlan::read(&args.plan)?;
    rt::die_with_parent(plan.supervisor_pid).map_err(anyhow::Error::msg)?;
    let params = files::params(plan.params.as_deref())?;
    let mut scenario = files::scenario(plan.scenario.as_deref())?;
    if let Some(d) = plan.duration_s {
        scenario.duration_s = d;
    }
    // Built (a plant FMU loaded and initialised) before anything else.
    let model =
        bench_server::offline::plant_model(&params, plan.mode, &scenario, plan.plant_fmu.as_ref())?;
    let mut stepper = Stepper::with_model(model, &scenario, &plan.signals, &params.sensors)?;
    if let Some(e) = stepper.plant_failure() {
        bail!("{e}");
    }
    stepper.set_recovery(plan.safe_after_steps, plan.ramp_nm_per_step);
    if stepper.columns() != plan.trace_columns || plan.trace_columns.len() > TRACE_MAX_COLUMNS {
        bail!(
            "the plan's trace columns do not match this plant's ({} columns)",
            stepper.columns().len()
        );
    }
    let pinned = plan.cores.plant.map(rt::pin_to_core);
    // Room for the summary, whatever fills the disk meanwhile.
    let reserve = files::Reserve::take(&plan.out, "plant", 64 << 10);
    let mut link = Link::open(&plan.run_id)?;
    let mut ports = link.plant_ports()?;
    let realtime = plan.realtime();
    let delivery = if realtime {
        TraceDelivery::NeverBlock
    } else {
        TraceDelivery::Lossless
    };
    let mut trace_out = link.trace_outbox(delivery)?;
    let mut progress = plan.progress.then(|| link.progress_outbox()).transpose()?;
    let mut driver_in = plan
        .live_driver()
        .then(|| link.driver_inbox())
        .transpose()?;
    link.wait_for_peer(true, Duration::from_millis(plan.peer_wait_ms))?;
    link.wait_for_recorder(Duration::from_secs(10))?;
    // Held until the process ends (the PM QoS request is released with it).
    let mut setup = match realtime {
        true => rt::RealtimeSetup::enter(PLANT_PRIORITY),
        false => rt::RealtimeSetup::default(),
    };
    if realtime && pinned != Some(true) {
        setup.degraded.push("not pinned to a core".into());
    }
    let start_wall = SystemTime::now();
    let (mut lockstep, mut rt_pacer) = if realtime {
        (None, Some(Realtime::new(&plan)))
    } else {
        (Some(Lockstep::new(&plan)), None)
    };
    let pacer: &mut dyn Pacer = match (&mut lockstep, &mut rt_pacer) {
        (Some(l), _) => l,
        (_, Some(r)) => r,
        _ => unreachable!("one pacer"),
    };
    let mut probe = rt::AllocProbe::new(1000.min(plan.steps / 2));
    let mut row_sample = TraceRow {
        n_values: stepper.columns().len() as u32,
        ..Default::default()
    };
    let mut late_outside_faults = 0u64;
    let mut live: Option<DriverStep> = None;
    let mut first_send: Option<Instant> = None;
    let mut last_answer = Instant::now();
    let stop = loop {
        if stepper.done() {
            break None;
        }
        let k = stepper.k();
        probe.mark(k);
        if let Some(progress) = progress.as_mut()
            && k % hil_samples::PROGRESS_EVERY == 0
        {
            // Never waited for (safe overflow); a lost progress sample is no loss.
            let _ = progress.send(hil_samples::Progress {
                steps: k,
                safe_state_steps: stepper.gate_counts().safe,
                ..pacer.progress()
            });
        }
        let t_ns = match pacer.start(k) {
            Ok(t) => t,
            Err(s) => break Some(s),
        };
        // A live pedal (io-bridge): the latest sample replaces the scenario's input.
        if let Some(inbox) = driver_in.as_mut() {
            while let Ok(Some(x)) = inbox.try_receive() {
                live = Some(DriverStep {
                    pedal_pct: x.pedal_pct,
                    brake_torque_nm: x.brake_torque_nm,
                });
            }
        }
        let view = stepper.view(live);
        first_send.get_or_insert_with(Instant::now);
        if let Err(e) = ports.send(state_sample(&view, t_ns)) {
            break Some(e.into());
        }
        // A stall injected in lockstep: the controller skips these states, nothing to wait for
        // (in realtime it really sleeps, and the answers come late).
        let reply = if !realtime && stepper.faults().stalls_controller(k) {
            Reply::Missing
        } else {
            match pacer.answer(k, &mut ports) {
                Ok(Answer::OnTime(c)) if c.flags & hil_samples::COMMAND_NONE != 0 => Reply::Missing,
                Ok(Answer::OnTime(c)) => Reply::Fresh(command_of(&c)),
                Ok(Answer::Late) => {
                    if !stepper.faults().explains_missing_commands(k) {
                        late_outside_faults += 1;
                    }
                    Reply::Missing
                }
                Err(s) => break Some(s),
            }
        };
        last_answer = Instant::now();
        let n = {
            let row = stepper.apply_reply(reply);
            row_sample.values[..row.len()].copy_from_slice(row);
            row.len()
        };
        debug_assert_eq!(n, row_sample.n_values as usize);
        row_sample.k = k;
        if let Some(e) = stepper.plant_failure() {
            // The step's row is not the plant's: end the run on the failure.
            break Some(Stop::Failed(e.to_string()));
        }
        row_sample.t_ns = if realtime { rt::monotonic_ns() } else { 0 };
        if let Err(e) = trace_out.send(row_sample) {
            break Some(e.into());
        }
    };
    let loop_s = first_send.map_or(0.0, |t| last_answer.duration_since(t).as_secs_f64());
    let failure = match &stop {
        None | Some(Stop::Duration) | Some(Stop::Signal) => None,
        Some(e) => Some(e.to_string()),
    };
    // Tell the controller and the recorder the run is over, whatever happened.
    let flags = FLAG_END | if failure.is_some() { FLAG_ABORTED } else { 0 };
    let _ = ports.send(PlantState {
        flags,
        ..Default::default()
    });
    let _ = trace_out.send(TraceRow {
        flags,
        ..Default::default()
    });
    let end = stepper.end();
    let mut summary = PlantSummary {
        rows: end.rows,
        steps: end.steps,
        commands: stepper.gate_counts().into(),
        substepped_steps: end.substepped_steps,
        rows_sent: trace_out.sent().saturating_sub(1),
        commands_lost: ports.lost(),
        driver_inputs_lost: driver_in.as_ref().map_or(0, |d| d.lost()),
        stale_commands: pacer.stale_commands(),
        loop_s,
        pinned,
        interrupted: matches!(stop, Some(Stop::Signal)),
        stop_signal: rt::stop_signal(),
        timing: None,
        degraded_reasons: std::mem::take(&mut setup.degraded),
        latency: Default::default(),
        memory: Memory {
            peak_rss_kib: rt::peak_rss_kib(),
            steady_state: probe.report(),
        },
        error: failure.clone(),
    };
    if let Some(r) = &rt_pacer {
        let lat_dir = plan.out.join("latency");
        // Period 0 started 10 periods after `start_wall` was read.
        let start = start_wall + Duration::from_nanos(10 * plan.period_ns());
        // The latency files are worth less than the summary: a failure (a full disk) is said
        // in it, not fatal.
        let written = r
            .hops()
            .iter()
            .try_for_each(|h| {
                h.write_files(&lat_dir, start, Duration::from_nanos(plan.period_ns()))
            })
            .with_context(|| format!("writing {}", lat_dir.display()))
            .and_then(|_| {
                r.write_overruns(&plan.out.join("overruns.csv"))
                    .with_context(|| format!("writing {}", plan.out.join("overruns.csv").display()))
            });
        if let Err(e) = written {
            summary.degraded_reasons.push(format!("{e:#}"));
        }
        summary.latency = r.latencies();
        summary.timing = Some(hil_runtime::summary::PlantTiming {
            late_commands_outside_faults: late_outside_faults,
            ..r.timing.clone()
        });
    }
    write_summary_reserved(reserve, &plan.out, "plant", &summary)
        .context("writing the plant's summary")?;
    match failure {
        None => Ok(()),
        Some(e) => bail!(
            "{e}; run stopped after {} complete steps (the recorder holds the trace up to there)",
            end.rows
        ),
    }
}
