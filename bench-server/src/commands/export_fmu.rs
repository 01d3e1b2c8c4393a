//! `export-fmu`: the bench's plant as a co-simulation FMU.

use std::path::Path;

use anyhow::{Context, Result};

use hil_fmu::FmiVersion;
use hil_fmu::export::{Export, find_binary, write};

pub fn run(
    mode: Option<plant::Mode>,
    params: Option<&Path>,
    fmi: u8,
    stop_time_s: f64,
    out: &Path,
) -> Result<()> {
    let params_toml = match params {
        Some(p) => std::fs::read_to_string(p)
            .with_context(|| format!("reading parameter file {}", p.display()))?,
        None => plant::params::DEFAULT_PARAMS_TOML.to_string(),
    };
    let parsed = plant::Params::from_toml_str(&params_toml).with_context(|| match params {
        Some(p) => format!("parameter file {}", p.display()),
        None => "embedded parameters".into(),
    })?;
    if !(stop_time_s.is_finite() && stop_time_s > 0.0) {
        anyhow::bail!("--stop-time-s must be a positive number of seconds (got {stop_time_s})");
    }
    let e = Export {
        mode: mode.unwrap_or(parsed.mode),
        params_toml,
        version: if fmi == 2 {
            FmiVersion::V2
        } else {
            FmiVersion::V3
        },
        stop_time_s,
        binary: find_binary()?,
    };
    write(&e, out)?;
    let n = hil_fmu::ModelInfo::parse(&hil_fmu::export::model_description(&e)?)
        .map(|m| m.variables.len())
        .unwrap_or(0);
    println!(
        "export-fmu: {} co-simulation FMU of the {} plant, {n} variables, token {}: {}",
        e.version,
        e.mode,
        hil_fmu::export::token(&e),
        out.display()
    );
    Ok(())
}
