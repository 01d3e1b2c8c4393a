//! One module per subcommand; each computes with the libraries, then renders text or JSON.

pub mod bench;
pub mod bench_fmu;
pub mod compare;
pub mod defaults;
pub mod doctor;
pub mod export_fmu;
pub mod metrics;
pub mod model;
pub mod outputs;
pub mod render;
pub mod run;
pub mod simulate;
pub mod validate;

use std::path::Path;

use anyhow::{Context, Result};

use crate::cli::{ControllerArg, RunFiles};
use controller::ControllerSpec;
use plant::{Mode, Params};

/// The run's vehicle, mode and scenario, loaded from the files or their embedded defaults.
pub struct Inputs {
    pub params: Params,
    pub mode: Mode,
    pub scenario: hil_runtime::scenario::Scenario,
}

/// Loads the inputs of `files`.
pub fn inputs(files: &RunFiles) -> Result<Inputs> {
    let params = hil_runtime::files::params(files.params.params.as_deref())?;
    let mode = files.mode.mode.unwrap_or(params.mode);
    let scenario = hil_runtime::files::scenario(files.scenario.as_deref())?;
    Ok(Inputs {
        params,
        mode,
        scenario,
    })
}

/// The controller in the loop: the file's (default: the paper's) or the pass-through. A
/// scenario that requests wheel torque directly bypasses any controller's pedal map.
pub fn controller_spec(
    on: &ControllerArg,
    files: &RunFiles,
    inputs: &Inputs,
) -> Result<ControllerSpec> {
    if *on == ControllerArg::Off {
        return Ok(ControllerSpec::Uncontrolled {});
    }
    if inputs.scenario.uses_wheel_torque {
        anyhow::bail!(
            "the scenario requests wheel torque directly (wheel_torque_nm), which bypasses the \
             controller's pedal map: use --controller off, or pedal_pct events"
        );
    }
    Ok(hil_runtime::files::controller_spec(
        files.controller_config.as_deref(),
    )?)
}

/// The controller in the loop, by kind: a native one designed here (a bad file fails with its
/// name), an FMU (loaded when planned), or an external process.
pub fn controller_choice(
    on: &ControllerArg,
    files: &RunFiles,
    inputs: &Inputs,
) -> Result<bench_server::hil::ControllerChoice> {
    use bench_server::hil::ControllerChoice;
    if files.fmu_mapping.is_some() && !matches!(on, ControllerArg::Fmu(_)) {
        anyhow::bail!(
            "--fmu-mapping is the mapping of a controller FMU: give --controller fmu:PATH"
        );
    }
    Ok(match on {
        ControllerArg::Fmu(p) => ControllerChoice::Fmu(hil_fmu::FmuSpec {
            path: p.clone(),
            mapping: files.fmu_mapping.clone(),
        }),
        ControllerArg::External => ControllerChoice::External,
        _ => {
            let spec = controller_spec(on, files, inputs)?;
            design(&spec, files, inputs)?;
            ControllerChoice::Native(spec)
        }
    })
}

/// The signals of `spec`'s controller, designed once here so that a bad file fails with its name
/// before anything runs.
pub fn design(spec: &ControllerSpec, files: &RunFiles, inputs: &Inputs) -> Result<Vec<String>> {
    bench_server::offline::signals_of(spec, &inputs.params, inputs.mode, &inputs.scenario)
        .with_context(|| match &files.controller_config {
            Some(p) => format!("controller file {}", p.display()),
            None => "embedded controller defaults".to_string(),
        })
}

/// Writes `bytes` to `dir/name` atomically, creating `dir`.
pub fn write_out(dir: &Path, name: &str, bytes: &[u8]) -> Result<std::path::PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("creating output directory {}", dir.display()))?;
    let p = dir.join(name);
    hil_runtime::files::write_atomic(&p, bytes)
        .with_context(|| format!("writing {}", p.display()))?;
    Ok(p)
}

/// Pretty JSON with a final newline.
pub fn pretty<T: serde::Serialize>(v: &T) -> Result<String> {
    Ok(serde_json::to_string_pretty(v)? + "\n")
}

/// A command that ran to its end and whose verdict failed: its exit code says how (see the
/// README's exit codes), its message why.
#[derive(Debug)]
pub struct Verdict {
    pub code: u8,
    pub message: String,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Verdict {}
