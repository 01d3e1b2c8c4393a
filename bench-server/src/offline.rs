//! Offline, single-process simulation of a scenario: the reference every other way of running the
//! bench (lockstep HIL, ECU-in-the-loop) is compared against, bit for bit.

use controller::{ControllerSpec, DriveController};
use hil_runtime::gate::Reply;
use hil_runtime::scenario::{Pwl, Scenario, Signal};
use hil_runtime::stepper::{Command, Stepper};
use hil_runtime::trace::{Table, sha256_hex};
use plant::{MachineTorques, Mode, Params};

use crate::metrics::{MetricsConfig, Tip, TipMetrics, tip_metrics};

pub use hil_runtime::DT_S;
pub use hil_runtime::stepper::{scenario_steps, trace_columns};

/// What drives the machines of an offline run.
#[derive(Debug, Clone)]
// A controller's configuration inline (a few hundred bytes): a value built once per run,
// not in a loop, where a box would only add an indirection.
#[allow(clippy::large_enum_variant)]
pub enum Drive {
    /// The scenario through a controller (the uncontrolled pass-through is one).
    Scenario(ControllerSpec),
    /// Recorded machine torques (Nm, ICE/FEM/REM) per step, e.g. from a measured trace.
    MachineTorques(Vec<[f64; 3]>),
    /// The scenario through a controller FMU.
    Fmu(hil_fmu::FmuSpec),
}

/// Options of an offline run.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// Vehicle.
    pub params: Params,
    /// Operating mode.
    pub mode: Mode,
    /// Driver inputs.
    pub scenario: Scenario,
    /// Machine drive.
    pub drive: Drive,
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct Run {
    /// The 1 kHz trace.
    pub trace: Table,
    /// The trace as CSV, exactly as written to `trace.csv`.
    pub csv: String,
    /// SHA-256 of `csv`.
    pub trace_sha256: String,
    /// Steps integrated.
    pub steps: u64,
    /// Steps that took the sub-stepped path (backlash events).
    pub substepped_steps: u64,
    /// Tip-in metrics, if the scenario has a tip-in.
    pub tip_in: Option<TipMetrics>,
    /// Tip-out metrics, if the scenario has a tip-out.
    pub tip_out: Option<TipMetrics>,
    /// Each gear shift, mode switch and engine start, rated ([`crate::transitions`]).
    pub transitions: Vec<crate::transitions::TransitionMetrics>,
    /// Why the controller stopped answering (a controller FMU's failed call): the steps from
    /// then on were unanswered (held, then the safe state) and the run failed.
    pub controller_failure: Option<String>,
}

/// Most trace memory an offline run holds (it keeps the whole trace): 4 GiB.
pub const MAX_OFFLINE_TRACE_BYTES: f64 = 4.0 * (1u64 << 30) as f64;

/// Why an offline run could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// The trace would not fit in memory.
    #[error(
        "the trace of {steps} steps x {columns} columns needs {gib:.1} GiB in memory (limit 4): shorten duration_s, or use `run --timing lockstep`, which streams it to disk"
    )]
    TooLong {
        /// Steps.
        steps: u64,
        /// Columns.
        columns: usize,
        /// GiB needed.
        gib: f64,
    },
    /// A CAN fault in a run without a CAN bus.
    #[error(
        "fault[{index}]: kind = {kind:?} acts on a CAN bus, and this run has none (use `run --ecu BUS` or `--pedal BUS`)"
    )]
    NoCanBus {
        /// The fault's index in the scenario.
        index: usize,
        /// Its kind.
        kind: &'static str,
    },
    /// The plant could not be built.
    #[error(transparent)]
    Model(#[from] hil_runtime::stepper::StepperError),
    /// The controller could not be designed.
    #[error(transparent)]
    Design(#[from] controller::DesignError),
    /// A controller or plant FMU could not be loaded.
    #[error(transparent)]
    Fmu(#[from] hil_fmu::FmuError),
    /// The plant model failed during the run (a plant FMU's call): the run is void.
    #[error("{0}")]
    Plant(String),
}

/// Why a scenario with mode, gear or engine requests cannot run with this controller.
pub const TRANSITIONS_UNCONTROLLED: &str = "the scenario requests mode, gear or engine changes: the vehicle's control unit splits the torque between the machines, so they run with a controller that asks for a wheel torque (the paper's, designed per mode and gear; the PI; a controller FMU with a wheel_torque_req_nm output; or --controller off); an ECU over CAN or an external controller commands the machines of one mode and is not told the driveline's mode and gear";

/// Why a controller FMU that commands machine torques cannot drive a run with transitions.
pub const TRANSITIONS_MACHINE_FMU: &str = "commands machine torques (torque_req_*), but the scenario requests mode, gear or engine changes, where the vehicle's control unit splits the torque: a controller FMU for such a run outputs wheel_torque_req_nm (and may read driveline_mode, driveline_gear)";

/// Runs a scenario offline.
pub fn run(spec: &RunSpec) -> Result<Run, RunError> {
    run_inner(spec, &spec.params, None)
}

/// Runs a scenario offline on a plant FMU instead of the bench's plant (None: the bench's).
pub fn run_on(spec: &RunSpec, plant: Option<&hil_fmu::FmuSpec>) -> Result<Run, RunError> {
    run_inner(spec, &spec.params, plant)
}

/// The plant model of a run: the bench's, or a plant FMU loaded for the vehicle `params` in
/// `mode` (its stop time: the scenario's end).
pub fn plant_model(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    fmu: Option<&hil_fmu::FmuSpec>,
) -> Result<Box<dyn plant::PlantModel>, RunError> {
    let params = &scenario
        .vehicle(params)
        .map_err(hil_runtime::stepper::StepperError::from)?;
    Ok(match fmu {
        // Mode, gear or engine requests: the plant with clutches and gears.
        None if scenario.has_transitions() => Box::new(
            plant::Plant::from_topology(plant::Topology::switchable(params, mode), DT_S)
                .map_err(hil_runtime::stepper::StepperError::from)?,
        ),
        None => Box::new(
            plant::Plant::new(params, mode, DT_S)
                .map_err(hil_runtime::stepper::StepperError::from)?,
        ),
        Some(f) => {
            let mapping = hil_fmu::FmuMapping::read(f.mapping.as_deref())?;
            Box::new(hil_fmu::FmuPlant::open(
                &f.path,
                &mapping,
                params,
                mode,
                DT_S,
                Some(scenario.duration_s),
            )?)
        }
    })
}

/// Runs the controlled scenario on a plant of `plant_params` with the controller designed on
/// `design_params` (robustness studies).
pub fn run_with_design(
    plant_params: &Params,
    design_params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &controller::ControllerConfig,
) -> Result<Run, RunError> {
    let spec = RunSpec {
        params: plant_params.clone(),
        mode,
        scenario: scenario.clone(),
        drive: Drive::Scenario(ControllerSpec::Paper(cfg.clone())),
    };
    run_inner(&spec, design_params, None)
}

fn run_inner(
    spec: &RunSpec,
    design_params: &Params,
    plant: Option<&hil_fmu::FmuSpec>,
) -> Result<Run, RunError> {
    let model = || plant_model(&spec.params, spec.mode, &spec.scenario, plant);
    match &spec.drive {
        Drive::Scenario(c) => {
            let mut ctl = native_controller(c, design_params, spec.mode, &spec.scenario)?;
            controlled(ctl.as_mut(), spec, model()?)
        }
        Drive::Fmu(f) => {
            let mut ctl = open_fmu_controller(f, design_params, spec.mode, &spec.scenario)?;
            controlled(&mut ctl, spec, model()?)
        }
        Drive::MachineTorques(tq) => {
            run_loop(model()?, &spec.scenario, &[], &spec.params.sensors, |v| {
                let i = (v.k as usize).min(tq.len().saturating_sub(1));
                let t = MachineTorques::from_array(tq.get(i).copied().unwrap_or([0.0; 3]));
                Some(Command::wheel_only(f64::NAN, t))
            })
        }
    }
}

/// Loads a controller FMU for the vehicle `params` in `mode` (its stop time: the scenario's end).
pub fn open_fmu_controller(
    f: &hil_fmu::FmuSpec,
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
) -> Result<hil_fmu::FmuController, hil_fmu::FmuError> {
    let mapping = hil_fmu::FmuMapping::read(f.mapping.as_deref())?;
    let c = hil_fmu::FmuController::open(
        &f.path,
        &mapping,
        params,
        mode,
        DT_S,
        Some(scenario.duration_s),
    )?;
    if scenario.has_transitions() && !c.commands_wheel_torque() {
        return Err(hil_fmu::FmuError::Variable {
            fmu: c.fmu().label().to_string(),
            msg: TRANSITIONS_MACHINE_FMU.to_string(),
        });
    }
    Ok(c)
}

/// The run through `ctl`: once it reports a failure its steps go unanswered (the gate holds,
/// then enters the safe state), and the run carries the failure.
fn controlled(
    ctl: &mut dyn DriveController,
    spec: &RunSpec,
    model: Box<dyn plant::PlantModel>,
) -> Result<Run, RunError> {
    let names = ctl.signal_names().to_vec();
    let n = names.len();
    let mut run = run_loop(model, &spec.scenario, &names, &spec.params.sensors, |v| {
        let c = Command::from_controller(ctl, v, n);
        ctl.failure().is_none().then_some(c)
    })?;
    run.controller_failure = ctl.failure().map(str::to_string);
    Ok(run)
}

/// The bench's fixed-step loop in one process, keeping the trace in memory, hashed and evaluated
/// at the end. The HIL plant process drives the same [`Stepper`], so traces compare bit for bit.
pub fn run_loop(
    model: Box<dyn plant::PlantModel>,
    scenario: &Scenario,
    signals: &[String],
    sensors: &plant::sensor::SensorSpec,
    mut decide: impl FnMut(&hil_runtime::stepper::StepView) -> Option<Command>,
) -> Result<Run, RunError> {
    if let Some((index, f)) = scenario
        .faults
        .iter()
        .enumerate()
        .find(|(_, f)| f.kind.can().is_some())
    {
        return Err(RunError::NoCanBus {
            index,
            kind: f.kind.name(),
        });
    }
    let mut stepper = Stepper::with_model(model, scenario, signals, sensors)?;
    if let Some(f) = stepper.plant_failure() {
        return Err(RunError::Plant(f.to_string()));
    }
    let bytes = (stepper.steps() + 1) as f64 * stepper.columns().len() as f64 * 8.0;
    if bytes > MAX_OFFLINE_TRACE_BYTES {
        return Err(RunError::TooLong {
            steps: stepper.steps(),
            columns: stepper.columns().len(),
            gib: bytes / (1u64 << 30) as f64,
        });
    }
    let mut trace = Table::with_columns(stepper.columns(), stepper.steps() as usize + 1);
    while !stepper.done() {
        let v = stepper.view(None);
        // An injected stall: the controller's answers do not come (it sees every state, as a
        // stalled process works through its backlog; a lockstep run does the same).
        let cmd = decide(&v);
        let reply = match cmd {
            Some(cmd) if !stepper.faults().stalls_controller(v.k) => Reply::Fresh(cmd),
            _ => Reply::Missing,
        };
        for (c, x) in trace.cols.iter_mut().zip(stepper.apply_reply(reply)) {
            c.push(*x);
        }
        if let Some(f) = stepper.plant_failure() {
            return Err(RunError::Plant(f.to_string()));
        }
    }
    let end = stepper.end();
    Ok(finish(trace, scenario, end.steps, end.substepped_steps))
}

/// Hashes and evaluates a finished trace.
pub fn finish(trace: Table, scenario: &Scenario, steps: u64, substepped_steps: u64) -> Run {
    let csv = trace.to_csv();
    let trace_sha256 = sha256_hex(csv.as_bytes());
    let (tip_in, tip_out) = tip_pair_checked(
        scenario,
        trace.column("t_s").expect("own column"),
        trace.column("accel_mps2").expect("own column"),
        trace.column("command_state").ok(),
        trace.column("faults").ok(),
    );
    Run {
        tip_in,
        tip_out,
        transitions: crate::transitions::transitions(&trace),
        csv,
        trace_sha256,
        steps,
        substepped_steps,
        controller_failure: None,
        trace,
    }
}

/// Tip-in and tip-out metrics of a trace's time and acceleration columns, in the scenario's tip
/// windows (default metric settings).
pub fn tip_pair(
    scenario: &Scenario,
    t: &[f64],
    a: &[f64],
) -> (Option<TipMetrics>, Option<TipMetrics>) {
    tip_pair_checked(scenario, t, a, None, None)
}

/// [`tip_pair`], each window checked against the trace's `command_state` and `faults` columns
/// where it has them: a window the plant's fallback or a fault touched is invalid, its metrics
/// null with the reason ([`crate::metrics::window_problem`]).
pub fn tip_pair_checked(
    scenario: &Scenario,
    t: &[f64],
    a: &[f64],
    command_state: Option<&[f64]>,
    faults: Option<&[f64]>,
) -> (Option<TipMetrics>, Option<TipMetrics>) {
    let (tin, tout) = scenario.tip_windows();
    let cfg = MetricsConfig::default();
    let metric = |w: Option<(f64, f64)>, tip: Tip| {
        w.and_then(|(t0, t1)| {
            let mut m = tip_metrics(t, a, t0, t1, tip, &cfg).ok()?;
            if let Some(why) = crate::metrics::window_problem(t, command_state, faults, t0, t1) {
                m.invalidate(why);
            }
            Some(m)
        })
    };
    (metric(tin, Tip::In), metric(tout, Tip::Out))
}

/// Why a measured trace cannot drive the model.
#[derive(Debug, thiserror::Error)]
pub enum MeasuredError {
    /// A column is missing or malformed.
    #[error(transparent)]
    Table(#[from] hil_runtime::trace::TableError),
    /// No torque column at all.
    #[error(
        "{0}: no torque column to drive the model (expected any of torque_ice_nm, torque_fem_nm, torque_rem_nm); or pass --simulated"
    )]
    NoTorque(String),
    /// The model failed.
    #[error(transparent)]
    Run(#[from] RunError),
}

/// Drives the model with the machine torques of a measured trace (zero-order hold on the 1 kHz
/// grid; brake and grade columns as inputs where present) and returns the simulated trace, on the
/// measured trace's time axis. The torques are what acted on the driveline (a trace's
/// `torque_*_nm`, a vehicle's estimated machine torques), so the model takes them through ideal
/// actuators: its own lags and delays would act twice.
pub fn simulate_measured(
    measured: &Table,
    params: Params,
    mode: Mode,
) -> Result<Table, MeasuredError> {
    let t = measured.column("t_s")?;
    let cols = ["torque_ice_nm", "torque_fem_nm", "torque_rem_nm"];
    if !cols.iter().any(|c| measured.has(c)) {
        return Err(MeasuredError::NoTorque(measured.source.clone()));
    }
    let t_first = t[0];
    let steps = ((t[t.len() - 1] - t_first) / DT_S).round() as usize;
    let mut torques = Vec::with_capacity(steps + 1);
    for k in 0..=steps {
        let tk = t_first + k as f64 * DT_S;
        // Zero-order hold: the last measured torque at or before t_k.
        let i = t.partition_point(|&ti| ti <= tk + 1e-12).saturating_sub(1);
        let mut q = [0.0; 3];
        for (s, c) in cols.iter().enumerate() {
            if let Ok(col) = measured.column(c) {
                q[s] = col[i];
            }
        }
        torques.push(q);
    }
    let mut signals: [Pwl; 4] = Default::default();
    for sig in [Signal::BrakeTorqueNm, Signal::GradePct] {
        if let Ok(col) = measured.column(sig.as_str()) {
            signals[sig as usize] = Pwl {
                points: t
                    .iter()
                    .map(|ti| ti - t_first)
                    .zip(col.iter().copied())
                    .collect(),
            };
        }
    }
    let scenario = Scenario {
        name: format!("driven by {}", measured.source),
        duration_s: steps as f64 * DT_S,
        initial_speed_mps: measured
            .column("speed_mps")
            .map(|v| v[0].max(0.0))
            .unwrap_or(0.0),
        signals,
        uses_wheel_torque: false,
        drive_events: Vec::new(),
        faults: Vec::new(),
        transitions: Vec::new(),
        initial_gear: None,
        shift_map: None,
    };
    let run = run(&RunSpec {
        params: params.with_ideal_actuators(),
        mode,
        scenario,
        drive: Drive::MachineTorques(torques),
    })?;
    let mut trace = run.trace;
    for v in &mut trace.cols[0] {
        *v += t_first;
    }
    trace.source = "simulation".into();
    Ok(trace)
}

/// The signal names of a controller file's controller, designed for `params` in `mode` and
/// `scenario` (a bad design fails here, before any process starts).
pub fn signals_of(
    spec: &ControllerSpec,
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
) -> Result<Vec<String>, RunError> {
    Ok(native_controller(spec, params, mode, scenario)?
        .signal_names()
        .to_vec())
}

/// A controller file's controller for a run of `scenario` on the vehicle `params` in `mode`:
/// with mode, gear or engine requests the one for a switchable driveline
/// ([`ControllerSpec::build_switching`]: the paper's designed per mode and gear), on the
/// vehicle in the scenario's initial gear.
pub fn native_controller(
    spec: &ControllerSpec,
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
) -> Result<Box<dyn DriveController>, RunError> {
    Ok(if scenario.has_transitions() {
        let p = scenario
            .vehicle(params)
            .map_err(hil_runtime::stepper::StepperError::from)?;
        spec.build_switching(&p, mode, DT_S)?
    } else {
        spec.build(params, mode, DT_S)?
    })
}

/// The internal signals of a controller FMU (loaded, checked against its mapping and
/// initialised once here, so that a bad FMU fails before any process starts).
pub fn fmu_signals_of(
    f: &hil_fmu::FmuSpec,
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
) -> Result<Vec<String>, hil_fmu::FmuError> {
    Ok(open_fmu_controller(f, params, mode, scenario)?
        .signal_names()
        .to_vec())
}
