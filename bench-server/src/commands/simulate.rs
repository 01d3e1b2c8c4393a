//! `simulate`: the scenario offline, in one process, deterministic.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use bench_server::metrics::TipMetrics;
use bench_server::offline::{self, DT_S, Drive, RunSpec};

use super::render::print_tip_table;
use super::{controller_choice, inputs, pretty};
use crate::cli::{ControllerArg, RunFiles};

/// `report.json` of `simulate`.
#[derive(Serialize)]
struct SimulateReport {
    command: &'static str,
    mode: plant::Mode,
    controller: String,
    scenario: String,
    dt_s: f64,
    steps: u64,
    substepped_steps: u64,
    tip_in: Option<TipMetrics>,
    tip_out: Option<TipMetrics>,
    transitions: Vec<bench_server::transitions::TransitionMetrics>,
    trace_sha256: String,
    trace_csv: String,
    /// Why the controller stopped answering (a controller FMU's failed call): the run failed.
    controller_failure: Option<String>,
}

pub fn run(on: &ControllerArg, files: &RunFiles, out: &Path, json: bool) -> Result<()> {
    use bench_server::hil::ControllerChoice;
    let inp = inputs(files)?;
    let (kind, drive) = match controller_choice(on, files, &inp)? {
        ControllerChoice::Native(spec) => (spec.kind().to_string(), Drive::Scenario(spec)),
        ControllerChoice::Fmu(f) => (format!("fmu {}", f.path.display()), Drive::Fmu(f)),
        ControllerChoice::External => anyhow::bail!(
            "--controller external waits for a process of yours over shared memory: use `run`"
        ),
    };
    let plant = files.plant_fmu().map_err(anyhow::Error::msg)?;
    let run = offline::run_on(
        &RunSpec {
            params: inp.params.clone(),
            mode: inp.mode,
            scenario: inp.scenario.clone(),
            drive,
        },
        plant.as_ref(),
    )
    .map_err(|e| match (&e, &files.scenario) {
        // A scenario's mistake names the scenario.
        (offline::RunError::NoCanBus { .. }, Some(p)) => anyhow::anyhow!("{}: {e}", p.display()),
        (offline::RunError::Plant(_), _) => anyhow::Error::new(e).context("the plant FMU failed"),
        _ => anyhow::Error::new(e).context("building the plant and controller"),
    })?;
    // From here on the directory holds this run's files only.
    let mut outputs = super::outputs::Outputs::claim(out, "simulate", "report.json")?;
    let trace_path = outputs.write("trace.csv", run.csv.as_bytes())?;
    let report = SimulateReport {
        command: "simulate",
        mode: inp.mode,
        controller: kind.clone(),
        scenario: inp.scenario.name.clone(),
        dt_s: DT_S,
        steps: run.steps,
        substepped_steps: run.substepped_steps,
        tip_in: run.tip_in.clone(),
        tip_out: run.tip_out.clone(),
        transitions: run.transitions.clone(),
        trace_sha256: run.trace_sha256.clone(),
        trace_csv: trace_path.display().to_string(),
        controller_failure: run.controller_failure.clone(),
    };
    let png = outputs.path("trace.png")?;
    trace_figure(
        &png,
        &format!("simulate: {}, controller {kind}: trace", inp.mode),
        &run.trace,
        &inp.scenario,
        run.tip_in.as_ref(),
        run.tip_out.as_ref(),
    )?;
    let figures = transition_figures(
        &mut outputs,
        &format!("simulate: {}, controller {kind}", inp.mode),
        &[("", &run.trace)],
        &run.transitions,
    )?;
    let report_path = outputs.write("report.json", pretty(&report)?.as_bytes())?;
    // Written whole, and failed: the controller stopped answering (the trace shows the held
    // command and the safe state that followed).
    let failed = |r: &SimulateReport| -> Result<()> {
        match &r.controller_failure {
            Some(f) => Err(anyhow::anyhow!(
                "{f}; its steps from then on went unanswered (held, then the safe state): see {}",
                report_path.display()
            )),
            None => Ok(()),
        }
    };
    if json {
        print!("{}", pretty(&report)?);
        return failed(&report);
    }
    println!(
        "simulate: mode {}, controller {kind}, scenario {:?}, {} steps of {} ms",
        inp.mode,
        inp.scenario.name,
        run.steps,
        DT_S * 1e3
    );
    print_tip_table(&[("tip-in", &run.tip_in), ("tip-out", &run.tip_out)]);
    super::render::print_transition_table(&run.transitions);
    println!(
        "trace   {} (sha256 {})",
        trace_path.display(),
        run.trace_sha256
    );
    println!("figure  {}", png.display());
    for f in &figures {
        println!("figure  {}", f.display());
    }
    println!("report  {}", report_path.display());
    failed(&report)
}

/// One figure per transition (`transition-N.png`, N from 1), of each trace over the first's
/// transition window; returns the files written. (An earlier run's figures that this run does
/// not have were removed when `out` was claimed: a directory never mixes two runs' figures.)
pub fn transition_figures(
    out: &mut super::outputs::Outputs,
    title: &str,
    traces: &[(&str, &hil_runtime::trace::Table)],
    transitions: &[bench_server::transitions::TransitionMetrics],
) -> Result<Vec<std::path::PathBuf>> {
    let mut files = Vec::new();
    for (i, m) in transitions.iter().enumerate() {
        let png = out.path(&format!("transition-{}.png", i + 1))?;
        let window = (
            m.t_start_s - 0.3,
            m.t_end_s + bench_server::transitions::SETTLE_S,
        );
        bench_server::plot::transition_figure(
            &png,
            &format!("{title}: {} at {:.3} s", m.kind.label(), m.t_start_s),
            traces,
            window,
        )
        .with_context(|| format!("writing {}", png.display()))?;
        files.push(png);
    }
    Ok(files)
}

/// The trace figure of a run (`trace.png`): its tip windows marked with their metrics.
pub fn trace_figure(
    png: &Path,
    title: &str,
    trace: &hil_runtime::trace::Table,
    scenario: &hil_runtime::scenario::Scenario,
    tip_in: Option<&TipMetrics>,
    tip_out: Option<&TipMetrics>,
) -> Result<()> {
    let (tin, tout) = scenario.tip_windows();
    let mut tips = Vec::new();
    // The first second after each tip: where kick, jerk and bump live.
    if let Some((t0, t1)) = tin {
        tips.push(("tip-in", (t0, (t0 + 1.0).min(t1)), tip_in));
    }
    if let Some((t0, t1)) = tout {
        tips.push(("tip-out", (t0, (t0 + 1.0).min(t1)), tip_out));
    }
    bench_server::plot::trace_figure(png, title, trace, &tips)
        .with_context(|| format!("writing {}", png.display()))
}
