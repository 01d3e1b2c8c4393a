//! The command line's schema: one struct per subcommand, shared argument groups flattened in.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

use bench_server::metrics::MetricsConfig;
use hil_runtime::plan::{OverrunPolicy, Timing};
use plant::Mode;

#[derive(Parser)]
#[command(
    name = "bench-server",
    version,
    about = "HEV drivability HIL bench (Jauch et al. 2018)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// Operating mode (default: the parameter file's `mode`).
#[derive(Args, Clone, Copy)]
pub struct ModeArg {
    /// Operating mode (default: the parameter file's `mode`).
    #[arg(long, value_parser = parse_mode)]
    pub mode: Option<Mode>,
}

/// `compare --case`: a vehicle of the robustness grid (`KS,KD,KJ,KM[,ACT[,DELAY]]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaseArg {
    /// Stiffness, damping, inertia, mass factors.
    pub factors: [f64; 4],
    /// Factor on the actuators' time constants and delay (absent: 1).
    pub actuator_time_factor: Option<f64>,
    /// The measured acceleration's delay, samples (absent: the parameter file's).
    pub sensor_delay_samples: Option<u32>,
}

fn parse_case(s: &str) -> Result<CaseArg, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if !(4..=6).contains(&parts.len()) {
        return Err(format!(
            "{} values; give KS,KD,KJ,KM (stiffness, damping, inertia, mass factors), then optionally ACT (actuator time factor) and DELAY (samples)",
            parts.len()
        ));
    }
    let names = ["KS", "KD", "KJ", "KM", "ACT"];
    let mut factors = [0.0; 5];
    for (i, p) in parts.iter().take(5).enumerate() {
        let v: f64 = p
            .parse()
            .map_err(|_| format!("{}: `{p}` is not a number", names[i]))?;
        if !(v.is_finite() && v > 0.0) {
            return Err(format!(
                "{}: a factor must be finite and > 0 (got {p})",
                names[i]
            ));
        }
        factors[i] = v;
    }
    let delay = match parts.get(5) {
        Some(p) => Some(
            p.parse::<u32>()
                .map_err(|_| format!("DELAY: `{p}` is not a whole number of samples"))?,
        ),
        None => None,
    };
    Ok(CaseArg {
        factors: [factors[0], factors[1], factors[2], factors[3]],
        actuator_time_factor: (parts.len() > 4).then_some(factors[4]),
        sensor_delay_samples: delay,
    })
}

fn parse_mode(s: &str) -> Result<Mode, String> {
    s.parse().map_err(|e: plant::UnknownMode| e.to_string())
}

/// The parameter file.
#[derive(Args, Clone)]
pub struct ParamsArg {
    /// Parameter TOML (default: embedded Malibu-class PHEV).
    #[arg(long)]
    pub params: Option<PathBuf>,
}

/// `--json`.
#[derive(Args, Clone, Copy)]
pub struct JsonArg {
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The controller in the loop (`--controller`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ControllerArg {
    /// `on`: the controller file's controller (default: the paper's).
    On,
    /// `off`: the uncontrolled vehicle (pass-through).
    Off,
    /// `fmu:PATH`: a co-simulation FMU (FMI 2.0 or 3.0).
    Fmu(PathBuf),
    /// `external`: a process the user starts over the shared-memory ABI (`run` only).
    External,
}

/// The plant (`--plant`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PlantArg {
    /// The bench's plant.
    Native,
    /// A co-simulation FMU.
    Fmu(PathBuf),
}

fn parse_plant(s: &str) -> Result<PlantArg, String> {
    match s {
        "native" => Ok(PlantArg::Native),
        _ => match s.strip_prefix("fmu:") {
            Some(p) if !p.is_empty() => Ok(PlantArg::Fmu(PathBuf::from(p))),
            _ => Err(format!("expected native or fmu:PATH (got {s:?})")),
        },
    }
}

impl RunFiles {
    /// The plant FMU, if the run has one.
    pub fn plant_fmu(&self) -> Result<Option<hil_fmu::FmuSpec>, String> {
        match (&self.plant, &self.plant_mapping) {
            (PlantArg::Native, Some(_)) => {
                Err("--plant-mapping is the mapping of a plant FMU: give --plant fmu:PATH".into())
            }
            (PlantArg::Native, None) => Ok(None),
            (PlantArg::Fmu(p), m) => Ok(Some(hil_fmu::FmuSpec {
                path: p.clone(),
                mapping: m.clone(),
            })),
        }
    }
}

fn parse_controller(s: &str) -> Result<ControllerArg, String> {
    match s {
        "on" => Ok(ControllerArg::On),
        "off" => Ok(ControllerArg::Off),
        "external" => Ok(ControllerArg::External),
        _ => match s.strip_prefix("fmu:") {
            Some(p) if !p.is_empty() => Ok(ControllerArg::Fmu(PathBuf::from(p))),
            _ => Err(format!(
                "expected on, off, fmu:PATH or external (got {s:?})"
            )),
        },
    }
}

/// The input files of a run; each defaults to its embedded version.
#[derive(Args, Clone)]
pub struct RunFiles {
    /// Controller TOML: `kind` (paper, uncontrolled, pi) and its keys (default: embedded paper
    /// controller; `bench-server defaults controller`).
    #[arg(long)]
    pub controller_config: Option<PathBuf>,
    /// Mapping TOML of a controller FMU (`--controller fmu:...`): renamed variables, parameter
    /// start values (default: the bench's variable names, units checked).
    #[arg(long)]
    pub fmu_mapping: Option<PathBuf>,
    /// The plant: `native` (the bench's) or `fmu:PATH`, a co-simulation FMU (FMI 2.0/3.0)
    /// stepped at 1 ms; `--params`/`--mode` still give the uncontrolled split and the limits.
    #[arg(long, value_parser = parse_plant, default_value = "native")]
    pub plant: PlantArg,
    /// Mapping TOML of a plant FMU (`--plant fmu:...`).
    #[arg(long)]
    pub plant_mapping: Option<PathBuf>,
    /// Scenario TOML (default: embedded tip-in at 1 s, tip-out at 6 s, end at 9 s).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    #[command(flatten)]
    pub params: ParamsArg,
    #[command(flatten)]
    pub mode: ModeArg,
}

/// The timing flags of `run`.
#[derive(Args, Clone)]
pub struct TimingArgs {
    /// `realtime`: 1 kHz on absolute deadlines, SCHED_FIFO and mlockall when permitted;
    /// `lockstep`: deterministic, as fast as possible, bit-identical to `simulate`.
    #[arg(long, value_parser = parse_timing, default_value = "realtime")]
    pub timing: Timing,
    /// Run this long instead of the scenario's duration_s, s (inputs hold their last value).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Realtime overrun policy: skip (missed periods are counted, not executed), catch-up
    /// (executed back to back), halt:N (fail at the N-th overrun).
    #[arg(long, default_value = "skip")]
    pub overrun: OverrunPolicy,
    /// Consecutive late commands before the plant requests zero torque (safe state).
    #[arg(long, default_value_t = hil_runtime::plan::DEFAULT_SAFE_AFTER_STEPS)]
    pub safe_after: u64,
    /// Leaving the safe state, the applied torque ramps to the controller's command at this rate
    /// per machine, Nm per ms (bumpless recovery).
    #[arg(long, default_value_t = hil_runtime::plan::DEFAULT_RAMP_NM_PER_STEP)]
    pub ramp_nm_per_ms: f64,
    /// Realtime: wake this many µs before each deadline and spin to it (0: sleep to it).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Watchdog: a command missing this long ends the run, ms.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
    /// An external ECU (--ecu) silent this long ends the run: its link is dead, ms.
    #[arg(long, default_value_t = hil_runtime::plan::ECU_SILENCE_MS)]
    pub ecu_silence_ms: u64,
    /// Realtime on a tty bus (slcan:, slcan-pty:): hold the kernel's tty workers (kworker/u*)
    /// at this SCHED_FIFO priority for the run, restored after (0: leave them alone; the
    /// io-bridge then stays SCHED_OTHER so as not to starve them).
    #[arg(long, default_value_t = hil_runtime::plan::TTY_WORKERS_PRIORITY, value_parser = clap::value_parser!(u8).range(0..=99))]
    pub tty_workers_fifo: u8,
}

fn parse_timing(s: &str) -> Result<Timing, String> {
    match s {
        "lockstep" => Ok(Timing::Lockstep),
        "realtime" => Ok(Timing::Realtime),
        _ => Err(format!("expected lockstep or realtime (got {s:?})")),
    }
}

/// The CAN flags of `run`.
#[derive(Args, Clone)]
pub struct CanArgs {
    /// ECU-in-the-loop: torque requests from an external ECU on this CAN bus replace the
    /// internal controller (socketcan:IFACE, slcan:PATH, slcan-pty:LINK, udp://HOST:PORT).
    #[arg(long)]
    pub ecu: Option<String>,
    /// A pedal on this CAN bus replaces the scenario's pedal.
    #[arg(long)]
    pub pedal: Option<String>,
    /// DBC of the CAN buses (default: the bench's embedded DBC).
    #[arg(long)]
    pub dbc: Option<PathBuf>,
    /// Signal mapping TOML of the CAN buses (default: embedded).
    #[arg(long)]
    pub mapping: Option<PathBuf>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchArg {
    Ipc,
    Lockstep,
    Realtime,
    Memory,
    /// FMU and external controllers against the native ones (needs --fmu).
    Fmu,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum TipArg {
    In,
    Out,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum DefaultsArg {
    Params,
    Scenario,
    Controller,
    Budgets,
    /// The bench's CAN database (the messages of `run --ecu` and `--pedal`).
    Dbc,
    /// The signal mapping of that DBC (which signal carries what; the template for a foreign
    /// ECU's DBC).
    Mapping,
    /// The default parameters as the paper's vehicle: ideal actuators, no measurement chain (the
    /// defaults have issue 14's typical actuators and a noisy, late, quantised sensor chain).
    Paper,
}

#[derive(Subcommand)]
// Parsed once per process: the size of the largest variant costs nothing.
#[allow(clippy::large_enum_variant)]
pub enum Cmd {
    /// Simulate a scenario offline (single process, deterministic) and report its drivability.
    Simulate {
        /// `on`: the controller file's controller; `off`: the uncontrolled vehicle; `fmu:PATH`:
        /// a co-simulation FMU (FMI 2.0/3.0).
        #[arg(long, value_parser = parse_controller, default_value = "on")]
        controller: ControllerArg,
        #[command(flatten)]
        files: RunFiles,
        /// Output directory for trace.csv and report.json; it holds this run's files only (the
        /// previous run's, listed in .simulate-files, are removed first).
        #[arg(long, default_value = "out")]
        out: PathBuf,
        #[command(flatten)]
        json: JsonArg,
    },
    /// Drivability metrics of any trace (columns t_s, accel_mps2).
    Metrics {
        /// Trace CSV.
        #[arg(long)]
        trace: PathBuf,
        /// Time of the input (tip-in or tip-out), s.
        #[arg(long)]
        t0: f64,
        /// End of the evaluation window, s (default: end of trace).
        #[arg(long)]
        t_end: Option<f64>,
        /// Which tip.
        #[arg(long, value_enum, default_value = "in")]
        tip: TipArg,
        /// Smallest oscillation that counts, m/s^2.
        #[arg(long, default_value_t = MetricsConfig::default().prominence_mps2)]
        prominence: f64,
        #[command(flatten)]
        json: JsonArg,
    },
    /// Validate the model against a measured trace: |a|rms (eq. 15), |v|rel (eq. 16), frequencies.
    Validate {
        /// Measured trace: t_s, accel_mps2, optional speed_mps, and torque columns
        /// (torque_ice_nm, torque_fem_nm, torque_rem_nm; optional brake_torque_nm, grade_pct) when
        /// --simulated is not given.
        #[arg(long)]
        measured: PathBuf,
        /// Simulated trace to compare (default: simulate the model driven by the measured torques).
        #[arg(long)]
        simulated: Option<PathBuf>,
        #[command(flatten)]
        mode: ModeArg,
        #[command(flatten)]
        params: ParamsArg,
        #[command(flatten)]
        json: JsonArg,
    },
    /// The linear model (A, B, C, D) and its oscillating modes.
    Model {
        #[command(flatten)]
        mode: ModeArg,
        #[command(flatten)]
        params: ParamsArg,
        #[command(flatten)]
        json: JsonArg,
    },
    /// Run the plant, controller and recorder as separate processes over iceoryx2 shared memory.
    Run {
        /// `on`: the controller file's controller; `off`: the uncontrolled vehicle; `fmu:PATH`:
        /// a co-simulation FMU (FMI 2.0/3.0) in the controller process; `external`: a process
        /// you start over the shared-memory ABI (docs/abi.md), given the --run-id.
        #[arg(long, value_parser = parse_controller, default_value = "on")]
        controller: ControllerArg,
        #[command(flatten)]
        files: RunFiles,
        #[command(flatten)]
        timing: TimingArgs,
        /// The run id, which names the run's shared-memory services (default: a new one); an
        /// external controller opens them by it.
        #[arg(long)]
        run_id: Option<String>,
        /// How long the plant waits for an external controller to connect, s.
        #[arg(long, default_value_t = 60.0)]
        external_wait_s: f64,
        /// Budget TOML, enforced (default: embedded PREEMPT_RT budgets, enforced only on a host
        /// `doctor` finds real-time capable).
        #[arg(long)]
        budgets: Option<PathBuf>,
        #[command(flatten)]
        can: CanArgs,
        /// Output directory for trace.csv, report.json, plan.json, latency/ and overruns.csv.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        #[command(flatten)]
        json: JsonArg,
    },
    /// The host's real-time fitness: kernel, PREEMPT_RT, isolated cores, limits, clocksource.
    Doctor {
        #[command(flatten)]
        json: JsonArg,
    },
    /// Uncontrolled vs controlled per mode: kick, jerk, bump, response time, the controller's
    /// targets.
    #[command(group = clap::ArgGroup::new("cases").args(["robustness", "case"]))]
    Compare {
        /// Also run the robustness grid: stiffness, damping, inertia, mass each at -x, 0, +x.
        #[arg(long)]
        robustness: bool,
        /// Instead of the modes: each transition type (shift, mode switches, engine start), by
        /// the vehicle's control unit alone, coordinated (the REM filling) and coordinated under
        /// the paper's controller, side by side (with --robustness: each case on the grid too).
        #[arg(long)]
        transitions: bool,
        /// Ideal actuators against real ones (the parameter file's, or typical ones if it has
        /// none: plant::actuator's `TYPICAL_*`), side by side, each with its targets and the
        /// torque rates the controller asks for.
        #[arg(long, conflicts_with = "transitions")]
        actuators: bool,
        /// Spread of the robustness grid (fraction).
        #[arg(long, default_value_t = 0.2)]
        spread: f64,
        /// With --robustness: the extended grid (the 81 vehicles times the actuator time
        /// factors x0.5/1/2 and acceleration delays 0-2 samples, the target) or its design point
        /// alone (the 81 at the vehicle's own actuators and delay: ten times faster, for
        /// calibrating; its verdict is that of the 81).
        #[arg(long, value_enum, default_value_t = bench_server::compare::GridExtent::Extended, requires = "robustness", conflicts_with = "transitions")]
        grid: bench_server::compare::GridExtent,
        /// With --robustness: what each case's controller is designed on. `nominal` is the
        /// grid's target; `mass` (the case's mass known: a perfect mass estimate) and `vehicle`
        /// (every factor known) are diagnostics that tell a robustness failure from a limit of
        /// the design, their verdicts reported, not binding.
        #[arg(long, value_enum, default_value_t = bench_server::compare::GridDesign::Nominal, requires = "cases", conflicts_with = "transitions")]
        design_on: bench_server::compare::GridDesign,
        /// Instead of the whole grid: one vehicle of it, stiffness, damping, inertia and mass
        /// factors, then optionally the factor on the actuators' time constants (default 1) and
        /// the acceleration's delay in samples (default: the parameter file's). Its traces
        /// (`trace-MODE-{off,on}-case.csv`), figure (`compare-MODE-case.png`) and verdict
        /// against the grid's targets, beside the modes' comparison.
        #[arg(long, value_name = "KS,KD,KJ,KM[,ACT[,DELAY]]", value_parser = parse_case, conflicts_with_all = ["transitions", "actuators", "seeds"])]
        case: Option<CaseArg>,
        /// Runs at once on the robustness grid and over the seeds (threads; default: the
        /// machine's cores). The results do not depend on it.
        #[arg(long, default_value_t = bench_server::compare::default_jobs())]
        jobs: usize,
        /// With sensor noise (`[sensors] accel_noise_rms_mps2` in the parameter file): compare
        /// each mode with this many noise seeds from the file's `seed` on; every target must hold
        /// on every seed, and the worst seed's runs are the ones reported and drawn. With
        /// --robustness the grid too: each seed's grid run and judged (`grid-MODE-seed-S.csv`),
        /// the worst seed's reported (`grid-MODE.csv`, the worst case's traces).
        #[arg(long, default_value_t = 1, conflicts_with = "transitions")]
        seeds: u64,
        #[command(flatten)]
        files: RunFiles,
        /// Output directory for compare.json and the traces; it holds this run's files only (the
        /// previous run's, listed in .compare-files, are removed first).
        #[arg(long, default_value = "out/compare")]
        out: PathBuf,
        #[command(flatten)]
        json: JsonArg,
    },
    /// Benchmarks of the runtime: `ipc` (raw iceoryx2 ping-pong floor), `lockstep` (the real
    /// processes, as fast as possible), `realtime` (a 1 kHz run beside cyclictest), `memory`
    /// (peak RSS, steady-state allocations); all when none is named.
    Bench {
        /// Which benchmarks.
        #[arg(value_enum)]
        which: Vec<BenchArg>,
        /// Round trips of the IPC benchmark.
        #[arg(long, default_value_t = 200_000)]
        round_trips: u64,
        /// Simulated seconds of the lockstep benchmark (one step per ms).
        #[arg(long, default_value_t = 120.0)]
        lockstep_seconds: f64,
        /// Wall-clock seconds of the realtime benchmark (and of cyclictest after it).
        #[arg(long, default_value_t = 30.0)]
        realtime_seconds: f64,
        /// `bench fmu`: the controller FMU measured against the native controller.
        #[arg(long)]
        fmu: Option<PathBuf>,
        /// `bench fmu`: also an external controller, started as `CMD --run-id ID` (e.g.
        /// "python3 examples/external_controller.py").
        #[arg(long)]
        external_cmd: Option<String>,
        /// Output directory: bench.json and the round-trip histogram ipc_rtt.hgrm (this run's
        /// only: the previous run's, listed in .bench-files, are removed first).
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        #[command(flatten)]
        json: JsonArg,
    },
    /// The echo side of `bench ipc` (internal).
    #[command(hide = true)]
    BenchPong {
        #[arg(long)]
        run_id: String,
        #[arg(long, default_value_t = 1)]
        core: usize,
    },
    /// Write the bench's plant as a co-simulation FMU (FMI 3.0, or 2.0) whose doStep runs the
    /// same Plant::step; the parameter file's numbers become its parameters.
    ExportFmu {
        #[command(flatten)]
        mode: ModeArg,
        #[command(flatten)]
        params: ParamsArg,
        /// FMI version: 3 or 2.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
        fmi: u8,
        /// The default experiment's stop time, s.
        #[arg(long, default_value_t = 9.0)]
        stop_time_s: f64,
        /// The FMU file to write.
        #[arg(long, default_value = "plant.fmu")]
        out: PathBuf,
    },
    /// Print an embedded default file to start editing from.
    Defaults {
        /// Which file.
        #[arg(value_enum)]
        what: DefaultsArg,
    },
    /// Print the JSON Schema of `report.json` (generated from the report's types).
    Schema,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// clap's own checks of the definition (a group and an argument of one name, a `requires`
    /// naming nothing, ...): they exist in debug builds only, so this test does too
    /// (`tests/run.sh` runs it in a debug build).
    #[cfg(debug_assertions)]
    #[test]
    fn the_command_line_is_well_formed() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn a_case_is_four_factors_then_the_actuators_and_the_delay() {
        let c = parse_case("1.2,0.8, 1,1").unwrap();
        assert_eq!(c.factors, [1.2, 0.8, 1.0, 1.0]);
        assert_eq!(
            (c.actuator_time_factor, c.sensor_delay_samples),
            (None, None)
        );
        let c = parse_case("1,1,1,1,2,0").unwrap();
        assert_eq!(
            (c.actuator_time_factor, c.sensor_delay_samples),
            (Some(2.0), Some(0))
        );
        for bad in [
            "",
            "1,1,1",
            "1,1,1,1,1,1,1",
            "1,1,1,-1",
            "1,1,1,inf",
            "1,1,1,1,0",
            "1,1,1,1,1,x",
        ] {
            assert!(parse_case(bad).is_err(), "{bad}");
        }
    }
}
