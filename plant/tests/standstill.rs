//! Standstill (issue 13's fidelity point): a braked car held below its brake's capacity stays
//! still with the stick model, where the regularised friction lets it creep.

use plant::params::{DEFAULT_PARAMS_TOML, Standstill};
use plant::{MachineTorques, Mode, Params, Plant, PlantInput};

fn params(model: Standstill) -> Params {
    Params {
        standstill_model: model,
        ..Params::default()
    }
}

fn input(rem_nm: f64, brake_nm: f64, grade_rad: f64) -> PlantInput {
    PlantInput {
        torque_request: MachineTorques {
            ice_nm: 0.0,
            fem_nm: 0.0,
            rem_nm,
        },
        brake_torque_nm: brake_nm,
        grade_rad,
    }
}

/// Speed after `steps` of `u` from `p`'s current state.
fn hold(p: &mut Plant, u: &PlantInput, steps: usize) -> f64 {
    for _ in 0..steps {
        p.step(u);
    }
    p.measure().speed_mps
}

#[test]
fn a_braked_car_driven_below_the_brake_stays_still_with_stick_and_creeps_without() {
    // 3000 Nm of brake against 500 Nm of drive at the wheels (the REM's 7:1 gear).
    let u = input(500.0 / 7.0, 3000.0, 0.0);
    let mut creep = Plant::new(&params(Standstill::Regularized), Mode::CsSeries, 0.001).unwrap();
    let v = hold(&mut creep, &u, 5000);
    assert!(
        (v - 0.016).abs() < 0.002,
        "the regularised model creeps: {v}"
    );
    let mut held = Plant::new(&params(Standstill::Stick), Mode::CsSeries, 0.001).unwrap();
    let v = hold(&mut held, &u, 5000);
    assert_eq!(v, 0.0, "held still");
    assert_eq!(held.measure().accel_mps2, 0.0);
    // The driveline winds up against the held body: the tyres carry the drive.
    assert!(held.measure().twist_rad.iter().any(|t| t.abs() > 1e-4));
    // Brake released: it drives away.
    let v = hold(&mut held, &input(500.0 / 7.0, 0.0, 0.0), 2000);
    assert!(v > 0.3, "{v}");
}

#[test]
fn a_car_braked_to_a_stop_stays_stopped_and_one_on_a_steep_grade_rolls_back() {
    let mut p = Plant::new(&params(Standstill::Stick), Mode::CsSeries, 0.001).unwrap();
    p.set_initial_speed(5.0);
    // 2000 Nm of brake: about 3.3 m/s^2, stopped within 2 s, then held for 3 s.
    let u = input(0.0, 2000.0, 0.0);
    let mut stopped_at = None;
    for k in 0..5000 {
        p.step(&u);
        let v = p.measure().speed_mps;
        assert!(
            v >= 0.0,
            "never rolls backwards under its brake: {v} at {k}"
        );
        if v == 0.0 && stopped_at.is_none() {
            stopped_at = Some(k);
        }
    }
    let k = stopped_at.expect("it stops");
    assert!((1200..2000).contains(&k), "stopped at step {k}");
    assert_eq!(p.measure().speed_mps, 0.0);
    // Without brake on a 5 % grade the rolling resistance cannot hold it: it rolls back.
    let grade = (0.05f64).atan();
    let mut q = Plant::new(&params(Standstill::Stick), Mode::CsSeries, 0.001).unwrap();
    let v = hold(&mut q, &input(0.0, 0.0, grade), 1000);
    assert!(v < -0.1, "{v}");
    // With the brake it is held.
    let mut h = Plant::new(&params(Standstill::Stick), Mode::CsSeries, 0.001).unwrap();
    assert_eq!(hold(&mut h, &input(0.0, 1500.0, grade), 1000), 0.0);
}

#[test]
fn the_file_key_selects_it_with_either_contact_and_its_absence_is_the_default() {
    // The embedded vehicle holds a braked car still (issue 13); the regularised rule stays
    // available by the key, and a file without the key is the embedded default.
    let stick = Params::default();
    assert_eq!(stick.standstill_model, Standstill::Stick);
    let text = DEFAULT_PARAMS_TOML.replacen(
        "standstill_model = \"stick\"",
        "standstill_model = \"regularized\"",
        1,
    );
    assert_ne!(text, DEFAULT_PARAMS_TOML);
    assert_eq!(
        Params::from_toml_str(&text).unwrap().standstill_model,
        Standstill::Regularized
    );
    // Stick with the dead-zone contact: checked against the reference together
    // (hil-tests reference), accepted.
    let both = DEFAULT_PARAMS_TOML.replacen(
        "backlash_contact = \"no-tension\"",
        "backlash_contact = \"dead-zone\"",
        1,
    );
    assert_ne!(both, DEFAULT_PARAMS_TOML);
    let p = Params::from_toml_str(&both).unwrap();
    assert_eq!(p.standstill_model, Standstill::Stick);
    assert_eq!(p.backlash_contact, plant::params::BacklashContact::DeadZone);
    let without: String = DEFAULT_PARAMS_TOML
        .lines()
        .filter(|l| !l.starts_with("standstill_model"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(
        format!("{:?}", Params::from_toml_str(&without).unwrap()),
        format!("{stick:?}")
    );
}
