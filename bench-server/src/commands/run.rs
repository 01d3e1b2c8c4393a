//! `run`: a HIL run through the plant, controller (or io-bridge and an ECU) and recorder
//! processes. Plans the run, supervises it, merges the typed summaries into the report, judges
//! the budgets, draws the latency plot, renders.

use std::path::Path;

use anyhow::{Context, Result};

use bench_server::budget::BudgetFile;
use bench_server::hil::{PlanArgs, run_processes_with};
use bench_server::plot::Limit;
use bench_server::report::{CommandedBy, RunReport, RunVerdict};
use hil_runtime::latency::Hop;
use hil_runtime::plan::RunPlan;
use hil_runtime::rt;

use super::render::print_tip_table;
use super::{Verdict, controller_choice, inputs, pretty, write_out};
use crate::cli::{CanArgs, ControllerArg, RunFiles, TimingArgs};

/// The flags of `run` beyond the shared groups.
pub struct Extra {
    pub run_id: Option<String>,
    pub external_wait_s: f64,
    pub budgets: Option<std::path::PathBuf>,
}

/// Builds the plan from the command line.
fn plan(
    on: &ControllerArg,
    files: &RunFiles,
    x: &Extra,
    t: &TimingArgs,
    can: &CanArgs,
    out: &Path,
) -> Result<(RunPlan, hil_runtime::scenario::Scenario)> {
    let inp = inputs(files)?;
    let controller = match &can.ecu {
        Some(_) => {
            bench_server::hil::ControllerChoice::Native(controller::ControllerSpec::Uncontrolled {})
        }
        None => controller_choice(on, files, &inp)?,
    };
    if !(x.external_wait_s.is_finite() && x.external_wait_s > 0.0 && x.external_wait_s <= 3600.0) {
        anyhow::bail!(
            "--external-wait-s must be in (0, 3600] (got {})",
            x.external_wait_s
        );
    }
    bench_server::hil::plan(&PlanArgs {
        mode: Some(inp.mode),
        params: files.params.params.clone(),
        scenario: files.scenario.clone(),
        controller,
        plant: files.plant_fmu().map_err(anyhow::Error::msg)?,
        run_id: x.run_id.clone(),
        external_wait_s: x.external_wait_s,
        timing: t.timing,
        duration_s: t.duration,
        overrun: t.overrun,
        safe_after_steps: t.safe_after,
        ramp_nm_per_step: t.ramp_nm_per_ms,
        spin_us: t.spin_us,
        timeout_ms: t.timeout_ms,
        ecu_silence_ms: t.ecu_silence_ms,
        tty_workers_fifo: t.tty_workers_fifo,
        ecu: can.ecu.clone(),
        pedal: can.pedal.clone(),
        dbc: can.dbc.clone(),
        mapping: can.mapping.clone(),
        out: out.to_path_buf(),
    })
}

pub fn run(
    on: &ControllerArg,
    files: &RunFiles,
    x: &Extra,
    t: &TimingArgs,
    can: &CanArgs,
    out: &Path,
    json: bool,
) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let host = bench_server::doctor::inspect();
    let (plan, scenario) = plan(on, files, x, t, can, out)?;
    if let hil_runtime::plan::CommandSource::External = plan.commands {
        eprintln!(
            "run: waiting up to {:.0} s for an external controller on run id {} (services {}, docs/abi.md)",
            x.external_wait_s,
            plan.run_id,
            hil_samples::service_name(&plan.run_id, "*")
        );
    }
    let hops = plan.hops();
    let (budget_file, enforced) = match x.budgets.as_deref() {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading budget file {}", p.display()))?;
            let f = BudgetFile::from_toml_str(&text)
                .and_then(|f| f.check_hops(&hops, plan.timing.as_str()).map(|_| f))
                .with_context(|| format!("budget file {}", p.display()))?;
            (f, true)
        }
        None => (
            BudgetFile::defaults().only_hops(&hops),
            host.realtime_capable,
        ),
    };
    let bar = progress_bar(json, plan.steps, "steps");
    let mut show = |p: &hil_samples::Progress| {
        if let Some(b) = &bar {
            b.set_position(p.steps);
            b.set_message(format!(
                "late {} miss {} safe {}",
                p.late_commands, p.deadline_misses, p.safe_state_steps
            ));
        }
    };
    let outcome = run_processes_with(
        &plan,
        bar.is_some()
            .then_some(&mut show as &mut dyn FnMut(&hil_samples::Progress)),
    )?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let out = &plan.out;
    let mut report = RunReport::new(&outcome, &scenario, host);
    report.budgets = budget_file.judge(&report, enforced);
    report
        .budgets
        .extend(budget_file.verdict_limits_not_in().judge(&report, true));
    report.budgets_enforced = enforced;
    report.verdict = RunVerdict::of(&report);
    let curves: Vec<(Hop, Vec<(f64, f64)>)> = hops
        .iter()
        .filter_map(|h| {
            let t = std::fs::read_to_string(out.join("latency").join(format!("{h}.hgrm"))).ok()?;
            Some((*h, hil_runtime::latency::parse_hgrm(&t)))
        })
        .collect();
    if !curves.is_empty() {
        let png = out.join("latency.png");
        let mut limits = vec![Limit {
            label: "period 1 ms".into(),
            hop: None,
            us: plan.period_ns() as f64 / 1000.0,
        }];
        limits.extend(
            budget_file
                .latency_limits()
                .into_iter()
                .map(|(name, hop, ns)| Limit {
                    label: format!("{name} <= {} us", ns / 1000.0),
                    hop: Some(hop),
                    us: ns / 1000.0,
                }),
        );
        match bench_server::plot::plot_percentiles(
            &png,
            &format!(
                "latency per hop, realtime run {} ({} steps)",
                plan.run_id, report.steps
            ),
            &curves,
            &limits,
        ) {
            Ok(()) => report.latency_png = Some(png),
            Err(e) => figure_failed(&mut report, &png, &format!("{e:#}")),
        }
    }
    if let Some(csv) = &report.trace_csv
        && let Ok(trace) = hil_runtime::trace::Table::read_path(csv)
        && trace.rows() >= 2
    {
        let png = out.join("trace.png");
        match super::simulate::trace_figure(
            &png,
            &format!(
                "run {} ({}, {}): trace",
                plan.run_id,
                plan.mode,
                plan.timing.as_str()
            ),
            &trace,
            &scenario,
            report.tip_in.as_ref(),
            report.tip_out.as_ref(),
        ) {
            Ok(()) => report.trace_png = Some(png),
            Err(e) => figure_failed(&mut report, &png, &format!("{e:#}")),
        }
    }
    let report_path = write_out(out, "report.json", pretty(&report)?.as_bytes())?;
    if json {
        print!("{}", pretty(&report)?);
    } else {
        render(&report);
    }
    let v = &report.verdict;
    if v.pass {
        return Ok(());
    }
    let why: Vec<&str> = v.failures.iter().map(|f| f.what.as_str()).collect();
    Err(Verdict {
        code: v.exit_code,
        message: format!(
            "the run {} ({}); report {}",
            if v.invalid {
                "is invalid"
            } else {
                "failed its budgets"
            },
            why.join("; "),
            report_path.display()
        ),
    }
    .into())
}

/// A figure that could not be written (a full disk): no partial file left, the report says so.
fn figure_failed(report: &mut RunReport, png: &Path, e: &str) {
    let _ = std::fs::remove_file(png);
    let w = format!("{} not written: {e}", png.display());
    eprintln!("warning: {w}");
    report.warnings.push(w);
}

/// A progress bar on stderr when it is a terminal and the output is text (none otherwise).
pub fn progress_bar(json: bool, len: u64, unit: &str) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    if json || !std::io::stderr().is_terminal() {
        return None;
    }
    let b = indicatif::ProgressBar::new(len);
    b.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {unit} {{msg}}"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    Some(b)
}

fn render(r: &RunReport) {
    let t = &r.timing;
    let by = match &r.commanded_by {
        CommandedBy::Controller { kind } => format!("controller {kind}"),
        CommandedBy::Ecu { bus } => format!("external ECU on {bus}"),
        CommandedBy::Fmu { path } => format!("controller FMU {path}"),
        CommandedBy::External => "external controller process".to_string(),
    };
    println!(
        "run ({}, plant, controller/io-bridge and recorder processes over iceoryx2): mode {}, {by}, {} steps{}",
        t.mode.as_str(),
        r.mode,
        r.steps,
        if t.degraded {
            format!(" (DEGRADED: {:?})", t.degraded_reasons)
        } else {
            String::new()
        }
    );
    let l = &t.samples_lost;
    println!(
        "timing: deadline misses {} (overruns {}, policy {}), late commands {}, safe-state steps {}, samples lost {} (commands {}, states {}, trace rows {}, driver inputs {})",
        t.deadline_misses,
        t.overruns,
        t.overrun_policy.map_or("-".to_string(), |p| p.to_string()),
        t.late_commands,
        t.safe_state_steps,
        l.total,
        l.commands,
        l.states,
        l.trace_rows,
        l.driver_inputs
    );
    if !r.latency.is_empty() {
        println!(
            "{:<20} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9}",
            "latency (us)", "count", "min", "p50", "p90", "p99", "p99.9", "max"
        );
        for (hop, p) in &r.latency {
            let us = |v: u64| v as f64 / 1000.0;
            println!(
                "{:<20} {:>8} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>9.1}",
                hop.as_str(),
                p.count,
                us(p.min),
                us(p.p50),
                us(p.p90),
                us(p.p99),
                us(p.p999),
                us(p.max)
            );
        }
    }
    print_tip_table(&[("tip-in", &r.tip_in), ("tip-out", &r.tip_out)]);
    super::render::print_transition_table(&r.transitions);
    println!(
        "trace   {} (sha256 {}){}",
        r.trace_csv
            .as_ref()
            .map_or("-".into(), |p| p.display().to_string()),
        r.trace_sha256.as_deref().unwrap_or("-"),
        if r.trace_complete { "" } else { " INCOMPLETE" }
    );
    if let Some(png) = &r.latency_png {
        println!(
            "latency {}, per-hop .hgrm/.hlog in latency/, overruns in overruns.csv",
            png.display()
        );
    }
    render_budgets(&r.budgets, r.budgets_enforced);
    let v = &r.verdict;
    match (v.pass, v.invalid) {
        (true, _) => println!("verdict: PASS"),
        (false, invalid) => {
            println!(
                "verdict: FAIL, {} (exit {})",
                if invalid {
                    "the run is invalid"
                } else {
                    "budgets failed"
                },
                v.exit_code
            );
            for f in &v.failures {
                println!("  {:<18} {}", format!("{:?}", f.kind), f.what);
            }
        }
    }
}

fn render_budgets(verdicts: &[bench_server::budget::Verdict], enforced: bool) {
    println!(
        "budgets ({}):",
        if enforced {
            "enforced"
        } else {
            "latency defaults reported only: this host is not real-time capable (see bench-server doctor), they are sized for PREEMPT_RT; the rest enforced"
        }
    );
    for v in verdicts {
        println!(
            "  {:<24} limit {:>10} value {:>10}  {:<4} {}",
            v.name,
            v.limit,
            v.value.map_or("-".to_string(), |x| format!("{x}")),
            match (v.value, v.pass) {
                (None, _) => "n/a",
                (_, true) => "PASS",
                _ => "FAIL",
            },
            if v.enforced { "enforced" } else { "reported" }
        );
    }
}
