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

/// One event of a scenario file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventSpec {
    /// Start time, s.
    pub t_s: f64,
    /// Which signal.
    pub signal: Signal,
    /// Target value, in the signal's unit.
    pub value: f64,
    /// Ramp duration, s (0: step).
    #[serde(default)]
    pub ramp_s: f64,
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
    /// Events.
    #[serde(default)]
    pub event: Vec<EventSpec>,
    /// CSV time series instead of (or in addition to) events.
    pub input_csv: Option<String>,
    /// Injected faults ([`crate::faults`]).
    #[serde(default)]
    pub fault: Vec<crate::faults::FaultSpec>,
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
    /// One signal per [`Signal::ALL`] entry.
    pub signals: [Pwl; 4],
    /// Whether any wheel-torque event or column exists (then the pedal map is bypassed).
    pub uses_wheel_torque: bool,
    /// Times at which the drive request (pedal or wheel torque) starts to change, with the
    /// direction of the change (+1 tip-in, -1 tip-out).
    pub drive_events: Vec<(f64, i8)>,
    /// Injected faults, in file order.
    pub faults: Vec<crate::faults::Fault>,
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
        let mut signals: [Pwl; 4] = Default::default();
        let mut uses_wheel_torque = false;
        let mut events: Vec<(usize, &EventSpec)> = spec.event.iter().enumerate().collect();
        for (i, e) in &events {
            let k = format!("event[{i}]");
            if !(e.t_s.is_finite() && e.t_s >= 0.0) {
                return bad(format!("{k}.t_s must be >= 0 (got {})", e.t_s));
            }
            if !(e.ramp_s.is_finite() && e.ramp_s >= 0.0) {
                return bad(format!("{k}.ramp_s must be >= 0 (got {})", e.ramp_s));
            }
            check_value(e.signal, e.value).map_err(|m| ScenarioError(format!("{k}.value: {m}")))?;
        }
        events.sort_by(|a, b| a.1.t_s.total_cmp(&b.1.t_s));
        for sig in Signal::ALL {
            let mut pts: Vec<(f64, f64)> = vec![(0.0, 0.0)];
            for (i, e) in events.iter().filter(|(_, e)| e.signal == sig) {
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
                pts.push((e.t_s + e.ramp_s, e.value));
            }
            signals[sig as usize] = Pwl { points: pts };
        }
        if spec.event.iter().any(|e| e.signal == Signal::WheelTorqueNm) {
            uses_wheel_torque = true;
        }
        if let Some(csv) = &spec.input_csv {
            if !spec.event.is_empty() {
                return bad("give either [[event]] entries or input_csv, not both".into());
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
            signals,
            uses_wheel_torque,
            drive_events,
            faults,
        })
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
        let e = Scenario::from_toml_str("duration_s = -1\n", None).unwrap_err();
        assert!(e.0.contains("duration_s"), "{e}");
        let e = Scenario::from_toml_str("duration_s = 1e9\n", None).unwrap_err();
        assert!(e.0.contains("duration_s") && e.0.contains("86400"), "{e}");
    }
}
