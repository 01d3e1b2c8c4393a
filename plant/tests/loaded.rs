//! `Plant::set_loaded`: a driveline put rolling with its shafts carrying the machines' torque.

use plant::{Mode, Params, Plant, PlantInput};

/// Peak-to-peak of the acceleration over `steps` with the wheel torque `wheel_nm` held, after
/// `start` set the state.
fn ripple(mode: Mode, wheel_nm: f64, start: impl Fn(&mut Plant, &PlantInput)) -> (f64, f64) {
    let p = Params::default().with_typical_actuators();
    let mut plant = Plant::new(&p, mode, 0.001).unwrap();
    let input = PlantInput {
        torque_request: plant.topology().split_wheel_torque(wheel_nm),
        ..Default::default()
    };
    start(&mut plant, &input);
    let mut a = Vec::new();
    for _ in 0..300 {
        a.push(plant.measure().accel_mps2);
        plant.step(&input);
    }
    let max = a.iter().cloned().fold(f64::MIN, f64::max);
    let min = a.iter().cloned().fold(f64::MAX, f64::min);
    (max - min, a.iter().sum::<f64>() / a.len() as f64)
}

/// Loaded, the driveline goes on accelerating as one body: the acceleration under the same
/// torque moves by less than 0.02 m/s^2 over 0.3 s (measured 0.004-0.007), where from untwisted
/// shafts and centred lashes it swings by 1.9-3.6 m/s^2 through the lashes and the shafts'
/// modes. Both directions of torque, every mode, typical actuators.
#[test]
fn a_loaded_driveline_carries_its_torque_without_a_transient() {
    for mode in Mode::ALL {
        for wheel in [1200.0, -600.0] {
            let (loaded, mean) = ripple(mode, wheel, |p, i| {
                p.set_loaded(8.0, &i.torque_request);
            });
            let (bare, _) = ripple(mode, wheel, |p, _| p.set_initial_speed(8.0));
            assert!(
                loaded < 0.02 && mean.abs() > 0.5,
                "{mode} {wheel} Nm: loaded p-p {loaded} (mean {mean})"
            );
            eprintln!("{mode} {wheel} Nm: p-p loaded {loaded:.3}, bare {bare:.3}, mean {mean:.3}");
            assert!(
                bare > 50.0 * loaded,
                "{mode} {wheel} Nm: bare {bare}, loaded {loaded}"
            );
        }
    }
}
