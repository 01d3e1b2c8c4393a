//! Helpers shared by the bench's cross-crate integration tests (`tests/tests/*.rs`).

use std::path::PathBuf;
use std::process::Command;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// A fresh, empty scratch directory under the target directory, unique per test name.
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = workspace_root()
        .join("target")
        .join("test-scratch")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// The Python interpreter with numpy and scipy for reference checks: `HIL_PYTHON`, else
/// `python3`. Returns `None` only when `HIL_SKIP_REFERENCE=1` says to skip; otherwise a missing
/// interpreter or scipy fails the calling test with instructions.
pub fn reference_python() -> Option<String> {
    reference_python_with(&["numpy", "scipy"])
}

/// The Python interpreter (as [`reference_python`]) that can import `modules` (e.g. `hdrh`, the
/// HdrHistogram project's Python implementation; `can`, python-can; `cantools`).
pub fn reference_python_with(modules: &[&str]) -> Option<String> {
    if std::env::var("HIL_SKIP_REFERENCE").as_deref() == Ok("1") {
        eprintln!("HIL_SKIP_REFERENCE=1: reference check skipped");
        return None;
    }
    let py = std::env::var("HIL_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let import = format!("import {}", modules.join(", "));
    let ok = Command::new(&py)
        .args(["-c", &import])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "{py} cannot `{import}`: run the tests with tests/run.sh (it installs tests/requirements.txt \
         in a virtualenv and sets HIL_PYTHON), or set HIL_SKIP_REFERENCE=1 to skip reference checks"
    );
    Some(py)
}
