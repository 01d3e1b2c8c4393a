//! The run report: one struct, built from the processes' typed summaries, that `report.json`
//! and `run --json` serialize and the text table renders. Its JSON Schema
//! (`bench-server schema`, generated from these types) is published as
//! `docs/report.schema.json`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use hil_runtime::latency::{Hop, Percentiles};
use hil_runtime::plan::{CommandSource, OverrunPolicy, RunPlan, Timing};
use hil_runtime::summary::{BridgeSummary, Memory};

use crate::budget::Verdict;
use crate::doctor::Doctor;
use crate::hil::Outcome;
use crate::metrics::TipMetrics;

/// Who commanded the machines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case", tag = "source")]
pub enum CommandedBy {
    /// The controller process, with a controller of this kind.
    Controller {
        /// `paper`, `uncontrolled`, `pi`, ...
        kind: String,
    },
    /// An external ECU on a CAN bus.
    Ecu {
        /// The bus.
        bus: String,
    },
    /// A controller FMU in the controller process.
    Fmu {
        /// The `.fmu` file.
        path: String,
    },
    /// A controller process the user started (`docs/abi.md`).
    External,
}

/// Samples lost, per stream; each lost sample counted once.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SamplesLost {
    /// Commands missing at the plant.
    pub commands: u64,
    /// States missing at the controller (or at the io-bridge, ECU-in-the-loop).
    pub states: u64,
    /// Trace rows the plant sent that the trace does not hold.
    pub trace_rows: u64,
    /// Live driver inputs missing at the plant.
    pub driver_inputs: u64,
    /// The sum.
    pub total: u64,
}

impl SamplesLost {
    fn new(commands: u64, states: u64, trace_rows: u64, driver_inputs: u64) -> SamplesLost {
        SamplesLost {
            commands,
            states,
            trace_rows,
            driver_inputs,
            total: commands + states + trace_rows + driver_inputs,
        }
    }
}

/// The run's timing counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TimingReport {
    /// Lockstep or realtime.
    pub mode: Timing,
    /// Steps integrated.
    pub steps: u64,
    /// Rows in the trace on disk.
    pub rows: u64,
    /// Rows the plant produced (lockstep: steps + 1, the final sample; realtime: steps).
    pub plant_rows: u64,
    /// Periods of the run (realtime).
    pub periods: Option<u64>,
    /// Periods whose deadline passed before the loop reached them.
    pub deadline_misses: u64,
    /// Overrun events.
    pub overruns: u64,
    /// The overrun policy (realtime).
    pub overrun_policy: Option<OverrunPolicy>,
    /// Commands not back in time (the last one was held).
    pub late_commands: u64,
    /// Steps at zero torque because the commands stopped.
    pub safe_state_steps: u64,
    /// Late commands outside injected command-path faults (and their tails): what the
    /// `late_commands` and `late_commands_pct` budgets limit.
    pub late_commands_outside_faults: u64,
    /// Safe-state steps outside injected faults: what the `safe_state_steps` budget limits.
    pub safe_state_steps_outside_faults: u64,
    /// Answers to an earlier step (ignored).
    pub stale_commands: u64,
    /// Samples lost.
    pub samples_lost: SamplesLost,
    /// CAN frames the bench's buses lost (a peer that did not take them, a full receive queue,
    /// cannelloni packets missing, a closed channel; not the injected CAN faults): what the
    /// `can_frames_dropped` budget limits.
    pub can_frames_dropped: u64,
    /// The realtime setup is not what it should be.
    pub degraded: bool,
    /// Why.
    pub degraded_reasons: Vec<String>,
}

/// The counts a budget can limit.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Late commands.
    pub late_commands: u64,
    /// Safe-state steps.
    pub safe_state_steps: u64,
    /// Samples lost (total).
    pub samples_lost: u64,
    /// CAN frames the buses lost.
    pub can_frames_dropped: u64,
    /// Steps executed (the base of the percentages).
    pub steps: u64,
}

/// A count a budget can limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Count {
    /// Deadline misses.
    DeadlineMisses,
    /// Late commands.
    LateCommands,
    /// Late commands, % of the steps executed.
    LateCommandsPct,
    /// Safe-state steps.
    SafeStateSteps,
    /// Samples lost (total).
    SamplesLost,
    /// CAN frames the buses lost.
    CanFramesDropped,
}

impl Count {
    /// Every count, with its budget name.
    pub const ALL: [(Count, &'static str); 6] = [
        (Count::DeadlineMisses, "deadline_misses"),
        (Count::LateCommands, "late_commands"),
        (Count::LateCommandsPct, "late_commands_pct"),
        (Count::SafeStateSteps, "safe_state_steps"),
        (Count::SamplesLost, "samples_lost"),
        (Count::CanFramesDropped, "can_frames_dropped"),
    ];
}

impl Counts {
    /// The value of a count.
    pub fn get(&self, c: Count) -> f64 {
        match c {
            Count::DeadlineMisses => self.deadline_misses as f64,
            Count::LateCommands => self.late_commands as f64,
            Count::LateCommandsPct => {
                // To 0.001 %: a figure to read, not 0.30000000000000004.
                let pct = 100.0 * self.late_commands as f64 / self.steps.max(1) as f64;
                (pct * 1000.0).round() / 1000.0
            }
            Count::SafeStateSteps => self.safe_state_steps as f64,
            Count::SamplesLost => self.samples_lost as f64,
            Count::CanFramesDropped => self.can_frames_dropped as f64,
        }
    }
}

/// Why a run failed its verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// A process died, failed or wrote no summary.
    ProcessFailed,
    /// Stopped by SIGINT/SIGTERM before its end.
    Interrupted,
    /// A sample of some stream was lost.
    SamplesLost,
    /// The trace on disk misses rows (a crash, a full disk).
    TraceIncomplete,
    /// The external ECU never answered a step in time (silent, or each answer late).
    EcuSilent,
    /// The external ECU states another mode or vehicle configuration than the run's, or none.
    EcuMismatch,
    /// An enforced budget failed (latencies, deadline misses, late commands, the safe state).
    Budget,
}

impl FailureKind {
    /// The run's data cannot be trusted (as opposed to a run that was recorded whole and missed
    /// its timing limits).
    pub fn invalidates(self) -> bool {
        !matches!(self, FailureKind::Budget)
    }
}

/// One reason a run failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Failure {
    /// What kind of failure.
    pub kind: FailureKind,
    /// In words, with the figures.
    pub what: String,
}

/// The verdict of a run: it passes only when nothing failed.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunVerdict {
    /// Nothing failed.
    pub pass: bool,
    /// The run's data cannot be trusted (a failure other than a budget).
    pub invalid: bool,
    /// `bench-server run`'s exit code: 0 pass, 3 budgets failed (timing), 4 invalid run.
    pub exit_code: u8,
    /// Every failure.
    pub failures: Vec<Failure>,
}

/// Exit code of a run that was recorded whole but failed an enforced budget.
pub const EXIT_BUDGET: u8 = 3;
/// Exit code of a run whose data cannot be trusted.
pub const EXIT_INVALID: u8 = 4;

impl RunVerdict {
    /// The verdict of a report whose budgets are judged.
    pub fn of(r: &RunReport) -> RunVerdict {
        let mut f = Vec::new();
        let mut fail = |kind, what: String| f.push(Failure { kind, what });
        for p in &r.failures {
            let why = match &r.plant_error {
                // Unless the plant's own last word (its stderr) already says it.
                Some(e) if p.starts_with("the plant process") && !p.contains(e.as_str()) => {
                    format!(": {e}")
                }
                _ => String::new(),
            };
            fail(FailureKind::ProcessFailed, format!("{p}{why}"));
        }
        if r.interrupted {
            fail(
                FailureKind::Interrupted,
                format!(
                    "interrupted: stopped by a signal after {} steps (trace and report flushed)",
                    r.steps
                ),
            );
        }
        let l = &r.timing.samples_lost;
        if l.total > 0 {
            fail(
                FailureKind::SamplesLost,
                format!(
                    "{} samples lost (commands {}, states {}, trace rows {}, driver inputs {})",
                    l.total, l.commands, l.states, l.trace_rows, l.driver_inputs
                ),
            );
        }
        if !r.trace_complete {
            let why = r
                .trace_error
                .as_deref()
                .map(|e| format!(" ({e})"))
                .unwrap_or_default();
            let expected = (r.duration_s / r.dt_s).round() as u64;
            fail(
                FailureKind::TraceIncomplete,
                if r.timing.rows < r.timing.plant_rows {
                    format!(
                        "the trace holds {} rows of the {} the plant produced{why}",
                        r.timing.rows, r.timing.plant_rows
                    )
                } else {
                    format!(
                        "the run ended early: the trace holds the {} rows the plant produced, {} steps of {expected}{why}",
                        r.timing.rows, r.steps
                    )
                },
            );
        }
        if let (CommandedBy::Ecu { bus }, Some(can)) = (&r.commanded_by, &r.can) {
            let answered = can
                .bridge
                .as_ref()
                .map_or(0, |b| b.counters.commands_published);
            if let Some(b) = &can.bridge
                && let Some(want) = b.expected_identity
            {
                let mode = |i: u64| {
                    plant::Mode::ALL
                        .get(i as usize)
                        .map_or(format!("mode index {i}"), |m| m.to_string())
                };
                match b.ecu_identity {
                    None if answered > 0 => fail(
                        FailureKind::EcuMismatch,
                        format!(
                            "the ECU on {bus} never stated its mode and configuration (EcuIdentity)"
                        ),
                    ),
                    Some(got) if got != want => fail(
                        FailureKind::EcuMismatch,
                        format!(
                            "the ECU on {bus} states it is designed for {} with parameters {:08x}; this run is {} with {:08x}",
                            mode(got.mode),
                            got.config_hash,
                            mode(want.mode),
                            want.config_hash
                        ),
                    ),
                    _ => {}
                }
            }
            if answered == 0 {
                let late = can
                    .bridge
                    .as_ref()
                    .map_or(0, |b| b.counters.stale_torque_requests);
                fail(
                    FailureKind::EcuSilent,
                    match late {
                        0 => format!(
                            "the ECU on {bus} never answered ({} steps, no torque request for any)",
                            r.steps
                        ),
                        n => format!(
                            "the ECU on {bus} never answered in time ({} steps; its {n} torque requests each came after its step's answer time, or for another step)",
                            r.steps
                        ),
                    },
                );
            }
        }
        for b in r.budgets.iter().filter(|b| b.enforced && !b.pass) {
            fail(
                FailureKind::Budget,
                match b.value {
                    Some(v) => format!("{} = {v} > {}", b.name, b.limit),
                    None => format!("{}: not measured by this run", b.name),
                },
            );
        }
        let invalid = f.iter().any(|x| x.kind.invalidates());
        RunVerdict {
            pass: f.is_empty(),
            invalid,
            exit_code: match (f.is_empty(), invalid) {
                (true, _) => 0,
                (false, false) => EXIT_BUDGET,
                (false, true) => EXIT_INVALID,
            },
            failures: f,
        }
    }
}

impl TimingReport {
    /// The counts budgets limit.
    pub fn counts(&self) -> Counts {
        // Injected faults are the test, not the bench's failure: the budgets count what is
        // outside them.
        Counts {
            deadline_misses: self.deadline_misses,
            late_commands: self.late_commands_outside_faults,
            safe_state_steps: self.safe_state_steps_outside_faults,
            samples_lost: self.samples_lost.total,
            can_frames_dropped: self.can_frames_dropped,
            steps: self.steps,
        }
    }
}

/// Memory of each process.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MemoryReport {
    /// The plant.
    pub plant: Option<Memory>,
    /// The controller.
    pub controller: Option<Memory>,
    /// The recorder's peak RSS, KiB.
    pub recorder_peak_rss_kib: Option<u64>,
}

/// The CAN side of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CanReport {
    /// The ECU's bus.
    pub ecu: Option<String>,
    /// The pedal's bus.
    pub pedal: Option<String>,
    /// The candump log of every frame.
    pub log: PathBuf,
    /// The bridge's summary.
    pub bridge: Option<BridgeSummary>,
}

/// The report of one `bench-server run`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunReport {
    /// Always `run`.
    pub command: String,
    /// Operating mode.
    pub mode: plant::Mode,
    /// Who commanded the machines.
    pub commanded_by: CommandedBy,
    /// The scenario's name.
    pub scenario: String,
    /// Duration, s.
    pub duration_s: f64,
    /// Scopes the shared-memory services.
    pub run_id: String,
    /// The step, s.
    pub dt_s: f64,
    /// Steps integrated.
    pub steps: u64,
    /// Tip-in metrics, from the trace on disk (None: no tip-in in the scenario, or no trace).
    pub tip_in: Option<TipMetrics>,
    /// Tip-out metrics.
    pub tip_out: Option<TipMetrics>,
    /// Each gear shift, mode switch and engine start of the trace, rated (empty without).
    pub transitions: Vec<crate::transitions::TransitionMetrics>,
    /// SHA-256 of the trace file.
    pub trace_sha256: Option<String>,
    /// The trace file.
    pub trace_csv: Option<PathBuf>,
    /// Every row of the run is in the trace.
    pub trace_complete: bool,
    /// Why the trace is incomplete (the recorder's word).
    pub trace_error: Option<String>,
    /// Stopped by SIGINT/SIGTERM.
    pub interrupted: bool,
    /// Timing counters.
    pub timing: TimingReport,
    /// Latency percentiles per hop, ns (realtime).
    pub latency: BTreeMap<Hop, Percentiles>,
    /// Memory per process.
    pub memory: MemoryReport,
    /// The CAN side (None without a bus).
    pub can: Option<CanReport>,
    /// The kernel's tty workers raised for a realtime run on a tty bus.
    pub tty_workers: Option<hil_runtime::summary::TtyWorkersSummary>,
    /// Process failures, one line each.
    pub failures: Vec<String>,
    /// The injected faults of the scenario.
    pub faults: Vec<hil_runtime::faults::Fault>,
    /// What the plant's command gate did (held, safe state, ramp back, faulted commands).
    pub commands: Option<hil_runtime::summary::CommandCounts>,
    /// States the controller lost to an injected stall (not counted in `samples_lost`).
    pub states_lost_in_faults: u64,
    /// Why the plant stopped early.
    pub plant_error: Option<String>,
    /// The host, as `doctor` sees it.
    pub host: Doctor,
    /// Budget verdicts.
    pub budgets: Vec<Verdict>,
    /// The run's verdict: every failure, and the exit code.
    pub verdict: RunVerdict,
    /// Whether a failing budget fails the run.
    pub budgets_enforced: bool,
    /// The latency plot.
    pub latency_png: Option<PathBuf>,
    /// The trace plot.
    pub trace_png: Option<PathBuf>,
    /// What could not be done and did not change the verdict (a figure not written).
    pub warnings: Vec<String>,
}

/// The tip metrics of the trace the recorder wrote, read back from disk.
type TraceMetrics = (
    Option<TipMetrics>,
    Option<TipMetrics>,
    Vec<crate::transitions::TransitionMetrics>,
);

fn trace_metrics(o: &Outcome, scenario: &hil_runtime::scenario::Scenario) -> TraceMetrics {
    let Some(rec) = &o.recorder else {
        return (None, None, Vec::new());
    };
    let Ok(t) = hil_runtime::trace::Table::read_path(&rec.trace_csv) else {
        return (None, None, Vec::new());
    };
    let (tip_in, tip_out) = match (t.column("t_s"), t.column("accel_mps2")) {
        (Ok(ts), Ok(a)) if ts.len() >= 3 => crate::offline::tip_pair_checked(
            scenario,
            ts,
            a,
            t.column("command_state").ok(),
            t.column("faults").ok(),
        ),
        _ => (None, None),
    };
    (tip_in, tip_out, crate::transitions::transitions(&t))
}

impl RunReport {
    /// Merges the processes' summaries (budgets are judged afterwards).
    pub fn new(o: &Outcome, scenario: &hil_runtime::scenario::Scenario, host: Doctor) -> RunReport {
        Self::build(o, scenario, host, true)
    }

    /// The report without the tip metrics (they read the whole trace back from disk): for the
    /// benchmarks, which judge counts and timing only.
    pub fn without_metrics(
        o: &Outcome,
        scenario: &hil_runtime::scenario::Scenario,
        host: Doctor,
    ) -> RunReport {
        Self::build(o, scenario, host, false)
    }

    fn build(
        o: &Outcome,
        scenario: &hil_runtime::scenario::Scenario,
        host: Doctor,
        metrics: bool,
    ) -> RunReport {
        let plan: &RunPlan = &o.plan;
        let p = o.plant.as_ref();
        let rec = o.recorder.as_ref();
        let rt = p.and_then(|p| p.timing.as_ref());
        let mut latency = BTreeMap::new();
        for l in [
            p.map(|p| &p.latency),
            o.controller.as_ref().map(|c| &c.latency),
            o.bridge.as_ref().map(|b| &b.latency),
        ]
        .into_iter()
        .flatten()
        {
            latency.extend(l.iter().map(|(h, v)| (*h, *v)));
        }
        let trace_rows_lost = match (p, rec) {
            (Some(p), Some(r)) => p.rows_sent.saturating_sub(r.rows),
            _ => 0,
        };
        let states_lost = o.controller.as_ref().map_or(0, |c| {
            c.states_lost - c.states_lost_in_faults.min(c.states_lost)
        }) + o.bridge.as_ref().map_or(0, |b| b.states_lost);
        let lost = SamplesLost::new(
            p.map_or(0, |p| p.commands_lost),
            states_lost,
            trace_rows_lost,
            p.map_or(0, |p| p.driver_inputs_lost),
        );
        let mut degraded_reasons: Vec<String> =
            p.map(|p| p.degraded_reasons.clone()).unwrap_or_default();
        if let Some(c) = &o.controller {
            degraded_reasons.extend(
                c.degraded_reasons
                    .iter()
                    .map(|d| format!("controller: {d}")),
            );
        }
        if let Some(b) = &o.bridge {
            degraded_reasons.extend(b.degraded_reasons.iter().map(|d| format!("io-bridge: {d}")));
        }

        let (tip_in, tip_out, transitions) = if metrics {
            trace_metrics(o, scenario)
        } else {
            (None, None, Vec::new())
        };
        RunReport {
            command: "run".into(),
            mode: plan.mode,
            commanded_by: match &plan.commands {
                CommandSource::Process { spec } => CommandedBy::Controller {
                    kind: spec.kind().into(),
                },
                CommandSource::Ecu { bus } => CommandedBy::Ecu { bus: bus.clone() },
                CommandSource::Fmu { fmu } => CommandedBy::Fmu {
                    path: fmu.path.display().to_string(),
                },
                CommandSource::External => CommandedBy::External,
            },
            scenario: scenario.name.clone(),
            duration_s: scenario.duration_s,
            run_id: plan.run_id.clone(),
            dt_s: hil_runtime::DT_S,
            steps: p.map_or(0, |p| p.steps),
            tip_in,
            tip_out,
            transitions,
            trace_sha256: rec.map(|r| r.trace_sha256.clone()),
            trace_csv: rec.map(|r| r.trace_csv.clone()),
            trace_complete: rec.is_some_and(|r| r.complete) && trace_rows_lost == 0,
            trace_error: match rec {
                None => Some("the recorder wrote no summary".into()),
                Some(r) => r.error.clone(),
            },
            // A plant stopped by bench-server (after another process failed) was not
            // interrupted; one that got a signal from elsewhere was.
            interrupted: o.interrupted
                || (p.is_some_and(|p| p.interrupted) && o.failures.is_empty()),
            timing: TimingReport {
                mode: plan.timing,
                steps: p.map_or(0, |p| p.steps),
                rows: rec.map_or(0, |r| r.rows),
                plant_rows: p.map_or(0, |p| p.rows_sent),
                periods: rt.map(|t| t.periods),
                deadline_misses: rt.map_or(0, |t| t.deadline_misses),
                overruns: rt.map_or(0, |t| t.overruns),
                overrun_policy: rt.map(|t| t.overrun_policy),
                late_commands: rt.map_or(0, |t| t.late_commands),
                safe_state_steps: p.map_or(0, |p| p.commands.safe_state_steps),
                late_commands_outside_faults: rt.map_or(0, |t| t.late_commands_outside_faults),
                safe_state_steps_outside_faults: p
                    .map_or(0, |p| p.commands.safe_state_steps_outside_faults),
                stale_commands: p.map_or(0, |p| p.stale_commands),
                samples_lost: lost,
                can_frames_dropped: o.bridge.as_ref().map_or(0, |b| {
                    [b.ecu_bus, b.pedal_bus]
                        .iter()
                        .flatten()
                        .map(|s| s.tx_dropped + s.rx_overrun + s.packets_lost + s.dropped)
                        .sum()
                }),
                degraded: plan.realtime() && !degraded_reasons.is_empty(),
                degraded_reasons,
            },
            latency,
            memory: MemoryReport {
                plant: p.map(|p| p.memory),
                controller: o.controller.as_ref().map(|c| c.memory),
                recorder_peak_rss_kib: rec.and_then(|r| r.peak_rss_kib),
            },
            can: plan.can.as_ref().map(|c| CanReport {
                ecu: c.ecu.clone(),
                pedal: c.pedal.clone(),
                log: c.record.clone(),
                bridge: o.bridge.clone(),
            }),
            tty_workers: o.bridge.as_ref().and_then(|b| b.tty_workers.clone()),
            failures: o.failures.clone(),
            faults: scenario.faults.clone(),
            commands: p.map(|p| p.commands),
            states_lost_in_faults: o.controller.as_ref().map_or(0, |c| c.states_lost_in_faults),
            plant_error: p.and_then(|p| p.error.clone()),
            host,
            budgets: Vec::new(),
            verdict: RunVerdict::default(),
            budgets_enforced: false,
            latency_png: None,
            trace_png: None,
            warnings: Vec::new(),
        }
    }

    /// The JSON Schema of `report.json`.
    pub fn schema() -> schemars::Schema {
        schemars::schema_for!(RunReport)
    }
}
