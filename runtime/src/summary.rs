//! What each process of a run reports: one serde struct per process, written atomically to
//! `<name>.summary.json` in the run directory and read back as that type by `bench-server`
//! ([`read_summary`]). A summary that is missing or does not parse is an error that names the
//! process, never a default.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::latency::{Hop, Percentiles};
use crate::plan::OverrunPolicy;

/// Latency percentiles per hop, ns.
pub type Latencies = BTreeMap<Hop, Percentiles>;

/// Allocations of a loop after its warm-up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SteadyState {
    /// First step counted.
    pub from_step: u64,
    /// Last step counted.
    pub to_step: u64,
    /// Allocations in between (all).
    pub allocations: u64,
    /// Per step (all).
    pub allocations_per_step: f64,
    /// Per step inside iceoryx2's `loan_uninit` (upstream eclipse-iceoryx/iceoryx2#101).
    pub in_iceoryx2_loan_per_step: f64,
    /// Per step in the bench's own code (must be 0).
    pub own_allocations_per_step: f64,
}

/// Memory figures of a process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Memory {
    /// Peak resident set size, KiB.
    pub peak_rss_kib: Option<u64>,
    /// Steady-state allocations (None: the loop ran too short, or the process has no counter).
    pub steady_state: Option<SteadyState>,
}

/// The realtime plant's timing counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantTiming {
    /// Periods of the run (duration x 1 kHz).
    pub periods: u64,
    /// Periods executed.
    pub executed_periods: u64,
    /// Periods whose deadline passed before the loop reached them.
    pub deadline_misses: u64,
    /// Overrun events: one per stall, however many late periods it made (a step starting more
    /// than half a period late begins one; the late steps right after it continue it).
    pub overruns: u64,
    /// The policy.
    pub overrun_policy: OverrunPolicy,
    /// Events in `overruns.csv`.
    pub overruns_logged: u64,
    /// Events beyond the log's capacity (counted, not logged).
    pub overruns_not_logged: u64,
    /// Commands not back half a period after the deadline (the last one was held).
    pub late_commands: u64,
    /// Of which outside an injected command-path fault and its tail.
    pub late_commands_outside_faults: u64,
}

/// What the plant's command gate did ([`crate::gate`]), in steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CommandCounts {
    /// The last command held (the step's came late, was dropped, or the controller stalled).
    pub held_steps: u64,
    /// Zero torque: no command for `safe_after_steps` in a row.
    pub safe_state_steps: u64,
    /// Of which outside an injected command-path fault and its tail (the bench's, not the
    /// fault's, doing).
    pub safe_state_steps_outside_faults: u64,
    /// Ramping back to the command after the safe state.
    pub ramp_steps: u64,
    /// Commands dropped by an injected fault.
    pub dropped_by_fault: u64,
    /// Steps whose command an injected fault delayed.
    pub delayed_by_fault: u64,
}

impl From<crate::gate::GateCounts> for CommandCounts {
    fn from(g: crate::gate::GateCounts) -> CommandCounts {
        CommandCounts {
            held_steps: g.held,
            safe_state_steps: g.safe,
            safe_state_steps_outside_faults: g.safe_unexplained,
            ramp_steps: g.ramping,
            dropped_by_fault: g.dropped,
            delayed_by_fault: g.delayed,
        }
    }
}

/// The plant process's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantSummary {
    /// Trace rows produced.
    pub rows: u64,
    /// Steps integrated.
    pub steps: u64,
    /// What the command gate did.
    pub commands: CommandCounts,
    /// Steps that took the sub-stepped path (backlash events).
    pub substepped_steps: u64,
    /// Trace rows handed to shared memory.
    pub rows_sent: u64,
    /// Commands missing from the received sequence.
    pub commands_lost: u64,
    /// Live driver inputs missing from the received sequence.
    pub driver_inputs_lost: u64,
    /// Answers to an earlier step (ignored).
    pub stale_commands: u64,
    /// The loop's wall time, first state to last command, s.
    pub loop_s: f64,
    /// Pinned to its core.
    pub pinned: Option<bool>,
    /// Stopped by SIGINT/SIGTERM.
    pub interrupted: bool,
    /// The signal that stopped it (0: none).
    pub stop_signal: i32,
    /// Realtime counters (None in lockstep).
    pub timing: Option<PlantTiming>,
    /// Why the realtime setup is not what it should be (no SCHED_FIFO, not pinned, ...).
    pub degraded_reasons: Vec<String>,
    /// Latency per hop (realtime).
    pub latency: Latencies,
    /// Memory.
    pub memory: Memory,
    /// Why the run failed (watchdog, overrun policy, shared memory).
    pub error: Option<String>,
}

/// The controller process's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ControllerSummary {
    /// The controller's kind.
    pub kind: String,
    /// Why it stopped answering (a controller FMU's failed call or non-finite output): the run
    /// fails with it.
    pub failure: Option<String>,
    /// States answered "no command" after the failure.
    pub states_unanswered: u64,
    /// States answered.
    pub states: u64,
    /// States missing from the received sequence.
    pub states_lost: u64,
    /// Of which lost to an injected controller stall (its buffer overflowed while it slept).
    pub states_lost_in_faults: u64,
    /// States not answered because an injected stall covered them (lockstep).
    pub states_stalled: u64,
    /// Pinned to its core.
    pub pinned: Option<bool>,
    /// Why the realtime setup is not what it should be.
    pub degraded_reasons: Vec<String>,
    /// Latency per hop (realtime).
    pub latency: Latencies,
    /// Stopped by SIGINT/SIGTERM.
    pub stopped_by_signal: bool,
    /// Memory.
    pub memory: Memory,
}

/// The recorder process's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RecorderSummary {
    /// The trace file.
    pub trace_csv: PathBuf,
    /// SHA-256 of its bytes.
    pub trace_sha256: String,
    /// Rows written.
    pub rows: u64,
    /// Rows missing from the received sequence.
    pub rows_lost: u64,
    /// Rows of the wrong width (ignored).
    pub wrong_width_rows: u64,
    /// The plant ended the run normally and no row is missing.
    pub complete: bool,
    /// The plant's end-of-run row arrived.
    pub ended_by_plant: bool,
    /// That row said the run failed.
    pub aborted: bool,
    /// Pinned to its core.
    pub pinned: Option<bool>,
    /// Why the recorder could not lower its priority.
    pub nice_error: Option<String>,
    /// Peak RSS, KiB.
    pub peak_rss_kib: Option<u64>,
    /// Why the trace is incomplete.
    pub error: Option<String>,
}

/// The io-bridge's counters.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BridgeCounters {
    /// Plant states seen.
    pub states: u64,
    /// State frames sent to the ECU.
    pub state_frames_out: u64,
    /// Torque request frames from the ECU.
    pub torque_requests: u64,
    /// Commands published to the plant.
    pub commands_published: u64,
    /// Torque requests for an earlier step or with a wrong counter.
    pub stale_torque_requests: u64,
    /// Pedal frames.
    pub pedal_frames: u64,
    /// Mode request frames (decoded, counted).
    pub mode_requests: u64,
    /// ECU identity frames.
    pub identity_frames: u64,
    /// Frames that failed to decode.
    pub rejected_frames: u64,
    /// Decoded values outside their range (clamped, flagged).
    pub flagged_values: u64,
    /// Plant values clamped to their signal's range on the way out.
    pub clamped_state_values: u64,
    /// Frames with an id the mapping does not use.
    pub unknown_ids: u64,
    /// Frames a `can_drop` fault dropped (both directions).
    pub fault_dropped_frames: u64,
    /// Frames a `can_corrupt` fault corrupted (both directions).
    pub fault_corrupted_frames: u64,
    /// Lockstep: steps the plant was told have no answer (a CAN fault took it or its state).
    pub no_answer_steps: u64,
}

/// The kernel's tty workers during a run ([`crate::rt::TtyWorkersHold`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TtyWorkersSummary {
    /// The SCHED_FIFO priority given.
    pub fifo_priority: u8,
    /// Threads raised (put back to SCHED_OTHER after the run).
    pub threads: usize,
    /// Why they could not be raised.
    pub error: Option<String>,
}

/// The io-bridge process's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BridgeSummary {
    /// The plant's end of run arrived.
    pub ended_by_plant: bool,
    /// Pinned to its core.
    pub pinned: Option<bool>,
    /// Loop wall time, s.
    pub loop_s: f64,
    /// Frames in and out per second.
    pub frames_per_s: f64,
    /// Counters.
    pub counters: BridgeCounters,
    /// States missing from the received sequence.
    pub states_lost: u64,
    /// The ECU bus's own counters.
    pub ecu_bus: Option<io_bridge::backend::BusStats>,
    /// The pedal bus's own counters.
    pub pedal_bus: Option<io_bridge::backend::BusStats>,
    /// Latency per hop (the CAN round trip).
    pub latency: Latencies,
    /// Its SCHED_FIFO priority (None: SCHED_OTHER).
    pub fifo_priority: Option<u8>,
    /// What the ECU stated it was designed for (the first that differed from the expected one,
    /// else the last); None: it stated nothing.
    pub ecu_identity: Option<io_bridge::mapping::EcuIdentity>,
    /// What it should have stated (None: not checked, the mapping carries no identity).
    pub expected_identity: Option<io_bridge::mapping::EcuIdentity>,
    /// Why its real-time setup is short (a refused call).
    pub degraded_reasons: Vec<String>,
    /// The kernel's tty workers it held real-time (a realtime run on a tty bus).
    pub tty_workers: Option<TtyWorkersSummary>,
}

/// The file a process's summary goes to.
pub fn summary_path(dir: &Path, process: &str) -> PathBuf {
    dir.join(format!("{process}.summary.json"))
}

/// Writes a summary atomically (temporary file, then rename).
pub fn write_summary<T: Serialize>(dir: &Path, process: &str, s: &T) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(s)?;
    crate::files::write_atomic(&summary_path(dir, process), text.as_bytes())
}

/// Writes a summary atomically into the space `reserve` holds (taken at the process's start),
/// so a disk filled meanwhile, by this run or another writer, still gets the summary.
pub fn write_summary_reserved<T: Serialize>(
    reserve: crate::files::Reserve,
    dir: &Path,
    process: &str,
    s: &T,
) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(s)?;
    reserve.write_atomic(&summary_path(dir, process), text.as_bytes())
}

/// A summary that cannot be had.
#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    /// The process wrote none (it died, or failed before its end).
    #[error("the {process} process wrote no summary ({path}): {why}")]
    Missing {
        /// Which process.
        process: String,
        /// Where it should be.
        path: String,
        /// The read error.
        why: String,
    },
    /// It does not parse as the process's summary type.
    #[error("the {process} process's summary {path} is not a valid summary: {why}")]
    Invalid {
        /// Which process.
        process: String,
        /// The file.
        path: String,
        /// The parse error.
        why: String,
    },
}

/// Reads a process's summary as its type.
pub fn read_summary<T: serde::de::DeserializeOwned>(
    dir: &Path,
    process: &str,
) -> Result<T, SummaryError> {
    let path = summary_path(dir, process);
    let text = std::fs::read_to_string(&path).map_err(|e| SummaryError::Missing {
        process: process.into(),
        path: path.display().to_string(),
        why: e.to_string(),
    })?;
    serde_json::from_str(&text).map_err(|e| SummaryError::Invalid {
        process: process.into(),
        path: path.display().to_string(),
        why: e.to_string(),
    })
}
