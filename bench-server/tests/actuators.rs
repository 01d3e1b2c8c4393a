//! Real actuators across processes (issue 14): the controller process builds the same copies
//! of the plant's actuators for its observer as an offline run does, so a lockstep run with
//! them gives the offline trace bit for bit, in every mode.

use std::process::Command;

mod common;
use common::{exe, json_of, scratch, serial};

/// The paper's parameters with the typical actuators of `plant::actuator::TYPICAL_*` (1.5 ms and
/// 50 kNm/s machines; the engine's 15 ms delay, 50 ms manifold and 50 Nm spark path), written
/// into the file by hand: the actuators without the default's sensor chain.
fn typical_actuators() -> String {
    let mut text = plant::params::paper_toml();
    for (key, value) in [
        ("torque_time_constant_s", "0.0015"),
        ("torque_rate_limit_nm_per_s", "50000.0"),
        ("torque_delay_s", "0.015"),
        ("manifold_time_constant_s", "0.05"),
        ("spark_reduction_limit_nm", "50.0"),
    ] {
        let zero = format!("\n{key} = 0.0 ");
        assert!(text.contains(&zero), "{key} in the defaults");
        text = text.replace(&zero, &format!("\n{key} = {value} "));
    }
    let p: plant::Params = plant::Params::from_toml_str(&text).unwrap();
    assert_eq!(p, plant::Params::paper().with_typical_actuators());
    text
}

#[test]
fn lockstep_and_offline_runs_with_real_actuators_give_the_same_trace() {
    let _serial = serial();
    let d = scratch("actuators-lockstep");
    let pf = d.join("params.toml");
    std::fs::write(&pf, typical_actuators()).unwrap();
    for mode in ["cs-series", "cd", "cs-parallel"] {
        let lock = json_of(
            Command::new(exe("bench-server"))
                .args(["run", "--timing", "lockstep", "--json", "--mode", mode])
                .arg("--params")
                .arg(&pf)
                .arg("--out")
                .arg(d.join(format!("lock-{mode}"))),
        );
        let sim = json_of(
            Command::new(exe("bench-server"))
                .args(["simulate", "--json", "--mode", mode])
                .arg("--params")
                .arg(&pf)
                .arg("--out")
                .arg(d.join(format!("sim-{mode}"))),
        );
        assert_eq!(lock["trace_sha256"], sim["trace_sha256"], "{mode}");
        assert_eq!(lock["verdict"]["pass"], true, "{mode}: {}", lock["verdict"]);
        // And not the ideal actuators' trace: the actuators are in it.
        let ideal = json_of(
            Command::new(exe("bench-server"))
                .args(["simulate", "--json", "--mode", mode])
                .arg("--out")
                .arg(d.join(format!("ideal-{mode}"))),
        );
        assert_ne!(sim["trace_sha256"], ideal["trace_sha256"], "{mode}");
    }
}
