//! `bench-server`: runs, records and evaluates the HEV drivability bench.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use serde_json::{Value, json};

use bench_server::hil::{Outcome, RunOptions, Timing, run_processes};
use bench_server::metrics::{self, MetricsConfig, Tip, TipMetrics};
use bench_server::offline::{self, ControllerKind, DT_S, Drive, RunSpec};
use bench_server::scenario::{DEFAULT_SCENARIO_TOML, Pwl, Scenario, Signal};
use bench_server::trace::Table;
use plant::params::DEFAULT_PARAMS_TOML;
use plant::{LinearModel, Mode, Params, Topology};

#[derive(Parser)]
#[command(
    name = "bench-server",
    version,
    about = "HEV drivability HIL bench (Jauch et al. 2018)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModeArg {
    #[value(name = "cs-series")]
    CsSeries,
    #[value(name = "cd")]
    Cd,
    #[value(name = "cs-parallel")]
    CsParallel,
}

impl From<ModeArg> for Mode {
    fn from(m: ModeArg) -> Mode {
        match m {
            ModeArg::CsSeries => Mode::CsSeries,
            ModeArg::Cd => Mode::ChargeDepleting,
            ModeArg::CsParallel => Mode::CsParallel,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OnOff {
    On,
    Off,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BenchArg {
    Ipc,
    Lockstep,
    Realtime,
    Memory,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum TimingArg {
    Lockstep,
    Realtime,
}

#[derive(Clone, Copy, ValueEnum)]
enum TipArg {
    In,
    Out,
}

/// The input files of a run; each defaults to its embedded version.
#[derive(Args)]
struct RunFiles {
    /// Controller TOML (default: embedded; `bench-server defaults controller`).
    #[arg(long)]
    controller_config: Option<PathBuf>,
    /// Scenario TOML (default: embedded tip-in at 1 s, tip-out at 6 s, end at 9 s).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Parameter TOML (default: embedded Malibu-class PHEV).
    #[arg(long)]
    params: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Simulate a scenario offline (single process, deterministic) and report its drivability.
    Simulate {
        /// Operating mode (default: the parameter file's `mode`).
        #[arg(long, value_enum)]
        mode: Option<ModeArg>,
        /// Drivability controller in the loop.
        #[arg(long, value_enum, default_value = "on")]
        controller: OnOff,
        #[command(flatten)]
        files: RunFiles,
        /// Output directory for trace.csv and report.json.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Print the report as JSON instead of a table.
        #[arg(long)]
        json: bool,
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
        /// Print JSON.
        #[arg(long)]
        json: bool,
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
        /// Operating mode of the simulation (default: the parameter file's `mode`).
        #[arg(long, value_enum)]
        mode: Option<ModeArg>,
        /// Parameter TOML for the simulation.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// The linear model (A, B, C, D) and its oscillating modes.
    Model {
        /// Operating mode (default: the parameter file's `mode`).
        #[arg(long, value_enum)]
        mode: Option<ModeArg>,
        /// Parameter TOML.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Print JSON (matrices, modes, topology).
        #[arg(long)]
        json: bool,
    },
    /// Run the plant, controller and recorder as separate processes over iceoryx2 shared memory.
    Run {
        /// Operating mode (default: the parameter file's `mode`).
        #[arg(long, value_enum)]
        mode: Option<ModeArg>,
        /// Drivability controller in the loop.
        #[arg(long, value_enum, default_value = "on")]
        controller: OnOff,
        #[command(flatten)]
        files: RunFiles,
        /// `realtime`: 1 kHz on absolute deadlines, SCHED_FIFO and mlockall when permitted;
        /// `lockstep`: deterministic, as fast as possible, bit-identical to `simulate`.
        #[arg(long, value_enum, default_value = "realtime")]
        timing: TimingArg,
        /// Run this long instead of the scenario's duration_s, s (inputs hold their last value).
        #[arg(long)]
        duration: Option<f64>,
        /// Realtime overrun policy: skip (missed periods are counted, not executed), catch-up
        /// (executed back to back), halt:N (fail at the N-th overrun).
        #[arg(long, default_value = "skip")]
        overrun: String,
        /// Consecutive late commands before the plant requests zero torque (safe state).
        #[arg(long, default_value_t = 20)]
        safe_after: u64,
        /// Realtime: wake this many µs before each deadline and spin to it (0: sleep to it).
        #[arg(long, default_value_t = 0)]
        spin_us: u64,
        /// Watchdog: a command missing this long ends the run, ms.
        #[arg(long, default_value_t = 2000)]
        timeout_ms: u64,
        /// Budget TOML, enforced (default: embedded PREEMPT_RT budgets, enforced only on a host
        /// `doctor` finds real-time capable).
        #[arg(long)]
        budgets: Option<PathBuf>,
        /// ECU-in-the-loop: torque requests from an external ECU on this CAN bus replace the
        /// internal controller (socketcan:IFACE, slcan:PATH, slcan-pty:LINK, udp://HOST:PORT).
        #[arg(long)]
        ecu: Option<String>,
        /// A pedal on this CAN bus replaces the scenario's pedal.
        #[arg(long)]
        pedal: Option<String>,
        /// DBC of the CAN buses (default: the bench's embedded DBC).
        #[arg(long)]
        dbc: Option<PathBuf>,
        /// Signal mapping TOML of the CAN buses (default: embedded).
        #[arg(long)]
        mapping: Option<PathBuf>,
        /// Output directory for trace.csv, report.json, latency/ and overruns.csv.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// The host's real-time fitness: kernel, PREEMPT_RT, isolated cores, limits, clocksource.
    Doctor {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Uncontrolled vs controlled per mode: kick, jerk, bump, response time, targets of issue 3.
    Compare {
        /// One mode (default: all three).
        #[arg(long, value_enum)]
        mode: Option<ModeArg>,
        /// Also run the robustness grid: stiffness, damping, inertia, mass each at -x, 0, +x.
        #[arg(long)]
        robustness: bool,
        /// Spread of the robustness grid (fraction).
        #[arg(long, default_value_t = 0.2)]
        spread: f64,
        #[command(flatten)]
        files: RunFiles,
        /// Output directory for compare.json and the traces.
        #[arg(long, default_value = "out/compare")]
        out: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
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
        /// Output directory: bench.json and the round-trip histogram ipc_rtt.hgrm.
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// The echo side of `bench ipc` (internal).
    #[command(hide = true)]
    BenchPong {
        #[arg(long)]
        run_id: String,
        #[arg(long, default_value_t = 1)]
        core: usize,
    },
    /// Print an embedded default file to start editing from.
    Defaults {
        /// Which file.
        #[arg(value_enum)]
        what: DefaultsArg,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum DefaultsArg {
    Params,
    Scenario,
    Controller,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Simulate {
            mode,
            controller,
            files,
            out,
            json,
        } => simulate(mode, controller, &files, &out, json),
        Cmd::Metrics {
            trace,
            t0,
            t_end,
            tip,
            prominence,
            json,
        } => metrics_cmd(&trace, t0, t_end, tip, prominence, json),
        Cmd::Validate {
            measured,
            simulated,
            mode,
            params,
            json,
        } => validate_cmd(
            &measured,
            simulated.as_deref(),
            mode,
            params.as_deref(),
            json,
        ),
        Cmd::Model { mode, params, json } => model_cmd(mode, params.as_deref(), json),
        Cmd::Run {
            mode,
            controller,
            files,
            timing,
            duration,
            overrun,
            safe_after,
            spin_us,
            timeout_ms,
            budgets,
            ecu,
            pedal,
            dbc,
            mapping,
            out,
            json,
        } => run_cmd(
            RunArgs {
                mode,
                controller,
                files: &files,
                timing,
                duration,
                overrun: &overrun,
                safe_after,
                spin_us,
                timeout_ms,
                ecu,
                pedal,
                dbc,
                mapping,
            },
            budgets.as_deref(),
            &out,
            json,
        ),
        Cmd::Doctor { json } => {
            let d = bench_server::doctor::inspect();
            if json {
                println!("{}", serde_json::to_string_pretty(&d)?);
            } else {
                println!(
                    "kernel {} (PREEMPT_RT: {}), {} CPUs, isolated [{}], clocksource {}, governor {}",
                    d.kernel_release,
                    d.preempt_rt,
                    d.cpus,
                    d.isolated_cpus,
                    d.clocksource,
                    if d.cpu_governor.is_empty() {
                        "-"
                    } else {
                        &d.cpu_governor
                    }
                );
                println!(
                    "root {}, RLIMIT_RTPRIO {:?}, RLIMIT_MEMLOCK {:?}, /dev/shm free {:?} B",
                    d.root, d.rtprio_limit, d.memlock_limit_bytes, d.dev_shm_free_bytes
                );
                println!(
                    "cpuidle driver {}, cpu_dma_latency can be held at 0: {}",
                    if d.cpuidle_driver.is_empty() {
                        "-"
                    } else {
                        &d.cpuidle_driver
                    },
                    d.cpu_dma_latency_writable
                );
                println!(
                    "real-time capable: {}",
                    if d.realtime_capable { "yes" } else { "NO" }
                );
                for f in &d.findings {
                    println!("- {f}");
                }
            }
            Ok(())
        }
        Cmd::Bench {
            which,
            round_trips,
            lockstep_seconds,
            realtime_seconds,
            out,
            json,
        } => bench_cmd(
            &which,
            &BenchOpts {
                round_trips,
                lockstep_seconds,
                realtime_seconds,
            },
            &out,
            json,
        ),
        Cmd::BenchPong { run_id, core } => Ok(bench_server::bench::pong(&run_id, core)?),
        Cmd::Compare {
            mode,
            robustness,
            spread,
            files,
            out,
            json,
        } => compare_cmd(mode, robustness, spread, &files, &out, json),
        Cmd::Defaults { what } => {
            print!(
                "{}",
                match what {
                    DefaultsArg::Params => DEFAULT_PARAMS_TOML,
                    DefaultsArg::Scenario => DEFAULT_SCENARIO_TOML,
                    DefaultsArg::Controller => controller::DEFAULT_CONTROLLER_TOML,
                }
            );
            Ok(())
        }
    }
}

fn load_params(path: Option<&Path>) -> Result<Params> {
    Ok(bench_server::files::params(path)?)
}

fn load_controller(path: Option<&Path>) -> Result<controller::ControllerConfig> {
    Ok(bench_server::files::controller(path)?)
}

fn load_scenario(path: Option<&Path>) -> Result<Scenario> {
    Ok(bench_server::files::scenario(path)?)
}

fn tip_json(m: &Option<TipMetrics>) -> Value {
    match m {
        None => Value::Null,
        Some(m) => serde_json::to_value(m).expect("plain struct"),
    }
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.prec$}"))
}

fn print_tip_table(rows: &[(&str, &Option<TipMetrics>)]) {
    println!(
        "{:<9} {:>10} {:>10} {:>9} {:>15}",
        "", "kick m/s2", "jerk m/s2", "bump deg", "response time s"
    );
    // No drop above the prominence: say so instead of a bare dash.
    let below = format!("<{}", MetricsConfig::default().prominence_mps2);
    let drop = |v: Option<f64>| v.map_or(below.clone(), |x| format!("{x:.3}"));
    for (name, m) in rows {
        match m {
            Some(m) => println!(
                "{:<9} {:>10} {:>10} {:>9} {:>15}",
                name,
                drop(m.kick_mps2),
                drop(m.jerk_mps2),
                fmt_opt(m.bump_deg, 2),
                fmt_opt(m.response_time_s, 3)
            ),
            None => println!("{name:<9} (no such event in the scenario)"),
        }
    }
}

fn simulate(
    mode: Option<ModeArg>,
    controller: OnOff,
    files: &RunFiles,
    out: &Path,
    json: bool,
) -> Result<()> {
    let controller_cfg = files.controller_config.as_deref();
    let scenario = files.scenario.as_deref();
    let params = load_params(files.params.as_deref())?;
    let mode = mode.map(Mode::from).unwrap_or(params.mode);
    let scenario = load_scenario(scenario)?;
    let spec = RunSpec {
        params: params.clone(),
        mode,
        scenario: scenario.clone(),
        drive: Drive::Scenario(match controller {
            OnOff::Off => ControllerKind::Off,
            OnOff::On => {
                if scenario.uses_wheel_torque {
                    bail!(
                        "the scenario requests wheel torque directly (wheel_torque_nm), which bypasses the \
                         controller's pedal map: use --controller off, or pedal_pct events"
                    );
                }
                let cfg = load_controller(controller_cfg)?;
                // Design once here so a bad file is reported with its name.
                controller::Controller::new(&params, mode, &cfg, DT_S).with_context(|| {
                    match controller_cfg {
                        Some(p) => format!("controller file {}", p.display()),
                        None => "embedded controller defaults".to_string(),
                    }
                })?;
                ControllerKind::On(Box::new(cfg))
            }
        }),
    };
    let run = offline::run(&spec).context("building the plant and controller")?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output directory {}", out.display()))?;
    let trace_path = out.join("trace.csv");
    std::fs::write(&trace_path, &run.csv)
        .with_context(|| format!("writing {}", trace_path.display()))?;
    let report = json!({
        "command": "simulate",
        "mode": mode.as_str(),
        "controller": if controller == OnOff::On { "on" } else { "off" },
        "scenario": spec.scenario.name,
        "dt_s": DT_S,
        "steps": run.steps,
        "substepped_steps": run.substepped_steps,
        "tip_in": tip_json(&run.tip_in),
        "tip_out": tip_json(&run.tip_out),
        "trace_sha256": run.trace_sha256,
        "trace_csv": trace_path.display().to_string(),
    });
    let report_path = out.join("report.json");
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", report_path.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "simulate: mode {mode}, controller {}, scenario {:?}, {} steps of {} ms",
            if controller == OnOff::On { "on" } else { "off" },
            spec.scenario.name,
            run.steps,
            DT_S * 1e3
        );
        print_tip_table(&[("tip-in", &run.tip_in), ("tip-out", &run.tip_out)]);
        println!(
            "trace   {} (sha256 {})",
            trace_path.display(),
            run.trace_sha256
        );
        println!("report  {}", report_path.display());
    }
    Ok(())
}

fn read_table(path: &Path) -> Result<Table> {
    Table::read_path(path).map_err(|e| anyhow!(e))
}

fn metrics_cmd(
    path: &Path,
    t0: f64,
    t_end: Option<f64>,
    tip: TipArg,
    prominence: f64,
    json: bool,
) -> Result<()> {
    if !(prominence.is_finite() && prominence > 0.0) {
        bail!("--prominence must be > 0 (got {prominence})");
    }
    let table = read_table(path)?;
    let t = table.column("t_s")?;
    let a = table.column("accel_mps2")?;
    table.check_time_axis("t_s")?;
    if t.len() < 3 {
        bail!(
            "{}: too short: {} rows, need at least 3",
            path.display(),
            t.len()
        );
    }
    let t_end = t_end.unwrap_or(t[t.len() - 1] + 1e-9);
    let cfg = MetricsConfig {
        prominence_mps2: prominence,
        ..Default::default()
    };
    let (tip, key) = match tip {
        TipArg::In => (Tip::In, "tip_in"),
        TipArg::Out => (Tip::Out, "tip_out"),
    };
    let m = metrics::tip_metrics(t, a, t0, t_end, tip, &cfg)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    if json {
        let mut obj = serde_json::Map::new();
        obj.insert(key.to_string(), serde_json::to_value(&m)?);
        obj.insert("trace".into(), json!(path.display().to_string()));
        println!("{}", serde_json::to_string_pretty(&Value::Object(obj))?);
    } else {
        let name = if key == "tip_in" { "tip-in" } else { "tip-out" };
        print_tip_table(&[(name, &Some(m))]);
    }
    Ok(())
}

/// Drives the model with the machine torques of a measured trace and returns the simulated trace.
fn simulate_measured(measured: &Table, params: Params, mode: Mode) -> Result<Table> {
    let t = measured.column("t_s")?;
    let cols = ["torque_ice_nm", "torque_fem_nm", "torque_rem_nm"];
    if !cols.iter().any(|c| measured.has(c)) {
        bail!(
            "{}: no torque column to drive the model (expected any of {}); or pass --simulated",
            measured.source,
            cols.join(", ")
        );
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
    };
    let run = offline::run(&RunSpec {
        params,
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

fn validate_cmd(
    measured: &Path,
    simulated: Option<&Path>,
    mode: Option<ModeArg>,
    params: Option<&Path>,
    json: bool,
) -> Result<()> {
    let meas = read_table(measured)?;
    meas.check_time_axis("t_s")?;
    let sim = match simulated {
        Some(p) => {
            let s = read_table(p)?;
            s.check_time_axis("t_s")?;
            s
        }
        None => {
            let params = load_params(params)?;
            let mode = mode.map(Mode::from).unwrap_or(params.mode);
            simulate_measured(&meas, params, mode)?
        }
    };
    let v_meas = meas.column("speed_mps").ok();
    let v_sim = sim.column("speed_mps").ok();
    let r = metrics::validate(
        meas.column("t_s")?,
        meas.column("accel_mps2")?,
        v_meas,
        sim.column("t_s")?,
        sim.column("accel_mps2")?,
        v_sim,
    )
    .map_err(|e| anyhow!(e))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "|a|rms {:.4} m/s2 (limit {})   |v|rel {} % (limit {})   {}",
            r.a_rms_mps2,
            metrics::A_RMS_LIMIT_MPS2,
            fmt_opt(r.v_rel_pct, 3),
            metrics::V_REL_LIMIT_PCT,
            if r.valid { "VALID" } else { "NOT VALID" }
        );
        println!(
            "dominant frequency: measured {} Hz, simulated {} Hz (peaks {:?} / {:?})",
            fmt_opt(r.measured_freq_hz, 2),
            fmt_opt(r.simulated_freq_hz, 2),
            r.measured_peaks_hz,
            r.simulated_peaks_hz
        );
    }
    Ok(())
}

fn matrix_json(m: &plant::nalgebra::DMatrix<f64>) -> Value {
    Value::Array(
        (0..m.nrows())
            .map(|i| Value::Array((0..m.ncols()).map(|j| json!(m[(i, j)])).collect()))
            .collect(),
    )
}

fn model_cmd(mode: Option<ModeArg>, params: Option<&Path>, json: bool) -> Result<()> {
    let params = load_params(params)?;
    let mode = mode.map(Mode::from).unwrap_or(params.mode);
    let lin = LinearModel::new(&params, mode);
    let modes = lin.oscillating_modes();
    let real = lin.real_poles();
    if json {
        let topo = Topology::new(&params, mode);
        let out = json!({
            "mode": mode.as_str(),
            "states": lin.states,
            "inputs": lin.inputs.iter().map(|s| format!("torque_{}_nm", s.as_str())).collect::<Vec<_>>(),
            "outputs": lin.outputs,
            "A": matrix_json(&lin.a),
            "B": matrix_json(&lin.b),
            "C": matrix_json(&lin.c),
            "D": matrix_json(&lin.d),
            "b_req": lin.b_req.iter().copied().collect::<Vec<_>>(),
            "modes": modes,
            "real_poles_per_s": real,
            "topology": topo,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "linear model, mode {mode}: {} DOF, {} states, inputs {:?}",
            mode.dof(),
            lin.a.nrows(),
            lin.inputs.iter().map(|s| s.as_str()).collect::<Vec<_>>()
        );
        println!("{:>10} {:>14} {:>10}", "freq Hz", "damped f Hz", "zeta");
        for m in &modes {
            println!(
                "{:>10.3} {:>14.3} {:>10.4}",
                m.freq_hz, m.damped_freq_hz, m.damping_ratio
            );
        }
        println!(
            "real poles (1/s): {}",
            real.iter()
                .map(|r| format!("{r:.4e}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        if let Some(g) = lin.gn(0.1) {
            println!(
                "Gn at 0.1 Hz: {:.4e} (m/s2)/Nm at the wheels (vehicle alone, 1/(r m): {:.4e})",
                g.norm(),
                1.0 / (params.tyre_radius_m * params.mass_kg)
            );
        }
    }
    Ok(())
}

fn compare_cmd(
    mode: Option<ModeArg>,
    robust: bool,
    spread: f64,
    files: &RunFiles,
    out: &Path,
    json: bool,
) -> Result<()> {
    let (controller_cfg, scenario, params) = (
        files.controller_config.as_deref(),
        files.scenario.as_deref(),
        files.params.as_deref(),
    );
    use bench_server::compare;
    if !(spread.is_finite() && spread > 0.0 && spread < 0.9) {
        bail!("--spread must be within (0, 0.9) (got {spread})");
    }
    let params = load_params(params)?;
    let scenario = load_scenario(scenario)?;
    let cfg = load_controller(controller_cfg)?;
    let modes: Vec<Mode> = match mode {
        Some(m) => vec![m.into()],
        None => Mode::ALL.to_vec(),
    };
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output directory {}", out.display()))?;
    let mut results = Vec::new();
    let mut robust_results = Vec::new();
    for &m in &modes {
        let c = compare::compare_mode(&params, m, &scenario, &cfg)
            .with_context(|| format!("mode {m}"))?;
        let (off, on) = compare::run_pair(&params, m, &scenario, &cfg)?;
        for (name, r) in [("off", &off), ("on", &on)] {
            let p = out.join(format!("trace-{m}-{name}.csv"));
            std::fs::write(&p, &r.csv).with_context(|| format!("writing {}", p.display()))?;
        }
        let fig = out.join(format!("compare-{m}.png"));
        compare::write_figure(&fig, m, &scenario, &off, &on)
            .with_context(|| format!("writing {}", fig.display()))?;
        results.push(c);
        if robust {
            robust_results.push(
                compare::robustness(&params, m, &scenario, &cfg, spread)
                    .with_context(|| format!("robustness, mode {m}"))?,
            );
        }
    }
    let all_pass = results.iter().all(|c| c.targets.iter().all(|t| t.pass))
        && robust_results.iter().all(|r| r.pass);
    let report = json!({
        "command": "compare",
        "modes": results,
        "robustness": if robust { json!(robust_results) } else { Value::Null },
        "all_targets_met": all_pass,
    });
    let path = out.join("compare.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let f = |v: Option<f64>, p: usize| fmt_opt(v, p);
    println!(
        "{:<12} {:<8} {:>10} {:>10} {:>9} {:>11}",
        "mode", "tip-in", "kick m/s2", "jerk m/s2", "bump deg", "response s"
    );
    for c in &results {
        for (name, m) in [("off", &c.off_tip_in), ("on", &c.on_tip_in)] {
            let g = |f: fn(&TipMetrics) -> Option<f64>| m.as_ref().and_then(f);
            // A controlled response with no oscillation at the default prominence: what is left
            // at the fine one, or "<" that one when nothing is.
            let fine = |v: Option<f64>, found: Option<f64>| match (found, v) {
                (Some(x), _) => format!("{x:.3}"),
                (None, Some(x)) if x <= bench_server::compare::FINE_PROMINENCE_MPS2 => {
                    format!("<{x:.3}")
                }
                (None, Some(x)) => format!("{x:.4}"),
                (None, None) => "-".into(),
            };
            let (kick, jerk) = if name == "on" {
                (
                    fine(c.on_kick_mps2, g(|m| m.kick_mps2)),
                    fine(c.on_jerk_mps2, g(|m| m.jerk_mps2)),
                )
            } else {
                (f(g(|m| m.kick_mps2), 3), f(g(|m| m.jerk_mps2), 3))
            };
            println!(
                "{:<12} {:<8} {:>10} {:>10} {:>9} {:>11}",
                c.mode.as_str(),
                name,
                kick,
                jerk,
                f(g(|m| m.bump_deg), 2),
                f(g(|m| m.response_time_s), 3)
            );
        }
        println!(
            "{:<12} {:<8} {:>9}x {:>9}x {:>+9.2} {:>+11.3}   peak torque {:.0} % of limit{}",
            "",
            if c.on_tip_in.as_ref().and_then(|m| m.kick_mps2).is_none() {
                "ratio >="
            } else {
                "ratio"
            },
            f(c.kick_ratio, 1),
            f(c.jerk_ratio, 1),
            c.bump_delta_deg.unwrap_or(f64::NAN),
            c.response_delta_s.unwrap_or(f64::NAN),
            100.0 * c.peak_torque_fraction,
            if c.on_tip_in.as_ref().and_then(|m| m.kick_mps2).is_none() {
                format!(
                    " (controlled: nothing above the {} m/s2 prominence; measured again at {} m/s2, an upper bound: ratios are lower bounds)",
                    MetricsConfig::default().prominence_mps2,
                    bench_server::compare::FINE_PROMINENCE_MPS2
                )
            } else {
                String::new()
            }
        );
        for t in &c.targets {
            println!(
                "{:<21} {:<26} {:>10} (limit {})  {}",
                "",
                t.name,
                f(t.value, 3),
                t.limit,
                if t.pass { "PASS" } else { "FAIL" }
            );
        }
    }
    for r in &robust_results {
        println!(
            "robustness {:<12} {} cases, all stable: {}, worst kick / nominal uncontrolled kick {:.3} (< 0.25) at {:?}, worst jerk ratio {:.2} (>= 4) at {:?}  {}",
            r.mode.as_str(),
            r.cases,
            r.all_stable,
            r.worst_kick_vs_nominal_uncontrolled,
            r.worst_kick_case.factors,
            r.worst_jerk_ratio,
            r.worst_jerk_case.factors,
            if r.pass { "PASS" } else { "FAIL" }
        );
    }
    println!(
        "report {}, figures {}/compare-MODE.png",
        path.display(),
        out.display()
    );
    Ok(())
}

/// The run's flags.
struct RunArgs<'a> {
    mode: Option<ModeArg>,
    controller: OnOff,
    files: &'a RunFiles,
    timing: TimingArg,
    duration: Option<f64>,
    overrun: &'a str,
    safe_after: u64,
    spin_us: u64,
    timeout_ms: u64,
    ecu: Option<String>,
    pedal: Option<String>,
    dbc: Option<PathBuf>,
    mapping: Option<PathBuf>,
}

/// Checks a run's inputs, builds its options (the controller is designed here once, so a bad
/// design fails before any process starts).
fn run_options(a: &RunArgs, out: &Path) -> Result<(RunOptions, Scenario)> {
    let params = load_params(a.files.params.as_deref())?;
    let mode = a.mode.map(Mode::from).unwrap_or(params.mode);
    let mut scenario = load_scenario(a.files.scenario.as_deref())?;
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds (got {d})");
        }
        scenario.duration_s = d;
    }
    if a.overrun != "skip"
        && a.overrun != "catch-up"
        && a.overrun
            .strip_prefix("halt:")
            .and_then(|n| n.parse::<u64>().ok())
            .is_none_or(|n| n < 1)
    {
        bail!(
            "--overrun must be skip, catch-up or halt:N with N >= 1 (got {:?})",
            a.overrun
        );
    }
    for (flag, bus) in [("--ecu", &a.ecu), ("--pedal", &a.pedal)] {
        if let Some(b) = bus {
            io_bridge::backend::check_spec(b).context(flag)?;
        }
    }
    if a.controller == OnOff::On && a.ecu.is_none() {
        if scenario.uses_wheel_torque {
            bail!(
                "the scenario requests wheel torque directly (wheel_torque_nm): use --controller off"
            );
        }
        let cfg = load_controller(a.files.controller_config.as_deref())?;
        controller::Controller::new(&params, mode, &cfg, DT_S)
            .context("designing the controller")?;
    }
    Ok((
        RunOptions {
            mode,
            controller_on: a.controller == OnOff::On,
            params: a.files.params.clone(),
            scenario: a.files.scenario.clone(),
            controller_config: a.files.controller_config.clone(),
            timing: match a.timing {
                TimingArg::Lockstep => Timing::Lockstep,
                TimingArg::Realtime => Timing::Realtime,
            },
            timeout_ms: a.timeout_ms,
            overrun: a.overrun.to_string(),
            safe_after: a.safe_after,
            spin_us: a.spin_us,
            duration_s: a.duration,
            steps: offline::scenario_steps(&scenario),
            out: out.to_path_buf(),
            ecu: a.ecu.clone(),
            pedal: a.pedal.clone(),
            dbc: a.dbc.clone(),
            mapping: a.mapping.clone(),
        },
        scenario,
    ))
}

/// The hops of a run in report order: the plant's, then the controller's.
const HOPS: [&str; 8] = [
    "wake_up",
    "period_jitter",
    "plant_to_controller",
    "controller_compute",
    "controller_to_plant",
    "round_trip",
    "plant_compute",
    "can_round_trip",
];

/// Merges the processes' summaries into the run report.
fn run_report(o: &RunOptions, scenario: &Scenario, r: &Outcome, host: &Value) -> Value {
    let (p, c, rec, br) = (&r.plant, &r.controller, &r.recorder, &r.bridge);
    let u = |v: &Value| v.as_u64().unwrap_or(0);
    let mut latency = serde_json::Map::new();
    for hop in HOPS {
        for src in [&p["latency_ns"], &c["latency_ns"], &br["latency_ns"]] {
            if let Some(v) = src.get(hop) {
                latency.insert(hop.into(), v.clone());
            }
        }
    }
    // Samples lost anywhere: commands at the plant, states at the controller, rows at the
    // recorder (its sequence check includes the end-of-run row, so a lost tail counts), and rows
    // the plant sent that the recorder does not hold.
    let rows_missing = u(&p["rows_sent"]).saturating_sub(u(&rec["rows"]));
    let lost = u(&p["samples_lost"])
        + u(&c["samples_lost"])
        + u(&rec["samples_lost"])
        + u(&br["samples_lost"]);
    let mut degraded_reasons: Vec<Value> = p["timing"]["degraded_reasons"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    for d in c["degraded_reasons"].as_array().into_iter().flatten() {
        degraded_reasons.push(json!(format!("controller: {}", d.as_str().unwrap_or("?"))));
    }
    let realtime = o.timing == Timing::Realtime;
    json!({
        "command": "run",
        "mode": o.mode.as_str(),
        "controller": match (&o.ecu, o.controller_on) {
            (Some(bus), _) => format!("external ECU on {bus}"),
            (None, true) => "on".to_string(),
            (None, false) => "off".to_string(),
        },
        "scenario": scenario.name,
        "duration_s": scenario.duration_s,
        "run_id": r.run_id,
        "dt_s": DT_S,
        "steps": p["steps"],
        "tip_in": rec["tip_in"],
        "tip_out": rec["tip_out"],
        "trace_sha256": rec["trace_sha256"],
        "trace_csv": rec["trace_csv"],
        "trace_complete": rec["complete"],
        "interrupted": r.interrupted || p["interrupted"].as_bool() == Some(true),
        "timing": {
            "mode": o.timing.as_str(),
            "steps": p["steps"],
            "rows": rec["rows"],
            "periods": p["timing"]["periods"],
            "deadline_misses": u(&p["timing"]["deadline_misses"]),
            "overruns": u(&p["timing"]["overruns"]),
            "overrun_policy": if realtime { json!(o.overrun) } else { Value::Null },
            "late_commands": u(&p["timing"]["late_commands"]),
            "safe_state_steps": u(&p["timing"]["safe_state_steps"]),
            "stale_commands": p["stale_commands"],
            "samples_lost": lost + rows_missing,
            "degraded": realtime && !degraded_reasons.is_empty(),
            "degraded_reasons": degraded_reasons,
        },
        "latency": latency,
        "memory": {
            "plant": p["memory"],
            "controller": c["memory"],
            "recorder": { "peak_rss_kib": rec["peak_rss_kib"] },
        },
        "can": if br.is_null() { Value::Null } else { json!({
            "ecu": o.ecu,
            "pedal": o.pedal,
            "log": o.out.join("can.log").display().to_string(),
            "bridge": br,
        }) },
        "failures": r.failures,
        "plant_error": p["error"],
        "host": host,
    })
}

fn run_cmd(a: RunArgs, budgets: Option<&Path>, out: &Path, json: bool) -> Result<()> {
    use bench_server::budget::BudgetFile;
    bench_server::rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let host = bench_server::doctor::inspect();
    let (budget_file, enforced) = match budgets {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading budget file {}", p.display()))?;
            let f = BudgetFile::from_toml_str(&text)
                .with_context(|| format!("budget file {}", p.display()))?;
            (f, true)
        }
        None => (BudgetFile::defaults(), host.realtime_capable),
    };
    let (opts, scenario) = run_options(&a, out)?;
    let outcome = run_processes(&opts)?;
    let mut report = run_report(&opts, &scenario, &outcome, &serde_json::to_value(&host)?);
    let verdicts = budget_file.judge(&report["timing"], &report["latency"], enforced);
    let failed = verdicts.iter().any(|v| v.enforced && !v.pass);
    report["budgets"] = serde_json::to_value(&verdicts)?;
    report["budgets_enforced"] = json!(enforced);
    // The latency percentile plot, from the .hgrm files the processes wrote.
    let lat_dir = out.join("latency");
    let curves: Vec<(String, Vec<(f64, f64)>)> = HOPS
        .iter()
        .filter_map(|h| {
            let t = std::fs::read_to_string(lat_dir.join(format!("{h}.hgrm"))).ok()?;
            Some((h.to_string(), bench_server::latency::parse_hgrm(&t)))
        })
        .collect();
    if !curves.is_empty() {
        let png = out.join("latency.png");
        bench_server::latency::plot_percentiles(
            &png,
            &format!(
                "latency per hop, realtime run {} ({} steps)",
                outcome.run_id, report["steps"]
            ),
            &curves,
        )
        .with_context(|| format!("writing {}", png.display()))?;
        report["latency_png"] = json!(png.display().to_string());
    }
    let report_path = out.join("report.json");
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", report_path.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_run_report(&report, &verdicts, enforced);
    }
    if !outcome.failures.is_empty() {
        let why = report["plant_error"]
            .as_str()
            .map(|e| format!(": {e}"))
            .unwrap_or_default();
        bail!(
            "the run failed ({}){why}; report {}",
            outcome.failures.join(", "),
            report_path.display()
        );
    }
    if report["interrupted"].as_bool() == Some(true) {
        bail!(
            "interrupted by a signal after {} steps; trace and report flushed ({})",
            report["steps"],
            report_path.display()
        );
    }
    if failed {
        let names: Vec<&str> = verdicts
            .iter()
            .filter(|v| v.enforced && !v.pass)
            .map(|v| v.name.as_str())
            .collect();
        bail!("enforced budgets failed: {}", names.join(", "));
    }
    Ok(())
}

fn print_run_report(report: &Value, verdicts: &[bench_server::budget::Verdict], enforced: bool) {
    let t = &report["timing"];
    println!(
        "run ({}, plant, controller/io-bridge and recorder processes over iceoryx2): mode {}, controller {}, {} steps{}",
        t["mode"].as_str().unwrap_or("?"),
        report["mode"].as_str().unwrap_or("?"),
        report["controller"].as_str().unwrap_or("?"),
        report["steps"],
        if t["degraded"].as_bool() == Some(true) {
            format!(" (DEGRADED: {})", t["degraded_reasons"])
        } else {
            String::new()
        }
    );
    println!(
        "timing: deadline misses {} (overruns {}, policy {}), late commands {}, safe-state steps {}, samples lost {}",
        t["deadline_misses"],
        t["overruns"],
        t["overrun_policy"].as_str().unwrap_or("-"),
        t["late_commands"],
        t["safe_state_steps"],
        t["samples_lost"]
    );
    if let Some(lat) = report["latency"].as_object().filter(|l| !l.is_empty()) {
        println!(
            "{:<20} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9}",
            "latency (us)", "count", "min", "p50", "p90", "p99", "p99.9", "max"
        );
        for (hop, p) in lat {
            let g = |k: &str| p[k].as_u64().unwrap_or(0) as f64 / 1000.0;
            println!(
                "{:<20} {:>8} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>9.1}",
                hop,
                p["count"].as_u64().unwrap_or(0),
                g("min"),
                g("p50"),
                g("p90"),
                g("p99"),
                g("p999"),
                g("max")
            );
        }
    }
    let tin: Option<TipMetrics> = serde_json::from_value(report["tip_in"].clone()).ok();
    let tout: Option<TipMetrics> = serde_json::from_value(report["tip_out"].clone()).ok();
    print_tip_table(&[("tip-in", &tin), ("tip-out", &tout)]);
    println!(
        "trace   {} (sha256 {}){}",
        report["trace_csv"].as_str().unwrap_or("?"),
        report["trace_sha256"].as_str().unwrap_or("?"),
        if report["trace_complete"].as_bool() == Some(true) {
            ""
        } else {
            " INCOMPLETE"
        }
    );
    if let Some(png) = report["latency_png"].as_str() {
        println!("latency {png}, per-hop .hgrm/.hlog in latency/, overruns in overruns.csv");
    }
    println!(
        "budgets ({}):",
        if enforced {
            "enforced"
        } else {
            "reported only: this host is not real-time capable (see bench-server doctor); the defaults are sized for PREEMPT_RT"
        }
    );
    for v in verdicts {
        println!(
            "  {:<24} limit {:>10} value {:>10}  {}",
            v.name,
            v.limit,
            v.value.map_or("-".to_string(), |x| format!("{x}")),
            if v.value.is_none() {
                "n/a"
            } else if v.pass {
                "PASS"
            } else {
                "FAIL"
            }
        );
    }
}

/// Options of `bench`.
struct BenchOpts {
    round_trips: u64,
    lockstep_seconds: f64,
    realtime_seconds: f64,
}

fn bench_run(timing: Timing, seconds: f64, dir: &Path) -> Result<Outcome> {
    let opts = RunOptions {
        mode: Mode::CsParallel,
        controller_on: true,
        params: None,
        scenario: None,
        controller_config: None,
        timing,
        timeout_ms: 2000,
        overrun: "skip".into(),
        safe_after: 20,
        spin_us: 0,
        duration_s: Some(seconds),
        steps: (seconds / DT_S).round() as u64,
        out: dir.to_path_buf(),
        ecu: None,
        pedal: None,
        dbc: None,
        mapping: None,
    };
    let r = run_processes(&opts)?;
    if !r.failures.is_empty() {
        bail!(
            "benchmark run in {} failed: {}",
            dir.display(),
            r.failures.join(", ")
        );
    }
    Ok(r)
}

/// Wake-up latency percentiles from `cyclictest -h` histogram output (1 µs buckets), ns.
fn cyclictest_percentiles(text: &str) -> Option<bench_server::bench::Percentiles> {
    let mut h = bench_server::bench::latency_histogram();
    let mut overflows = 0u64;
    let mut max_us = 0u64;
    for l in text.lines() {
        if let Some(v) = l.strip_prefix("# Histogram Overflows:") {
            overflows = v.split_whitespace().next()?.parse().ok()?;
        } else if let Some(v) = l.strip_prefix("# Max Latencies:") {
            max_us = v.split_whitespace().next()?.parse().ok()?;
        } else if !l.starts_with('#') {
            let mut f = l.split_whitespace();
            let (Some(b), Some(c)) = (f.next(), f.next()) else {
                continue;
            };
            let (Ok(bucket), Ok(count)) = (b.parse::<u64>(), c.parse::<u64>()) else {
                continue;
            };
            if count > 0 {
                // The bucket is [us, us+1): record its middle.
                h.record_n(bucket * 1000 + 500, count).ok()?;
            }
        }
    }
    if overflows > 0 {
        h.record_n(max_us.max(1) * 1000, overflows).ok()?;
    }
    (!h.is_empty()).then(|| bench_server::bench::Percentiles::of(&h))
}

fn bench_cmd(which: &[BenchArg], o: &BenchOpts, out: &Path, json: bool) -> Result<()> {
    use bench_server::bench;
    if o.round_trips == 0 {
        bail!("--round-trips must be > 0");
    }
    if !(o.lockstep_seconds.is_finite() && o.lockstep_seconds >= 1.0) {
        bail!(
            "--lockstep-seconds must be >= 1 (got {})",
            o.lockstep_seconds
        );
    }
    if !(o.realtime_seconds.is_finite() && o.realtime_seconds >= 1.0) {
        bail!(
            "--realtime-seconds must be >= 1 (got {})",
            o.realtime_seconds
        );
    }
    bench_server::rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let all = which.is_empty();
    let want = |b: BenchArg| all || which.contains(&b);
    let me = std::env::current_exe().context("locating the bench-server executable")?;
    let mut report = serde_json::Map::new();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // The lockstep ratio needs the floor measured in the same invocation.
    let ipc = if want(BenchArg::Ipc) || want(BenchArg::Lockstep) {
        Some(bench::ipc_floor(&me, o.round_trips)?)
    } else {
        None
    };
    if let Some(f) = &ipc {
        report.insert("ipc".into(), serde_json::to_value(f)?);
        let p = out.join("ipc_rtt.hgrm");
        std::fs::write(&p, &f.rtt_hgrm).with_context(|| format!("writing {}", p.display()))?;
    }
    let mut memory_from: Option<(&str, Outcome)> = None;
    if want(BenchArg::Lockstep) || want(BenchArg::Memory) {
        let dir = out.join("lockstep");
        let r = bench_run(Timing::Lockstep, o.lockstep_seconds, &dir)?;
        // Commands timed: all but the first step's (the clock starts when it is sent).
        let steps = r.plant["steps"].as_f64().unwrap_or(0.0);
        let loop_s = r.plant["loop_s"].as_f64().unwrap_or(f64::NAN);
        let steps_per_s = steps / loop_s;
        let floor = ipc
            .as_ref()
            .map(|f| f.round_trips_per_s)
            .unwrap_or(f64::NAN);
        if want(BenchArg::Lockstep) {
            report.insert(
                "lockstep".into(),
                json!({
                    "mode": "cs-parallel",
                    "controller": "on",
                    "steps": steps,
                    "loop_s": loop_s,
                    "steps_per_s": steps_per_s,
                    "ratio_to_ipc_floor": steps_per_s / floor,
                    "samples_lost": r.plant["samples_lost"].as_u64().unwrap_or(0)
                        + r.controller["samples_lost"].as_u64().unwrap_or(0)
                        + r.recorder["samples_lost"].as_u64().unwrap_or(0),
                    "pinned": r.plant["pinned"],
                }),
            );
        }
        memory_from = Some(("lockstep", r));
    }
    if want(BenchArg::Realtime) {
        let dir = out.join("realtime");
        let r = bench_run(Timing::Realtime, o.realtime_seconds, &dir)?;
        let ours = r.plant["latency_ns"]["wake_up"].clone();
        let cyclictest = which_exe("cyclictest").map(|exe| {
            let loops = (o.realtime_seconds * 1000.0).round() as u64;
            // Same core as the plant, same period and priority, histogram in 1 µs buckets.
            let outp = std::process::Command::new(&exe)
                .args(["-m", "-q", "-p", "80", "-i", "1000", "-a", "0", "-t", "1"])
                .args(["-h", "20000", "-l"])
                .arg(loops.to_string())
                .output();
            match outp {
                Ok(o) if o.status.success() => {
                    match cyclictest_percentiles(&String::from_utf8_lossy(&o.stdout)) {
                        Some(p) => json!({ "wake_up_ns": p, "command": "cyclictest -m -q -p 80 -i 1000 -a 0 -t 1 -h 20000 -l N" }),
                        None => json!({ "error": "no histogram in cyclictest's output" }),
                    }
                }
                Ok(o) => json!({ "error": format!("cyclictest failed: {} {}", o.status, String::from_utf8_lossy(&o.stderr).trim()) }),
                Err(e) => json!({ "error": format!("running {}: {e}", exe.display()) }),
            }
        });
        let ratio = cyclictest
            .as_ref()
            .and_then(|c| Some(ours["p99"].as_f64()? / c["wake_up_ns"]["p99"].as_f64()?));
        report.insert(
            "realtime".into(),
            json!({
                "seconds": o.realtime_seconds,
                "steps": r.plant["steps"],
                "deadline_misses": r.plant["timing"]["deadline_misses"],
                "late_commands": r.plant["timing"]["late_commands"],
                "samples_lost": r.plant["samples_lost"].as_u64().unwrap_or(0)
                    + r.controller["samples_lost"].as_u64().unwrap_or(0)
                    + r.recorder["samples_lost"].as_u64().unwrap_or(0),
                "degraded_reasons": r.plant["timing"]["degraded_reasons"],
                "latency_ns": {
                    "wake_up": ours,
                    "round_trip": r.plant["latency_ns"]["round_trip"],
                    "plant_to_controller": r.controller["latency_ns"]["plant_to_controller"],
                    "controller_to_plant": r.plant["latency_ns"]["controller_to_plant"],
                },
                "cyclictest": cyclictest.unwrap_or(json!({ "error": "cyclictest not installed (Debian: apt-get install rt-tests)" })),
                "wake_up_p99_ratio_to_cyclictest": ratio,
            }),
        );
        if memory_from.is_none() {
            memory_from = Some(("realtime", r));
        }
    }
    if want(BenchArg::Memory)
        && let Some((from, r)) = &memory_from
    {
        report.insert(
            "memory".into(),
            json!({
                "run": from,
                "peak_rss_kib": {
                    "plant": r.plant["memory"]["peak_rss_kib"],
                    "controller": r.controller["memory"]["peak_rss_kib"],
                    "recorder": r.recorder["peak_rss_kib"],
                },
                "steady_state_allocations": {
                    "plant": r.plant["memory"]["steady_state"],
                    "controller": r.controller["memory"]["steady_state"],
                },
            }),
        );
    }
    let report = Value::Object(report);
    let p = out.join("bench.json");
    std::fs::write(&p, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", p.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    if let Some(f) = &ipc {
        let p = &f.rtt_ns;
        println!(
            "ipc floor ({} B samples, cores {:?}): {} round trips, {:.0} /s; rtt ns p50 {} p90 {} p99 {} p99.9 {} max {}",
            f.sample_bytes,
            f.cores,
            f.round_trips,
            f.round_trips_per_s,
            p.p50,
            p.p90,
            p.p99,
            p.p999,
            p.max
        );
    }
    if let Some(l) = report.get("lockstep") {
        println!(
            "lockstep (plant + controller + recorder processes, cs-parallel, controller on): {} steps in {:.3} s = {:.0} steps/s, ratio to the IPC floor {:.3}, samples lost {}",
            l["steps"],
            l["loop_s"].as_f64().unwrap_or(f64::NAN),
            l["steps_per_s"].as_f64().unwrap_or(f64::NAN),
            l["ratio_to_ipc_floor"].as_f64().unwrap_or(f64::NAN),
            l["samples_lost"]
        );
    }
    if let Some(r) = report.get("realtime") {
        let w = &r["latency_ns"]["wake_up"];
        let us = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN) / 1000.0;
        println!(
            "realtime {} s: {} steps, {} deadline misses, {} late commands, samples lost {}",
            r["seconds"], r["steps"], r["deadline_misses"], r["late_commands"], r["samples_lost"]
        );
        println!(
            "  wake-up us (ours)        p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
            us(w, "p50"),
            us(w, "p99"),
            us(w, "p999"),
            us(w, "max")
        );
        let c = &r["cyclictest"];
        match c.get("wake_up_ns") {
            Some(cw) => println!(
                "  wake-up us (cyclictest)  p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}; p99 ratio ours/cyclictest {:.2}",
                us(cw, "p50"),
                us(cw, "p99"),
                us(cw, "p999"),
                us(cw, "max"),
                r["wake_up_p99_ratio_to_cyclictest"]
                    .as_f64()
                    .unwrap_or(f64::NAN)
            ),
            None => println!("  cyclictest: {}", c["error"].as_str().unwrap_or("?")),
        }
    }
    if let Some(m) = report.get("memory") {
        println!(
            "memory ({} run): peak RSS KiB plant {} controller {} recorder {}; steady-state allocations per step plant {} controller {}",
            m["run"].as_str().unwrap_or("?"),
            m["peak_rss_kib"]["plant"],
            m["peak_rss_kib"]["controller"],
            m["peak_rss_kib"]["recorder"],
            m["steady_state_allocations"]["plant"]["allocations_per_step"],
            m["steady_state_allocations"]["controller"]["allocations_per_step"]
        );
    }
    Ok(())
}

/// An executable on PATH.
fn which_exe(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(name))
        .find(|p| p.is_file())
}
