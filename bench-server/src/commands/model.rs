//! `model`: the linear model (A, B, C, D) and its oscillating modes.

use anyhow::Result;
use serde_json::{Value, json};

use plant::{LinearModel, Topology};

use crate::cli::{ModeArg, ParamsArg};

fn matrix_json(m: &plant::nalgebra::DMatrix<f64>) -> Value {
    Value::Array(
        (0..m.nrows())
            .map(|i| Value::Array((0..m.ncols()).map(|j| json!(m[(i, j)])).collect()))
            .collect(),
    )
}

pub fn run(mode: ModeArg, params: &ParamsArg, json: bool) -> Result<()> {
    let params = hil_runtime::files::params(params.params.as_deref())?;
    let mode = mode.mode.unwrap_or(params.mode);
    let lin = LinearModel::new(&params, mode);
    let modes = lin.oscillating_modes();
    let real = lin.real_poles();
    if json {
        let topo = Topology::new(&params, mode);
        let out = json!({
            "mode": mode.as_str(),
            "states": lin.states,
            "inputs": lin.inputs.iter().map(|s| format!("torque_{}_nm", s.as_str())).collect::<Vec<_>>(),
            "outputs": lin.outputs,
            "A": matrix_json(&lin.a),
            "B": matrix_json(&lin.b),
            "C": matrix_json(&lin.c),
            "D": matrix_json(&lin.d),
            "b_req": lin.b_req.iter().copied().collect::<Vec<_>>(),
            "modes": modes,
            "real_poles_per_s": real,
            "topology": topo,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "linear model, mode {mode}: {} DOF, {} states, inputs {:?}",
            mode.dof(),
            lin.a.nrows(),
            lin.inputs.iter().map(|s| s.as_str()).collect::<Vec<_>>()
        );
        println!("{:>10} {:>14} {:>10}", "freq Hz", "damped f Hz", "zeta");
        for m in &modes {
            println!(
                "{:>10.3} {:>14.3} {:>10.4}",
                m.freq_hz, m.damped_freq_hz, m.damping_ratio
            );
        }
        println!(
            "real poles (1/s): {}",
            real.iter()
                .map(|r| format!("{r:.4e}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        if let Some(g) = lin.gn(0.1) {
            println!(
                "Gn at 0.1 Hz: {:.4e} (m/s2)/Nm at the wheels (vehicle alone, 1/(r m): {:.4e})",
                g.norm(),
                1.0 / (params.tyre_radius_m * params.mass_kg)
            );
        }
    }
    Ok(())
}
