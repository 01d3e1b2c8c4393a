//! Loading the run's input files (or their embedded defaults), shared by `bench-server` and the
//! processes, and writing files atomically.

use std::path::Path;

use plant::Params;

use crate::scenario::Scenario;

/// A file that cannot be used; the message names it and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct LoadError(pub String);

fn read(kind: &str, p: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(p)
        .map_err(|e| LoadError(format!("reading {kind} file {}: {e}", p.display())))
}

/// Vehicle parameters, embedded default without a path.
pub fn params(path: Option<&Path>) -> Result<Params, LoadError> {
    match path {
        None => Ok(Params::default()),
        Some(p) => Params::from_toml_str(&read("parameter", p)?)
            .map_err(|e| LoadError(format!("parameter file {}: {e}", p.display()))),
    }
}

/// Scenario, embedded default without a path.
pub fn scenario(path: Option<&Path>) -> Result<Scenario, LoadError> {
    match path {
        None => Ok(Scenario::default_scenario()),
        Some(p) => Scenario::from_toml_str(&read("scenario", p)?, p.parent())
            .map_err(|e| LoadError(format!("scenario file {}: {e}", p.display()))),
    }
}

/// Controller configuration, embedded default without a path.
pub fn controller(path: Option<&Path>) -> Result<controller::ControllerConfig, LoadError> {
    match path {
        None => Ok(controller::ControllerConfig::default()),
        Some(p) => controller::ControllerConfig::from_toml_str(&read("controller", p)?)
            .map_err(|e| LoadError(format!("controller file {}: {e}", p.display()))),
    }
}

/// Controller file (kind and configuration), embedded default (the paper's controller) without
/// a path.
pub fn controller_spec(path: Option<&Path>) -> Result<controller::ControllerSpec, LoadError> {
    match path {
        None => Ok(controller::ControllerSpec::default()),
        Some(p) => controller::ControllerSpec::from_toml_str(&read("controller", p)?)
            .map_err(|e| LoadError(format!("controller file {}: {e}", p.display()))),
    }
}

/// Writes `bytes` to `path` atomically: into a temporary file beside it, flushed to disk, then
/// renamed over `path`, so a reader (or a crash) sees the old file or the new one, never half.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other(format!("{} has no file name", path.display())))?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let r = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

/// Disk space held for a file that must be written at the end whatever fills the disk meanwhile
/// (a summary, a report): a preallocated placeholder, released just before the write.
pub struct Reserve {
    path: std::path::PathBuf,
}

impl Reserve {
    /// Holds `bytes` in `dir` for `name` (best effort: a file system that cannot preallocate
    /// gives an empty placeholder).
    pub fn take(dir: &Path, name: &str, bytes: u64) -> Reserve {
        let path = dir.join(format!(".{name}.reserve"));
        if let Ok(f) = std::fs::File::create(&path) {
            let _ = nix::fcntl::fallocate(
                &f,
                nix::fcntl::FallocateFlags::empty(),
                0,
                bytes as nix::libc::off_t,
            );
        }
        Reserve { path }
    }

    /// Frees the space (for the write that follows).
    pub fn release(self) {}
}

impl Drop for Reserve {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}
