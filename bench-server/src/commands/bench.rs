//! `bench`: the runtime's benchmarks, side by side in one invocation.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use bench_server::bench::{self, IpcFloor, cyclictest_percentiles};
use bench_server::hil::{Outcome, PlanArgs, run_processes};
use bench_server::report::{RunReport, SamplesLost};
use hil_runtime::latency::{Hop, Percentiles};
use hil_runtime::plan::Timing;
use hil_runtime::rt;
use hil_runtime::summary::SteadyState;

use crate::cli::BenchArg;

/// Options of `bench`.
pub struct Opts {
    pub round_trips: u64,
    pub lockstep_seconds: f64,
    pub realtime_seconds: f64,
    pub fmu: Option<std::path::PathBuf>,
    pub external_cmd: Option<String>,
}

#[derive(Serialize)]
struct Lockstep {
    mode: plant::Mode,
    controller: &'static str,
    steps: u64,
    loop_s: f64,
    steps_per_s: f64,
    ratio_to_ipc_floor: f64,
    samples_lost: SamplesLost,
    pinned: Option<bool>,
}

#[derive(Serialize)]
struct Cyclictest {
    command: &'static str,
    wake_up_ns: Option<Percentiles>,
    error: Option<String>,
}

#[derive(Serialize)]
struct Realtime {
    seconds: f64,
    steps: u64,
    deadline_misses: u64,
    late_commands: u64,
    samples_lost: SamplesLost,
    degraded_reasons: Vec<String>,
    latency_ns: std::collections::BTreeMap<Hop, Percentiles>,
    cyclictest: Cyclictest,
    wake_up_p99_ratio_to_cyclictest: Option<f64>,
}

#[derive(Serialize)]
struct MemoryBench {
    run: &'static str,
    peak_rss_kib_plant: Option<u64>,
    peak_rss_kib_controller: Option<u64>,
    peak_rss_kib_recorder: Option<u64>,
    steady_state_plant: Option<SteadyState>,
    steady_state_controller: Option<SteadyState>,
}

#[derive(Serialize, Default)]
struct BenchReport {
    ipc: Option<IpcFloor>,
    lockstep: Option<Lockstep>,
    realtime: Option<Realtime>,
    memory: Option<MemoryBench>,
    fmu: Option<super::bench_fmu::FmuBench>,
}

/// A benchmark run: cs-parallel, the paper's controller, as `run` plans it.
fn bench_run(timing: Timing, seconds: f64, dir: &Path) -> Result<(Outcome, RunReport)> {
    // A benchmark's run is disposable: keep the last one only (a 600 s lockstep trace is 200 MB).
    let _ = std::fs::remove_dir_all(dir.join("runs"));
    let (plan, scenario) = bench_server::hil::plan(&PlanArgs {
        mode: Some(plant::Mode::CsParallel),
        timing,
        duration_s: Some(seconds),
        ..PlanArgs::new(dir)
    })?;
    let o = run_processes(&plan)?;
    if !o.failures.is_empty() {
        bail!(
            "benchmark run in {} failed: {}",
            dir.display(),
            o.failures.join(", ")
        );
    }
    let r = RunReport::without_metrics(&o, &scenario, bench_server::doctor::inspect());
    Ok((o, r))
}

fn cyclictest(seconds: f64) -> Option<Cyclictest> {
    let exe = which::which("cyclictest").ok()?;
    let command = "cyclictest -m -q -p 80 -i 1000 -a 0 -t 1 -h 20000 -l N";
    let loops = (seconds * 1000.0).round() as u64;
    // Same core as the plant, same period and priority, histogram in 1 µs buckets.
    let out = std::process::Command::new(&exe)
        .args([
            "-m", "-q", "-p", "80", "-i", "1000", "-a", "0", "-t", "1", "-h", "20000", "-l",
        ])
        .arg(loops.to_string())
        .output();
    let (wake_up_ns, error) = match out {
        Ok(o) if o.status.success() => {
            match cyclictest_percentiles(&String::from_utf8_lossy(&o.stdout)) {
                Some(p) => (Some(p), None),
                None => (
                    None,
                    Some("no histogram in cyclictest's output".to_string()),
                ),
            }
        }
        Ok(o) => (
            None,
            Some(format!(
                "cyclictest failed: {} {}",
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            )),
        ),
        Err(e) => (None, Some(format!("running {}: {e}", exe.display()))),
    };
    Some(Cyclictest {
        command,
        wake_up_ns,
        error,
    })
}

pub fn run(which: &[BenchArg], o: &Opts, out: &Path, json: bool) -> Result<()> {
    if o.round_trips == 0 {
        bail!("--round-trips must be > 0");
    }
    for (flag, v) in [
        ("--lockstep-seconds", o.lockstep_seconds),
        ("--realtime-seconds", o.realtime_seconds),
    ] {
        if !(v.is_finite() && (1.0..=86_400.0).contains(&v)) {
            bail!("{flag} must be within [1, 86400] (got {v})");
        }
    }
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    // `fmu` needs an FMU: part of "all" only when one is given.
    let want = |b: BenchArg| {
        which.contains(&b) || (which.is_empty() && (b != BenchArg::Fmu || o.fmu.is_some()))
    };
    if want(BenchArg::Fmu) && o.fmu.is_none() {
        bail!("bench fmu measures a controller FMU: give --fmu PATH");
    }
    let me = std::env::current_exe().context("locating the bench-server executable")?;
    // bench.json and ipc_rtt.hgrm of this run only (a `bench lockstep` after a `bench` leaves
    // no earlier round-trip histogram beside its report); the runs' own directories are below.
    let mut outputs = super::outputs::Outputs::claim(out, "bench", "bench.json")?;
    let mut report = BenchReport::default();
    let phases = [BenchArg::Ipc, BenchArg::Lockstep, BenchArg::Realtime]
        .iter()
        .filter(|b| want(**b))
        .count()
        + usize::from(want(BenchArg::Realtime))
        + usize::from(want(BenchArg::Fmu));
    let bar = super::run::progress_bar(json, phases as u64, "phases");
    let phase = |msg: &str| {
        if let Some(b) = &bar {
            b.set_message(msg.to_string());
        }
    };
    let done = || {
        if let Some(b) = &bar {
            b.inc(1);
        }
    };
    if let Some(b) = &bar {
        b.enable_steady_tick(std::time::Duration::from_millis(200));
    }
    // The lockstep ratio needs the floor measured in the same invocation.
    if want(BenchArg::Ipc) || want(BenchArg::Lockstep) {
        phase("ipc floor");
        let f = bench::ipc_floor(&me, o.round_trips)?;
        done();
        outputs.write("ipc_rtt.hgrm", f.rtt_hgrm.as_bytes())?;
        report.ipc = Some(f);
    }
    let mut memory_from: Option<(&'static str, Outcome)> = None;
    if want(BenchArg::Lockstep) || want(BenchArg::Memory) {
        phase("lockstep run");
        let (oc, r) = bench_run(Timing::Lockstep, o.lockstep_seconds, &out.join("lockstep"))?;
        done();
        let p = oc
            .plant
            .as_ref()
            .context("the lockstep run's plant wrote no summary")?;
        let steps_per_s = p.steps as f64 / p.loop_s;
        if want(BenchArg::Lockstep) {
            report.lockstep = Some(Lockstep {
                mode: plant::Mode::CsParallel,
                controller: "paper",
                steps: p.steps,
                loop_s: p.loop_s,
                steps_per_s,
                ratio_to_ipc_floor: steps_per_s
                    / report
                        .ipc
                        .as_ref()
                        .map_or(f64::NAN, |f| f.round_trips_per_s),
                samples_lost: r.timing.samples_lost,
                pinned: p.pinned,
            });
        }
        memory_from = Some(("lockstep", oc));
    }
    if want(BenchArg::Realtime) {
        phase("realtime run");
        let (oc, r) = bench_run(Timing::Realtime, o.realtime_seconds, &out.join("realtime"))?;
        done();
        phase("cyclictest");
        let c = cyclictest(o.realtime_seconds).unwrap_or(Cyclictest {
            command: "cyclictest",
            wake_up_ns: None,
            error: Some("cyclictest not installed (Debian: apt-get install rt-tests)".into()),
        });
        done();
        let ours = r.latency.get(&Hop::WakeUp).map(|p| p.p99 as f64);
        let ratio = ours
            .zip(c.wake_up_ns.map(|p| p.p99 as f64))
            .map(|(a, b)| a / b);
        report.realtime = Some(Realtime {
            seconds: o.realtime_seconds,
            steps: r.steps,
            deadline_misses: r.timing.deadline_misses,
            late_commands: r.timing.late_commands,
            samples_lost: r.timing.samples_lost,
            degraded_reasons: r.timing.degraded_reasons.clone(),
            latency_ns: r.latency.clone(),
            cyclictest: c,
            wake_up_p99_ratio_to_cyclictest: ratio,
        });
        memory_from.get_or_insert(("realtime", oc));
    }
    if want(BenchArg::Memory)
        && let Some((from, oc)) = &memory_from
    {
        report.memory = Some(MemoryBench {
            run: from,
            peak_rss_kib_plant: oc.plant.as_ref().and_then(|p| p.memory.peak_rss_kib),
            peak_rss_kib_controller: oc.controller.as_ref().and_then(|c| c.memory.peak_rss_kib),
            peak_rss_kib_recorder: oc.recorder.as_ref().and_then(|r| r.peak_rss_kib),
            steady_state_plant: oc.plant.as_ref().and_then(|p| p.memory.steady_state),
            steady_state_controller: oc.controller.as_ref().and_then(|c| c.memory.steady_state),
        });
    }
    if want(BenchArg::Fmu)
        && let Some(f) = &o.fmu
    {
        phase("fmu and external controllers");
        report.fmu = Some(super::bench_fmu::run(
            f,
            o.external_cmd.as_deref(),
            &out.join("fmu"),
        )?);
        done();
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    outputs.write("bench.json", super::pretty(&report)?.as_bytes())?;
    if json {
        print!("{}", super::pretty(&report)?);
        return Ok(());
    }
    render(&report);
    Ok(())
}

fn render(r: &BenchReport) {
    let us = |v: u64| v as f64 / 1000.0;
    if let Some(f) = &r.fmu {
        super::bench_fmu::render(f);
    }
    if let Some(f) = &r.ipc {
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
    if let Some(l) = &r.lockstep {
        println!(
            "lockstep (plant + controller + recorder processes, cs-parallel, paper controller): {} steps in {:.3} s = {:.0} steps/s, ratio to the IPC floor {:.3}, samples lost {}",
            l.steps, l.loop_s, l.steps_per_s, l.ratio_to_ipc_floor, l.samples_lost.total
        );
    }
    if let Some(rt) = &r.realtime {
        println!(
            "realtime {} s: {} steps, {} deadline misses, {} late commands, samples lost {}",
            rt.seconds, rt.steps, rt.deadline_misses, rt.late_commands, rt.samples_lost.total
        );
        if let Some(w) = rt.latency_ns.get(&Hop::WakeUp) {
            println!(
                "  wake-up us (ours)        p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}",
                us(w.p50),
                us(w.p99),
                us(w.p999),
                us(w.max)
            );
        }
        match (&rt.cyclictest.wake_up_ns, &rt.cyclictest.error) {
            (Some(c), _) => println!(
                "  wake-up us (cyclictest)  p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1}; p99 ratio ours/cyclictest {:.2}",
                us(c.p50),
                us(c.p99),
                us(c.p999),
                us(c.max),
                rt.wake_up_p99_ratio_to_cyclictest.unwrap_or(f64::NAN)
            ),
            (None, e) => println!("  cyclictest: {}", e.as_deref().unwrap_or("?")),
        }
    }
    if let Some(m) = &r.memory {
        let per = |s: &Option<SteadyState>| {
            s.map_or("-".into(), |s| format!("{}", s.allocations_per_step))
        };
        println!(
            "memory ({} run): peak RSS KiB plant {:?} controller {:?} recorder {:?}; steady-state allocations per step plant {} controller {}",
            m.run,
            m.peak_rss_kib_plant,
            m.peak_rss_kib_controller,
            m.peak_rss_kib_recorder,
            per(&m.steady_state_plant),
            per(&m.steady_state_controller)
        );
    }
}
