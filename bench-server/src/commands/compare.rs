//! `compare`: uncontrolled vs controlled per mode, the controller's targets, the robustness
//! grid; exits non-zero when a target fails.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use bench_server::metrics::{MetricsConfig, TipMetrics};
use plant::Mode;

use super::render::fmt_opt;
use crate::cli::{CaseArg, RunFiles};

/// `compare.json` and `compare --json`.
#[derive(Serialize)]
struct CompareReport<'a> {
    command: &'static str,
    /// The actuators of `modes`: `as given` (the parameter file's), or `ideal` with
    /// `--actuators`.
    actuators: &'static str,
    modes: &'a [bench_server::compare::ModeComparison],
    robustness: Option<&'a Vec<bench_server::compare::Robustness>>,
    /// With `--seeds N` (N > 1): every seed's result per mode (ideal actuators; with
    /// `--actuators` the real ones' follow), the worst seed's comparison being `modes`'.
    seeds: Option<&'a Vec<bench_server::compare::SeedSweep>>,
    /// With `--robustness --seeds N` (N > 1): every seed's grid verdict per mode, the worst
    /// seed's grid being `robustness`' (a grid's target holds only if it holds on every seed).
    robustness_seeds: Option<&'a Vec<bench_server::compare::GridSeedSweep>>,
    /// With `--actuators`: the same comparison with real actuators.
    real_actuators: Option<RealActuators<'a>>,
    /// With `--case`: that vehicle of the grid, per mode.
    case: Option<&'a Vec<CaseVerdict>>,
    all_targets_met: bool,
}

/// One vehicle of the robustness grid (`compare --case`) and its verdict.
#[derive(Serialize)]
struct CaseVerdict {
    mode: Mode,
    #[serde(flatten)]
    case: bench_server::compare::RobustCase,
    /// The grid's kick limit (of the nominal uncontrolled kick, exclusive).
    kick_limit: f64,
    /// The grid's least jerk ratio.
    jerk_ratio_limit: f64,
    /// The grid's targets met (settled, kick, jerk).
    meets_targets: bool,
    /// Whether it decides the exit code: designed on the nominal vehicle (`--design-on`
    /// nominal); the other designs are diagnostics, reported only.
    binding: bool,
}

/// The comparison with real actuators (`compare --actuators`).
#[derive(Serialize)]
struct RealActuators<'a> {
    /// `the parameter file's` or `typical` (plant::actuator's `TYPICAL_*`, the file's ideal).
    source: &'static str,
    ice: plant::actuator::ActuatorSpec,
    fem: plant::actuator::ActuatorSpec,
    rem: plant::actuator::ActuatorSpec,
    modes: &'a [bench_server::compare::ModeComparison],
}

/// What `compare` (over the modes) is asked for.
pub struct Options {
    /// Also the robustness grid.
    pub robustness: bool,
    /// Its spread.
    pub spread: f64,
    /// Ideal and real actuators side by side.
    pub actuators: bool,
    /// Noise seeds per mode.
    pub seeds: u64,
    /// What each grid case's controller is designed on.
    pub design: bench_server::compare::GridDesign,
    /// Which grid.
    pub extent: bench_server::compare::GridExtent,
    /// One vehicle of the grid instead of all of it.
    pub case: Option<CaseArg>,
    /// Runs at once.
    pub jobs: usize,
}

pub fn run(opt: Options, files: &RunFiles, out: &Path, json: bool) -> Result<()> {
    use bench_server::compare;
    let Options {
        robustness: robust,
        spread,
        actuators,
        seeds,
        design,
        extent,
        case,
        jobs,
    } = opt;
    if jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    if !(spread.is_finite() && spread > 0.0 && spread < 0.9) {
        bail!("--spread must be within (0, 0.9) (got {spread})");
    }
    let given = hil_runtime::files::params(files.params.params.as_deref())?;
    if seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    if seeds > 1 && given.sensors.accel_noise_rms_mps2 == 0.0 {
        bail!(
            "--seeds {seeds}: the parameter file has no acceleration noise ([sensors] accel_noise_rms_mps2), so every seed gives the same runs"
        );
    }
    // With --actuators: ideal first, then real (the file's, or the typical ones if it has
    // none), side by side.
    let (params, real) = if actuators {
        let (real, source) = if given.ideal_actuators() {
            (given.with_typical_actuators(), "typical")
        } else {
            (given.clone(), "the parameter file's")
        };
        (given.with_ideal_actuators(), Some((real, source)))
    } else {
        (given, None)
    };
    let at = case.map(|c| grid_point(c, &params)).transpose()?;
    let scenario = hil_runtime::files::scenario(files.scenario.as_deref())?;
    // compare rates the paper's controller against the uncontrolled vehicle.
    let cfg = match hil_runtime::files::controller_spec(files.controller_config.as_deref())? {
        controller::ControllerSpec::Paper(c) => c,
        other => bail!(
            "compare rates the paper's controller; the controller file is of kind {:?}",
            other.kind()
        ),
    };
    let modes: Vec<Mode> = match files.mode.mode {
        Some(m) => vec![m],
        None => Mode::ALL.to_vec(),
    };
    // From here on the directory holds this run's files only.
    let mut outputs = super::outputs::Outputs::claim(out, "compare", "compare.json")?;
    let out = &mut outputs;
    // The grid's cases per mode: 81 vehicles, times the actuator and delay levels it extends by.
    let cases = if robust {
        let (act, delays) = extent.levels(&params);
        81 * act.len() * delays.len()
    } else {
        at.is_some() as usize
    };
    let sets = 1 + real.is_some() as usize;
    let bar = super::run::progress_bar(
        json,
        (modes.len() * (sets * seeds as usize + cases * if robust { seeds as usize } else { 1 }))
            as u64,
        "runs",
    );
    let mut results = Vec::new();
    let mut robust_results = Vec::new();
    let mut real_results = Vec::new();
    let mut sweeps = Vec::new();
    let mut grid_sweeps = Vec::new();
    let mut case_results = Vec::new();
    for &m in &modes {
        let mut one = |p: &plant::Params, suffix: &str| -> Result<_> {
            let c = if seeds > 1 {
                let (_, sweep) =
                    compare::compare_seeds(p, m, &scenario, &cfg, (p.sensors.seed, seeds), jobs)
                        .with_context(|| format!("mode {m}, {seeds} seeds"))?;
                // The worst seed's runs written and drawn.
                let mut worst = p.clone();
                worst.sensors.seed = sweep.worst_seed;
                let c = compare_one(&worst, m, &scenario, &cfg, &mut *out, suffix)?;
                sweeps.push(sweep);
                c
            } else {
                compare_one(p, m, &scenario, &cfg, &mut *out, suffix)?
            };
            if let Some(b) = &bar {
                b.inc(seeds);
            }
            Ok(c)
        };
        results.push(one(&params, "")?);
        if let Some((rp, _)) = &real {
            real_results.push(one(rp, "-real")?);
        }
        if robust {
            let spec = compare::GridSpec {
                spread,
                design,
                extent,
                jobs,
            };
            let mut tick = |_: usize, _: usize| {
                if let Some(b) = &bar {
                    b.inc(1);
                    b.set_message(format!("robustness {m}"));
                }
            };
            // With noise seeds every seed's grid: each seed's cases in grid-MODE-seed-S.csv,
            // the worst seed's grid the one judged and written as with one seed.
            let (seed, r) = if seeds > 1 {
                let compare::GridSeeds {
                    mut grids,
                    sweep,
                    worst,
                } = compare::robustness_seeds(
                    &params,
                    m,
                    &scenario,
                    &cfg,
                    &spec,
                    (params.sensors.seed, seeds),
                    &mut tick,
                )
                .with_context(|| format!("robustness, mode {m}, {seeds} seeds"))?;
                for (s, g) in &grids {
                    let mut csv = Vec::new();
                    compare::write_grid_csv(&mut csv, &g.grid).context("the grid as CSV")?;
                    out.write(&format!("grid-{m}-seed-{s}.csv"), &csv)?;
                }
                grid_sweeps.push(sweep);
                grids.swap_remove(worst)
            } else {
                let r = compare::robustness_with(&params, m, &scenario, &cfg, &spec, &mut tick)
                    .with_context(|| format!("robustness, mode {m}"))?;
                (params.sensors.seed, r)
            };
            // The worst case again on the seed it was judged on: its traces give its kick.
            let mut at = params.clone();
            at.sensors.seed = seed;
            write_case(
                &at,
                (m, &scenario, &cfg),
                (&r.worst_kick_case, design),
                &mut *out,
                "worst",
            )?;
            let mut grid = Vec::new();
            compare::write_grid_csv(&mut grid, &r.grid).context("the grid as CSV")?;
            out.write(&format!("grid-{m}.csv"), &grid)?;
            robust_results.push(r);
        }
        if let Some(at) = at {
            let c = compare::robust_case(&params, m, &scenario, &cfg, at, design)
                .with_context(|| format!("mode {m}, the case {}", point(&at)))?;
            if let Some(b) = &bar {
                b.inc(1);
            }
            write_case(
                &params,
                (m, &scenario, &cfg),
                (&c, design),
                &mut *out,
                "case",
            )?;
            case_results.push(CaseVerdict {
                mode: m,
                meets_targets: c.meets_targets(),
                binding: design == compare::GridDesign::Nominal,
                kick_limit: compare::GRID_KICK_LIMIT,
                jerk_ratio_limit: compare::GRID_JERK_RATIO_LIMIT,
                case: c,
            });
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let all_pass = results
        .iter()
        .chain(&real_results)
        .all(|c| c.targets.iter().all(|t| t.pass))
        && robust_results.iter().all(|r| r.pass || !r.binding())
        && case_results.iter().all(|c| c.meets_targets || !c.binding);
    let report = CompareReport {
        command: "compare",
        actuators: if real.is_some() { "ideal" } else { "as given" },
        modes: &results,
        robustness: robust.then_some(&robust_results),
        seeds: (seeds > 1).then_some(&sweeps),
        robustness_seeds: (robust && seeds > 1).then_some(&grid_sweeps),
        real_actuators: real.as_ref().map(|(p, source)| RealActuators {
            source,
            ice: p.ice.actuator(),
            fem: p.fem.actuator(),
            rem: p.rem.actuator(),
            modes: &real_results,
        }),
        case: at.is_some().then_some(&case_results),
        all_targets_met: all_pass,
    };
    let path = out.write("compare.json", super::pretty(&report)?.as_bytes())?;
    let out = out.dir();
    if json {
        print!("{}", super::pretty(&report)?);
        return verdict(all_pass, &path);
    }
    if let Some((p, source)) = &real {
        println!("ideal actuators (the paper's: torque as asked within the step)");
        print_table(&results);
        println!(
            "real actuators ({source}): FEM/REM lag {} / {} s, rate limit {} / {} Nm/s; ICE delay {} s, manifold {} s, spark {} Nm",
            p.fem.torque_time_constant_s,
            p.rem.torque_time_constant_s,
            p.fem.torque_rate_limit_nm_per_s,
            p.rem.torque_rate_limit_nm_per_s,
            p.ice.torque_delay_s,
            p.ice.manifold_time_constant_s,
            p.ice.spark_reduction_limit_nm,
        );
        print_table(&real_results);
    } else {
        print_table(&results);
    }
    print_seeds(&sweeps);
    print_robustness(&robust_results);
    print_grid_seeds(&grid_sweeps);
    print_cases(&case_results);
    println!(
        "report {}, figures {}/compare-MODE{}.png{}",
        path.display(),
        out.display(),
        if real.is_some() { "[-real]" } else { "" },
        if robust {
            format!(
                ", every grid case {}/grid-MODE.csv{}",
                out.display(),
                if seeds > 1 {
                    " (the worst seed's; each seed's grid-MODE-seed-S.csv)"
                } else {
                    ""
                }
            )
        } else if at.is_some() {
            format!(
                ", the case's {}/compare-MODE-case.png and trace-MODE-{{off,on}}-case.csv",
                out.display()
            )
        } else {
            String::new()
        }
    );
    verdict(all_pass, &path)
}

/// One mode compared, its traces and figure written (names ending in `suffix`).
fn compare_one(
    params: &plant::Params,
    m: Mode,
    scenario: &hil_runtime::scenario::Scenario,
    cfg: &controller::ControllerConfig,
    out: &mut super::outputs::Outputs,
    suffix: &str,
) -> Result<bench_server::compare::ModeComparison> {
    use bench_server::compare;
    let c = compare::compare_mode(params, m, scenario, cfg).with_context(|| format!("mode {m}"))?;
    let (off, on) = compare::run_pair(params, m, scenario, cfg)?;
    for (name, r) in [("off", &off), ("on", &on)] {
        out.write(&format!("trace-{m}-{name}{suffix}.csv"), r.csv.as_bytes())?;
    }
    let fig = out.path(&format!("compare-{m}{suffix}.png"))?;
    compare::write_figure(&fig, m, scenario, &off, &on)
        .with_context(|| format!("writing {}", fig.display()))?;
    Ok(c)
}

/// A vehicle of the grid run again, its traces (`trace-MODE-{off,on}-TAG.csv`) and figure
/// (`compare-MODE-TAG.png`) written: the grid's worst-kick case (`worst`), the case a user looks
/// at when the grid fails, or the one asked for (`case`).
fn write_case(
    params: &plant::Params,
    (m, scenario, cfg): (
        Mode,
        &hil_runtime::scenario::Scenario,
        &controller::ControllerConfig,
    ),
    (c, design): (
        &bench_server::compare::RobustCase,
        bench_server::compare::GridDesign,
    ),
    out: &mut super::outputs::Outputs,
    tag: &str,
) -> Result<()> {
    use bench_server::compare;
    let (off, on) = compare::case_runs(
        params,
        m,
        scenario,
        cfg,
        c.factors,
        c.actuator_time_factor,
        c.sensor_delay_samples,
        design,
    )
    .with_context(|| format!("robustness, mode {m}: the case {} again", case(c)))?;
    for (name, r) in [("off", &off), ("on", &on)] {
        out.write(&format!("trace-{m}-{name}-{tag}.csv"), r.csv.as_bytes())?;
    }
    let fig = out.path(&format!("compare-{m}-{tag}.png"))?;
    let what = if tag == "worst" {
        "the grid's worst kick"
    } else {
        "a case of the grid"
    };
    compare::write_figure_titled(
        &fig,
        &format!(
            "{m}: {what}, {}{} (controller designed on {design}): uncontrolled (off) vs controlled (on)",
            case(c),
            // With noise the case is a sample of its seed (`--seeds`: the worst seed's).
            if params.sensors.accel_noise_rms_mps2 > 0.0 {
                format!(", noise seed {}", params.sensors.seed)
            } else {
                String::new()
            }
        ),
        scenario,
        &off,
        &on,
    )
    .with_context(|| format!("writing {}", fig.display()))
}

/// The grid point `--case` names, its defaults filled in from the parameters (actuators as
/// they are, the acceleration's own delay).
fn grid_point(c: CaseArg, params: &plant::Params) -> Result<bench_server::compare::GridPoint> {
    let act = c.actuator_time_factor.unwrap_or(1.0);
    if params.ideal_actuators() && act != 1.0 {
        bail!(
            "--case: actuator time factor {act}, but the parameter file's actuators are ideal (no time constants to scale); leave it out or give 1"
        );
    }
    if let Some(d) = c.sensor_delay_samples
        && d as usize > plant::sensor::MAX_DELAY_SAMPLES
    {
        bail!(
            "--case: a delay of {d} samples is more than the sensor model's {}",
            plant::sensor::MAX_DELAY_SAMPLES
        );
    }
    Ok(bench_server::compare::GridPoint {
        factors: c.factors,
        actuator_time_factor: act,
        sensor_delay_samples: c
            .sensor_delay_samples
            .unwrap_or(params.sensors.accel_delay_samples),
    })
}

fn point(p: &bench_server::compare::GridPoint) -> String {
    format!(
        "{:?} actuators x{} delay {}",
        p.factors, p.actuator_time_factor, p.sensor_delay_samples
    )
}

/// Per mode the `--case` vehicle against the grid's targets.
fn print_cases(cases: &[CaseVerdict]) {
    for c in cases {
        let r = &c.case;
        println!(
            "case {:<12} {} (controller designed on {}): kick {:.4} m/s^2, {:.3} of the nominal uncontrolled kick (limit < {}), jerk ratio {:.2} (limit >= {}), settled: {}  {}; tip-out kick {:.4} m/s^2, {:.3} of the nominal uncontrolled one (reported); largest tip-in drop {:.4} m/s^2, {:.3} of the nominal uncontrolled kick (reported)",
            c.mode.to_string(),
            case(r),
            r.design,
            r.kick_mps2,
            r.kick_vs_nominal_uncontrolled,
            c.kick_limit,
            r.jerk_ratio,
            c.jerk_ratio_limit,
            r.stable,
            verdict_word(c.meets_targets, c.binding),
            r.tip_out_kick_mps2,
            r.tip_out_kick_vs_nominal_uncontrolled,
            r.largest_drop_mps2,
            r.largest_drop_vs_nominal_uncontrolled,
        );
    }
}

/// Per mode (and actuator set) the spread over the seeds.
fn print_seeds(sweeps: &[bench_server::compare::SeedSweep]) {
    for s in sweeps {
        let mut k: Vec<f64> = s.seeds.iter().filter_map(|r| r.kick_ratio).collect();
        k.sort_by(f64::total_cmp);
        let spread = match (k.first(), k.last()) {
            (Some(lo), Some(hi)) => format!(
                "kick ratio min {lo:.1}x median {:.1}x max {hi:.1}x",
                k[k.len() / 2]
            ),
            _ => "no kick ratio".to_string(),
        };
        println!(
            "seeds {:<12} {} seeds from {}: {spread}; every target met on {} of {}; reported: seed {} (the worst)",
            s.mode.as_str(),
            s.seeds.len(),
            s.seeds[0].seed,
            s.passed,
            s.seeds.len(),
            s.worst_seed
        );
    }
}

fn print_table(results: &[bench_server::compare::ModeComparison]) {
    let f = |v: Option<f64>, p: usize| fmt_opt(v, p);
    println!(
        "{:<12} {:<8} {:>10} {:>10} {:>9} {:>11}",
        "mode", "tip-in", "kick m/s2", "jerk m/s2", "bump deg", "response s"
    );
    for c in results {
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
        let rates: Vec<String> = c
            .torque_rates
            .iter()
            .map(|r| {
                format!(
                    "{} p99 {:.0} max {:.0}{}",
                    r.source,
                    r.requested_p99_nm_per_s,
                    r.requested_max_nm_per_s,
                    r.limit_nm_per_s
                        .map_or(String::new(), |l| format!(" (limit {l:.0})"))
                )
            })
            .collect();
        println!("{:<21} torque rate asked, Nm/s: {}", "", rates.join(", "));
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
}

/// A grid case's factors: stiffness, damping, inertia, mass, then the actuators' time factor and
/// the sensor delay where the grid has them.
fn case(c: &bench_server::compare::RobustCase) -> String {
    let mut s = format!("{:?}", c.factors);
    if c.actuator_time_factor != 1.0 {
        s += &format!(" actuators x{}", c.actuator_time_factor);
    }
    if c.sensor_delay_samples != 0 {
        s += &format!(" delay {} samples", c.sensor_delay_samples);
    }
    s
}

fn print_robustness(robust_results: &[bench_server::compare::Robustness]) {
    if let Some(r) = robust_results.iter().find(|r| !r.binding()) {
        println!(
            "robustness: each case's controller designed on {} (a diagnostic: the grid's target designs on the nominal vehicle, so its verdict is reported, not binding)",
            r.design
        );
    }
    if robust_results
        .iter()
        .any(|r| r.extent == bench_server::compare::GridExtent::DesignPoint)
    {
        println!(
            "robustness: the 81 vehicles at the vehicle's own actuators and delay alone (--grid design-point); the extended grid, the target, was not run"
        );
    }
    for r in robust_results {
        // The first few on the screen; every one in compare.json.
        const SHOWN: usize = 5;
        if !r.unsettled.is_empty() {
            let first: Vec<String> = r.unsettled.iter().take(SHOWN).map(case).collect();
            println!(
                "robustness {:<12} {} of {} cases unsettled: {}{}",
                r.mode.as_str(),
                r.unsettled.len(),
                r.cases,
                first.join("; "),
                if r.unsettled.len() > SHOWN {
                    "; ... (all in compare.json)"
                } else {
                    ""
                }
            );
        }
    }
    for r in robust_results {
        println!(
            "robustness {:<12} {} cases, all stable: {}, worst kick / nominal uncontrolled kick {:.3} (limit < {}; {} of {} cases over) at {}, worst jerk ratio {:.2} (limit >= {}) at {}  {}",
            r.mode.as_str(),
            r.cases,
            r.all_stable,
            r.worst_kick_vs_nominal_uncontrolled,
            bench_server::compare::GRID_KICK_LIMIT,
            r.over_kick_limit,
            r.cases,
            case(&r.worst_kick_case),
            r.worst_jerk_ratio,
            bench_server::compare::GRID_JERK_RATIO_LIMIT,
            case(&r.worst_jerk_case),
            verdict_word(r.pass, r.binding())
        );
        println!(
            "robustness {:<12} tip-out (reported, not judged): worst kick / nominal uncontrolled tip-out kick {:.3} at {}",
            r.mode.as_str(),
            r.worst_tip_out_kick_vs_nominal_uncontrolled,
            case(&r.worst_tip_out_case),
        );
        println!(
            "robustness {:<12} largest tip-in drop (reported, not judged; the kick is the first): worst / nominal uncontrolled kick {:.3} at {}, {} of the {} cases within the kick limit with a larger drop over it",
            r.mode.as_str(),
            r.worst_largest_drop_vs_nominal_uncontrolled,
            case(&r.worst_largest_drop_case),
            r.drop_over_kick_limit,
            r.cases - r.over_kick_limit,
        );
        // The controller issue's grid at the vehicle's own actuators and delay, when the grid
        // is extended beyond it: how much of a failure is the extension's.
        match &r.design_point {
            Some(d) if d.cases < r.cases => println!(
                "robustness {:<12} of which at the vehicle's actuators (x{}) and delay ({} samples): {} cases, all stable: {}, worst kick / nominal uncontrolled kick {:.3} ({} over), worst jerk ratio {:.2}  {}",
                r.mode.as_str(),
                d.actuator_time_factor,
                d.sensor_delay_samples,
                d.cases,
                d.all_stable,
                d.worst_kick_vs_nominal_uncontrolled,
                d.over_kick_limit,
                d.worst_jerk_ratio,
                verdict_word(d.pass, r.binding())
            ),
            Some(_) => {}
            None => println!(
                "robustness {:<12} the vehicle's own acceleration delay is not on the grid: no design-point figures",
                r.mode.as_str()
            ),
        }
    }
}

/// Per mode, the grid's verdict on each noise seed (`--robustness --seeds N`).
fn print_grid_seeds(sweeps: &[bench_server::compare::GridSeedSweep]) {
    for s in sweeps {
        let (first, last) = (s.seeds[0].seed, s.seeds[s.seeds.len() - 1].seed);
        let (over, worst) = per_seed(
            s.seeds
                .iter()
                .map(|g| (g.over_kick_limit, g.worst_kick_vs_nominal_uncontrolled)),
        );
        println!(
            "robustness {:<12} seeds {first}-{last}: targets met on {} of {} (cases over the kick limit {}; worst kick {}); reported: seed {} (the worst)",
            s.mode.as_str(),
            s.passed,
            s.seeds.len(),
            over,
            worst,
            s.worst_seed,
        );
        let (hidden, worst_drop) = per_seed(s.seeds.iter().map(|g| {
            (
                g.drop_over_kick_limit,
                g.worst_largest_drop_vs_nominal_uncontrolled,
            )
        }));
        println!(
            "robustness {:<12} seeds {first}-{last}: largest tip-in drop (reported, not judged): cases within the kick limit with a larger drop over it {hidden}; worst drop {worst_drop}",
            s.mode.as_str(),
        );
        let dp: Vec<&bench_server::compare::DesignPointGrid> = s
            .seeds
            .iter()
            .filter_map(|g| g.design_point.as_ref())
            .collect();
        if let Some(d0) = dp
            .first()
            .filter(|d| dp.len() == s.seeds.len() && d.cases < s.seeds[0].cases)
        {
            let (over, worst) = per_seed(
                dp.iter()
                    .map(|d| (d.over_kick_limit, d.worst_kick_vs_nominal_uncontrolled)),
            );
            println!(
                "robustness {:<12} of which at the vehicle's actuators (x{}) and delay ({} samples): met on {} of {} seeds (over {}; worst kick {})",
                s.mode.as_str(),
                d0.actuator_time_factor,
                d0.sensor_delay_samples,
                s.design_point_passed,
                s.seeds.len(),
                over,
                worst,
            );
        }
    }
}

/// Each seed's cases over the kick limit and worst kick, as two space-separated lists.
fn per_seed(seeds: impl Iterator<Item = (usize, f64)>) -> (String, String) {
    let (over, worst): (Vec<String>, Vec<String>) = seeds
        .map(|(o, w)| (o.to_string(), format!("{w:.3}")))
        .unzip();
    (over.join(" "), worst.join(" "))
}

/// compare exits non-zero when a target fails.
fn verdict(all_pass: bool, path: &Path) -> Result<()> {
    if !all_pass {
        bail!("a target failed (see the table, or {})", path.display());
    }
    Ok(())
}

/// PASS / FAIL of a target, and for one that does not decide the verdict, its result as reported.
fn verdict_word(pass: bool, binding: bool) -> &'static str {
    match (pass, binding) {
        (true, true) => "PASS",
        (false, true) => "FAIL",
        (true, false) => "met (reported)",
        (false, false) => "missed (reported)",
    }
}

/// `compare.json` of `compare --transitions`.
#[derive(Serialize)]
struct TransitionsReport<'a> {
    command: &'static str,
    transitions: &'a [bench_server::compare_transitions::CaseComparison],
    robustness: Option<&'a Vec<bench_server::compare_transitions::CaseRobustness>>,
    all_targets_met: bool,
}

/// `compare --transitions`: each embedded transition case uncontrolled and coordinated, side by
/// side, its figure, the targets; exits non-zero when one fails.
pub fn transitions(
    (robust_spread, jobs): (Option<f64>, usize),
    files: &RunFiles,
    out: &Path,
    json: bool,
) -> Result<()> {
    use bench_server::compare_transitions::{CASES, robustness, run_case};
    if jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    if let Some(s) = robust_spread
        && !(s.is_finite() && s > 0.0 && s < 0.9)
    {
        bail!("--spread must be within (0, 0.9) (got {s})");
    }
    if files.scenario.is_some() || files.mode.mode.is_some() {
        bail!(
            "compare --transitions runs its own cases (examples/scenarios/, each in its mode): no --scenario or --mode"
        );
    }
    let params = hil_runtime::files::params(files.params.params.as_deref())?;
    let mut outputs = super::outputs::Outputs::claim(out, "compare", "compare.json")?;
    let mut rows = Vec::new();
    for (name, _, _) in CASES {
        let pair = run_case(&params, name).with_context(|| format!("case {name}"))?;
        for (which, r) in [
            ("off", &pair.uncontrolled),
            ("on", &pair.coordinated),
            ("paper", &pair.controlled),
        ] {
            outputs.write(&format!("trace-{name}-{which}.csv"), r.csv.as_bytes())?;
        }
        if let Some(t) = &pair.comparison.uncontrolled.transition {
            // All runs' transitions, whole (coordinated ones may take longer).
            let window = (
                t.t_start_s - 0.3,
                [&pair.comparison.coordinated, &pair.comparison.controlled]
                    .iter()
                    .filter_map(|r| r.transition.as_ref())
                    .fold(t.t_end_s, |e, c| e.max(c.t_end_s))
                    + bench_server::transitions::SETTLE_S,
            );
            for (file, title, runs) in [
                (
                    format!("transition-{name}.png"),
                    "uncontrolled (solid) vs coordinated (dashed)",
                    [
                        ("uncontrolled", &pair.uncontrolled.trace),
                        ("coordinated", &pair.coordinated.trace),
                    ],
                ),
                (
                    format!("transition-{name}-controlled.png"),
                    "coordinated (solid) vs the paper's controller (dashed)",
                    [
                        ("coordinated", &pair.coordinated.trace),
                        ("controlled", &pair.controlled.trace),
                    ],
                ),
            ] {
                let png = outputs.path(&file)?;
                bench_server::plot::transition_figure(
                    &png,
                    &format!("{}: {title}", t.kind.label()),
                    &runs,
                    window,
                )
                .with_context(|| format!("writing {}", png.display()))?;
            }
        }
        rows.push(pair.comparison);
    }
    let mut grid = Vec::new();
    if let Some(spread) = robust_spread {
        let bar = super::run::progress_bar(json, CASES.len() as u64, "cases on the grid");
        for (name, _, _) in CASES {
            grid.push(
                robustness(&params, name, spread, jobs).with_context(|| format!("case {name}"))?,
            );
            if let Some(b) = &bar {
                b.inc(1);
            }
        }
        if let Some(b) = &bar {
            b.finish_and_clear();
        }
    }
    let all_pass = rows
        .iter()
        .all(|c| c.targets.iter().all(|t| t.pass || !t.binding))
        && grid.iter().all(|g| g.pass);
    let report = TransitionsReport {
        command: "compare --transitions",
        transitions: &rows,
        robustness: robust_spread.map(|_| &grid),
        all_targets_met: all_pass,
    };
    let path = outputs.write("compare.json", super::pretty(&report)?.as_bytes())?;
    if json {
        print!("{}", super::pretty(&report)?);
        return verdict(all_pass, &path);
    }
    println!(
        "{:<20} {:<13} {:>7} {:>9} {:>9} {:>10} {:>11} {:>8}",
        "case", "", "dur s", "dip m/s2", "p-p m/s2", "p-p m/s3", "clunk m/s3", "slip J"
    );
    for c in &rows {
        for (name, r) in [
            ("uncontrolled", &c.uncontrolled),
            ("coordinated", &c.coordinated),
            ("controlled", &c.controlled),
        ] {
            match &r.transition {
                Some(m) => println!(
                    "{:<20} {:<13} {:>7.3} {:>9.3} {:>9.3} {:>10.1} {:>11} {:>8.1}",
                    c.case,
                    name,
                    m.duration_s,
                    m.torque_interruption_mps2,
                    m.peak_to_peak_mps2,
                    m.jerk_peak_to_peak_mps3,
                    fmt_opt(m.lockup_jerk_mps3, 1),
                    m.slip_energy_j
                ),
                None => println!("{:<20} {:<13} (no transition)", c.case, name),
            }
        }
        for t in &c.targets {
            println!(
                "{:<20} {:<60} {:>9.3} (limit {})  {}",
                "",
                t.what,
                t.value,
                t.limit,
                verdict_word(t.pass, t.binding)
            );
        }
    }
    for g in &grid {
        println!(
            "robustness {:<20} {} vehicles, {} without the transition  {}",
            g.case,
            g.cells,
            g.cells_without_transition,
            if g.pass { "PASS" } else { "FAIL" }
        );
        for t in &g.targets {
            println!(
                "{:<31} {:<60} worst {:>9.3} (limit {}) at {:?}, failed in {} of {}{}",
                "",
                t.what,
                t.worst,
                t.limit,
                t.worst_factors,
                t.failed_cells,
                g.cells,
                if t.binding { "" } else { " (reported)" }
            );
        }
    }
    println!(
        "report {}, figures {}/transition-CASE.png",
        path.display(),
        out.display()
    );
    verdict(all_pass, &path)
}
