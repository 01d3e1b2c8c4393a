//! Loading the run's input files (or their embedded defaults), shared by `bench-server` and the
//! `plant` and `controller` processes.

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
