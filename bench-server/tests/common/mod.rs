//! Helpers shared by the process-level tests (each test binary includes this module).
#![allow(dead_code)] // not every test binary uses every helper

use std::path::{Path, PathBuf};
use std::process::Command;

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
    let (plan, _) = bench_server::hil::plan(&a).unwrap();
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
