//! The bench's fixed-step engine as a pull API: [`Stepper::view`] gives what the plant side knows
//! at step `k` (the driver's input and the measurement), [`Stepper::apply`] integrates `[k, k+1)`
//! with a command and returns the step's trace row. Whoever drives it (the offline loop, the
//! plant process in lockstep or in real time) owns the loop and its timing; the engine reads no
//! clock and allocates nothing after [`Stepper::new`], so every way of running the bench gives
//! the same rows, bit for bit.
//!
//! ```
//! use hil_runtime::scenario::Scenario;
//! use hil_runtime::stepper::{Command, Stepper};
//! use plant::{Mode, Params};
//!
//! let mut s = Stepper::new(&Params::default(), Mode::CsSeries, &Scenario::default_scenario(), 0)?;
//! while !s.done() {
//!     let v = s.view(None);
//!     let row = s.apply(&Command::wheel_only(v.pedal_pct * 10.0, s.split(v.pedal_pct * 10.0)));
//!     assert_eq!(row.len(), s.columns().len());
//! }
//! assert_eq!(s.end().rows, 9001);
//! # Ok::<(), hil_runtime::stepper::StepperError>(())
//! ```

use hil_samples::MAX_SIGNALS;
use plant::{MachineTorques, Mode, Params, Plant, PlantInput, PlantModel, Source};

use crate::DT_S;
use crate::faults::Faults;
use crate::gate::{CommandState, Gate, GateCounts, Reply};
use crate::plan::{DEFAULT_RAMP_NM_PER_STEP, DEFAULT_SAFE_AFTER_STEPS};
use crate::scenario::{Scenario, Signal};

/// What the plant side knows at step `k`, handed to whoever decides the command.
#[derive(Debug, Clone, Copy)]
pub struct StepView {
    /// Step index.
    pub k: u64,
    /// Pedal at `k`, %.
    pub pedal_pct: f64,
    /// Brake torque at `k`, Nm.
    pub brake_torque_nm: f64,
    /// The scenario's wheel-torque request at `k` when it has one (then the pedal map is bypassed).
    pub wheel_torque_req_nm: Option<f64>,
    /// The measurement at `k`, as the controller gets it: through the plant's sensors
    /// ([`plant::sensor`], when on) and the injected sensor faults.
    pub sample: plant::Sample,
    /// What the plant applied at `k - 1` when it was not that step's command (held, safe state,
    /// ramping; see [`controller::ControllerInput::applied`]).
    pub applied: Option<controller::Applied>,
    /// The faults active at `k` ([`crate::faults::FaultKind::bit`]).
    pub faults: u32,
    /// The mode and gear of a switchable plant at `k` (`None`: a fixed-mode plant).
    pub driveline: Option<plant::Driveline>,
}

impl StepView {
    /// The controller's input of this step.
    pub fn controller_input(&self) -> controller::ControllerInput {
        controller::ControllerInput {
            k: self.k,
            pedal_pct: self.pedal_pct,
            brake_torque_nm: self.brake_torque_nm,
            accel_mps2: self.sample.accel_mps2,
            speed_mps: self.sample.speed_mps,
            machine_speed_rad_s: self.sample.machine_speed_rad_s,
            wheel_torque_req_nm: self.wheel_torque_req_nm,
            applied: self.applied,
            driveline: self.driveline,
        }
    }
}

/// The command for one step: machine torque requests, the wheel-torque request they stand for,
/// and the controller's internal signals (first `n` of [`MAX_SIGNALS`] used, `n` fixed per run).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Wheel-torque request before the limits, Nm (NaN when driven by machine torques).
    pub wheel_torque_req_nm: f64,
    /// Machine torque requests.
    pub torque: MachineTorques,
    /// What the controller adds per machine to the plain split of its wheel-torque request
    /// ([`controller::DriveCommand::trim`]): the vehicle's control unit applies it on top of
    /// its own split on a switchable plant.
    pub trim: MachineTorques,
    /// The controller's internal signals, in the run's signal order.
    pub signals: [f64; MAX_SIGNALS],
}

impl Command {
    /// A command without internal signals.
    pub fn wheel_only(wheel_torque_req_nm: f64, torque: MachineTorques) -> Command {
        Command {
            wheel_torque_req_nm,
            torque,
            trim: MachineTorques::default(),
            signals: [0.0; MAX_SIGNALS],
        }
    }

    /// Zero torque (the safe state).
    pub fn zero() -> Command {
        Command::wheel_only(0.0, MachineTorques::default())
    }

    /// One controller step at `v`, as a command.
    pub fn from_controller(
        c: &mut dyn controller::DriveController,
        v: &StepView,
        n_signals: usize,
    ) -> Command {
        let mut cmd = Command::zero();
        let d = c.step(&v.controller_input(), &mut cmd.signals[..n_signals]);
        cmd.torque = d.torque;
        cmd.trim = d.trim;
        cmd.wheel_torque_req_nm = d.wheel_torque_req_nm;
        cmd
    }
}

/// The columns of a run on the switchable plant (a scenario with transitions): the mode (its
/// index in [`Mode::ALL`]: 0 cs-series, 1 cd, 2 cs-parallel), the gear, the control unit's
/// [`plant::Phase`] (its number), each clutch's slip speed (rad/s at its input shaft), lock state
/// (1 locked) and transmitted torque (Nm at its input shaft), whether the engine runs (1; not
/// running it drags, whatever was asked), all at the row's time.
pub const SWITCHING_COLUMNS: [&str; 10] = [
    "mode",
    "gear",
    "tcu_phase",
    "slip_cl1_rad_s",
    "slip_cl2_rad_s",
    "locked_cl1",
    "locked_cl2",
    "torque_cl1_nm",
    "torque_cl2_nm",
    "ice_running",
];

/// The measured signals, recorded beside the true ones (`accel_mps2`, `speed_mps`,
/// `speed_MACHINE_rad_s` are always the plant's truth) when the run has sensors or sensor faults:
/// what the controller got.
pub const MEASURED_COLUMNS: [&str; 5] = [
    "accel_meas_mps2",
    "speed_meas_mps",
    "speed_ice_meas_rad_s",
    "speed_fem_meas_rad_s",
    "speed_rem_meas_rad_s",
];

/// Whether a run of `scenario` with the sensors `sensors` records [`MEASURED_COLUMNS`].
pub fn records_measurement(sensors: &plant::sensor::SensorSpec, scenario: &Scenario) -> bool {
    !sensors.is_off() || scenario.faults.iter().any(|f| f.kind.on_measurement())
}

/// Trace column names for a plant topology and a controller's signals: inputs, requests, applied
/// torques, outputs, twists, then the controller's internal signals.
pub fn trace_columns(topology: &plant::Topology, signals: &[String]) -> Vec<String> {
    trace_columns_with(topology, true, false, signals)
}

/// [`trace_columns`] of a plant that reports its twists or not (a plant FMU does not), recording
/// the measurement beside the truth or not ([`records_measurement`]).
pub fn trace_columns_with(
    topology: &plant::Topology,
    twists: bool,
    measured: bool,
    signals: &[String],
) -> Vec<String> {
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
    if twists {
        for sp in topology.springs() {
            c.push(format!("twist_{}_rad", sp.name));
        }
    }
    if topology.switching().is_some() {
        c.extend(SWITCHING_COLUMNS.iter().map(|s| s.to_string()));
    }
    if measured {
        c.extend(MEASURED_COLUMNS.iter().map(|s| s.to_string()));
    }
    // What the plant did with the step's command (0 fresh, 1 held, 2 safe state, 3 ramping back)
    // and the injected faults active (bits of crate::faults::FaultKind::bit).
    c.push("command_state".into());
    c.push("faults".into());
    c.extend(signals.iter().cloned());
    c
}

/// Steps of a scenario: `round` keeps t = k dt on the grid for durations like 9.0 that are not
/// exact in binary.
pub fn scenario_steps(scenario: &Scenario) -> u64 {
    (scenario.duration_s / DT_S).round() as u64
}

/// How far a run got.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopEnd {
    /// Rows produced.
    pub rows: u64,
    /// Steps integrated.
    pub steps: u64,
    /// Steps that took the sub-stepped path (backlash events).
    pub substepped_steps: u64,
}

/// The driver's input of one step (from the scenario; a live pedal may replace it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverStep {
    /// Pedal, %.
    pub pedal_pct: f64,
    /// Brake torque, Nm.
    pub brake_torque_nm: f64,
}

/// Why a [`Stepper`] cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepperError {
    /// The plant could not be built.
    #[error(transparent)]
    Model(#[from] plant::ModelError),
    /// The controller has more internal signals than a command carries.
    #[error("the controller has {n} internal signals; a command carries at most {MAX_SIGNALS}")]
    TooManySignals {
        /// How many it has.
        n: usize,
    },
    /// The scenario does not fit the vehicle (its initial gear).
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// The scenario asks for mode, gear or engine changes of a plant that has no clutches (a
    /// plant FMU).
    #[error(
        "the scenario requests mode, gear or engine changes: only the bench's own plant has clutches and gears (not a plant FMU)"
    )]
    NotSwitchable,
    /// The sensor keys are bad.
    #[error(transparent)]
    Sensors(#[from] plant::sensor::SensorError),
    /// The trace would have more columns than a trace sample carries.
    #[error("the trace would have {n} columns; a trace sample carries at most {max}")]
    TooManyColumns {
        /// How many.
        n: usize,
        /// The most.
        max: usize,
    },
}

/// The fixed-step engine of one run.
pub struct Stepper {
    plant: Box<dyn PlantModel>,
    scenario: Scenario,
    columns: Vec<String>,
    n_signals: usize,
    steps: u64,
    k: u64,
    view: Option<StepView>,
    grade_pct: f64,
    row: Vec<f64>,
    end: LoopEnd,
    faults: Faults,
    gate: Gate,
    // What the plant applied at the last step and what it did with the command (the gate's
    // state, or `Derated` where an injected derating cut a command applied as it came): what
    // the controller hears of it at the next step, as an inverter reports the torque it makes.
    reported: (MachineTorques, CommandState),
    // The vehicle's control unit, on the switchable plant; the next scenario request.
    tcu: Option<plant::Tcu>,
    next_request: usize,
    // The measurement chain (None: off) and the step's true sample (the trace's truth).
    sensors: Option<plant::sensor::Sensors>,
    measured: bool,
    truth: plant::Sample,
}

impl Stepper {
    /// The engine of `scenario` on the vehicle `params` in `mode`, for a controller with
    /// `n_signals` internal signals.
    pub fn new(
        params: &Params,
        mode: Mode,
        scenario: &Scenario,
        n_signals: usize,
    ) -> Result<Stepper, StepperError> {
        Self::with_signals(params, mode, scenario, &vec![String::new(); n_signals])
    }

    /// As [`Stepper::new`], with the signals' names (the trace's last columns).
    pub fn with_signals(
        params: &Params,
        mode: Mode,
        scenario: &Scenario,
        signals: &[String],
    ) -> Result<Stepper, StepperError> {
        let params = &scenario.vehicle(params)?;
        let plant = if scenario.has_transitions() {
            Plant::from_topology(plant::Topology::switchable(params, mode), DT_S)?
        } else {
            Plant::new(params, mode, DT_S)?
        };
        Self::with_model(Box::new(plant), scenario, signals, &params.sensors)
    }

    /// As [`Stepper::with_signals`], on any plant model (a plant FMU, ...), measured through
    /// `sensors`.
    pub fn with_model(
        mut plant: Box<dyn PlantModel>,
        scenario: &Scenario,
        signals: &[String],
        sensors: &plant::sensor::SensorSpec,
    ) -> Result<Stepper, StepperError> {
        if signals.len() > MAX_SIGNALS {
            return Err(StepperError::TooManySignals { n: signals.len() });
        }
        let tcu = plant
            .switchable_mut()
            .and_then(|p| plant::Tcu::for_plant(p));
        if scenario.has_transitions() && tcu.is_none() {
            return Err(StepperError::NotSwitchable);
        }
        plant.set_initial_speed(scenario.initial_speed_mps);
        let measured = records_measurement(sensors, scenario);
        let columns =
            trace_columns_with(plant.topology(), plant.reports_twists(), measured, signals);
        let truth = plant.measure();
        let sensors = match sensors.is_off() {
            true => None,
            false => Some(plant::sensor::Sensors::new(*sensors, DT_S)?),
        };
        if columns.len() > hil_samples::TRACE_MAX_COLUMNS {
            return Err(StepperError::TooManyColumns {
                n: columns.len(),
                max: hil_samples::TRACE_MAX_COLUMNS,
            });
        }
        let faults = Faults::new(&scenario.faults);
        let gate = Gate::new(DEFAULT_SAFE_AFTER_STEPS, DEFAULT_RAMP_NM_PER_STEP, &faults);
        Ok(Stepper {
            faults,
            gate,
            reported: (MachineTorques::default(), CommandState::Fresh),
            row: vec![0.0; columns.len()],
            columns,
            n_signals: signals.len(),
            steps: scenario_steps(scenario),
            scenario: scenario.clone(),
            plant,
            k: 0,
            view: None,
            grade_pct: 0.0,
            end: LoopEnd::default(),
            tcu,
            next_request: 0,
            sensors,
            measured,
            truth,
        })
    }

    /// Enters the safe state after `safe_after_steps` missing commands in a row and ramps back
    /// at `ramp_nm_per_step` per machine (defaults: the plan's). Call before the loop.
    pub fn set_recovery(&mut self, safe_after_steps: u64, ramp_nm_per_step: f64) {
        self.gate = Gate::new(safe_after_steps, ramp_nm_per_step, &self.faults);
    }

    /// The run's injected faults.
    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    /// What the command gate counted: held, safe-state, ramping steps, faulted commands.
    pub fn gate_counts(&self) -> GateCounts {
        self.gate.counts
    }

    /// The trace's columns.
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// The plant's topology.
    pub fn topology(&self) -> &plant::Topology {
        self.plant.topology()
    }

    /// Why the plant model cannot go on (a plant FMU's failed call); check after each step.
    pub fn plant_failure(&self) -> Option<&str> {
        self.plant.failure()
    }

    /// The uncontrolled split of a wheel-torque request in this mode.
    pub fn split(&self, wheel_torque_nm: f64) -> MachineTorques {
        self.plant.topology().split_wheel_torque(wheel_torque_nm)
    }

    /// Steps of the run (rows are one more: the final sample has its own row).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The next step's index.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// Every row produced.
    pub fn done(&self) -> bool {
        self.k > self.steps
    }

    /// How far the run got.
    pub fn end(&self) -> LoopEnd {
        LoopEnd {
            substepped_steps: self.plant.substepped_steps(),
            ..self.end
        }
    }

    /// What the plant side knows at the current step: the scenario's input (or `live`'s, a
    /// pedal's) and the measurement. Call once per step, before [`Stepper::apply`].
    pub fn view(&mut self, live: Option<DriverStep>) -> StepView {
        let t = self.k as f64 * DT_S;
        let sc = &self.scenario;
        let d = live.unwrap_or(DriverStep {
            pedal_pct: sc.at(Signal::PedalPct, t),
            brake_torque_nm: sc.at(Signal::BrakeTorqueNm, t),
        });
        self.grade_pct = sc.at(Signal::GradePct, t);
        self.truth = self.plant.measure();
        let mut sample = match self.sensors.as_mut() {
            Some(s) => s.measure(&self.truth),
            None => self.truth,
        };
        self.faults.falsify(self.k, &mut sample);
        let (applied, state) = self.reported;
        let v = StepView {
            k: self.k,
            pedal_pct: d.pedal_pct,
            brake_torque_nm: d.brake_torque_nm,
            wheel_torque_req_nm: sc
                .uses_wheel_torque
                .then(|| sc.at(Signal::WheelTorqueNm, t)),
            sample,
            applied: state.fallback().map(|by| controller::Applied {
                torque_nm: applied,
                by,
            }),
            faults: self.faults.mask(self.k),
            driveline: self.plant.driveline(),
        };
        self.view = Some(v);
        v
    }

    /// Integrates the current step with `cmd` (the last row records the final sample; no step
    /// follows it) and returns its trace row, in [`Stepper::columns`] order.
    pub fn apply(&mut self, cmd: &Command) -> &[f64] {
        self.apply_reply(Reply::Fresh(*cmd))
    }

    /// [`Stepper::apply`] for what came back for this step: the step's command or none, through
    /// the command gate (hold, safe state, ramp back, injected command faults).
    pub fn apply_reply(&mut self, reply: Reply) -> &[f64] {
        let v = self
            .view
            .take()
            .expect("Stepper::view before Stepper::apply");
        let (gated, mut state) = self.gate.next(self.k, reply, &self.faults);
        let cmd = *gated;
        let cmd = &cmd;
        let mut torque_request = cmd.torque;
        let mut switching = [0.0; SWITCHING_COLUMNS.len()];
        if let (Some(tcu), Some(p)) = (self.tcu.as_mut(), self.plant.switchable_mut()) {
            // The driver's requests due by now, then the control unit's torques for the
            // wheel torque asked for (the uncontrolled path's request; none in the safe state).
            let t = self.k as f64 * DT_S;
            let due = &self.scenario.transitions;
            while self.next_request < due.len() && due[self.next_request].t_s <= t + 1e-9 {
                tcu.request(due[self.next_request].request);
                self.next_request += 1;
            }
            // The shift map, while nothing else is under way: one gear up or down.
            if let Some(map) = &self.scenario.shift_map
                && tcu.phase() == plant::Phase::Idle
                && tcu.pending() == 0
            {
                let g = p.gear();
                let want = map.gear_for(g, v.sample.speed_mps, v.pedal_pct);
                if want != g && (1..=p.gears()).contains(&want) {
                    tcu.request(plant::Request::Gear(want));
                }
            }
            let wheel = match cmd.wheel_torque_req_nm {
                w if w.is_finite() => w,
                _ => 0.0,
            };
            torque_request = tcu.step_trimmed(p, wheel, &cmd.trim);
            switching = switching_row(p, tcu.phase());
        }
        // What the plant is asked for: the command's torques, or the control unit's.
        let requested = torque_request;
        let derate = self.faults.derate(self.k);
        if derate
            != (plant::PerSource {
                ice: 1.0,
                fem: 1.0,
                rem: 1.0,
            })
        {
            // An injected derating: the machine's interval, cut to its share.
            let b = self.plant.torque_bounds();
            let mut t = torque_request.per_source();
            for s in Source::ALL {
                let (lo, hi) = b[s];
                t[s] = t[s].clamp(lo * derate[s], hi * derate[s]);
            }
            let cut = MachineTorques::from_per_source(t);
            // The controller hears of it where it commands the machines itself (with a
            // control unit, the torques are the unit's, not the command's).
            if state == CommandState::Fresh && self.tcu.is_none() && cut != torque_request {
                state = CommandState::Derated;
            }
            torque_request = cut;
        }
        self.reported = match self.tcu {
            None => (torque_request, state),
            Some(_) => (cmd.torque, state),
        };
        let input = PlantInput {
            torque_request,
            brake_torque_nm: v.brake_torque_nm,
            grade_rad: (self.grade_pct / 100.0).atan(),
        };
        let applied = if self.k < self.steps {
            self.end.steps += 1;
            self.plant.step(&input, self.grade_pct)
        } else {
            self.plant.limited_torques(&input)
        };
        let y = self.truth;
        let n_springs = match self.plant.reports_twists() {
            true => self.plant.topology().springs().len(),
            false => 0,
        };
        let wheel_req = cmd.wheel_torque_req_nm;
        let mut j = 0;
        let row = &mut self.row;
        let mut put = |x: f64| {
            row[j] = x;
            j += 1;
        };
        put(self.k as f64 * DT_S);
        put(v.pedal_pct);
        put(if wheel_req.is_nan() { 0.0 } else { wheel_req });
        put(v.brake_torque_nm);
        put(self.grade_pct);
        for x in requested.to_array() {
            put(x);
        }
        for x in applied.to_array() {
            put(x);
        }
        put(y.accel_mps2);
        put(y.speed_mps);
        for x in y.machine_speed_rad_s {
            put(x);
        }
        for x in &y.twist_rad[..n_springs] {
            put(*x);
        }
        if self.tcu.is_some() {
            for x in switching {
                put(x);
            }
        }
        if self.measured {
            let m = v.sample;
            put(m.accel_mps2);
            put(m.speed_mps);
            for x in m.machine_speed_rad_s {
                put(x);
            }
        }
        put(state as u32 as f64);
        put(v.faults as f64);
        for x in &cmd.signals[..self.n_signals] {
            put(*x);
        }
        self.k += 1;
        self.end.rows += 1;
        &self.row
    }
}

/// The [`SWITCHING_COLUMNS`] of the plant's state now.
fn switching_row(p: &Plant, phase: plant::Phase) -> [f64; SWITCHING_COLUMNS.len()] {
    use plant::Clutch::{Cl1, Cl2};
    let mode = Mode::ALL
        .iter()
        .position(|m| *m == p.current_mode())
        .expect("a mode");
    [
        mode as f64,
        p.gear() as f64,
        phase as u32 as f64,
        p.clutch_slip_rad_s(Cl1),
        p.clutch_slip_rad_s(Cl2),
        f64::from(u8::from(p.clutch_locked(Cl1))),
        f64::from(u8::from(p.clutch_locked(Cl2))),
        p.clutch_torque_nm(Cl1),
        p.clutch_torque_nm(Cl2),
        f64::from(u8::from(p.ice_running())),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_controller_with_too_many_signals_is_an_error_not_a_panic() {
        let p = Params::default();
        let sc = Scenario::default_scenario();
        let e = Stepper::new(&p, Mode::CsParallel, &sc, MAX_SIGNALS + 1).err();
        assert_eq!(e, Some(StepperError::TooManySignals { n: MAX_SIGNALS + 1 }));
        // The most signals fit the trace in every mode.
        for mode in Mode::ALL {
            assert!(Stepper::new(&p, mode, &sc, MAX_SIGNALS).is_ok(), "{mode}");
        }
    }
}
