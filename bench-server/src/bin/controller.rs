//! `controller`: the controller process of a HIL run (started by `bench-server run --plan`). It
//! answers every plant state with a command for the same step from the plan's controller (any
//! [`controller::DriveController`]: the paper's, the uncontrolled pass-through, a PI, ...).
//!
//! In realtime it runs SCHED_FIFO with locked memory (when permitted) and sleeps to an absolute
//! wake-up just before the next state is due (the plant's publish time + one period - the plan's
//! lead) instead of spinning the whole period, so a real-time priority never starves its core.
//! It records the plant-to-controller one-way latency and its own compute time.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result, bail};
use clap::Parser;

use controller::DriveController;
use hil_runtime::faults::Faults;
use hil_runtime::latency::{Hop, HopRecorder};
use hil_runtime::plan::{CONTROLLER_PRIORITY, CommandSource, RunPlan};
use hil_runtime::shm::{Backoff, Link, command_sample, view_of};
use hil_runtime::stepper::Command;
use hil_runtime::summary::{ControllerSummary, Memory, write_summary_reserved};
use hil_runtime::{files, rt};
use hil_samples::FLAG_END;

/// Counts allocations, so the summary can say how many the steady-state loop made (zero).
#[global_allocator]
static ALLOC: rt::CountingAlloc = rt::CountingAlloc;

#[derive(Parser)]
#[command(
    name = "controller",
    about = "Controller process of a HIL run (started by bench-server run)"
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
            eprintln!("controller: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Give up when no plant state arrives for this long.
const NO_STATE_TIMEOUT: Duration = Duration::from_secs(10);

fn run(args: Args) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let plan = RunPlan::read(&args.plan)?;
    rt::die_with_parent(plan.supervisor_pid).map_err(anyhow::Error::msg)?;
    let params = files::params(plan.params.as_deref())?;
    let mut scenario = files::scenario(plan.scenario.as_deref())?;
    if let Some(d) = plan.duration_s {
        scenario.duration_s = d;
    }
    // The controller owns the injected stalls: in realtime it sleeps through them, in lockstep
    // it skips their states (the plant knows and does not wait).
    let faults = Faults::new(&scenario.faults);
    // Built (an FMU loaded and initialised) before anything else: nothing is loaded per step.
    let (kind, mut ctl): (String, Box<dyn DriveController>) = match &plan.commands {
        CommandSource::Process { spec } => (
            spec.kind().to_string(),
            bench_server::offline::native_controller(spec, &params, plan.mode, &scenario)
                .context("designing the controller")?,
        ),
        CommandSource::Fmu { fmu } => (
            "fmu".to_string(),
            Box::new(bench_server::offline::open_fmu_controller(
                fmu, &params, plan.mode, &scenario,
            )?),
        ),
        CommandSource::Ecu { .. } | CommandSource::External => {
            bail!("the plan's commands do not come from the controller process")
        }
    };
    if ctl.signal_names() != plan.signals.as_slice() {
        bail!(
            "the controller's signals {:?} are not the plan's {:?}",
            ctl.signal_names(),
            plan.signals
        );
    }
    let n_signals = plan.signals.len();
    let realtime = plan.realtime();
    let pinned = plan.cores.controller.map(rt::pin_to_core);
    // Room for the summary, whatever fills the disk meanwhile.
    let reserve = files::Reserve::take(&plan.out, "controller", 64 << 10);
    // Held until the process ends (the PM QoS request is released with it).
    let mut setup = match realtime {
        true => rt::RealtimeSetup::enter(CONTROLLER_PRIORITY),
        false => rt::RealtimeSetup::default(),
    };
    let link = Link::open(&plan.run_id)?;
    let mut ports = link.controller_ports()?;
    link.wait_for_peer(false, Duration::from_secs(10))?;
    let start_wall = SystemTime::now();
    let mut p2c = HopRecorder::new(Hop::PlantToController, plan.steps + 1, 1000);
    let mut compute = HopRecorder::new(Hop::ControllerCompute, plan.steps + 1, 1000);
    let period_ns = plan.period_ns();
    let lead_ns = plan.controller_lead_us * 1000;
    let mut probe = rt::AllocProbe::new(1000.min(plan.steps / 2));
    let mut states = 0u64;
    let (mut stalled, mut lost_seen, mut lost_in_faults) = (0u64, 0u64, 0u64);
    let mut unanswered = 0u64;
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
            if last.elapsed() > NO_STATE_TIMEOUT {
                bail!(
                    "no plant state for {} ms: the plant stopped",
                    NO_STATE_TIMEOUT.as_millis()
                );
            }
            if rt::stop_requested() && last.elapsed() > Duration::from_millis(200) {
                // The plant ends the run on the same signal; if it is gone, stop too.
                stopped_by_signal = true;
                break;
            }
            if !realtime {
                backoff.snooze();
            } else if rt::monotonic_ns() > spin_until {
                // A late state: do not spin at real-time priority; re-poll every 20 µs.
                rt::sleep_until_ns(rt::monotonic_ns() + 20_000);
            } else {
                std::hint::spin_loop();
            }
            continue;
        };
        let received = if realtime { rt::monotonic_ns() } else { 0 };
        backoff.reset();
        last = Instant::now();
        if s.flags & FLAG_END != 0 {
            break;
        }
        let lost = ports.lost();
        if lost > lost_seen {
            if faults.explains_missing_commands(s.k) {
                lost_in_faults += lost - lost_seen;
            }
            lost_seen = lost;
        }
        // An injected stall. Realtime: a real one, nothing read or answered for its length
        // (then the backlog is worked through). Lockstep: every state is computed, as the
        // backlog would be, and the stalled ones are not answered (the plant does not wait).
        let stall = faults.stalls_controller(s.k);
        if stall
            && realtime
            && let Some(n) = faults.stall_starting(s.k)
        {
            std::thread::sleep(Duration::from_nanos(n * period_ns));
        }
        probe.mark(states);
        let cmd = Command::from_controller(ctl.as_mut(), &view_of(&s), n_signals);
        if stall && !realtime {
            stalled += 1;
            states += 1;
            continue;
        }
        let sent = if realtime { rt::monotonic_ns() } else { 0 };
        let mut sample = command_sample(s.k, sent, &cmd, n_signals);
        if ctl.failure().is_some() {
            // The controller cannot answer (its FMU failed): say so at once, so the plant holds,
            // then enters the safe state, without waiting for its watchdog; the run fails.
            sample.flags |= hil_samples::COMMAND_NONE;
            unanswered += 1;
        }
        ports.send(sample)?;
        if realtime {
            if s.t_ns > 0 {
                p2c.record(states, received.saturating_sub(s.t_ns));
                next_due = Some(s.t_ns + period_ns);
            }
            compute.record(states, sent.saturating_sub(received));
        }
        states += 1;
    }
    let mut latency = Default::default();
    if realtime {
        let lat_dir = plan.out.join("latency");
        for h in [&p2c, &compute] {
            h.write_files(&lat_dir, start_wall, Duration::from_nanos(period_ns))
                .with_context(|| format!("writing {}", lat_dir.display()))?;
        }
        latency = [&p2c, &compute]
            .iter()
            .map(|h| (h.hop(), h.percentiles()))
            .collect();
    }
    let summary = ControllerSummary {
        kind,
        failure: ctl.failure().map(str::to_string),
        states_unanswered: unanswered,
        states,
        states_lost: ports.lost(),
        states_lost_in_faults: lost_in_faults,
        states_stalled: stalled,
        pinned,
        degraded_reasons: std::mem::take(&mut setup.degraded),
        latency,
        stopped_by_signal,
        memory: Memory {
            peak_rss_kib: rt::peak_rss_kib(),
            steady_state: probe.report(),
        },
    };
    write_summary_reserved(reserve, &plan.out, "controller", &summary)
        .context("writing the controller's summary")
}
