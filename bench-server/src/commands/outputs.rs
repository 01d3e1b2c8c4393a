//! The files a command writes into a directory it reuses (`simulate`'s `out/`, `compare`'s
//! `out/compare/`, `bench`'s `out/bench/`), so that the directory only ever holds one run's.
//!
//! `run` gives every run a new directory; these commands keep a fixed one that a user (or a
//! script) reads after each call. Without care, a run that writes fewer files than the one
//! before it (`compare --case` after `compare --robustness`, `simulate` of a scenario without a
//! transition after one with) leaves the earlier run's files beside its own report, and a run
//! that fails half-way leaves the earlier run's report beside its own new traces. So:
//!
//! - **A manifest** (`.COMMAND-files`, one file name per line) lists what the command wrote,
//!   each name added *before* its file is written: the next run removes exactly those, never a
//!   user's file that merely looks like one (a directory may be shared, e.g. `--out .`).
//! - **The report goes first**: the previous report is removed before anything else, and the new
//!   one is written last, so a crash or a full disk leaves no report, never a stale one.
//! - **A lock** (`.COMMAND.lock`, `flock`-style, released when the process ends however it ends)
//!   refuses a second run of the same command into the same directory while one is writing.

use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// A directory claimed by one run of a command: the earlier run's files are gone, and every
/// file this run writes is recorded before it is written.
pub struct Outputs {
    dir: PathBuf,
    manifest: PathBuf,
    names: Vec<String>,
    // Held for the life of the run; the OS releases it at exit, crash included.
    _lock: File,
}

/// A manifest line that names a file of the directory itself (nothing with a path separator,
/// nothing hidden: a corrupted or hand-edited manifest never reaches outside the directory or
/// the command's own bookkeeping).
fn plain_name(name: &str) -> bool {
    !name.is_empty() && !name.starts_with('.') && !name.contains('/') && !name.contains('\0')
}

impl Outputs {
    /// Claims `dir` for a run of `command` whose report is `report` (e.g. `compare.json`): creates
    /// the directory, takes its lock, removes the previous report, then every file the previous
    /// run's manifest lists.
    pub fn claim(dir: &Path, command: &str, report: &str) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating output directory {}", dir.display()))?;
        let lock_path = dir.join(format!(".{command}.lock"));
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .with_context(|| format!("opening {}", lock_path.display()))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => bail!(
                "another `{command}` is writing into {} (it holds {}): wait for it, or give another --out",
                dir.display(),
                lock_path.display()
            ),
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("locking {}", lock_path.display()));
            }
        }
        let manifest = dir.join(format!(".{command}-files"));
        let remove = |p: &Path| -> Result<()> {
            match std::fs::remove_file(p) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e).with_context(|| {
                    format!(
                        "removing {} (an earlier `{command}` run's file)",
                        p.display()
                    )
                }),
                _ => Ok(()),
            }
        };
        remove(&dir.join(report))?;
        match std::fs::read_to_string(&manifest) {
            Ok(text) => {
                for name in text.lines().filter(|n| plain_name(n)) {
                    remove(&dir.join(name))?;
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(e).with_context(|| format!("reading {}", manifest.display()));
            }
        }
        let mut o = Outputs {
            dir: dir.to_path_buf(),
            manifest,
            names: Vec::new(),
            _lock: lock,
        };
        o.record(report)?;
        Ok(o)
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn record(&mut self, name: &str) -> Result<()> {
        if !plain_name(name) {
            bail!("internal: output file name {name:?} is not a plain file name");
        }
        if self.names.iter().any(|n| n == name) {
            return Ok(());
        }
        self.names.push(name.to_string());
        let text: String = self.names.iter().map(|n| format!("{n}\n")).collect();
        hil_runtime::files::write_atomic(&self.manifest, text.as_bytes())
            .with_context(|| format!("writing {}", self.manifest.display()))
    }

    /// The path of the output file `name`, recorded as this run's: for files another library
    /// writes (figures).
    pub fn path(&mut self, name: &str) -> Result<PathBuf> {
        self.record(name)?;
        Ok(self.dir.join(name))
    }

    /// Writes `bytes` to the output file `name` atomically, recorded first.
    pub fn write(&mut self, name: &str, bytes: &[u8]) -> Result<PathBuf> {
        let p = self.path(name)?;
        hil_runtime::files::write_atomic(&p, bytes)
            .with_context(|| format!("writing {}", p.display()))?;
        Ok(p)
    }

    /// The files recorded so far (the report among them, written or not).
    #[cfg(test)]
    fn names(&self) -> &[String] {
        &self.names
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hil-outputs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_run_removes_the_previous_runs_files_and_nothing_else() {
        let d = tmp("prev");
        {
            let mut o = Outputs::claim(&d, "cmd", "r.json").unwrap();
            o.write("a.csv", b"a").unwrap();
            o.write("grid.csv", b"g").unwrap();
            o.write("r.json", b"{}").unwrap();
        }
        std::fs::write(d.join("mine.txt"), b"user").unwrap();
        std::fs::write(d.join("other.json"), b"another command's").unwrap();
        let mut o = Outputs::claim(&d, "cmd", "r.json").unwrap();
        assert!(!d.join("a.csv").exists() && !d.join("grid.csv").exists());
        assert!(!d.join("r.json").exists(), "the stale report is gone first");
        assert_eq!(std::fs::read(d.join("mine.txt")).unwrap(), b"user");
        assert!(d.join("other.json").exists());
        o.write("a.csv", b"a2").unwrap();
        assert_eq!(o.names(), ["r.json", "a.csv"]);
        let manifest = std::fs::read_to_string(d.join(".cmd-files")).unwrap();
        assert_eq!(manifest, "r.json\na.csv\n");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_run_that_died_half_way_is_cleaned_by_the_next() {
        let d = tmp("died");
        let mut o = Outputs::claim(&d, "cmd", "r.json").unwrap();
        // Recorded, then the process dies before the report.
        o.write("trace.csv", b"t").unwrap();
        let p = o.path("fig.png").unwrap();
        std::fs::write(&p, b"half a figure").unwrap();
        drop(o);
        assert!(!d.join("r.json").exists());
        let _o = Outputs::claim(&d, "cmd", "r.json").unwrap();
        assert!(!d.join("trace.csv").exists() && !d.join("fig.png").exists());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_second_run_into_the_same_directory_is_refused_while_the_first_writes() {
        let d = tmp("lock");
        let first = Outputs::claim(&d, "cmd", "r.json").unwrap();
        let e = Outputs::claim(&d, "cmd", "r.json").err().unwrap();
        assert!(
            format!("{e:#}").contains("another `cmd` is writing into"),
            "{e:#}"
        );
        // Another command has its own lock and manifest.
        Outputs::claim(&d, "other", "o.json").unwrap();
        drop(first);
        Outputs::claim(&d, "cmd", "r.json").unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_manifest_never_reaches_outside_its_directory() {
        let d = tmp("escape");
        std::fs::create_dir_all(d.join("sub")).unwrap();
        std::fs::write(d.join("sub").join("keep"), b"k").unwrap();
        std::fs::write(d.join(".hidden"), b"h").unwrap();
        std::fs::write(d.join(".cmd-files"), "../escape\nsub/keep\n.hidden\n\n").unwrap();
        Outputs::claim(&d, "cmd", "r.json").unwrap();
        assert!(d.join("sub").join("keep").exists() && d.join(".hidden").exists());
        let _ = std::fs::remove_dir_all(&d);
    }
}
