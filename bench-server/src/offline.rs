//! Offline, single-process simulation of a scenario: the reference every other way of running the
//! bench (lockstep HIL, ECU-in-the-loop) is compared against, bit for bit.

use controller::{Controller, ControllerInput};
use plant::{MachineTorques, Mode, Params, Plant, PlantInput, Source};

use crate::metrics::{MetricsConfig, Tip, TipMetrics, tip_metrics};
use crate::scenario::{Scenario, Signal};
use crate::trace::{Table, sha256_hex};

/// The bench's fixed step: 1 kHz.
pub const DT_S: f64 = 0.001;

/// Who turns the driver's input into machine torques.
#[derive(Debug, Clone)]
pub enum ControllerKind {
    /// Uncontrolled: pedal map to wheel torque, split by mode, straight to the machines.
    Off,
    /// The drivability controller with this configuration.
    On(Box<controller::ControllerConfig>),
}

/// What drives the machines of an offline run.
#[derive(Debug, Clone)]
pub enum Drive {
    /// The scenario through the uncontrolled input path.
    Scenario(ControllerKind),
    /// Recorded machine torques (Nm, ICE/FEM/REM) per step, e.g. from a measured trace.
    MachineTorques(Vec<[f64; 3]>),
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
}

/// Trace column names for a plant topology: inputs, requests, applied torques, outputs, twists,
/// controller parts.
pub fn trace_columns(topology: &plant::Topology) -> Vec<String> {
    let mut c: Vec<String> = [
        "t_s",
        "pedal_pct",
        "wheel_torque_req_nm",
        "brake_torque_nm",
        "grade_pct",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for s in Source::ALL {
        c.push(format!("torque_req_{}_nm", s.as_str()));
    }
    for s in Source::ALL {
        c.push(format!("torque_{}_nm", s.as_str()));
    }
    c.push("accel_mps2".into());
    c.push("speed_mps".into());
    for s in Source::ALL {
        c.push(format!("speed_{}_rad_s", s.as_str()));
    }
    for sp in &topology.springs {
        c.push(format!("twist_{}_rad", sp.name));
    }
    c.extend(CONTROLLER_COLUMNS.iter().map(|s| s.to_string()));
    c
}

/// Wheel torque requested at 100 % pedal by the uncontrolled input path, Nm.
pub fn full_pedal_wheel_torque_nm(params: &Params) -> f64 {
    params.full_pedal_wheel_torque_nm
}

/// Why an offline run could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// The plant could not be built.
    #[error(transparent)]
    Model(#[from] plant::ModelError),
    /// The controller could not be designed.
    #[error(transparent)]
    Design(#[from] controller::DesignError),
}

/// Controller columns of the trace.
pub const CONTROLLER_COLUMNS: [&str; 8] = [
    "accel_desired_mps2",
    "accel_ref_mps2",
    "u_ff_nm",
    "u_dob_nm",
    "u_pd_nm",
    "u_damp_nm",
    "u_total_nm",
    "u_applied_nm",
];

/// Runs a scenario offline.
pub fn run(spec: &RunSpec) -> Result<Run, RunError> {
    run_inner(spec, &spec.params)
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
        drive: Drive::Scenario(ControllerKind::On(Box::new(cfg.clone()))),
    };
    run_inner(&spec, design_params)
}

/// What the plant side knows at step `k`, handed to whoever decides the command: an in-process
/// controller ([`run`]) or the controller process over shared memory (`bench-server run`).
#[derive(Debug, Clone, Copy)]
pub struct StepView {
    /// Step index.
    pub k: u64,
    /// Pedal at `k`, %.
    pub pedal_pct: f64,
    /// The scenario's wheel-torque request at `k` when it has one (then the pedal map is bypassed).
    pub wheel_torque_req_nm: Option<f64>,
    /// The measurement at `k`.
    pub sample: plant::Sample,
}

/// The command for step `k`.
#[derive(Debug, Clone, Copy)]
pub struct Command {
    /// Wheel-torque request before the limits, Nm (NaN when driven by machine torques).
    pub wheel_torque_req_nm: f64,
    /// Machine torque requests.
    pub torque: MachineTorques,
    /// Controller parts, [`CONTROLLER_COLUMNS`] order (zeros when uncontrolled).
    pub parts: [f64; CONTROLLER_COLUMNS.len()],
}

/// The uncontrolled input path: the scenario's wheel torque, or pedal x full-pedal torque, split by
/// the mode.
pub fn uncontrolled_command(topo: &plant::Topology, params: &Params, v: &StepView) -> Command {
    let w = v
        .wheel_torque_req_nm
        .unwrap_or(v.pedal_pct / 100.0 * full_pedal_wheel_torque_nm(params));
    Command {
        wheel_torque_req_nm: w,
        torque: topo.split_wheel_torque(w),
        parts: [0.0; CONTROLLER_COLUMNS.len()],
    }
}

/// One controller step as a command (the in-process and the controller-process path share it).
pub fn controlled_command(c: &mut Controller, v: &StepView) -> Command {
    let o = c.step(&ControllerInput {
        k: v.k,
        pedal_pct: v.pedal_pct,
        accel_mps2: v.sample.accel_mps2,
        speed_mps: v.sample.speed_mps,
        machine_speed_rad_s: v.sample.machine_speed_rad_s,
    });
    Command {
        wheel_torque_req_nm: o.u_total_nm,
        torque: o.torque,
        parts: [
            o.accel_desired_mps2,
            o.accel_ref_mps2,
            o.u_ff_nm,
            o.u_dob_nm,
            o.u_pd_nm,
            o.u_damp_nm,
            o.u_total_nm,
            o.u_applied_nm,
        ],
    }
}

fn run_inner(spec: &RunSpec, design_params: &Params) -> Result<Run, RunError> {
    let mut ctl = match &spec.drive {
        Drive::Scenario(ControllerKind::On(cfg)) => {
            Some(Controller::new(design_params, spec.mode, cfg, DT_S)?)
        }
        _ => None,
    };
    let topo = plant::Topology::new(&spec.params, spec.mode);
    run_loop(&spec.params, spec.mode, &spec.scenario, |v| {
        Ok::<_, std::convert::Infallible>(match (&spec.drive, ctl.as_mut()) {
            (Drive::Scenario(ControllerKind::On(_)), Some(c)) => controlled_command(c, v),
            (Drive::Scenario(_), _) => uncontrolled_command(&topo, &spec.params, v),
            (Drive::MachineTorques(tq), _) => {
                let i = (v.k as usize).min(tq.len().saturating_sub(1));
                Command {
                    wheel_torque_req_nm: f64::NAN,
                    torque: MachineTorques::from_array(tq.get(i).copied().unwrap_or([0.0; 3])),
                    parts: [0.0; CONTROLLER_COLUMNS.len()],
                }
            }
        })
    })
    .map_err(|e| match e {
        LoopError::Model(m) => RunError::Model(m),
        LoopError::Decide(never, _) => match never {},
    })
}

/// Why [`run_loop`] stopped.
#[derive(Debug)]
pub enum LoopError<E> {
    /// The plant could not be built.
    Model(plant::ModelError),
    /// The command source failed (e.g. the controller process stopped answering), with the
    /// trace up to the last complete step.
    Decide(E, Box<Run>),
}

/// The bench's fixed-step loop, keeping the trace in memory: [`drive_loop`] with a table as the
/// row sink, hashed and evaluated at the end. Every offline way of running the bench goes through
/// it, and the HIL plant process runs the same [`drive_loop`], so traces compare bit for bit.
pub fn run_loop<E>(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    decide: impl FnMut(&StepView) -> Result<Command, E>,
) -> Result<Run, LoopError<E>> {
    let topo = plant::Topology::new(params, mode);
    let cols = trace_columns(&topo);
    let steps = scenario_steps(scenario);
    let mut trace = Table::with_columns(&cols, steps as usize + 1);
    let r = drive_loop(
        params,
        mode,
        scenario,
        |_, _| {},
        decide,
        |row| {
            for (c, v) in trace.cols.iter_mut().zip(row) {
                c.push(*v);
            }
            Ok(())
        },
    );
    match r {
        Ok(end) => Ok(finish(trace, scenario, end.steps, end.substepped_steps)),
        Err(DriveError::Model(m)) => Err(LoopError::Model(m)),
        Err(DriveError::Stopped(e, end)) => Err(LoopError::Decide(
            e,
            Box::new(finish(trace, scenario, end.rows, end.substepped_steps)),
        )),
    }
}

/// Steps of a scenario: `round` keeps t = k dt on the grid for durations like 9.0 that are not
/// exact in binary.
pub fn scenario_steps(scenario: &Scenario) -> u64 {
    (scenario.duration_s / DT_S).round() as u64
}

/// How far a [`drive_loop`] got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopEnd {
    /// Rows handed to the sink.
    pub rows: u64,
    /// Steps integrated.
    pub steps: u64,
    /// Steps that took the sub-stepped path (backlash events).
    pub substepped_steps: u64,
}

/// Why [`drive_loop`] stopped early.
#[derive(Debug)]
pub enum DriveError<E> {
    /// The plant could not be built.
    Model(plant::ModelError),
    /// `decide` or the row sink failed; the rows before it were delivered.
    Stopped(E, LoopEnd),
}

/// The driver's input of one step (from the scenario; a live pedal may override it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverStep {
    /// Pedal, %.
    pub pedal_pct: f64,
    /// Brake torque, Nm.
    pub brake_torque_nm: f64,
}

/// The bench's fixed-step loop: for each step `k` (t = k dt) the driver's input is taken from the
/// scenario (and handed to `driver`, which may replace it with a live pedal's), the plant is
/// measured, `decide` returns the command, the plant integrates `[k, k+1)` and one trace row (the
/// sample at `k`, the input applied over the step, in [`trace_columns`] order) goes to `row`.
/// Nothing in it allocates after the plant is built.
pub fn drive_loop<E>(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    mut driver: impl FnMut(u64, &mut DriverStep),
    mut decide: impl FnMut(&StepView) -> Result<Command, E>,
    mut row_sink: impl FnMut(&[f64]) -> Result<(), E>,
) -> Result<LoopEnd, DriveError<E>> {
    let mut plant = Plant::new(params, mode, DT_S).map_err(DriveError::Model)?;
    plant.set_initial_speed(scenario.initial_speed_mps);
    let steps = scenario_steps(scenario);
    let n_springs = plant.topology().springs.len();
    let n_cols = trace_columns(plant.topology()).len();
    let mut row = vec![0.0; n_cols];
    let mut end = LoopEnd {
        rows: 0,
        steps: 0,
        substepped_steps: 0,
    };
    for k in 0..=steps {
        let t = k as f64 * DT_S;
        let sc = scenario;
        let mut d = DriverStep {
            pedal_pct: sc.at(Signal::PedalPct, t),
            brake_torque_nm: sc.at(Signal::BrakeTorqueNm, t),
        };
        driver(k, &mut d);
        let (pedal, brake) = (d.pedal_pct, d.brake_torque_nm);
        let grade_pct = sc.at(Signal::GradePct, t);
        let y = plant.measure();
        let view = StepView {
            k,
            pedal_pct: pedal,
            wheel_torque_req_nm: sc
                .uses_wheel_torque
                .then(|| sc.at(Signal::WheelTorqueNm, t)),
            sample: y,
        };
        let cmd = match decide(&view) {
            Ok(c) => c,
            Err(e) => {
                end.substepped_steps = plant.substepped_steps();
                return Err(DriveError::Stopped(e, end));
            }
        };
        let input = PlantInput {
            torque_request: cmd.torque,
            brake_torque_nm: brake,
            grade_rad: (grade_pct / 100.0).atan(),
        };
        // The last row records the final sample; no step follows it.
        let applied = if k < steps {
            end.steps += 1;
            plant.step(&input)
        } else {
            limits_preview(&plant, &input)
        };
        let req = cmd.torque.to_array();
        let app = applied.to_array();
        let wheel_req = cmd.wheel_torque_req_nm;
        let mut j = 0;
        let mut put = |v: f64| {
            row[j] = v;
            j += 1;
        };
        put(t);
        put(pedal);
        put(if wheel_req.is_nan() { 0.0 } else { wheel_req });
        put(brake);
        put(grade_pct);
        for v in req {
            put(v);
        }
        for v in app {
            put(v);
        }
        put(y.accel_mps2);
        put(y.speed_mps);
        for v in y.machine_speed_rad_s {
            put(v);
        }
        for v in &y.twist_rad[..n_springs] {
            put(*v);
        }
        for v in cmd.parts {
            put(v);
        }
        if let Err(e) = row_sink(&row) {
            end.substepped_steps = plant.substepped_steps();
            return Err(DriveError::Stopped(e, end));
        }
        end.rows += 1;
    }
    end.substepped_steps = plant.substepped_steps();
    Ok(end)
}

/// Hashes and evaluates a finished trace.
pub fn finish(trace: Table, scenario: &Scenario, steps: u64, substepped_steps: u64) -> Run {
    let csv = trace.to_csv();
    let trace_sha256 = sha256_hex(csv.as_bytes());
    let (tip_in, tip_out) = tip_pair(
        scenario,
        trace.column("t_s").expect("own column"),
        trace.column("accel_mps2").expect("own column"),
    );
    Run {
        tip_in,
        tip_out,
        csv,
        trace_sha256,
        steps,
        substepped_steps,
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
    let (tin, tout) = scenario.tip_windows();
    let cfg = MetricsConfig::default();
    let metric = |w: Option<(f64, f64)>, tip: Tip| {
        w.and_then(|(t0, t1)| tip_metrics(t, a, t0, t1, tip, &cfg).ok())
    };
    (metric(tin, Tip::In), metric(tout, Tip::Out))
}

/// The torques the plant would apply for `input` now, without stepping (for the last trace row).
fn limits_preview(plant: &Plant, input: &PlantInput) -> MachineTorques {
    let topo = plant.topology();
    let n = topo.n();
    let x = plant.state();
    let req = input.torque_request.to_array();
    let mut out = [0.0; 3];
    for s in 0..3 {
        if let Some(node) = topo.source_node[s] {
            out[s] = topo.limits[s].apply(req[s], x[n + node]);
        }
    }
    MachineTorques::from_array(out)
}
