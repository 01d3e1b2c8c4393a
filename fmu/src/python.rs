//! What a host must provide before some FMUs load: a PythonFMU's binary calls libpython without
//! linking it (inside Python, e.g. under fmpy, the symbols are there already); its Python side
//! brings `pythonfmu` in its resources, but what the model imports besides (numpy, ...) must be on
//! the interpreter's `sys.path`. The bench asks that environment's `python` for both, loads libpython RTLD_GLOBAL and puts
//! the path into `PYTHONPATH`, once, before the FMU's binary is loaded (no thread of the bench
//! runs yet).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::FmuError;
use crate::model::{ModelInfo, OpenOptions};

/// A library loaded for an FMU (kept loaded for the life of the process).
pub type Preloaded = PathBuf;

/// Whether the FMU was written by PythonFMU.
pub fn is_python_fmu(info: &ModelInfo) -> bool {
    info.generation_tool
        .as_deref()
        .is_some_and(|t| t.to_ascii_lowercase().starts_with("pythonfmu"))
}

/// The interpreter a PythonFMU gets: `opts.python`, `$HIL_FMU_PYTHON`, else `python3`.
pub fn python_of(opts: &OpenOptions) -> PathBuf {
    opts.python
        .clone()
        .or_else(|| std::env::var_os("HIL_FMU_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"))
}

const ASK: &str = "import os, sys, sysconfig\n\
name = sysconfig.get_config_var('INSTSONAME') or sysconfig.get_config_var('LDLIBRARY')\n\
print(os.path.join(sysconfig.get_config_var('LIBDIR'), name))\n\
print(os.pathsep.join(p for p in sys.path if p))\n";

/// Loads what the FMU at `path` needs first (see the module docs).
pub fn preload_for(
    info: &ModelInfo,
    opts: &OpenOptions,
    path: &Path,
) -> Result<Vec<Preloaded>, FmuError> {
    let mut libs = opts.preload.clone();
    if libs.is_empty() && is_python_fmu(info) {
        let python = python_of(opts);
        let out = Command::new(&python)
            .args(["-c", ASK])
            .output()
            .map_err(|e| FmuError::Python {
                path: path.to_path_buf(),
                msg: format!("running {}: {e}", python.display()),
            })?;
        if !out.status.success() {
            return Err(FmuError::Python {
                path: path.to_path_buf(),
                msg: format!(
                    "{} failed: {}",
                    python.display(),
                    String::from_utf8_lossy(&out.stderr).trim()
                ),
            });
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let mut lines = text.lines();
        let lib = lines.next().unwrap_or_default().trim().to_string();
        let sys_path = lines.next().unwrap_or_default().trim().to_string();
        let old = std::env::var("PYTHONPATH").unwrap_or_default();
        if !old.split(':').any(|p| p == sys_path) {
            let new = if old.is_empty() {
                sys_path
            } else {
                format!("{sys_path}:{old}")
            };
            // SAFETY: called while loading the FMU, before the process starts any thread of its
            // own (the controller and plant processes open shared memory after it); nothing
            // reads the environment concurrently.
            unsafe { std::env::set_var("PYTHONPATH", new) };
        }
        libs.push(PathBuf::from(lib));
    }
    for lib in &libs {
        // SAFETY: loading a shared library runs its initialisers; these are the libraries the
        // user (or the FMU's generator) names as the FMU's own dependencies.
        let l = unsafe {
            libloading::os::unix::Library::open(
                Some(lib),
                libloading::os::unix::RTLD_NOW | libloading::os::unix::RTLD_GLOBAL,
            )
        }
        .map_err(|e| FmuError::Python {
            path: path.to_path_buf(),
            msg: format!("loading {}: {e}", lib.display()),
        })?;
        // Never unloaded: the FMU's binary keeps calling into it until the process ends.
        std::mem::forget(l);
    }
    Ok(libs)
}
