//! `compare --transitions`: each transition type run three times on the same vehicle: by the
//! vehicle's control unit alone ("uncontrolled": the front's torque simply goes out and comes
//! back, the pedal times the full-pedal torque), coordinated (the REM fills what the front does
//! not deliver, from the clutch's torque while it slips, and the closing clutch's slip follows
//! its engagement profile: [`plant::TcuConfig::rem_fill`]), and coordinated under the paper's
//! controller designed per mode and gear ([`controller::Scheduled`]: its pedal map, feedforward,
//! observer and PD switching with the driveline), side by side, with the targets.
//!
//! The cases are the scenarios of `examples/scenarios/` (embedded), each in its start mode.
//! Targets, on the coordinated run and on the controlled one: a shift's peak-to-peak
//! acceleration at least 3x smaller than the uncontrolled one's; a series → parallel switch at
//! constant pedal with peak-to-peak acceleration ≤ 0.3 m/s² and no lock-up jerk above 2 m/s³;
//! every run within the machines' torque limits (no request clamped by more than
//! [`CLAMP_TOLERANCE_NM`]).

use plant::{Mode, Params};

use crate::offline::{self, Drive, RunSpec};
use crate::transitions::{TransitionKind, TransitionMetrics};

/// A request clamped by the plant's limits by less than this is within them, Nm.
pub const CLAMP_TOLERANCE_NM: f64 = 1e-6;

/// The embedded cases: name, start mode, scenario TOML.
pub const CASES: [(&str, Mode, &str); 5] = [
    (
        "shift-2-3",
        Mode::ChargeDepleting,
        include_str!("../../examples/scenarios/shift-2-3.toml"),
    ),
    (
        "series-to-parallel",
        Mode::CsSeries,
        include_str!("../../examples/scenarios/series-to-parallel.toml"),
    ),
    (
        "engine-start",
        Mode::ChargeDepleting,
        include_str!("../../examples/scenarios/engine-start.toml"),
    ),
    (
        "parallel-to-cd",
        Mode::CsParallel,
        include_str!("../../examples/scenarios/parallel-to-cd.toml"),
    ),
    (
        "parallel-to-series",
        Mode::CsParallel,
        include_str!("../../examples/scenarios/parallel-to-series.toml"),
    ),
];

/// The transition each case asks for: its targets are chosen by it, and a run whose transition
/// is another one (one that did not complete: a clutch that never locked) fails, not passes
/// for want of targets.
pub fn expected_kind(case: &str) -> Option<TransitionKind> {
    Some(match case {
        "shift-2-3" => TransitionKind::Shift {
            from_gear: 2,
            to_gear: 3,
        },
        "series-to-parallel" => TransitionKind::ModeSwitch {
            from: Mode::CsSeries,
            to: Mode::CsParallel,
        },
        "engine-start" => TransitionKind::ModeSwitch {
            from: Mode::ChargeDepleting,
            to: Mode::CsParallel,
        },
        "parallel-to-cd" => TransitionKind::ModeSwitch {
            from: Mode::CsParallel,
            to: Mode::ChargeDepleting,
        },
        "parallel-to-series" => TransitionKind::ModeSwitch {
            from: Mode::CsParallel,
            to: Mode::CsSeries,
        },
        _ => return None,
    })
}

/// One target of a case.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TransitionTarget {
    /// What is asked.
    pub what: String,
    /// The limit.
    pub limit: f64,
    /// The value reached.
    pub value: f64,
    /// Whether it is met.
    pub pass: bool,
    /// Whether it decides the verdict: the controlled run's targets do (the targets
    /// are the controller's); the coordinated run's are reported beside them.
    pub binding: bool,
}

/// One run of a case.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CaseRun {
    /// Its transition (the case's first).
    pub transition: Option<TransitionMetrics>,
    /// Largest amount by which the plant clamped a torque request, Nm.
    pub clamped_nm: f64,
    /// SHA-256 of its trace.
    pub trace_sha256: String,
}

/// A case, uncontrolled and coordinated.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CaseComparison {
    /// Its name.
    pub case: String,
    /// The mode it starts in.
    pub mode: Mode,
    /// The control unit alone.
    pub uncontrolled: CaseRun,
    /// With the REM's fill.
    pub coordinated: CaseRun,
    /// Coordinated, under the paper's controller (designed per mode and gear).
    pub controlled: CaseRun,
    /// The targets that apply to it (on the coordinated and the controlled run).
    pub targets: Vec<TransitionTarget>,
}

/// Both runs of a case, with their traces (for figures).
pub struct CasePair {
    /// The comparison.
    pub comparison: CaseComparison,
    /// The uncontrolled run.
    pub uncontrolled: offline::Run,
    /// The coordinated run.
    pub coordinated: offline::Run,
    /// The controlled run.
    pub controlled: offline::Run,
}

/// Largest amount by which a torque request of a run's `trace` lay outside its machine's limits at the
/// machine's speed, Nm: what the plant clamped. Measured on the request against the limits,
/// not against the applied torque, which a real actuator's lag and rate limit keep behind any
/// request within the limits.
fn clamped(trace: &hil_runtime::trace::Table, params: &Params, mode: Mode) -> f64 {
    let mut worst: f64 = 0.0;
    let topo = plant::Topology::switchable(params, mode);
    // An engine that does not run drags whatever it is asked (the trace says when; the
    // column is the state at the row, and the engine stops or fires within a step).
    let running = trace.column("ice_running").ok();
    for s in plant::Source::ALL {
        let m = s.as_str();
        let (Ok(req), Ok(w)) = (
            trace.column(&format!("torque_req_{m}_nm")),
            trace.column(&format!("speed_{m}_rad_s")),
        ) else {
            continue;
        };
        // The last row's torques are not applied (no step follows).
        for k in 0..req.len().saturating_sub(1) {
            if s == plant::Source::Ice && running.is_some_and(|on| on[k] == 0.0 || on[k + 1] == 0.0)
            {
                continue;
            }
            let (lo, hi) = topo.limits()[s].bounds(w[k]);
            worst = worst.max(req[k] - hi).max(lo - req[k]);
        }
    }
    worst
}

/// Runs case `name` (one of [`CASES`]) on `params`, uncontrolled and coordinated.
pub fn run_case(params: &Params, name: &str) -> anyhow::Result<CasePair> {
    let (_, mode, toml) = CASES
        .iter()
        .find(|c| c.0 == name)
        .ok_or_else(|| anyhow::anyhow!("no transition case {name:?}"))?;
    let scenario = hil_runtime::scenario::Scenario::from_toml_str(toml, None)
        .map_err(|e| anyhow::anyhow!("case {name}: {e}"))?;
    let run = |fill: bool, spec: controller::ControllerSpec| -> anyhow::Result<offline::Run> {
        let mut p = params.clone();
        p.tcu.rem_fill = fill;
        Ok(offline::run(&RunSpec {
            params: p,
            mode: *mode,
            scenario: scenario.clone(),
            drive: Drive::Scenario(spec),
        })?)
    };
    let off = run(false, controller::ControllerSpec::Uncontrolled {})?;
    let on = run(true, controller::ControllerSpec::Uncontrolled {})?;
    let paper = run(true, controller::ControllerSpec::default())?;
    let case_run = |r: &offline::Run| CaseRun {
        transition: r.transitions.first().cloned(),
        clamped_nm: clamped(&r.trace, params, *mode),
        trace_sha256: r.trace_sha256.clone(),
    };
    let (u, c, k) = (case_run(&off), case_run(&on), case_run(&paper));
    let expected = expected_kind(name);
    let mut targets = targets_of("coordinated", expected, &u, &c, false);
    targets.extend(targets_of("controlled", expected, &u, &k, true));
    Ok(CasePair {
        comparison: CaseComparison {
            case: name.to_string(),
            mode: *mode,
            uncontrolled: u,
            coordinated: c,
            controlled: k,
            targets,
        },
        uncontrolled: off,
        coordinated: on,
        controlled: paper,
    })
}

/// The targets of run `c` (called `which`) against the uncontrolled run `u`.
fn targets_of(
    which: &str,
    expected: Option<TransitionKind>,
    u: &CaseRun,
    c: &CaseRun,
    binding: bool,
) -> Vec<TransitionTarget> {
    let mut targets = Vec::new();
    let got = c.transition.as_ref().map(|t| t.kind);
    if let Some(e) = expected {
        let ok = got == Some(e);
        targets.push(TransitionTarget {
            what: format!(
                "{which}: runs without the transition asked for, {} (at most)",
                e.label()
            ),
            limit: 0.0,
            value: f64::from(u8::from(!ok)),
            pass: ok,
            binding,
        });
    }
    let pp = |r: &CaseRun| {
        r.transition
            .as_ref()
            .map_or(f64::NAN, |t| t.peak_to_peak_mps2)
    };
    let kind = expected.or(got);
    match kind {
        Some(crate::transitions::TransitionKind::Shift { .. }) => {
            let ratio = pp(u) / pp(c);
            targets.push(TransitionTarget {
                what: format!("{which}: peak-to-peak acceleration, uncontrolled / {which} (x)"),
                limit: 3.0,
                value: ratio,
                pass: ratio >= 3.0,
                binding,
            });
        }
        Some(crate::transitions::TransitionKind::ModeSwitch {
            from: Mode::CsSeries,
            to: Mode::CsParallel,
        }) => {
            targets.push(TransitionTarget {
                what: format!("{which}: peak-to-peak acceleration, m/s2 (at most)"),
                limit: 0.3,
                value: pp(c),
                pass: pp(c) <= 0.3,
                binding,
            });
            let j = c
                .transition
                .as_ref()
                .and_then(|t| t.lockup_jerk_mps3)
                .unwrap_or(f64::NAN);
            targets.push(TransitionTarget {
                what: format!("{which}: lock-up jerk, m/s3 (at most)"),
                limit: 2.0,
                value: j,
                pass: j <= 2.0,
                binding,
            });
        }
        _ => {}
    }
    if c.transition.is_none() {
        targets.push(TransitionTarget {
            what: format!("{which}: a transition in the run"),
            limit: 1.0,
            value: 0.0,
            pass: false,
            binding,
        });
    }
    targets.push(TransitionTarget {
        what: format!("{which}: torque requests clamped by the machines' limits, Nm (at most)"),
        limit: CLAMP_TOLERANCE_NM,
        value: c.clamped_nm,
        pass: c.clamped_nm <= CLAMP_TOLERANCE_NM,
        binding,
    });
    targets
}

/// One target over the robustness grid: its worst value and where.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct WorstTarget {
    /// What is asked.
    pub what: String,
    /// The limit.
    pub limit: f64,
    /// The worst value over the grid.
    pub worst: f64,
    /// Its factors (stiffness, damping, inertia, mass).
    pub worst_factors: [f64; 4],
    /// Grid cells that failed it.
    pub failed_cells: usize,
    /// Whether it decides the verdict ([`TransitionTarget::binding`]).
    pub binding: bool,
}

/// A case over the grid of `compare --robustness` (stiffness, damping, inertia, mass at
/// 1 - spread, 1, 1 + spread: 81 vehicles), each vehicle both ways.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CaseRobustness {
    /// The case.
    pub case: String,
    /// Vehicles run.
    pub cells: usize,
    /// Cells whose coordinated or controlled run had no transition (it did not happen or did
    /// not finish).
    pub cells_without_transition: usize,
    /// Each target of the case, at its worst.
    pub targets: Vec<WorstTarget>,
    /// Every cell met every binding target.
    pub pass: bool,
}

/// Runs case `name` on the ±`spread` grid around `params`, `jobs` cells at once (the result
/// does not depend on it: the cells are judged in grid order).
pub fn robustness(
    params: &Params,
    name: &str,
    spread: f64,
    jobs: usize,
) -> anyhow::Result<CaseRobustness> {
    let levels = [1.0 - spread, 1.0, 1.0 + spread];
    let mut grid = Vec::new();
    for &ks in &levels {
        for &kd in &levels {
            for &kj in &levels {
                for &km in &levels {
                    grid.push([ks, kd, kj, km]);
                }
            }
        }
    }
    let runs = crate::compare::par_map(
        &grid,
        jobs,
        &|&[ks, kd, kj, km]| {
            let p = crate::compare::perturb(params, ks, kd, kj, km);
            anyhow::Ok(run_case(&p, name)?.comparison)
        },
        &mut |_, _| {},
    )?;
    let mut targets: Vec<WorstTarget> = Vec::new();
    let (mut cells, mut missing) = (0, 0);
    for (&[ks, kd, kj, km], c) in grid.iter().zip(runs) {
        cells += 1;
        if c.coordinated.transition.is_none() || c.controlled.transition.is_none() {
            missing += 1;
        }
        for t in &c.targets {
            let at_least = t.what.contains("(x)");
            let worse = |a: f64, b: f64| if at_least { a < b } else { a > b };
            let w = match targets.iter_mut().find(|w| w.what == t.what) {
                Some(w) => w,
                None => {
                    targets.push(WorstTarget {
                        what: t.what.clone(),
                        limit: t.limit,
                        worst: t.value,
                        worst_factors: [ks, kd, kj, km],
                        failed_cells: 0,
                        binding: t.binding,
                    });
                    targets.last_mut().expect("pushed")
                }
            };
            // NaN (a metric that could not be taken) is the worst of all.
            if t.value.is_nan() || worse(t.value, w.worst) {
                w.worst = t.value;
                w.worst_factors = [ks, kd, kj, km];
            }
            if !t.pass {
                w.failed_cells += 1;
            }
        }
    }
    let pass = missing == 0 && targets.iter().all(|t| !t.binding || t.failed_cells == 0);
    Ok(CaseRobustness {
        case: name.to_string(),
        cells,
        cells_without_transition: missing,
        targets,
        pass,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clamp is the request beyond the machine's limit at its speed (a request put 25 Nm
    /// above it is clamped by 25 Nm), and a real actuator's lag behind a request within the
    /// limit is none (the applied torque differs from the request by far more).
    #[test]
    fn a_request_beyond_the_limit_is_clamped_and_a_lag_is_not() {
        let (p, mode) = (Params::paper(), Mode::ChargeDepleting);
        let c = run_case(&p, "shift-2-3").unwrap();
        let mut t = c.coordinated.trace.clone();
        assert_eq!(clamped(&t, &p, mode), 0.0);
        let i = t
            .names
            .iter()
            .position(|n| n == "torque_req_rem_nm")
            .unwrap();
        let w = t.column("speed_rem_rad_s").unwrap()[2500];
        let (_, hi) = plant::Topology::switchable(&p, mode).limits()[plant::Source::Rem].bounds(w);
        t.cols[i][2500] = hi + 25.0;
        assert!((clamped(&t, &p, mode) - 25.0).abs() < 1e-9);
        let real = p.with_typical_actuators();
        let r = run_case(&real, "shift-2-3").unwrap();
        let t = &r.coordinated.trace;
        assert_eq!(clamped(t, &real, mode), 0.0);
        let (req, got) = (
            t.column("torque_req_rem_nm").unwrap(),
            t.column("torque_rem_nm").unwrap(),
        );
        let behind = req
            .iter()
            .zip(got)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(behind > 10.0, "{behind}");
    }

    #[test]
    fn a_run_without_the_transition_asked_for_fails_its_case() {
        let run = |transition| CaseRun {
            transition,
            clamped_nm: 0.0,
            trace_sha256: String::new(),
        };
        let expected = expected_kind("series-to-parallel");
        assert!(expected.is_some());
        // A clutch that never locked: no transition found, or one of another kind.
        for got in [None, Some(TransitionKind::EngineStart)] {
            let c = run(got.map(|kind| TransitionMetrics {
                kind,
                t_start_s: 2.0,
                t_end_s: 4.0,
                duration_s: 2.0,
                accel_before_mps2: 1.0,
                torque_interruption_mps2: 0.0,
                torque_interruption_pct: None,
                peak_to_peak_mps2: 0.01,
                jerk_peak_to_peak_mps3: 0.1,
                lockups: 0,
                lockup_jerk_mps3: None,
                slip_energy_j: 0.0,
                kick_mps2: None,
                jerk_mps2: None,
            }));
            let t = targets_of("controlled", expected, &run(None), &c, true);
            assert!(
                t.iter()
                    .any(|t| t.what.contains("without the transition") && !t.pass),
                "{t:?}"
            );
            // ... and the case's own targets are still asked (not skipped for want of a kind).
            assert!(t.iter().any(|t| t.what.contains("lock-up jerk")), "{t:?}");
        }
        assert_eq!(expected_kind("no-such-case"), None);
    }
}
