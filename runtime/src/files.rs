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
/// (a summary, a report): a preallocated placeholder that the file is later written into.
///
/// Writing into the reserved blocks ([`Reserve::write_atomic`]) rather than freeing them first
/// matters when several processes share the disk: space freed at the end of a run goes to
/// whichever writer asks first (the recorder formatting its trace, say), and the summary that
/// needed it would be lost.
pub struct Reserve {
    path: std::path::PathBuf,
    file: Option<std::fs::File>,
}

impl Reserve {
    /// Holds `bytes` in `dir` for `name` (best effort: a file system that cannot preallocate,
    /// or a disk already full, gives a placeholder without the space).
    pub fn take(dir: &Path, name: &str, bytes: u64) -> Reserve {
        let path = dir.join(format!(".{name}.reserve"));
        let file = std::fs::File::create(&path).ok();
        if let Some(f) = &file {
            let _ = nix::fcntl::fallocate(
                f,
                nix::fcntl::FallocateFlags::empty(),
                0,
                bytes as nix::libc::off_t,
            );
        }
        Reserve { path, file }
    }

    /// Writes `bytes` to `path` (in the same directory) atomically, into the reserved space:
    /// the placeholder is overwritten from its start, cut to the length, flushed to disk and
    /// renamed over `path`. Bytes beyond the reservation need free space like any write.
    pub fn write_atomic(mut self, path: &Path, bytes: &[u8]) -> std::io::Result<()> {
        use std::io::{Seek, Write};
        let Some(mut f) = self.file.take() else {
            // No placeholder: an ordinary atomic write, after freeing the name.
            let _ = std::fs::remove_file(&self.path);
            return write_atomic(path, bytes);
        };
        let r = (|| {
            f.seek(std::io::SeekFrom::Start(0))?;
            f.write_all(bytes)?;
            f.set_len(bytes.len() as u64)?;
            f.sync_all()?;
            std::fs::rename(&self.path, path)
        })();
        drop(f);
        if r.is_err() {
            // The space is freed (Drop) and the ordinary way tried: what is left may suffice.
            let _ = std::fs::remove_file(&self.path);
            return write_atomic(path, bytes);
        }
        Ok(())
    }

    /// Frees the space (for writes that follow).
    pub fn release(self) {}
}

impl Drop for Reserve {
    fn drop(&mut self) {
        // After a successful `write_atomic` the name is gone; removing it again is harmless.
        let _ = std::fs::remove_file(&self.path);
    }
}
