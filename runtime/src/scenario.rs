//! Scenarios: what the driver (or a test engineer) does over a run.
//!
//! A scenario TOML lists events on four input signals, or points to a CSV time series:
//!
//! ```toml
//! name = "tip-in-tip-out"
//! duration_s = 9.0
//! initial_speed_mps = 0.0
//!
//! [[event]]            # a step (ramp_s = 0) or a ramp to `value`, starting at t_s
//! t_s = 1.0
//! signal = "pedal_pct" # pedal_pct | wheel_torque_nm | brake_torque_nm | grade_pct
//! value = 40.0
//! ramp_s = 0.0
//!
//! [[event]]            # a request to the driveline (the plant then has clutches and gears):
//! t_s = 3.0            # mode_request (mode = "cs-series" | "cd" | "cs-parallel"),
//! signal = "gear_request"  # gear_request (value = the gear), engine_start
//! value = 3
//!
//! # or: input_csv = "inputs.csv"  (columns t_s and any of the four signals; linear
//! # interpolation, relative paths are relative to the scenario file)
//!
//! [[fault]]            # optional: injected faults, see crate::faults
//! t_s = 3.0
//! duration_s = 0.05
//! kind = "stall_controller"
//! ```
//!
//! Every signal starts at 0. `wheel_torque_nm` events bypass the pedal map (a torque request at the
//! wheels). The embedded default ([`DEFAULT_SCENARIO_TOML`]) is the paper's test: tip-in at 1 s,
//! tip-out at 6 s, end at 9 s.

use std::path::Path;

use serde::Deserialize;

use crate::trace::Table;

/// The longest scenario, s (24 h: 86.4 M steps at 1 kHz).
pub const MAX_DURATION_S: f64 = 86_400.0;

/// The embedded default scenario.
pub const DEFAULT_SCENARIO_TOML: &str = r#"# Embedded default: a pedal tip-in at 1 s and tip-out at 6 s from rest, as in the paper's tests.
name = "tip-in-tip-out"
duration_s = 9.0
initial_speed_mps = 0.0

[[event]]
t_s = 1.0
signal = "pedal_pct"
value = 40.0

[[event]]
t_s = 6.0
signal = "pedal_pct"
value = 0.0
"#;

/// The four input signals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Signal {
    /// Accelerator pedal, 0-100 %.
    PedalPct,
    /// Wheel-torque request, Nm at the wheels (bypasses the pedal map).
    WheelTorqueNm,
    /// Brake torque at the wheels, Nm.
    BrakeTorqueNm,
    /// Road grade, % (100 % = 45 deg).
    GradePct,
}

impl Signal {
    /// All signals, in CSV column order.
    pub const ALL: [Signal; 4] = [
        Signal::PedalPct,
        Signal::WheelTorqueNm,
        Signal::BrakeTorqueNm,
        Signal::GradePct,
    ];
    /// Column / key name.
    pub fn as_str(self) -> &'static str {
        match self {
            Signal::PedalPct => "pedal_pct",
            Signal::WheelTorqueNm => "wheel_torque_nm",
            Signal::BrakeTorqueNm => "brake_torque_nm",
            Signal::GradePct => "grade_pct",
        }
    }
}

/// What an event acts on: one of the four [`Signal`]s, or a request to the driveline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventSignal {
    /// [`Signal::PedalPct`].
    PedalPct,
    /// [`Signal::WheelTorqueNm`].
    WheelTorqueNm,
    /// [`Signal::BrakeTorqueNm`].
    BrakeTorqueNm,
    /// [`Signal::GradePct`].
    GradePct,
    /// Change the operating mode to `mode`.
    ModeRequest,
    /// Engage gear `value` (1-based).
    GearRequest,
    /// Start the engine.
    EngineStart,
}

impl EventSignal {
    /// The input signal it ramps, if it is one.
    pub fn signal(self) -> Option<Signal> {
        match self {
            EventSignal::PedalPct => Some(Signal::PedalPct),
            EventSignal::WheelTorqueNm => Some(Signal::WheelTorqueNm),
            EventSignal::BrakeTorqueNm => Some(Signal::BrakeTorqueNm),
            EventSignal::GradePct => Some(Signal::GradePct),
            _ => None,
        }
    }
}

/// One event of a scenario file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventSpec {
    /// Start time, s.
    pub t_s: f64,
    /// Which signal, or which request.
    pub signal: EventSignal,
    /// Target value, in the signal's unit (a gear request: the gear; a mode request and an
    /// engine start have none).
    pub value: Option<f64>,
    /// A mode request's mode.
    pub mode: Option<plant::Mode>,
    /// Ramp duration, s (0: step; signals only).
    #[serde(default)]
    pub ramp_s: f64,
}

/// A request to the driveline at a time (from a scenario's events or its shift map).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitionEvent {
    /// s.
    pub t_s: f64,
    /// What is asked.
    pub request: plant::Request,
}

/// A scenario file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    /// Name for reports.
    #[serde(default = "default_name")]
    pub name: String,
    /// Run length, s.
    pub duration_s: f64,
    /// Vehicle speed at t = 0, m/s.
    #[serde(default)]
    pub initial_speed_mps: f64,
    /// AMT gear at t = 0 (optional; the parameter file's `front.gear` when absent).
    pub initial_gear: Option<u32>,
    /// Events.
    #[serde(default)]
    pub event: Vec<EventSpec>,
    /// CSV time series instead of (or in addition to) events.
    pub input_csv: Option<String>,
    /// Injected faults ([`crate::faults`]).
    #[serde(default)]
    pub fault: Vec<crate::faults::FaultSpec>,
    /// Gear by speed and pedal: the AMT shifts by itself (optional).
    pub shift_map: Option<ShiftMap>,
}

/// A shift map: gear by vehicle speed and pedal. Row `g - 1` of `upshift_speed_mps` is the speed
/// above which gear `g` shifts up, at each `pedal_pct` (linear in between); row `g - 1` of
/// `downshift_speed_mps` the speed below which gear `g + 1` shifts down. An up-shift line must
/// lie above the down-shift line of the same pair of gears (the hysteresis that keeps the AMT
/// from hunting).
///
/// ```toml
/// [shift_map]
/// pedal_pct = [0.0, 50.0, 100.0]
/// upshift_speed_mps = [[4.0, 6.0, 9.0], [8.0, 11.0, 15.0]]    # 1 -> 2, 2 -> 3
/// downshift_speed_mps = [[2.5, 3.5, 6.0], [5.5, 7.0, 11.0]]   # 2 -> 1, 3 -> 2
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShiftMap {
    /// Pedal breakpoints, %, strictly increasing.
    pub pedal_pct: Vec<f64>,
    /// Up-shift speeds, m/s: one row per gear from 1st, one value per pedal breakpoint.
    pub upshift_speed_mps: Vec<Vec<f64>>,
    /// Down-shift speeds, m/s: one row per gear from 2nd (to the gear below).
    pub downshift_speed_mps: Vec<Vec<f64>>,
}

impl ShiftMap {
    fn check(&self) -> Result<(), String> {
        let p = &self.pedal_pct;
        if p.is_empty()
            || p.windows(2)
                .any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
            || p.iter().any(|x| !x.is_finite())
        {
            return Err("shift_map.pedal_pct must be finite and strictly increasing".into());
        }
        if self.upshift_speed_mps.len() != self.downshift_speed_mps.len()
            || self.upshift_speed_mps.is_empty()
            || self.upshift_speed_mps.len() >= plant::sim::MAX_GEARS
        {
            return Err(format!(
                "shift_map: upshift_speed_mps and downshift_speed_mps need the same number of rows, 1..{} (got {} and {})",
                plant::sim::MAX_GEARS,
                self.upshift_speed_mps.len(),
                self.downshift_speed_mps.len()
            ));
        }
        for (g, (up, down)) in self
            .upshift_speed_mps
            .iter()
            .zip(&self.downshift_speed_mps)
            .enumerate()
        {
            for (key, row) in [("upshift_speed_mps", up), ("downshift_speed_mps", down)] {
                if row.len() != p.len() || row.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(format!(
                        "shift_map.{key}[{g}] must have {} speeds >= 0 (one per pedal_pct)",
                        p.len()
                    ));
                }
            }
            if let Some(i) = (0..p.len()).find(|&i| up[i] <= down[i]) {
                return Err(format!(
                    "shift_map: at pedal {} % the up-shift {} -> {} ({} m/s) is not above the down-shift {} -> {} ({} m/s)",
                    p[i],
                    g + 1,
                    g + 2,
                    up[i],
                    g + 2,
                    g + 1,
                    down[i]
                ));
            }
        }
        Ok(())
    }

    /// The gear to be in at `speed_mps` and `pedal_pct` from `gear` (1-based): one up or down,
    /// or `gear`.
    pub fn gear_for(&self, gear: usize, speed_mps: f64, pedal_pct: f64) -> usize {
        let at = |row: &[f64]| plant::model::interp_clamped(&self.pedal_pct, row, pedal_pct);
        if let Some(up) = self.upshift_speed_mps.get(gear.wrapping_sub(1))
            && speed_mps > at(up)
        {
            return gear + 1;
        }
        if let Some(down) = gear
            .checked_sub(2)
            .and_then(|i| self.downshift_speed_mps.get(i))
            && speed_mps < at(down)
        {
            return gear - 1;
        }
        gear
    }
}

fn default_name() -> String {
    "scenario".to_string()
}

/// A piecewise-linear signal: breakpoints `(t, value)`, constant before the first and after the
/// last.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Pwl {
    /// Breakpoints, time non-decreasing (equal times make a step).
    pub points: Vec<(f64, f64)>,
}

impl Pwl {
    /// Value at `t` (at a step, the value after it).
    pub fn at(&self, t: f64) -> f64 {
        let p = &self.points;
        if p.is_empty() {
            return 0.0;
        }
        // Last breakpoint with time <= t.
        let idx = p.partition_point(|(tp, _)| *tp <= t);
        if idx == 0 {
            return p[0].1;
        }
        if idx == p.len() {
            return p[p.len() - 1].1;
        }
        let (t0, v0) = p[idx - 1];
        let (t1, v1) = p[idx];
        if t1 > t0 {
            v0 + (v1 - v0) * (t - t0) / (t1 - t0)
        } else {
            v1
        }
    }
}

/// An evaluation window `(t0, t_end)`, s.
pub type Window = (f64, f64);

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Name.
    pub name: String,
    /// s.
    pub duration_s: f64,
    /// m/s.
    pub initial_speed_mps: f64,
    /// The AMT gear at t = 0, if the scenario gives one (else the parameters').
    pub initial_gear: Option<u32>,
    /// One signal per [`Signal::ALL`] entry.
    pub signals: [Pwl; 4],
    /// Whether any wheel-torque event or column exists (then the pedal map is bypassed).
    pub uses_wheel_torque: bool,
    /// Times at which the drive request (pedal or wheel torque) starts to change, with the
    /// direction of the change (+1 tip-in, -1 tip-out).
    pub drive_events: Vec<(f64, i8)>,
    /// Injected faults, in file order.
    pub faults: Vec<crate::faults::Fault>,
    /// Requests to the driveline (mode, gear, engine start), in time order; a scenario with
    /// any (or a shift map) runs on the switchable plant ([`plant::Topology::switchable`]).
    pub transitions: Vec<TransitionEvent>,
    /// Gear by speed and pedal, if the scenario has one.
    pub shift_map: Option<ShiftMap>,
}

/// A scenario that cannot be used; the message names the key, event or row.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ScenarioError(pub String);

impl Scenario {
    /// The embedded default.
    pub fn default_scenario() -> Scenario {
        Scenario::from_toml_str(DEFAULT_SCENARIO_TOML, None).expect("embedded scenario is valid")
    }

    /// Parses and validates a scenario; `base_dir` resolves a relative `input_csv`.
    pub fn from_toml_str(text: &str, base_dir: Option<&Path>) -> Result<Scenario, ScenarioError> {
        let spec: ScenarioSpec = toml::from_str(text).map_err(|e| ScenarioError(e.to_string()))?;
        Scenario::from_spec(&spec, base_dir)
    }

    /// Validates a parsed scenario.
    pub fn from_spec(
        spec: &ScenarioSpec,
        base_dir: Option<&Path>,
    ) -> Result<Scenario, ScenarioError> {
        let bad = |m: String| Err(ScenarioError(m));
        if !(spec.duration_s.is_finite()
            && spec.duration_s > 0.0
            && spec.duration_s <= MAX_DURATION_S)
        {
            return bad(format!(
                "duration_s must be in (0, {MAX_DURATION_S}] s (got {})",
                spec.duration_s
            ));
        }
        if !(spec.initial_speed_mps.is_finite() && spec.initial_speed_mps >= 0.0) {
            return bad(format!(
                "initial_speed_mps must be >= 0 (got {})",
                spec.initial_speed_mps
            ));
        }
        if let Some(g) = spec
            .initial_gear
            .filter(|g| !(1..=plant::sim::MAX_GEARS as u32).contains(g))
        {
            return bad(format!(
                "initial_gear must be within 1..={} (got {g})",
                plant::sim::MAX_GEARS
            ));
        }
        let mut signals: [Pwl; 4] = Default::default();
        let mut uses_wheel_torque = false;
        let mut events: Vec<(usize, &EventSpec)> = spec.event.iter().enumerate().collect();
        let mut transitions = Vec::new();
        for (i, e) in &events {
            let k = format!("event[{i}]");
            if !(e.t_s.is_finite() && e.t_s >= 0.0) {
                return bad(format!("{k}.t_s must be >= 0 (got {})", e.t_s));
            }
            if !(e.ramp_s.is_finite() && e.ramp_s >= 0.0) {
                return bad(format!("{k}.ramp_s must be >= 0 (got {})", e.ramp_s));
            }
            let Some(sig) = e.signal.signal() else {
                if e.ramp_s != 0.0 {
                    return bad(format!("{k}.ramp_s: a request does not ramp"));
                }
                let request = match (e.signal, e.value, e.mode) {
                    (EventSignal::ModeRequest, None, Some(m)) => plant::Request::Mode(m),
                    (EventSignal::ModeRequest, _, _) => {
                        return bad(format!(
                            "{k}: a mode_request takes mode = \"cs-series\" | \"cd\" | \"cs-parallel\" and no value"
                        ));
                    }
                    (EventSignal::GearRequest, Some(g), None)
                        if g.fract() == 0.0
                            && (1.0..=plant::sim::MAX_GEARS as f64).contains(&g) =>
                    {
                        plant::Request::Gear(g as usize)
                    }
                    (EventSignal::GearRequest, _, _) => {
                        return bad(format!(
                            "{k}: a gear_request takes value = a gear (1..={}) and no mode",
                            plant::sim::MAX_GEARS
                        ));
                    }
                    (_, None, None) => plant::Request::EngineStart,
                    _ => return bad(format!("{k}: an engine_start takes no value and no mode")),
                };
                if e.t_s >= spec.duration_s {
                    return bad(format!(
                        "{k}.t_s = {} is not before the end of the scenario ({} s)",
                        e.t_s, spec.duration_s
                    ));
                }
                transitions.push(TransitionEvent {
                    t_s: e.t_s,
                    request,
                });
                continue;
            };
            if e.mode.is_some() {
                return bad(format!("{k}.mode: only a mode_request has a mode"));
            }
            let Some(value) = e.value else {
                return bad(format!(
                    "{k}.value: missing (the {} to reach)",
                    sig.as_str()
                ));
            };
            check_value(sig, value).map_err(|m| ScenarioError(format!("{k}.value: {m}")))?;
        }
        transitions.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        if let Some(m) = &spec.shift_map {
            m.check().map_err(ScenarioError)?;
        }
        if spec.initial_gear.is_some() && transitions.is_empty() && spec.shift_map.is_none() {
            // A fixed-gear run's controller is designed on the parameter file's gear.
            return bad(
                "initial_gear is for runs with mode_request, gear_request or engine_start events or a shift_map; a fixed-gear run takes front.gear from the parameter file".into(),
            );
        }
        events.sort_by(|a, b| a.1.t_s.total_cmp(&b.1.t_s));
        for sig in Signal::ALL {
            let mut pts: Vec<(f64, f64)> = vec![(0.0, 0.0)];
            for (i, e) in events
                .iter()
                .filter(|(_, e)| e.signal.signal() == Some(sig))
            {
                let last = *pts.last().expect("non-empty");
                if e.t_s < last.0 {
                    return bad(format!(
                        "event[{i}] at t_s = {} starts before the previous {} ramp ends ({} s)",
                        e.t_s,
                        sig.as_str(),
                        last.0
                    ));
                }
                let prev = last.1;
                pts.push((e.t_s, prev));
                pts.push((e.t_s + e.ramp_s, e.value.unwrap_or(0.0)));
            }
            signals[sig as usize] = Pwl { points: pts };
        }
        if spec
            .event
            .iter()
            .any(|e| e.signal == EventSignal::WheelTorqueNm)
        {
            uses_wheel_torque = true;
        }
        if let Some(csv) = &spec.input_csv {
            if spec.event.iter().any(|e| e.signal.signal().is_some()) {
                return bad("give either [[event]] signal entries or input_csv, not both".into());
            }
            let path = match base_dir {
                Some(d) => d.join(csv),
                None => Path::new(csv).to_path_buf(),
            };
            let table =
                Table::read_path(&path).map_err(|e| ScenarioError(format!("input_csv: {e:#}")))?;
            let t = table
                .column("t_s")
                .map_err(|e| ScenarioError(format!("input_csv: {e}")))?;
            table
                .check_time_axis("t_s")
                .map_err(|e| ScenarioError(format!("input_csv: {e}")))?;
            let mut any = false;
            for sig in Signal::ALL {
                if let Ok(col) = table.column(sig.as_str()) {
                    any = true;
                    for (row, v) in col.iter().enumerate() {
                        check_value(sig, *v).map_err(|m| {
                            ScenarioError(format!(
                                "{}: line {}: {}: {m}",
                                path.display(),
                                row + 2,
                                sig.as_str()
                            ))
                        })?;
                    }
                    signals[sig as usize] = Pwl {
                        points: t.iter().copied().zip(col.iter().copied()).collect(),
                    };
                    if sig == Signal::WheelTorqueNm {
                        uses_wheel_torque = true;
                    }
                }
            }
            if !any {
                return bad(format!(
                    "{}: no input column (expected any of pedal_pct, wheel_torque_nm, brake_torque_nm, grade_pct)",
                    path.display()
                ));
            }
        }
        let drive = if uses_wheel_torque {
            Signal::WheelTorqueNm
        } else {
            Signal::PedalPct
        };
        let drive_events = change_points(&signals[drive as usize]);
        let mut faults = Vec::new();
        for (i, f) in spec.fault.iter().enumerate() {
            let f = crate::faults::Fault::from_spec(i, f).map_err(ScenarioError)?;
            if f.t_s >= spec.duration_s {
                return bad(format!(
                    "fault[{i}].t_s = {} is not before the end of the scenario ({} s)",
                    f.t_s, spec.duration_s
                ));
            }
            faults.push(f);
        }
        Ok(Scenario {
            name: spec.name.clone(),
            duration_s: spec.duration_s,
            initial_speed_mps: spec.initial_speed_mps,
            initial_gear: spec.initial_gear,
            signals,
            uses_wheel_torque,
            drive_events,
            faults,
            transitions,
            shift_map: spec.shift_map.clone(),
        })
    }

    /// Whether the scenario asks the driveline to change mode, gear or start the engine (then
    /// it runs on the switchable plant).
    pub fn has_transitions(&self) -> bool {
        !self.transitions.is_empty() || self.shift_map.is_some()
    }

    /// The vehicle `params` with the scenario's initial gear engaged; an error names a gear
    /// the AMT does not have.
    pub fn vehicle(&self, params: &plant::Params) -> Result<plant::Params, ScenarioError> {
        let mut p = params.clone();
        if let Some(g) = self.initial_gear {
            if g as usize > p.gear_ratios.len() {
                return Err(ScenarioError(format!(
                    "initial_gear = {g}: the AMT has {} gears",
                    p.gear_ratios.len()
                )));
            }
            p.gear = g;
        }
        Ok(p)
    }

    /// Value of `sig` at `t`.
    pub fn at(&self, sig: Signal, t: f64) -> f64 {
        self.signals[sig as usize].at(t)
    }

    /// The first tip-in `(start, end of its window)` and the first tip-out after it.
    pub fn tip_windows(&self) -> (Option<Window>, Option<Window>) {
        let window = |i: usize| {
            let t0 = self.drive_events[i].0;
            let t1 = self
                .drive_events
                .get(i + 1)
                .map(|e| e.0)
                .unwrap_or(self.duration_s);
            (t0, t1)
        };
        let tin = self.drive_events.iter().position(|e| e.1 > 0);
        let tout = tin.and_then(|i| {
            self.drive_events[i + 1..]
                .iter()
                .position(|e| e.1 < 0)
                .map(|j| i + 1 + j)
        });
        (tin.map(window), tout.map(window))
    }
}

fn check_value(sig: Signal, v: f64) -> Result<(), String> {
    if !v.is_finite() {
        return Err(format!("must be finite (got {v})"));
    }
    match sig {
        Signal::PedalPct if !(0.0..=100.0).contains(&v) => {
            Err(format!("pedal must be within 0..=100 % (got {v})"))
        }
        Signal::BrakeTorqueNm if v < 0.0 => Err(format!("brake torque must be >= 0 (got {v})")),
        Signal::GradePct if v.abs() > 100.0 => {
            Err(format!("grade must be within -100..=100 % (got {v})"))
        }
        _ => Ok(()),
    }
}

/// Where a piecewise-linear signal starts to rise (+1) or fall (-1), merging consecutive segments
/// of the same direction (a CSV ramp is one event).
fn change_points(p: &Pwl) -> Vec<(f64, i8)> {
    let mut out: Vec<(f64, i8)> = Vec::new();
    let mut dir_now = 0i8;
    for w in p.points.windows(2) {
        let dv = w[1].1 - w[0].1;
        let d = if dv > 1e-9 {
            1
        } else if dv < -1e-9 {
            -1
        } else {
            0
        };
        if d != 0 && d != dir_now {
            out.push((w[0].0, d));
        }
        if d != 0 || w[1].0 > w[0].0 {
            dir_now = d;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_has_tip_in_and_tip_out() {
        let s = Scenario::default_scenario();
        let (tin, tout) = s.tip_windows();
        assert_eq!(tin, Some((1.0, 6.0)));
        assert_eq!(tout, Some((6.0, 9.0)));
        assert_eq!(s.at(Signal::PedalPct, 0.999), 0.0);
        assert_eq!(s.at(Signal::PedalPct, 1.0), 40.0);
        assert_eq!(s.at(Signal::PedalPct, 6.0), 0.0);
    }

    #[test]
    fn requests_become_transitions_in_time_order() {
        let s = Scenario::from_toml_str(
            "duration_s = 5\n\
             [[event]]\nt_s = 3\nsignal = \"mode_request\"\nmode = \"cs-parallel\"\n\
             [[event]]\nt_s = 1\nsignal = \"gear_request\"\nvalue = 3\n\
             [[event]]\nt_s = 2\nsignal = \"engine_start\"\n\
             [[event]]\nt_s = 0.5\nsignal = \"pedal_pct\"\nvalue = 20\n",
            None,
        )
        .unwrap();
        assert!(s.has_transitions());
        let r: Vec<_> = s.transitions.iter().map(|t| (t.t_s, t.request)).collect();
        assert_eq!(
            r,
            vec![
                (1.0, plant::Request::Gear(3)),
                (2.0, plant::Request::EngineStart),
                (3.0, plant::Request::Mode(plant::Mode::CsParallel)),
            ]
        );
        assert_eq!(s.at(Signal::PedalPct, 1.0), 20.0);
        assert!(!Scenario::default_scenario().has_transitions());
    }

    #[test]
    fn a_shift_map_is_checked_and_picks_one_gear_up_or_down() {
        let base = "duration_s = 3\n[shift_map]\npedal_pct = [0.0, 100.0]\n";
        let s = Scenario::from_toml_str(
            &format!("{base}upshift_speed_mps = [[4.0, 8.0], [9.0, 14.0]]\ndownshift_speed_mps = [[2.0, 5.0], [6.0, 10.0]]\n"),
            None,
        )
        .unwrap();
        assert!(
            s.has_transitions(),
            "a shift map runs on the switchable plant"
        );
        let m = s.shift_map.as_ref().unwrap();
        assert_eq!(m.gear_for(1, 3.0, 0.0), 1);
        assert_eq!(m.gear_for(1, 4.5, 0.0), 2);
        assert_eq!(m.gear_for(1, 4.5, 50.0), 1, "6 m/s at half pedal");
        assert_eq!(m.gear_for(2, 5.0, 0.0), 2, "hysteresis: between the lines");
        assert_eq!(m.gear_for(2, 1.5, 0.0), 1);
        assert_eq!(
            m.gear_for(3, 20.0, 0.0),
            3,
            "no row above the last gear of the map"
        );
        assert_eq!(m.gear_for(3, 5.0, 0.0), 2);
        for (rows, key) in [
            (
                "upshift_speed_mps = [[4.0, 8.0]]\ndownshift_speed_mps = [[5.0, 5.0]]",
                "not above",
            ),
            (
                "upshift_speed_mps = [[4.0]]\ndownshift_speed_mps = [[2.0]]",
                "upshift_speed_mps[0]",
            ),
            (
                "upshift_speed_mps = [[4.0, 8.0]]\ndownshift_speed_mps = []",
                "same number of rows",
            ),
            (
                "upshift_speed_mps = [[4.0, 8.0]]\ndownshift_speed_mps = [[2.0, 5.0]]\nhysteresis = 1",
                "hysteresis",
            ),
        ] {
            let e = Scenario::from_toml_str(&format!("{base}{rows}\n"), None).unwrap_err();
            assert!(e.0.contains(key), "{rows}: {e}");
        }
        let e = Scenario::from_toml_str(
            "duration_s = 3\n[shift_map]\npedal_pct = [50.0, 10.0]\nupshift_speed_mps = [[4.0, 8.0]]\ndownshift_speed_mps = [[2.0, 5.0]]\n",
            None,
        )
        .unwrap_err();
        assert!(e.0.contains("strictly increasing"), "{e}");
    }

    #[test]
    fn ramp_interpolates() {
        let s = Scenario::from_toml_str(
            "duration_s = 3\n[[event]]\nt_s = 1\nsignal = \"wheel_torque_nm\"\nvalue = 100\nramp_s = 0.5\n",
            None,
        )
        .unwrap();
        assert!(s.uses_wheel_torque);
        assert_eq!(s.at(Signal::WheelTorqueNm, 1.25), 50.0);
        assert_eq!(s.at(Signal::WheelTorqueNm, 2.0), 100.0);
        assert_eq!(s.drive_events, vec![(1.0, 1)]);
    }

    #[test]
    fn bad_inputs_name_the_key() {
        let e = Scenario::from_toml_str(
            "duration_s = 3\n[[event]]\nt_s = 1\nsignal = \"pedal_pct\"\nvalue = 120\n",
            None,
        )
        .unwrap_err();
        assert!(e.0.contains("event[0].value"), "{e}");
        let e = Scenario::from_toml_str("duration_s = 3\nbogus = 1\n", None).unwrap_err();
        assert!(e.0.contains("bogus"), "{e}");
        let e = Scenario::from_toml_str(
            "duration_s = 3\n[[event]]\nt_s = 1\nsignal = \"throttle\"\nvalue = 1\n",
            None,
        )
        .unwrap_err();
        assert!(e.0.contains("throttle"), "{e}");
        for (ev, key) in [
            ("signal = \"mode_request\"", "mode_request takes mode"),
            ("signal = \"mode_request\"\nmode = \"sport\"", "sport"),
            (
                "signal = \"gear_request\"\nvalue = 2.5",
                "gear_request takes value",
            ),
            (
                "signal = \"gear_request\"\nvalue = 9",
                "gear_request takes value",
            ),
            (
                "signal = \"engine_start\"\nvalue = 1",
                "engine_start takes no value",
            ),
            ("signal = \"pedal_pct\"", "event[0].value: missing"),
            (
                "signal = \"pedal_pct\"\nvalue = 1\nmode = \"cd\"",
                "only a mode_request",
            ),
            ("signal = \"engine_start\"\nramp_s = 1", "does not ramp"),
            ("signal = \"pedal_pct\"\nvalue = 1\n[x]", "x"),
        ] {
            let e = Scenario::from_toml_str(
                &format!("duration_s = 3\n[[event]]\nt_s = 1\n{ev}\n"),
                None,
            )
            .unwrap_err();
            assert!(e.0.contains(key), "{ev}: {e}");
        }
        let e = Scenario::from_toml_str("duration_s = 3\ninitial_gear = 3\n", None).unwrap_err();
        assert!(e.0.contains("initial_gear is for runs with"), "{e}");
        let e = Scenario::from_toml_str("duration_s = 3\ninitial_gear = 0\n", None).unwrap_err();
        assert!(e.0.contains("initial_gear must be within"), "{e}");
        let e = Scenario::from_toml_str("duration_s = -1\n", None).unwrap_err();
        assert!(e.0.contains("duration_s"), "{e}");
        let e = Scenario::from_toml_str("duration_s = 1e9\n", None).unwrap_err();
        assert!(e.0.contains("duration_s") && e.0.contains("86400"), "{e}");
    }
}
