//! Helpers shared by the process-level tests (each test binary includes this module).
#![allow(dead_code)] // not every test binary uses every helper

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use serde_json::Value;

/// The tests start busy-polling processes pinned to cores 0 and 1: one group at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds the one-group-at-a-time lock (a failed test does not poison it for the others).
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A binary of this package (cargo builds them all, next to each other, for integration tests).
pub fn exe(name: &str) -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_bench-server")).with_file_name(name)
}

/// A fresh, empty scratch directory.
pub fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `cmd`, asserts success, parses its stdout as JSON.
pub fn json_of(cmd: &mut Command) -> Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Plans a cs-series run into `dir` (lockstep unless `f` says otherwise) and writes its plan;
/// returns the plan and its path.
pub fn write_plan(
    dir: &Path,
    f: impl FnOnce(&mut bench_server::hil::PlanArgs),
) -> (hil_runtime::plan::RunPlan, PathBuf) {
    let mut a = bench_server::hil::PlanArgs::new(dir);
    a.mode = Some(plant::Mode::CsSeries);
    f(&mut a);
    let (mut plan, _) = bench_server::hil::plan(&a).unwrap();
    // Started by hand here: the run writes into `dir` itself, not a new `runs/` child.
    plan.out = dir.to_path_buf();
    if let Some(c) = plan.can.as_mut() {
        c.record = dir.join("can.log");
    }
    std::fs::create_dir_all(dir).unwrap();
    let p = plan.write().unwrap();
    (plan, p)
}

/// A process of the run planned at `plan`.
pub fn child(name: &str, plan: &Path) -> Command {
    let mut c = Command::new(exe(name));
    if name == "io-bridge" {
        c.arg("bridge");
    }
    c.arg("--plan").arg(plan);
    c
}

/// A process's summary in `dir`, as JSON.
pub fn summary(dir: &Path, name: &str) -> Value {
    let p = dir.join(format!("{name}.summary.json"));
    serde_json::from_str(
        &std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

/// The interpreter of the third-party peers (tests/run.sh's virtualenv, `HIL_PYTHON`) when it
/// imports `modules`; None when HIL_SKIP_REFERENCE=1 (the test says it skipped). A missing
/// module fails the test: a peer check never passes by not running.
pub fn python_with(modules: &str) -> Option<String> {
    if std::env::var("HIL_SKIP_REFERENCE").as_deref() == Ok("1") {
        eprintln!("HIL_SKIP_REFERENCE=1: peer check with {modules} skipped");
        return None;
    }
    let py = std::env::var("HIL_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", &format!("import {modules}")])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{py} cannot import {modules}: run tests/run.sh, or HIL_SKIP_REFERENCE=1"
    );
    Some(py)
}

/// Runs a realtime `run --json`: on this shared VM a stall may fail the run's timing budgets
/// (exit 3), never its data (exit 4). Asserts that the verdict matches the counters, whatever it
/// is, and returns the report.
pub fn realtime_report(cmd: &mut Command) -> Value {
    realtime_report_of(cmd.output().unwrap())
}

/// [`realtime_report`] of a finished `run --json`.
pub fn realtime_report_of(out: std::process::Output) -> Value {
    let code = out.status.code();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(matches!(code, Some(0) | Some(3)), "exit {code:?}: {stderr}");
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_verdict_matches_counters(&r);
    assert_eq!(r["verdict"]["exit_code"].as_i64(), code.map(i64::from));
    if code == Some(3) {
        eprintln!("timing budgets failed on this host (allowed here): {stderr}");
    }
    r
}

/// The verdict of a report is what its counters say: every failure present that the counters
/// call for, none that they do not.
pub fn assert_verdict_matches_counters(r: &Value) {
    let v = &r["verdict"];
    let failures = v["failures"].as_array().unwrap();
    let has = |kind: &str, what: &str| {
        failures
            .iter()
            .any(|f| f["kind"] == kind && f["what"].as_str().unwrap().contains(what))
    };
    let t = &r["timing"];
    let n = |x: &Value| x.as_u64().unwrap();
    assert_eq!(v["pass"], failures.is_empty(), "{v}");
    // The budgets count what injected faults do not explain.
    let late_pct =
        100.0 * n(&t["late_commands_outside_faults"]) as f64 / n(&t["steps"]).max(1) as f64;
    let late_pct = (late_pct * 1000.0).round() / 1000.0;
    let enforced_limit = |name: &str| {
        r["budgets"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["name"] == name && b["enforced"] == true)
            .map(|b| b["limit"].as_f64().unwrap())
            .unwrap_or_else(|| panic!("{name} is always enforced"))
    };
    let late_limit = enforced_limit("late_commands_pct");
    assert_eq!(
        late_pct > late_limit,
        has("budget", "late_commands_pct"),
        "{v}"
    );
    let can_limit = enforced_limit("can_frames_dropped");
    assert_eq!(
        n(&t["can_frames_dropped"]) as f64 > can_limit,
        has("budget", "can_frames_dropped"),
        "{v}"
    );
    let safe_limit = enforced_limit("safe_state_steps");
    assert_eq!(
        n(&t["safe_state_steps_outside_faults"]) as f64 > safe_limit,
        has("budget", "safe_state_steps"),
        "{v}"
    );
    assert_eq!(
        n(&t["samples_lost"]["total"]) > 0,
        has("samples_lost", ""),
        "{v}"
    );
    assert_eq!(
        r["trace_complete"] == false,
        has("trace_incomplete", ""),
        "{v}"
    );
    let invalid = failures.iter().any(|f| f["kind"] != "budget");
    assert_eq!(v["invalid"], invalid, "{v}");
    let code = match (failures.is_empty(), invalid) {
        (true, _) => 0,
        (false, false) => 3,
        _ => 4,
    };
    assert_eq!(v["exit_code"], code, "{v}");
}

/// The pid of the running `name` binary whose command line mentions `needle`.
pub fn find_process(name: &str, needle: &str) -> Option<u32> {
    let want = exe(name);
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.first().map(Path::new) == Some(want.as_path())
            && args.iter().any(|a| a.contains(needle))
        {
            return Some(pid);
        }
    }
    None
}

/// Stops process `pid` for `ms` (SIGSTOP, SIGCONT): a real, forced overrun.
pub fn stall(pid: u32, ms: u64) {
    std::thread::sleep(Duration::from_millis(600));
    let k = |sig: &str| {
        assert!(
            Command::new("kill")
                .args([sig, &pid.to_string()])
                .status()
                .unwrap()
                .success()
        )
    };
    k("-STOP");
    std::thread::sleep(Duration::from_millis(ms));
    k("-CONT");
}
