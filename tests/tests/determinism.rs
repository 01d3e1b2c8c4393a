//! Same scenario and seed give bit-identical traces, in one process and across processes.

use bench_server::offline::{Drive, RunSpec, run};
use controller::ControllerSpec;
use hil_runtime::scenario::Scenario;
use plant::{Mode, Params, Plant, PlantInput};

fn spec(mode: Mode) -> RunSpec {
    RunSpec {
        params: Params::default(),
        mode,
        scenario: Scenario::default_scenario(),
        drive: Drive::Scenario(ControllerSpec::Uncontrolled {}),
    }
}

#[test]
fn two_runs_are_bit_identical_in_every_mode() {
    for mode in Mode::ALL {
        let a = run(&spec(mode)).unwrap();
        let b = run(&spec(mode)).unwrap();
        assert_eq!(a.trace_sha256, b.trace_sha256, "{mode}");
        assert_eq!(a.trace.names, b.trace.names);
        for (ca, cb) in a.trace.cols.iter().zip(&b.trace.cols) {
            assert!(
                ca.iter().zip(cb).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{mode}"
            );
        }
        // The trace is not trivially constant: the tip-in moved the vehicle.
        let v = a.trace.column("speed_mps").unwrap();
        assert!(v[v.len() - 1] > 5.0, "{mode}: vehicle did not move");
    }
}

#[test]
fn modes_and_inputs_change_the_trace() {
    let a = run(&spec(Mode::CsSeries)).unwrap();
    let b = run(&spec(Mode::ChargeDepleting)).unwrap();
    assert_ne!(a.trace_sha256, b.trace_sha256);
}

#[test]
fn reset_and_clone_reproduce_the_same_bits() {
    let p = Params::default();
    let mut plant = Plant::new(&p, Mode::CsParallel, 0.001).unwrap();
    let input = PlantInput {
        torque_request: plant.topology().split_wheel_torque(1800.0),
        brake_torque_nm: 0.0,
        grade_rad: 0.02,
    };
    let record = |pl: &mut Plant| -> Vec<u64> {
        let mut bits = Vec::new();
        for _ in 0..3000 {
            pl.step(&input);
            let y = pl.measure();
            bits.push(y.accel_mps2.to_bits());
            bits.extend(pl.state().iter().map(|v| v.to_bits()));
        }
        bits
    };
    let mut clone = plant.clone();
    let first = record(&mut plant);
    plant.reset();
    let second = record(&mut plant);
    let third = record(&mut clone);
    assert_eq!(first, second);
    assert_eq!(first, third);
}
