//! The run plan: everything a HIL run is, written once by `bench-server` into the run's
//! directory (`plan.json`) and read by every process (`--plan FILE`). No child parses flag
//! strings: a plan that deserializes is a plan the child can run.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::latency::Hop;

/// How a HIL run is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Timing {
    /// Deterministic, as fast as possible, bit-identical to `simulate`.
    Lockstep,
    /// 1 kHz on absolute deadlines.
    Realtime,
}

impl Timing {
    /// The name on the command line and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Timing::Lockstep => "lockstep",
            Timing::Realtime => "realtime",
        }
    }
}

/// What the realtime plant does when a period's deadline passed before the loop reached it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case", tag = "policy")]
pub enum OverrunPolicy {
    /// Missed periods are counted, not executed.
    Skip,
    /// Missed periods are executed back to back until on time again.
    CatchUp,
    /// The run fails at the `after`-th overrun.
    Halt {
        /// Overruns tolerated before the run fails (>= 1).
        after: u64,
    },
}

impl std::str::FromStr for OverrunPolicy {
    type Err = String;
    /// `skip`, `catch-up` or `halt:N` (the command line's spelling).
    fn from_str(s: &str) -> Result<OverrunPolicy, String> {
        match s {
            "skip" => Ok(OverrunPolicy::Skip),
            "catch-up" => Ok(OverrunPolicy::CatchUp),
            _ => match s.strip_prefix("halt:").map(str::parse::<u64>) {
                Some(Ok(n)) if n >= 1 => Ok(OverrunPolicy::Halt { after: n }),
                _ => Err(format!(
                    "expected skip, catch-up or halt:N with N >= 1 (got {s:?})"
                )),
            },
        }
    }
}

impl std::fmt::Display for OverrunPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OverrunPolicy::Skip => f.write_str("skip"),
            OverrunPolicy::CatchUp => f.write_str("catch-up"),
            OverrunPolicy::Halt { after } => write!(f, "halt:{after}"),
        }
    }
}

/// Who answers the plant's states.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "source")]
// A controller's configuration inline (a few hundred bytes): a value built once per run,
// not in a loop, where a box would only add an indirection.
#[allow(clippy::large_enum_variant)]
pub enum CommandSource {
    /// The controller process, running this controller.
    Process {
        /// The controller's kind and configuration.
        spec: controller::ControllerSpec,
    },
    /// The controller process, running a controller FMU.
    Fmu {
        /// The FMU and its mapping.
        fmu: hil_fmu::FmuSpec,
    },
    /// A controller process the user starts, over the documented shared-memory ABI
    /// (`docs/abi.md`): the bench waits for it.
    External,
    /// An external ECU on a CAN bus, through the io-bridge process.
    Ecu {
        /// The bus spec (`slcan-pty:LINK`, `udp://...`, ...).
        bus: String,
    },
}

/// The CAN side of a run (the io-bridge process), when there is one.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CanPlan {
    /// The ECU's bus (ECU-in-the-loop).
    pub ecu: Option<String>,
    /// A pedal's bus (replaces the scenario's pedal).
    pub pedal: Option<String>,
    /// DBC (default: the bench's embedded one).
    pub dbc: Option<PathBuf>,
    /// Signal mapping TOML (default: embedded).
    pub mapping: Option<PathBuf>,
    /// Every frame in and out goes to this candump log.
    pub record: PathBuf,
}

/// Which core each process is pinned to (None: not pinned).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct CorePlan {
    /// The plant.
    pub plant: Option<usize>,
    /// The controller.
    pub controller: Option<usize>,
    /// The recorder.
    pub recorder: Option<usize>,
    /// The io-bridge.
    pub bridge: Option<usize>,
}

impl CorePlan {
    /// The bench's layout for a machine with `cpus` CPUs: plant on core 0, controller on core 1;
    /// the recorder on core 2 where there is one, else beside the plant (which sleeps most of
    /// each period; the recorder runs SCHED_OTHER, so the SCHED_FIFO plant always preempts it);
    /// the io-bridge on core 2, else on core 1 (it blocks in poll, so it shares the core with the
    /// controller or an external ECU, never with the plant, which spins while it waits for an
    /// answer).
    pub fn for_cpus(cpus: usize) -> CorePlan {
        if cpus < 2 {
            return CorePlan::default();
        }
        let third = if cpus >= 3 { 2 } else { 0 };
        CorePlan {
            plant: Some(0),
            controller: Some(1),
            recorder: Some(third),
            bridge: Some(if cpus >= 3 { 2 } else { 1 }),
        }
    }
}

/// An external ECU silent this long (no torque request in time) ends the run, by default: its link
/// is dead.
pub const ECU_SILENCE_MS: u64 = 100;

/// Missing commands in a row before the safe state (zero torque), by default.
pub const DEFAULT_SAFE_AFTER_STEPS: u64 = 20;
/// The default ramp back from the safe state, Nm per step (5 Nm per ms) per machine.
pub const DEFAULT_RAMP_NM_PER_STEP: f64 = 5.0;

/// SCHED_FIFO priorities of the realtime processes.
pub const PLANT_PRIORITY: u8 = 80;
/// The controller's priority: just below the plant's.
pub const CONTROLLER_PRIORITY: u8 = 79;
/// The io-bridge's priority (the CAN path of an ECU-in-the-loop run): below the controller's.
pub const BRIDGE_PRIORITY: u8 = 78;
/// A virtual ECU's priority: below the bridge's.
pub const ECU_PRIORITY: u8 = 70;
/// The kernel's tty workers during a realtime run on a tty bus ([`crate::rt::TtyWorkers`]):
/// below the plant, the controller and the bridge, above a virtual ECU (measured beside
/// `stress-ng --cpu 2`, 9 s ECU runs over `slcan-pty:`: CAN round trip p99 173-185 µs at 75,
/// 248-254 µs at 50; late commands 4-7 and 4-11 of 9000).
pub const TTY_WORKERS_PRIORITY: u8 = 75;

/// Whether a bus moves its bytes through a tty (an SLCAN adapter, or the bench's pty).
pub fn is_tty_bus(bus: &str) -> bool {
    bus.starts_with("slcan:") || bus.starts_with("slcan-pty:")
}

/// Everything a run is.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunPlan {
    /// Scopes the shared-memory services (unique per run).
    pub run_id: String,
    /// Operating mode.
    pub mode: plant::Mode,
    /// Timing.
    pub timing: Timing,
    /// Realtime overrun policy.
    pub overrun: OverrunPolicy,
    /// Consecutive late commands before the plant requests zero torque (safe state).
    pub safe_after_steps: u64,
    /// Leaving the safe state, the applied torque ramps to the command at this rate per
    /// machine, Nm per step (1 ms).
    pub ramp_nm_per_step: f64,
    /// Realtime: wake this many µs before each deadline and spin to it (0: sleep to it).
    pub spin_us: u64,
    /// Watchdog: a command missing this long ends the run, ms.
    pub timeout_ms: u64,
    /// An external ECU silent this long ends the run (a dead link), ms.
    pub ecu_silence_ms: u64,
    /// Realtime: the controller wakes this long before the next state is due, µs.
    pub controller_lead_us: u64,
    /// Steps of the run (duration x 1 kHz).
    pub steps: u64,
    /// The scenario's duration replaced by this, s (inputs hold their last value).
    pub duration_s: Option<f64>,
    /// Parameter TOML (None: embedded).
    pub params: Option<PathBuf>,
    /// Scenario TOML (None: embedded).
    pub scenario: Option<PathBuf>,
    /// Who answers the states.
    pub commands: CommandSource,
    /// A plant FMU in the plant process instead of the bench's plant.
    pub plant_fmu: Option<hil_fmu::FmuSpec>,
    /// How long the plant waits for whoever answers its states to connect, ms (an external
    /// controller is started by the user: longer).
    pub peer_wait_ms: u64,
    /// The internal signals the commands carry, by name, in order (trace columns).
    pub signals: Vec<String>,
    /// The trace's columns, in order.
    pub trace_columns: Vec<String>,
    /// The io-bridge's buses, if any.
    pub can: Option<CanPlan>,
    /// The supervisor holds the kernel's tty workers at this SCHED_FIFO priority for the run
    /// (a realtime run on a tty bus; None: left alone), so the bridge can run SCHED_FIFO too.
    pub tty_workers_fifo: Option<u8>,
    /// Core of each process.
    pub cores: CorePlan,
    /// The run's directory (every file of the run goes here).
    pub out: PathBuf,
    /// The supervising `bench-server`'s pid: every process dies with it.
    pub supervisor_pid: u32,
    /// The plant publishes progress samples (someone shows a progress bar); off, it publishes
    /// none, so a benchmark or a `--json` run pays nothing for them.
    pub progress: bool,
}

/// A plan that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("run plan {path}: {why}")]
pub struct PlanError {
    /// The file.
    pub path: String,
    /// What is wrong.
    pub why: String,
}

impl RunPlan {
    /// The plan file's name in the run directory.
    pub const FILE: &'static str = "plan.json";

    /// Reads a plan file.
    pub fn read(path: &Path) -> Result<RunPlan, PlanError> {
        let e = |why: String| PlanError {
            path: path.display().to_string(),
            why,
        };
        let text = std::fs::read_to_string(path).map_err(|x| e(x.to_string()))?;
        serde_json::from_str(&text).map_err(|x| e(x.to_string()))
    }

    /// Writes it atomically into `self.out`; returns the path.
    pub fn write(&self) -> std::io::Result<PathBuf> {
        let path = self.out.join(Self::FILE);
        crate::files::write_atomic(&path, serde_json::to_string_pretty(self)?.as_bytes())?;
        Ok(path)
    }

    /// Whether the plant waits for the real clock.
    pub fn realtime(&self) -> bool {
        self.timing == Timing::Realtime
    }

    /// Who answers the plant, for messages: "the controller" or "the ECU on BUS".
    pub fn answerer(&self) -> String {
        match self.ecu() {
            Some(bus) => format!("the ECU on {bus}"),
            None => "the controller".into(),
        }
    }

    /// How long the plant goes without an answer before the run fails: the watchdog, or for an
    /// external ECU its link's silence limit (default [`ECU_SILENCE_MS`]: a dead link is a death).
    pub fn watchdog(&self) -> std::time::Duration {
        std::time::Duration::from_millis(match self.ecu() {
            Some(_) => self.timeout_ms.min(self.ecu_silence_ms),
            None => self.timeout_ms,
        })
    }

    /// Whether an external ECU answers the states (its bus).
    pub fn ecu(&self) -> Option<&str> {
        match &self.commands {
            CommandSource::Ecu { bus } => Some(bus),
            CommandSource::Process { .. } | CommandSource::Fmu { .. } | CommandSource::External => {
                None
            }
        }
    }

    /// Whether the plant takes its pedal from a live driver input (io-bridge with a pedal bus).
    pub fn live_driver(&self) -> bool {
        self.can.as_ref().is_some_and(|c| c.pedal.is_some())
    }

    /// The hops this run measures.
    pub fn hops(&self) -> Vec<Hop> {
        Hop::ALL
            .into_iter()
            .filter(|h| h.exists_in(self.realtime(), self.ecu().is_some()))
            .collect()
    }

    /// The loop period, ns.
    pub fn period_ns(&self) -> u64 {
        (crate::DT_S * 1e9).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrun_policy_parses_and_prints_the_same() {
        for s in ["skip", "catch-up", "halt:3"] {
            let p: OverrunPolicy = s.parse().unwrap();
            assert_eq!(p.to_string(), s);
        }
        for bad in ["halt:0", "halt:", "halt:x", "Skip", ""] {
            assert!(bad.parse::<OverrunPolicy>().is_err(), "{bad}");
        }
    }

    #[test]
    fn core_plan_keeps_the_bridge_off_the_plant_core() {
        let two = CorePlan::for_cpus(2);
        assert_eq!(
            (two.plant, two.controller, two.bridge),
            (Some(0), Some(1), Some(1))
        );
        let four = CorePlan::for_cpus(4);
        assert_eq!((four.recorder, four.bridge), (Some(2), Some(2)));
        assert_eq!(CorePlan::for_cpus(1).plant, None);
    }
}
