//! `bench fmu`: what an FMU or an external process costs against the bench's own, side by side
//! in one invocation: the step through FFI (controller and plant), lockstep steps/s, and the late
//! commands of a realtime run of each kind.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use bench_server::hil::{ControllerChoice, PlanArgs, run_processes};
use bench_server::report::RunReport;
use controller::DriveController;
use hil_runtime::plan::Timing;
use hil_runtime::rt;
use hil_runtime::scenario::Scenario;
use hil_runtime::stepper::{Command, Stepper};
use plant::{MachineTorques, Mode, Params, PlantInput, PlantModel};

/// The cost of one call, ns.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct StepCost {
    calls: usize,
    p50_ns: u64,
    p99_ns: u64,
    max_ns: u64,
}

fn cost(mut v: Vec<u64>) -> StepCost {
    v.sort_unstable();
    let at = |q: f64| v[((v.len() as f64 - 1.0) * q).round() as usize];
    StepCost {
        calls: v.len(),
        p50_ns: at(0.5),
        p99_ns: at(0.99),
        max_ns: *v.last().unwrap_or(&0),
    }
}

/// One run of a kind.
#[derive(Debug, Clone, Serialize)]
pub struct KindRun {
    kind: String,
    steps: u64,
    loop_s: f64,
    steps_per_s: f64,
    deadline_misses: u64,
    late_commands: u64,
    samples_lost: u64,
    safe_state_steps: u64,
}

/// `bench fmu`'s figures.
#[derive(Debug, Clone, Serialize)]
pub struct FmuBench {
    fmu: String,
    mode: Mode,
    /// Per step: the controller FMU's step (set inputs, doStep, get outputs) and the native
    /// paper controller's, each closing its own loop on the default scenario.
    controller_step: Vec<(String, StepCost)>,
    /// Per step: the exported plant FMU's doStep and the native plant's step, same inputs.
    plant_step: Vec<(String, StepCost)>,
    lockstep: Vec<KindRun>,
    realtime: Vec<KindRun>,
}

fn controller_cost(ctl: &mut dyn DriveController, params: &Params, mode: Mode) -> Result<StepCost> {
    let sc = Scenario::default_scenario();
    let names = ctl.signal_names().to_vec();
    let mut s = Stepper::with_signals(params, mode, &sc, &names)?;
    let mut t = Vec::with_capacity(s.steps() as usize + 1);
    while !s.done() {
        let v = s.view(None);
        let t0 = rt::monotonic_ns();
        let c = Command::from_controller(ctl, &v, names.len());
        t.push(rt::monotonic_ns() - t0);
        s.apply(&c);
    }
    if let Some(f) = ctl.failure() {
        bail!("{f}");
    }
    Ok(cost(t))
}

fn plant_cost(p: &mut dyn PlantModel) -> Result<StepCost> {
    p.set_initial_speed(0.0);
    let mut t = Vec::with_capacity(9000);
    for k in 0..9000u64 {
        let rem = if (1000..6000).contains(&k) {
            150.0
        } else {
            0.0
        };
        let input = PlantInput {
            torque_request: MachineTorques {
                ice_nm: 0.0,
                fem_nm: 0.0,
                rem_nm: rem,
            },
            brake_torque_nm: 0.0,
            grade_rad: 0.0,
        };
        let t0 = rt::monotonic_ns();
        p.step(&input, 0.0);
        t.push(rt::monotonic_ns() - t0);
        std::hint::black_box(p.measure());
    }
    if let Some(f) = p.failure() {
        bail!("{f}");
    }
    Ok(cost(t))
}

fn kind_run(
    kind: &str,
    timing: Timing,
    controller: ControllerChoice,
    plant: Option<hil_fmu::FmuSpec>,
    external_cmd: Option<&str>,
    dir: &Path,
) -> Result<KindRun> {
    let _ = std::fs::remove_dir_all(dir.join("runs"));
    let run_id = format!("bench-{}-{}", std::process::id(), kind.replace(' ', "-"));
    let (plan, scenario) = bench_server::hil::plan(&PlanArgs {
        mode: Some(Mode::CsSeries),
        timing,
        controller,
        plant,
        run_id: Some(run_id.clone()),
        external_wait_s: 30.0,
        ..PlanArgs::new(dir)
    })?;
    let mut external = match external_cmd {
        Some(cmd) => Some(
            std::process::Command::new("sh")
                .args(["-c", &format!("{cmd} --run-id {run_id}")])
                .stdout(std::process::Stdio::null())
                .spawn()
                .with_context(|| format!("starting {cmd}"))?,
        ),
        None => None,
    };
    let o = run_processes(&plan)?;
    if let Some(e) = external.as_mut() {
        let _ = e.wait();
    }
    if !o.failures.is_empty() {
        bail!("the {kind} run failed: {}", o.failures.join(", "));
    }
    let r = RunReport::without_metrics(&o, &scenario, bench_server::doctor::inspect());
    let p = o.plant.as_ref().context("the plant wrote no summary")?;
    Ok(KindRun {
        kind: kind.to_string(),
        steps: p.steps,
        loop_s: p.loop_s,
        steps_per_s: p.steps as f64 / p.loop_s,
        deadline_misses: r.timing.deadline_misses,
        late_commands: r.timing.late_commands,
        samples_lost: r.timing.samples_lost.total,
        safe_state_steps: r.timing.safe_state_steps,
    })
}

/// Runs the FMU benchmark with the controller FMU `fmu` (and `external_cmd`, when given).
pub fn run(fmu: &Path, external_cmd: Option<&str>, out: &Path) -> Result<FmuBench> {
    let params = Params::default();
    let mode = Mode::CsSeries;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let spec = hil_fmu::FmuSpec {
        path: fmu.to_path_buf(),
        mapping: None,
    };
    let sc = Scenario::default_scenario();
    let mut f = bench_server::offline::open_fmu_controller(&spec, &params, mode, &sc)?;
    let mut native =
        controller::ControllerSpec::default().build(&params, mode, hil_runtime::DT_S)?;
    let controller_step = vec![
        ("fmu".to_string(), controller_cost(&mut f, &params, mode)?),
        (
            "native paper".to_string(),
            controller_cost(native.as_mut(), &params, mode)?,
        ),
    ];
    drop(f);
    // The bench's own plant as an FMU, against itself.
    let plant_fmu = out.join("plant.fmu");
    hil_fmu::export::write(
        &hil_fmu::export::Export {
            mode,
            params_toml: plant::params::DEFAULT_PARAMS_TOML.to_string(),
            version: hil_fmu::FmiVersion::V3,
            stop_time_s: 10.0,
            binary: hil_fmu::export::find_binary()?,
        },
        &plant_fmu,
    )?;
    let plant_spec = hil_fmu::FmuSpec {
        path: plant_fmu.clone(),
        mapping: None,
    };
    let mut pf = bench_server::offline::plant_model(&params, mode, &sc, Some(&plant_spec))?;
    let mut pn = bench_server::offline::plant_model(&params, mode, &sc, None)?;
    let plant_step = vec![
        ("plant fmu (FMI 3.0)".to_string(), plant_cost(pf.as_mut())?),
        ("native plant".to_string(), plant_cost(pn.as_mut())?),
    ];
    drop(pf);
    let mut kinds: Vec<(
        &str,
        ControllerChoice,
        Option<hil_fmu::FmuSpec>,
        Option<&str>,
    )> = vec![
        (
            "native paper",
            ControllerChoice::Native(controller::ControllerSpec::default()),
            None,
            None,
        ),
        (
            "fmu controller",
            ControllerChoice::Fmu(spec.clone()),
            None,
            None,
        ),
        (
            "plant fmu",
            ControllerChoice::Native(controller::ControllerSpec::default()),
            Some(plant_spec),
            None,
        ),
    ];
    if let Some(cmd) = external_cmd {
        kinds.push(("external", ControllerChoice::External, None, Some(cmd)));
    }
    let mut lockstep = Vec::new();
    let mut realtime = Vec::new();
    for (kind, c, p, ext) in &kinds {
        lockstep.push(kind_run(
            kind,
            Timing::Lockstep,
            c.clone(),
            p.clone(),
            *ext,
            &out.join("lockstep"),
        )?);
        realtime.push(kind_run(
            kind,
            Timing::Realtime,
            c.clone(),
            p.clone(),
            *ext,
            &out.join("realtime"),
        )?);
    }
    Ok(FmuBench {
        fmu: fmu.display().to_string(),
        mode,
        controller_step,
        plant_step,
        lockstep,
        realtime,
    })
}

/// The figures, one line each.
pub fn render(f: &FmuBench) {
    println!("fmu ({}, {}, default scenario, 9 s):", f.fmu, f.mode);
    for (what, c) in f.controller_step.iter().chain(&f.plant_step) {
        println!(
            "  step {what:<22} p50 {:>8.2} us  p99 {:>8.2} us  max {:>8.2} us  ({} calls)",
            c.p50_ns as f64 / 1e3,
            c.p99_ns as f64 / 1e3,
            c.max_ns as f64 / 1e3,
            c.calls
        );
    }
    for (timing, runs) in [("lockstep", &f.lockstep), ("realtime", &f.realtime)] {
        for r in runs {
            println!(
                "  {timing:<8} {:<15} {} steps in {:.3} s = {:>7.0} steps/s; late commands {}, deadline misses {}, samples lost {}, safe-state steps {}",
                r.kind,
                r.steps,
                r.loop_s,
                r.steps_per_s,
                r.late_commands,
                r.deadline_misses,
                r.samples_lost,
                r.safe_state_steps
            );
        }
    }
}
