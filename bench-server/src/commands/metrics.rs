//! `metrics`: the paper's drivability metrics of any trace.

use std::path::Path;

use anyhow::{Result, anyhow, bail};
use serde_json::{Value, json};

use bench_server::metrics::{self, MetricsConfig, Tip};
use hil_runtime::trace::Table;

use super::render::print_tip_table;
use crate::cli::TipArg;

pub fn run(
    path: &Path,
    t0: f64,
    t_end: Option<f64>,
    tip: TipArg,
    prominence: f64,
    json: bool,
) -> Result<()> {
    if !(prominence.is_finite() && prominence > 0.0) {
        bail!("--prominence must be > 0 (got {prominence})");
    }
    let table = Table::read_path(path)?;
    let t = table.column("t_s")?;
    let a = table.column("accel_mps2")?;
    table.check_time_axis("t_s")?;
    if t.len() < 3 {
        bail!(
            "{}: too short: {} rows, need at least 3",
            path.display(),
            t.len()
        );
    }
    let t_end = t_end.unwrap_or(t[t.len() - 1] + 1e-9);
    let cfg = MetricsConfig {
        prominence_mps2: prominence,
        ..Default::default()
    };
    let (tip, key) = match tip {
        TipArg::In => (Tip::In, "tip_in"),
        TipArg::Out => (Tip::Out, "tip_out"),
    };
    let m = metrics::tip_metrics(t, a, t0, t_end, tip, &cfg)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    if json {
        let mut obj = serde_json::Map::new();
        obj.insert(key.to_string(), serde_json::to_value(&m)?);
        obj.insert("trace".into(), json!(path.display().to_string()));
        println!("{}", serde_json::to_string_pretty(&Value::Object(obj))?);
    } else {
        let name = if key == "tip_in" { "tip-in" } else { "tip-out" };
        print_tip_table(&[(name, &Some(m))]);
    }
    Ok(())
}
