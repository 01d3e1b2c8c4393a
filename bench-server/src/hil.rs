//! Orchestration of a HIL run: starts the `recorder`, `controller` and `plant` processes (binaries
//! next to `bench-server`), pins them, supervises them, forwards SIGINT/SIGTERM, and collects their
//! JSON summaries into one [`Outcome`].
//!
//! Cores: the plant on core 0, the controller on core 1; the recorder on core 2 where the host has
//! one, else on core 0 beside the plant, which sleeps most of each period (SCHED_OTHER, so the
//! SCHED_FIFO plant always preempts it); the io-bridge on core 2, else on core 1 (it blocks in
//! poll when idle, so it shares the core with the controller or an external ECU).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::Value;

use crate::bench::cpu_count;
use crate::rt;

/// How a HIL run is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// Deterministic, as fast as possible, bit-identical to `simulate`.
    Lockstep,
    /// 1 kHz on absolute deadlines.
    Realtime,
}

impl Timing {
    /// The processes' `--timing` value.
    pub fn as_str(self) -> &'static str {
        match self {
            Timing::Lockstep => "lockstep",
            Timing::Realtime => "realtime",
        }
    }
}

/// Everything a run needs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Operating mode.
    pub mode: plant::Mode,
    /// Drivability controller in the loop.
    pub controller_on: bool,
    /// Parameter file.
    pub params: Option<PathBuf>,
    /// Scenario file.
    pub scenario: Option<PathBuf>,
    /// Controller file.
    pub controller_config: Option<PathBuf>,
    /// Timing.
    pub timing: Timing,
    /// Watchdog, ms.
    pub timeout_ms: u64,
    /// Overrun policy (`skip`, `catch-up`, `halt:N`).
    pub overrun: String,
    /// Consecutive late commands before the safe state.
    pub safe_after: u64,
    /// Realtime: wake this many µs before each deadline and spin to it (0: sleep to it).
    pub spin_us: u64,
    /// Run this long instead of the scenario's `duration_s`, s.
    pub duration_s: Option<f64>,
    /// Steps of the run (the duration x 1 kHz), for sizing the controller's histograms.
    pub steps: u64,
    /// Output directory.
    pub out: PathBuf,
    /// An external ECU on this bus replaces the internal controller (io-bridge).
    pub ecu: Option<String>,
    /// A pedal on this bus replaces the scenario's pedal (io-bridge).
    pub pedal: Option<String>,
    /// DBC and mapping of the io-bridge (default: embedded).
    pub dbc: Option<PathBuf>,
    /// Mapping TOML of the io-bridge.
    pub mapping: Option<PathBuf>,
}

/// What the processes reported.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The run id.
    pub run_id: String,
    /// The plant's summary.
    pub plant: Value,
    /// The controller's summary (Null if it printed none, or an external ECU replaced it).
    pub controller: Value,
    /// The io-bridge's summary (Null without an ECU or pedal bus).
    pub bridge: Value,
    /// The recorder's summary (Null if it printed none).
    pub recorder: Value,
    /// Failures, one line per process that failed.
    pub failures: Vec<String>,
    /// A stop was requested by SIGINT/SIGTERM.
    pub interrupted: bool,
}

/// The path of a sibling executable of the running one.
pub fn sibling_exe(name: &str) -> Result<PathBuf> {
    let me = std::env::current_exe().context("locating the bench-server executable")?;
    let p = me.with_file_name(name);
    if !p.exists() {
        bail!(
            "{} not found next to {} (build the workspace: cargo build --release)",
            p.display(),
            me.display()
        );
    }
    Ok(p)
}

/// A fresh run id: unique per process and time, so concurrent benches never share services.
pub fn new_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("{}-{nanos}", std::process::id())
}

struct Proc {
    name: &'static str,
    child: Child,
    stdout: PathBuf,
    status: Option<std::process::ExitStatus>,
}

impl Proc {
    fn poll(&mut self) -> Result<bool> {
        if self.status.is_none() {
            self.status = self.child.try_wait()?;
        }
        Ok(self.status.is_some())
    }

    fn summary(&self) -> Value {
        std::fs::read_to_string(&self.stdout)
            .ok()
            .and_then(|s| s.lines().rev().find_map(|l| serde_json::from_str(l).ok()))
            .unwrap_or(Value::Null)
    }

    fn wait_or_kill(&mut self, grace: Duration) -> Result<()> {
        let until = Instant::now() + grace;
        while !self.poll()? {
            if Instant::now() > until {
                let _ = self.child.kill();
                self.status = Some(self.child.wait()?);
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }
}

fn spawn(name: &'static str, mut cmd: Command, out: &Path) -> Result<Proc> {
    let stdout = out.join(format!("{name}.json"));
    let f =
        std::fs::File::create(&stdout).with_context(|| format!("creating {}", stdout.display()))?;
    cmd.stdout(Stdio::from(f));
    let child = cmd
        .spawn()
        .with_context(|| format!("starting the {name} process"))?;
    Ok(Proc {
        name,
        child,
        stdout,
        status: None,
    })
}

/// Runs one HIL run through the three processes and collects their summaries. SIGINT/SIGTERM to
/// this process (install [`rt::install_stop_handler`] first) is forwarded to the processes,
/// which finish the step, flush and exit.
pub fn run_processes(o: &RunOptions) -> Result<Outcome> {
    let cores = cpu_count();
    let two_cores = cores >= 2;
    std::fs::create_dir_all(&o.out)
        .with_context(|| format!("creating output directory {}", o.out.display()))?;
    let run_id = new_run_id();
    let common = |c: &mut Command, with_scenario: bool| {
        c.args(["--run-id", &run_id, "--mode", o.mode.as_str()]);
        if let Some(p) = &o.params {
            c.arg("--params").arg(p);
        }
        if with_scenario && let Some(p) = &o.scenario {
            c.arg("--scenario").arg(p);
        }
        if with_scenario && let Some(d) = o.duration_s {
            c.arg("--duration-s").arg(d.to_string());
        }
    };
    let mut rec = Command::new(sibling_exe("recorder")?);
    common(&mut rec, true);
    rec.arg("--out")
        .arg(&o.out)
        .args(["--timing", o.timing.as_str()]);
    if cores >= 3 {
        rec.args(["--core", "2"]);
    } else if two_cores {
        rec.args(["--core", "0"]);
    }
    let mut ctl = Command::new(sibling_exe("controller")?);
    common(&mut ctl, false);
    ctl.arg("--controller")
        .arg(if o.controller_on { "on" } else { "off" })
        .args(["--timing", o.timing.as_str()])
        .arg("--steps")
        .arg(o.steps.to_string())
        .arg("--out")
        .arg(&o.out);
    if let Some(p) = &o.controller_config {
        ctl.arg("--controller-config").arg(p);
    }
    if two_cores {
        ctl.args(["--core", "1"]);
    }
    let bridge = if o.ecu.is_some() || o.pedal.is_some() {
        let mut b = Command::new(sibling_exe("io-bridge")?);
        b.args(["bridge", "--run-id", &run_id])
            .arg("--steps")
            .arg(o.steps.to_string())
            .arg("--out")
            .arg(&o.out)
            .arg("--record")
            .arg(o.out.join("can.log"));
        if let Some(e) = &o.ecu {
            b.arg("--ecu").arg(e);
        }
        if let Some(p) = &o.pedal {
            b.arg("--pedal").arg(p);
        }
        if let Some(p) = &o.dbc {
            b.arg("--dbc").arg(p);
        }
        if let Some(p) = &o.mapping {
            b.arg("--mapping").arg(p);
        }
        // Never in the plant's way: on a third core where there is one, else on core 1 (the
        // plant spins on core 0 while it waits for each answer, at SCHED_FIFO), which it shares
        // with the controller or an external ECU: it blocks in poll instead of spinning.
        if cores >= 3 {
            b.args(["--core", "2"]);
        } else if two_cores {
            b.args(["--core", "1"]);
        }
        Some(b)
    } else {
        None
    };
    let mut plant = Command::new(sibling_exe("plant")?);
    common(&mut plant, true);
    plant
        .args(["--timing", o.timing.as_str()])
        .arg("--timeout-ms")
        .arg(o.timeout_ms.to_string())
        .arg("--overrun")
        .arg(&o.overrun)
        .arg("--safe-after")
        .arg(o.safe_after.to_string())
        .arg("--spin-us")
        .arg(o.spin_us.to_string())
        .arg("--out")
        .arg(&o.out);
    if o.pedal.is_some() {
        plant.arg("--live-driver");
    }
    if two_cores {
        plant.args(["--core", "0"]);
    }
    let mut procs = vec![spawn("recorder", rec, &o.out)?];
    if o.ecu.is_none() {
        procs.push(spawn("controller", ctl, &o.out)?);
    }
    if let Some(b) = bridge {
        procs.push(spawn("io-bridge", b, &o.out)?);
    }
    procs.push(spawn("plant", plant, &o.out)?);
    let plant_i = procs.len() - 1;
    // Supervise: until the plant ends; forward a stop once.
    let mut forwarded = false;
    loop {
        if procs[plant_i].poll()? {
            break;
        }
        if rt::stop_requested() && !forwarded {
            for p in &procs {
                rt::send_signal(p.child.id(), libc::SIGTERM);
            }
            forwarded = true;
        }
        // A controller or recorder that dies first: the plant's watchdog ends the run.
        std::thread::sleep(Duration::from_millis(5));
    }
    // The plant tells the others the run is over; give them time to flush, then make sure. A
    // pedal-only bridge has no plant state to see the end in: tell it.
    for p in &procs {
        if p.name == "io-bridge" && o.ecu.is_none() {
            rt::send_signal(p.child.id(), libc::SIGTERM);
        }
    }
    procs[0].wait_or_kill(Duration::from_secs(20))?;
    for p in procs.iter_mut().take(plant_i).skip(1) {
        p.wait_or_kill(Duration::from_secs(3))?;
    }
    let mut failures = Vec::new();
    for p in &procs {
        if let Some(st) = p.status
            && !st.success()
        {
            failures.push(format!("{} exited with {st}", p.name));
        }
    }
    let summary_of = |name: &str| {
        procs
            .iter()
            .find(|p| p.name == name)
            .map_or(Value::Null, |p| p.summary())
    };
    Ok(Outcome {
        run_id,
        plant: summary_of("plant"),
        controller: summary_of("controller"),
        bridge: summary_of("io-bridge"),
        recorder: summary_of("recorder"),
        failures,
        interrupted: rt::stop_requested(),
    })
}
