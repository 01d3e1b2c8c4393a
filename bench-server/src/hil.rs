//! Orchestration of a HIL run: starts the `recorder`, `controller` and `plant` processes (binaries
//! next to `bench-server`) with the run's plan, supervises them, forwards SIGINT/SIGTERM, and
//! reads their typed summaries into one [`Outcome`].
//!
//! Cores: the plant on core 0, the controller on core 1; the recorder on core 2 where the host has
//! one, else on core 0 beside the plant, which sleeps most of each period (SCHED_OTHER, so the
//! SCHED_FIFO plant always preempts it); the io-bridge on core 2, else on core 1 (it blocks in
//! poll when idle, so it shares the core with the controller or an external ECU).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use nix::sys::signal::Signal;

use hil_runtime::plan::{CanPlan, CommandSource, CorePlan, OverrunPolicy, RunPlan, Timing};
use hil_runtime::rt;
use hil_runtime::summary::{
    BridgeSummary, ControllerSummary, PlantSummary, RecorderSummary, read_summary,
};

/// What the processes reported.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The plan the run ran.
    pub plan: RunPlan,
    /// The plant's summary (None: it wrote none; `failures` says why).
    pub plant: Option<PlantSummary>,
    /// The controller's summary (None with an external ECU, or when it wrote none).
    pub controller: Option<ControllerSummary>,
    /// The io-bridge's summary (None without a CAN bus, or when it wrote none).
    pub bridge: Option<BridgeSummary>,
    /// The recorder's summary (None when it wrote none).
    pub recorder: Option<RecorderSummary>,
    /// Failures, one line per process that failed or wrote no summary.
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

/// The directory of a new run under the output root `root`: `root/runs/<UTC time>-<run id>`
/// (e.g. `out/runs/20261216T210305Z-4242-1797…`). Never an existing one: every run has its own.
pub fn run_dir(root: &Path, run_id: &str) -> PathBuf {
    let utc = humantime::format_rfc3339_seconds(std::time::SystemTime::now())
        .to_string()
        .replace(['-', ':'], "");
    root.join("runs").join(format!("{utc}-{run_id}"))
}

/// Creates a run's directory, refusing one that exists (an earlier run's files are never reused,
/// relabelled or truncated), and points `<root>/latest` at it (a relative symlink replaced
/// atomically) when it is a `runs/` child.
pub fn create_run_dir(dir: &Path) -> Result<()> {
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent)
        .with_context(|| format!("creating output directory {}", parent.display()))?;
    std::fs::create_dir(dir).with_context(|| {
        format!(
            "creating the run directory {} (a run never writes into an existing one)",
            dir.display()
        )
    })?;
    if parent.file_name().is_some_and(|n| n == "runs")
        && let (Some(root), Some(name)) = (parent.parent(), dir.file_name())
    {
        let latest = root.join("latest");
        let tmp = root.join(format!(".latest.{}", std::process::id()));
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(Path::new("runs").join(name), &tmp)
            .and_then(|_| std::fs::rename(&tmp, &latest))
            .with_context(|| format!("pointing {} at {}", latest.display(), dir.display()))?;
    }
    Ok(())
}

struct Proc {
    name: &'static str,
    child: Child,
    status: Option<std::process::ExitStatus>,
    // The last error line the process wrote to stderr (stderr itself is passed through live).
    last_error: std::sync::Arc<std::sync::Mutex<Option<String>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Proc {
    /// Once it has ended: everything it wrote to stderr has been read.
    fn settle(&mut self) {
        if self.status.is_some()
            && let Some(r) = self.reader.take()
        {
            let _ = r.join();
        }
    }

    /// How it ended, with its own last word on stderr when it failed.
    fn ended(&self, st: std::process::ExitStatus) -> String {
        let why = self
            .last_error
            .lock()
            .ok()
            .and_then(|e| e.clone())
            .map(|e| format!(": {e}"))
            .unwrap_or_default();
        format!("{}{why}", describe(st))
    }

    fn poll(&mut self) -> Result<bool> {
        if self.status.is_none() {
            self.status = self.child.try_wait()?;
        }
        Ok(self.status.is_some())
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

/// How a process ended, in words.
fn describe(st: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(sig)) => format!(
            "killed by signal {sig} ({})",
            Signal::try_from(sig).map_or("?", |s| s.as_str())
        ),
        _ => st.to_string(),
    }
}

/// Stops the processes already started (a later one failed to start).
fn stop_all(procs: &mut [Proc]) -> Result<()> {
    for p in procs.iter() {
        rt::send_signal(p.child.id(), Signal::SIGTERM);
    }
    for p in procs.iter_mut() {
        p.wait_or_kill(Duration::from_secs(2))?;
    }
    Ok(())
}

fn spawn(name: &'static str, exe: &str, args: &[&str], plan: &Path, log: &Path) -> Result<Proc> {
    let mut cmd = Command::new(sibling_exe(exe)?);
    cmd.args(args).arg("--plan").arg(plan);
    let f = std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    cmd.stdout(Stdio::from(f)).stderr(Stdio::piped());
    let mut child = cmd
        .spawn()
        .with_context(|| format!("starting the {name} process"))?;
    // Passed through as it comes; the last `error:` line is kept for the verdict.
    let last_error = std::sync::Arc::new(std::sync::Mutex::new(None));
    let mut reader = None;
    if let Some(err) = child.stderr.take() {
        let last = last_error.clone();
        reader = Some(std::thread::spawn(move || {
            use std::io::{BufRead, Write};
            for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
                let _ = writeln!(std::io::stderr(), "{line}");
                if line.contains("error:")
                    && let Ok(mut l) = last.lock()
                {
                    *l = Some(line);
                }
            }
        }));
    }
    Ok(Proc {
        name,
        child,
        status: None,
        last_error,
        reader,
    })
}

fn collect<T: serde::de::DeserializeOwned>(
    dir: &Path,
    name: &str,
    failures: &mut Vec<String>,
) -> Option<T> {
    read_summary::<T>(dir, name)
        .map_err(|e| failures.push(e.to_string()))
        .ok()
}

/// Runs one HIL run through its processes and collects their typed summaries. The plan is
/// written into its directory first; every process reads it. SIGINT/SIGTERM to this process
/// (install [`rt::install_stop_handler`] first) is forwarded to the processes, which finish the
/// step, flush and exit.
pub fn run_processes(plan: &RunPlan) -> Result<Outcome> {
    run_processes_with(plan, None)
}

/// [`run_processes`], calling `progress` with the plant's progress samples as they come (about
/// ten a second in realtime; for a progress bar).
pub fn run_processes_with(
    plan: &RunPlan,
    mut progress: Option<&mut dyn FnMut(&hil_samples::Progress)>,
) -> Result<Outcome> {
    let plan = &RunPlan {
        progress: progress.is_some(),
        supervisor_pid: std::process::id(),
        ..plan.clone()
    };
    let out = &plan.out;
    create_run_dir(out)?;
    // Room for the report and the figures at the end, whatever fills the disk meanwhile.
    let reserve = hil_runtime::files::Reserve::take(out, "report", 2 << 20);
    let plan_path = plan
        .write()
        .with_context(|| format!("writing the run plan into {}", out.display()))?;
    let log = |name: &str| out.join(format!("{name}.log"));
    // Start order: the recorder first (the plant waits for it), the plant last. A process that
    // cannot be started stops the ones already running.
    let mut wanted = vec![("recorder", "recorder", &[][..])];
    if matches!(
        plan.commands,
        CommandSource::Process { .. } | CommandSource::Fmu { .. }
    ) {
        wanted.push(("controller", "controller", &[][..]));
    }
    if plan.can.is_some() {
        wanted.push(("io-bridge", "io-bridge", &["bridge"][..]));
    }
    wanted.push(("plant", "plant", &[][..]));
    let mut procs: Vec<Proc> = Vec::new();
    for (name, exe, args) in wanted {
        match spawn(name, exe, args, &plan_path, &log(name)) {
            Ok(p) => procs.push(p),
            Err(e) => {
                // The run failed before it began: a report still says so.
                stop_all(&mut procs)?;
                return Ok(Outcome {
                    plan: plan.clone(),
                    plant: None,
                    controller: None,
                    bridge: None,
                    recorder: None,
                    failures: vec![format!("{e:#}")],
                    interrupted: false,
                });
            }
        }
    }
    let plant_i = procs.len() - 1;
    let link = match progress {
        Some(_) => Some(hil_runtime::shm::Link::open(&plan.run_id)?),
        None => None,
    };
    let mut progress_in = link.as_ref().map(|l| l.progress_inbox()).transpose()?;
    let started = Instant::now();
    // Supervise every process until the plant ends; forward a stop once. A process that dies
    // before the plant ends the run at once (within one 5 ms poll), named with how it died.
    let mut forwarded = false;
    let mut early: Vec<String> = Vec::new();
    loop {
        if procs[plant_i].poll()? {
            break;
        }
        for p in procs.iter_mut().take(plant_i) {
            // A clean exit is a process done with its part (the controller after the plant's end
            // of run, a pedal bridge at the end of its log); once the run is being stopped, the
            // others ending is what was asked of them.
            if p.status.is_none()
                && p.poll()?
                && !forwarded
                && let Some(st) = p.status.filter(|st| !st.success())
            {
                early.push(format!(
                    "the {} process failed before the plant's end ({}) {:.3} s into the run",
                    p.name,
                    p.ended(st),
                    started.elapsed().as_secs_f64()
                ));
            }
        }
        if !early.is_empty() && !forwarded {
            for p in &procs {
                rt::send_signal(p.child.id(), Signal::SIGTERM);
            }
            forwarded = true;
        }
        if let (Some(inbox), Some(f)) = (progress_in.as_mut(), progress.as_mut()) {
            while let Ok(Some(p)) = inbox.try_receive() {
                f(&p);
            }
        }
        if rt::stop_requested() && !forwarded {
            for p in &procs {
                rt::send_signal(p.child.id(), Signal::SIGTERM);
            }
            forwarded = true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // The plant tells the others the run is over; give them time to flush, then make sure. A
    // pedal-only bridge has no plant state to see the end in: tell it. A plant killed by a signal
    // told nobody: stop them all now.
    use std::os::unix::process::ExitStatusExt;
    let plant_killed = procs[plant_i]
        .status
        .is_some_and(|st| st.signal().is_some());
    if plant_killed {
        early.push(format!(
            "the plant process died ({}) {:.3} s into the run",
            describe(procs[plant_i].status.expect("polled")),
            started.elapsed().as_secs_f64()
        ));
    }
    for p in &procs {
        if plant_killed || (p.name == "io-bridge" && plan.ecu().is_none()) {
            rt::send_signal(p.child.id(), Signal::SIGTERM);
        }
    }
    procs[0].wait_or_kill(Duration::from_secs(20))?;
    for p in procs.iter_mut().take(plant_i).skip(1) {
        p.wait_or_kill(Duration::from_secs(3))?;
    }
    let mut failures = early;
    for p in procs.iter_mut() {
        p.settle();
    }
    for p in &procs {
        if let Some(st) = p.status
            && !st.success()
            && !failures
                .iter()
                .any(|f| f.contains(&format!("the {} process", p.name)))
        {
            failures.push(format!("the {} process ended with {}", p.name, p.ended(st)));
        }
    }
    // A process that ran and wrote no (valid) summary is a failure that names it.
    let names: Vec<&str> = procs.iter().map(|p| p.name).collect();
    let read = |name: &str| -> Option<String> { names.contains(&name).then(|| name.to_string()) };
    let plant = read("plant").and_then(|n| collect::<PlantSummary>(out, &n, &mut failures));
    let controller =
        read("controller").and_then(|n| collect::<ControllerSummary>(out, &n, &mut failures));
    if let Some(f) = controller.as_ref().and_then(|c| c.failure.as_ref()) {
        // It ran to the end answering "no command": a failure all the same.
        failures.push(format!("the controller process: {f}"));
    }
    let bridge = read("io-bridge").and_then(|n| collect::<BridgeSummary>(out, &n, &mut failures));
    let recorder = read("recorder")
        .and_then(|n| collect::<RecorderSummary>(out, &n, &mut failures))
        .or_else(|| salvage_spill(plan));
    reserve.release();
    Ok(Outcome {
        plan: plan.clone(),
        plant,
        controller,
        bridge,
        recorder,
        failures,
        interrupted: rt::stop_requested(),
    })
}

/// A lockstep recorder that died left its raw rows in the spill: format its whole rows into the
/// trace, so the run keeps everything up to the crash (the summary says it is incomplete).
fn salvage_spill(plan: &RunPlan) -> Option<RecorderSummary> {
    let spill = plan.out.join(hil_runtime::trace::SPILL_FILE);
    if !spill.is_file() {
        return None;
    }
    let csv = plan.out.join("trace.csv");
    let (rows, sha, why) = match hil_runtime::trace::spill_to_csv(&spill, &csv, &plan.trace_columns)
    {
        Ok((rows, sha)) => {
            let _ = std::fs::remove_file(&spill);
            (
                rows,
                sha,
                format!(
                    "the recorder died; bench-server formatted the {rows} whole rows of its spill"
                ),
            )
        }
        Err(e) => (
            e.rows,
            String::new(),
            format!("the recorder died, and its spill could not be formatted: {e}"),
        ),
    };
    Some(RecorderSummary {
        trace_csv: csv,
        trace_sha256: sha,
        rows,
        rows_lost: 0,
        wrong_width_rows: 0,
        complete: false,
        ended_by_plant: false,
        aborted: false,
        pinned: None,
        nice_error: None,
        peak_rss_kib: None,
        error: Some(why),
    })
}

/// Who answers the plant's states in a run without an ECU.
#[derive(Debug, Clone)]
// A controller's configuration inline (a few hundred bytes): a value built once per run,
// not in a loop, where a box would only add an indirection.
#[allow(clippy::large_enum_variant)]
pub enum ControllerChoice {
    /// One of the bench's controllers, in the controller process.
    Native(controller::ControllerSpec),
    /// A controller FMU, in the controller process.
    Fmu(hil_fmu::FmuSpec),
    /// A process the user starts (`docs/abi.md`); the bench waits for it.
    External,
}

/// What a run is made of, before it is planned: the command line's choices (tests and `bench`
/// fill one too).
#[derive(Debug, Clone)]
pub struct PlanArgs {
    /// Operating mode (None: the parameter file's).
    pub mode: Option<plant::Mode>,
    /// Parameter TOML (None: embedded).
    pub params: Option<PathBuf>,
    /// Scenario TOML (None: embedded).
    pub scenario: Option<PathBuf>,
    /// The controller in the loop (ignored with an ECU).
    pub controller: ControllerChoice,
    /// A plant FMU instead of the bench's plant.
    pub plant: Option<hil_fmu::FmuSpec>,
    /// The run id (None: a new one); an external controller needs to know it.
    pub run_id: Option<String>,
    /// How long the plant waits for an external controller to connect, s.
    pub external_wait_s: f64,
    /// Timing.
    pub timing: Timing,
    /// Run this long instead of the scenario's duration, s.
    pub duration_s: Option<f64>,
    /// Realtime overrun policy.
    pub overrun: OverrunPolicy,
    /// Late commands in a row before the safe state.
    pub safe_after_steps: u64,
    /// The ramp back from the safe state, Nm per step per machine.
    pub ramp_nm_per_step: f64,
    /// Realtime spin before each deadline, µs.
    pub spin_us: u64,
    /// Watchdog, ms.
    pub timeout_ms: u64,
    /// An external ECU silent this long ends the run, ms.
    pub ecu_silence_ms: u64,
    /// The kernel's tty workers' SCHED_FIFO priority in a realtime run on a tty bus (0: off).
    pub tty_workers_fifo: u8,
    /// ECU-in-the-loop bus.
    pub ecu: Option<String>,
    /// Pedal bus.
    pub pedal: Option<String>,
    /// DBC of the buses.
    pub dbc: Option<PathBuf>,
    /// Mapping of the buses.
    pub mapping: Option<PathBuf>,
    /// The output root: the run writes into a new `runs/<UTC time>-<run id>/` under it, and
    /// `latest` points there.
    pub out: PathBuf,
}

impl PlanArgs {
    /// The defaults of `bench-server run` (lockstep here: tests and benchmarks say realtime).
    pub fn new(out: &Path) -> PlanArgs {
        PlanArgs {
            mode: None,
            params: None,
            scenario: None,
            controller: ControllerChoice::Native(controller::ControllerSpec::default()),
            plant: None,
            run_id: None,
            external_wait_s: 60.0,
            timing: Timing::Lockstep,
            duration_s: None,
            overrun: OverrunPolicy::Skip,
            safe_after_steps: hil_runtime::plan::DEFAULT_SAFE_AFTER_STEPS,
            ramp_nm_per_step: hil_runtime::plan::DEFAULT_RAMP_NM_PER_STEP,
            spin_us: 0,
            timeout_ms: 2000,
            ecu_silence_ms: hil_runtime::plan::ECU_SILENCE_MS,
            tty_workers_fifo: hil_runtime::plan::TTY_WORKERS_PRIORITY,
            ecu: None,
            pedal: None,
            dbc: None,
            mapping: None,
            out: out.to_path_buf(),
        }
    }
}

/// Plans a run: every input checked and the controller designed before any process starts.
pub fn plan(a: &PlanArgs) -> Result<(RunPlan, hil_runtime::scenario::Scenario)> {
    let params = hil_runtime::files::params(a.params.as_deref())?;
    let mode = a.mode.unwrap_or(params.mode);
    let mut scenario = hil_runtime::files::scenario(a.scenario.as_deref())?;
    if !(a.ramp_nm_per_step.is_finite() && a.ramp_nm_per_step > 0.0) {
        bail!(
            "--ramp-nm-per-ms must be a positive number (got {})",
            a.ramp_nm_per_step
        );
    }
    if let Some(d) = a.duration_s {
        if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
            bail!("--duration must be a number of seconds in (0, 86400] (got {d})");
        }
        scenario.duration_s = d;
    }
    for (flag, bus) in [("--ecu", &a.ecu), ("--pedal", &a.pedal)] {
        if let Some(b) = bus {
            io_bridge::backend::check_spec(b).context(flag)?;
        }
    }
    // CAN faults act in the io-bridge: a run without a bus has nobody to apply them, and a
    // message the DBC does not have is a typo.
    let can_faults: Vec<(usize, &str, &str)> = scenario
        .faults
        .iter()
        .enumerate()
        .filter_map(|(i, f)| f.kind.can().map(|(m, _, _)| (i, f.kind.name(), m)))
        .collect();
    if let Some((i, kind, _)) = can_faults.first()
        && a.ecu.is_none()
        && a.pedal.is_none()
    {
        bail!(
            "fault[{i}]: kind = {kind:?} acts on a CAN bus, and this run has none (give --ecu BUS or --pedal BUS)"
        );
    }
    if !can_faults.is_empty() {
        let db = crate::can_process::load_db(&crate::can_process::DbcFiles {
            dbc: a.dbc.clone(),
            mapping: a.mapping.clone(),
        })?;
        for (i, _, m) in &can_faults {
            if db.message_by_name(m).is_none() {
                bail!(
                    "fault[{i}].message: no message {m:?} in the DBC ({})",
                    a.dbc
                        .as_ref()
                        .map_or("the bench's embedded one".into(), |p| p
                            .display()
                            .to_string())
                );
            }
        }
    }
    let (commands, signals) = match &a.ecu {
        Some(bus) => (CommandSource::Ecu { bus: bus.clone() }, Vec::new()),
        None => match &a.controller {
            ControllerChoice::Native(spec) => {
                let signals = crate::offline::signals_of(spec, &params, mode, &scenario)
                    .context("designing the controller")?;
                (CommandSource::Process { spec: spec.clone() }, signals)
            }
            ControllerChoice::Fmu(f) => {
                let signals = crate::offline::fmu_signals_of(f, &params, mode, &scenario)?;
                (CommandSource::Fmu { fmu: f.clone() }, signals)
            }
            ControllerChoice::External => (CommandSource::External, Vec::new()),
        },
    };
    let topology = if scenario.has_transitions() {
        // A controller FMU was checked above (`fmu_signals_of` opens it: one that commands
        // machine torques is refused there).
        if a.ecu.is_some() || matches!(a.controller, ControllerChoice::External) {
            bail!("{}", crate::offline::TRANSITIONS_UNCONTROLLED);
        }
        if a.plant.is_some() {
            bail!("{}", hil_runtime::stepper::StepperError::NotSwitchable);
        }
        plant::Topology::switchable(&params, mode)
    } else {
        plant::Topology::new(&params, mode)
    };
    if let Some(f) = &a.plant {
        // Loaded and initialised once here, so that a bad FMU or mapping fails before any
        // process starts.
        let mut m = crate::offline::plant_model(&params, mode, &scenario, Some(f))?;
        m.set_initial_speed(scenario.initial_speed_mps);
        if let Some(e) = m.failure() {
            bail!("{e}");
        }
    }
    let columns = hil_runtime::stepper::trace_columns_with(
        &topology,
        a.plant.is_none(),
        hil_runtime::stepper::records_measurement(&params.sensors, &scenario),
        &signals,
    );
    if signals.len() > hil_samples::MAX_SIGNALS || columns.len() > hil_samples::TRACE_MAX_COLUMNS {
        bail!(
            "the controller's {} internal signals make a trace of {} columns: a command carries at most {} signals, a trace row {} columns",
            signals.len(),
            columns.len(),
            hil_samples::MAX_SIGNALS,
            hil_samples::TRACE_MAX_COLUMNS
        );
    }
    let run_id = match &a.run_id {
        Some(id) => {
            if id.is_empty()
                || id.len() > 64
                || !id
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                bail!(
                    "--run-id {id:?}: 1-64 letters, digits, '-' or '_' (it names shared-memory services)"
                );
            }
            id.clone()
        }
        None => new_run_id(),
    };
    let out = run_dir(&a.out, &run_id);
    let plan = RunPlan {
        run_id,
        mode,
        timing: a.timing,
        overrun: a.overrun,
        safe_after_steps: a.safe_after_steps,
        ramp_nm_per_step: a.ramp_nm_per_step,
        spin_us: a.spin_us,
        timeout_ms: a.timeout_ms,
        ecu_silence_ms: a.ecu_silence_ms,
        controller_lead_us: 150,
        steps: hil_runtime::stepper::scenario_steps(&scenario),
        duration_s: a.duration_s,
        params: a.params.clone(),
        scenario: a.scenario.clone(),
        trace_columns: columns,
        signals,
        plant_fmu: a.plant.clone(),
        peer_wait_ms: match (&commands, a.external_wait_s) {
            (CommandSource::External, w) => (w * 1000.0) as u64,
            _ => 10_000,
        },
        commands,
        can: (a.ecu.is_some() || a.pedal.is_some()).then(|| CanPlan {
            ecu: a.ecu.clone(),
            pedal: a.pedal.clone(),
            dbc: a.dbc.clone(),
            mapping: a.mapping.clone(),
            record: out.join("can.log"),
        }),
        cores: CorePlan::for_cpus(rt::cpu_count()),
        tty_workers_fifo: (a.timing == Timing::Realtime
            && a.tty_workers_fifo > 0
            && [&a.ecu, &a.pedal]
                .into_iter()
                .flatten()
                .any(|b| hil_runtime::plan::is_tty_bus(b)))
        .then_some(a.tty_workers_fifo),
        out,
        supervisor_pid: std::process::id(),
        progress: false,
    };
    Ok((plan, scenario))
}
