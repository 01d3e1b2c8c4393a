//! `controller`: the controller process of a HIL run. It answers every plant state it receives
//! over iceoryx2 with a torque command: the drivability controller (`--controller on`) or the
//! uncontrolled input path (`off`). Started by `bench-server run`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Parser;

use bench_server::files;
use bench_server::offline::{self, DT_S, StepView};
use bench_server::shm::{Backoff, Link};
use hil_samples::{FLAG_END, TorqueCommand};
use plant::{Mode, Sample, Topology};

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
    let mode: Mode = args.mode.parse()?;
    let params = files::params(args.params.as_deref())?;
    let on = match args.controller.as_str() {
        "on" => true,
        "off" => false,
        other => bail!("--controller must be on or off (got {other:?})"),
    };
    let cfg = files::controller(args.controller_config.as_deref())?;
    let mut ctl = if on {
        Some(controller::Controller::new(&params, mode, &cfg, DT_S)?)
    } else {
        None
    };
    let topo = Topology::new(&params, mode);
    if let Some(c) = args.core {
        bench_server::bench::pin_to_core(c);
    }
    let link = Link::open(&args.run_id)?;
    let mut ports = link.controller_ports()?;
    link.wait_for_peer(false, Duration::from_secs(10))?;
    let timeout = Duration::from_millis(args.timeout_ms);
    let mut last = Instant::now();
    let mut backoff = Backoff::default();
    loop {
        let Some(s) = ports.try_receive()? else {
            if last.elapsed() > timeout {
                bail!(
                    "no plant state for {} ms: the plant stopped",
                    timeout.as_millis()
                );
            }
            backoff.snooze();
            continue;
        };
        backoff.reset();
        last = Instant::now();
        if s.flags & FLAG_END != 0 {
            return Ok(());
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
                ..Default::default()
            },
        };
        let cmd = match ctl.as_mut() {
            Some(c) => offline::controlled_command(c, &view),
            None => offline::uncontrolled_command(&topo, &params, &view),
        };
        ports.send(TorqueCommand {
            k: s.k,
            torque_nm: cmd.torque.to_array(),
            wheel_torque_req_nm: cmd.wheel_torque_req_nm,
            parts: cmd.parts,
            ..Default::default()
        })?;
    }
}
