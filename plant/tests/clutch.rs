//! The switchable driveline: clutches with stick and slip, AMT gears and the engine start.

use plant::{Clutch, MachineTorques, Mode, Params, Plant, PlantInput, Topology};

fn switchable(mode: Mode) -> Plant {
    Plant::from_topology(Topology::switchable(&Params::default(), mode), 0.001).unwrap()
}

fn wheel_torque(p: &Plant, w: f64) -> PlantInput {
    PlantInput {
        torque_request: p.topology().split_wheel_torque(w),
        ..Default::default()
    }
}

/// Each mode's switchable plant, with nothing switched, drives the body as the fixed-mode plant
/// does: bit for bit is not expected (more nodes in the matrix exponential), 1e-9 is (cd and
/// cs-parallel: the same equations) and 1 % in cs-series (front wheels on their tyre instead of
/// lumped into the body).
#[test]
fn with_nothing_switched_each_mode_is_the_fixed_mode_plant() {
    let p = Params::default();
    for (mode, tol) in [
        (Mode::ChargeDepleting, 1e-9),
        (Mode::CsParallel, 1e-9),
        (Mode::CsSeries, 1e-2),
    ] {
        let mut fixed = Plant::new(&p, mode, 0.001).unwrap();
        let mut sw = switchable(mode);
        assert_eq!(sw.current_mode(), mode);
        let input = wheel_torque(&fixed, 1400.0);
        assert_eq!(input, wheel_torque(&sw, 1400.0), "{mode}: same split");
        let mut worst: f64 = 0.0;
        for _ in 0..3000 {
            fixed.step(&input);
            sw.step(&input);
            let (a, b) = (fixed.measure(), sw.measure());
            worst = worst.max((a.accel_mps2 - b.accel_mps2).abs());
        }
        let steady = fixed.measure().accel_mps2;
        assert!(
            worst <= tol * steady.abs().max(1.0),
            "{mode}: worst {worst} m/s2"
        );
        assert_eq!(sw.current_mode(), mode, "{mode}: nothing switched");
        assert_eq!(
            sw.clutch_locks(Clutch::Cl1) + sw.clutch_locks(Clutch::Cl2),
            0
        );
    }
}

/// A fixed-mode plant has no clutches to command: the calls change nothing.
#[test]
fn a_fixed_mode_plant_ignores_clutch_and_gear_commands() {
    let p = Params::default();
    let mut a = Plant::new(&p, Mode::ChargeDepleting, 0.001).unwrap();
    let mut b = a.clone();
    b.set_clutch_capacity(Clutch::Cl2, 0.0);
    b.set_engine_enabled(false);
    assert!(b.select_gear(3).is_err());
    let input = wheel_torque(&a, 1000.0);
    for _ in 0..500 {
        a.step(&input);
        b.step(&input);
    }
    assert_eq!(a.state(), b.state());
    assert!(!a.is_switchable());
    assert_eq!(a.current_mode(), Mode::ChargeDepleting);
}

/// Charge depleting at 10 m/s in 3rd; the FEM cranks the engine through a slipping Cl1, the
/// engine fires above its firing speed, catches the AMT input and Cl1 locks: charge-sustaining
/// parallel. The vehicle's speed stays continuous; the slip energy is what the friction turned
/// into heat.
#[test]
fn an_engine_start_through_cl1_ends_locked_in_parallel() {
    let p = Params {
        gear: 3,
        ..Params::default()
    };
    let mut plant =
        Plant::from_topology(Topology::switchable(&p, Mode::ChargeDepleting), 0.001).unwrap();
    plant.set_initial_speed(10.0);
    assert!(!plant.ice_running());
    assert_eq!(
        plant.measure().machine_speed_rad_s[0],
        0.0,
        "declutched ICE at rest"
    );
    let drive = wheel_torque(&plant, 600.0);
    let mut last_v = plant.measure().speed_mps;
    let mut fired_at = None;
    // The lashes start centred: 1.2 s of drive closes them before the start (a lash impact
    // behind a freshly locked 60 Nm clutch makes it slip again, as it should).
    for k in 0..3000 {
        let mut input = drive;
        if k >= 1200 {
            plant.set_engine_enabled(true);
            // Slipping at 60 Nm; once locked, clamped fully (the ICE then crosses the front
            // lash, which a 60 Nm clutch would not hold).
            let cap = if plant.clutch_locked(Clutch::Cl1) {
                350.0
            } else {
                60.0
            };
            plant.set_clutch_capacity(Clutch::Cl1, cap);
        }
        if plant.ice_running() {
            fired_at.get_or_insert(k);
            input.torque_request.ice_nm = 30.0;
        }
        plant.step(&input);
        let v = plant.measure().speed_mps;
        assert!(
            (v - last_v).abs() < 0.01,
            "step {k}: speed jumps {last_v} -> {v}"
        );
        last_v = v;
    }
    let fired = fired_at.expect("the engine fired");
    assert!(fired > 1200 && fired < 1600, "fired at step {fired}");
    assert!(plant.clutch_locked(Clutch::Cl1));
    assert_eq!(
        plant.clutch_locks(Clutch::Cl1),
        1,
        "locked once, no chatter"
    );
    assert_eq!(plant.current_mode(), Mode::CsParallel);
    let y = plant.measure();
    let input_speed = y.machine_speed_rad_s[1] / p.belt_ratio;
    assert!(
        (y.machine_speed_rad_s[0] - input_speed).abs() < 0.5,
        "ICE {} rad/s, AMT input {input_speed} rad/s",
        y.machine_speed_rad_s[0]
    );
    assert!(plant.clutch_slip_energy_j(Clutch::Cl1) > 100.0);
}

/// An AMT shift 2 -> 3 in charge depleting: Cl2 opens (the FEM's torque is taken away
/// first), the gear changes, Cl2 closes with a fixed capacity and its friction brings the
/// AMT input and the FEM down to the new gear's speed. With only the friction acting on
/// the front powertrain, the heat is that of two inertias synchronised by a constant friction
/// torque: 1/2 J_red dw^2, J_red = J_in J_veh / (J_in + J_veh) (road loads and the shafts'
/// dampers make the rest of the 2 % allowed).
#[test]
fn a_gear_shift_synchronises_through_cl2_and_its_heat_is_half_j_dw2() {
    let mut p = Params {
        gear: 2,
        ..Params::default()
    };
    // Nothing but the clutch on the front powertrain: no friction there.
    p.fem.coulomb_friction_nm = 0.0;
    p.fem.viscous_friction_nm_s_per_rad = 0.0;
    let mut plant =
        Plant::from_topology(Topology::switchable(&p, Mode::ChargeDepleting), 0.001).unwrap();
    plant.set_initial_speed(8.0);
    let none = PlantInput::default();
    // Cl2 open: a locked clutch does not shift.
    assert!(plant.select_gear(3).is_err());
    plant.set_clutch_capacity(Clutch::Cl2, 0.0);
    plant.step(&none);
    assert!(!plant.clutch_locked(Clutch::Cl2));
    assert_eq!(plant.current_mode(), Mode::CsSeries, "front disconnected");
    plant.select_gear(3).unwrap();
    plant.step(&none);
    assert_eq!(plant.gear(), 3);
    let slip0 = plant.clutch_slip_rad_s(Clutch::Cl2);
    let j_in = p.input_inertia_kgm2 + p.fem.rotor_inertia_kgm2 * p.belt_ratio.powi(2);
    // The rest of the vehicle, referred to the AMT input in 3rd.
    let r = p.tyre_radius_m;
    let j_wheels = p.mass_kg * r * r
        + p.front_wheels_inertia_kgm2
        + p.rear_wheels_inertia_kgm2
        + p.rem.rotor_inertia_kgm2 * p.rear_gear_ratio.powi(2);
    let j_veh = j_wheels / plant.front_ratio().powi(2);
    let j_red = j_in * j_veh / (j_in + j_veh);
    assert!(
        slip0 > 50.0,
        "the input turns at the 2nd gear's speed: slip {slip0}"
    );
    plant.set_clutch_capacity(Clutch::Cl2, 100.0);
    let mut steps = 0;
    while !plant.clutch_locked(Clutch::Cl2) {
        plant.step(&none);
        steps += 1;
        assert!(steps < 1000, "Cl2 did not lock");
    }
    // Synchronisation time J dw / T (the vehicle barely slows).
    let t_sync = j_in * slip0 / 100.0;
    assert!(
        ((steps as f64) * 0.001 - t_sync).abs() < 0.01,
        "{steps} ms vs {t_sync} s"
    );
    let e = plant.clutch_slip_energy_j(Clutch::Cl2);
    let e_expected = 0.5 * j_red * slip0 * slip0;
    assert!(
        (e - e_expected).abs() < 0.02 * e_expected,
        "slip energy {e} J vs 1/2 J dw^2 {e_expected} J"
    );
    assert_eq!(plant.current_mode(), Mode::ChargeDepleting);
    assert_eq!(plant.clutch_locks(Clutch::Cl2), 1);
    let _ = MachineTorques::default();
}

/// A locked clutch whose capacity falls below what it carries breaks loose and slips.
#[test]
fn a_locked_clutch_breaks_loose_when_its_torque_exceeds_the_capacity() {
    let mut plant = switchable(Mode::CsParallel);
    let input = PlantInput {
        torque_request: MachineTorques {
            ice_nm: 120.0,
            ..Default::default()
        },
        ..Default::default()
    };
    for _ in 0..300 {
        plant.step(&input);
    }
    assert!(plant.clutch_locked(Clutch::Cl1));
    let carried = plant.clutch_torque_nm(Clutch::Cl1);
    assert!(carried > 20.0, "Cl1 carries {carried} Nm");
    plant.set_clutch_capacity(Clutch::Cl1, 0.5 * carried);
    plant.step(&input);
    assert!(!plant.clutch_locked(Clutch::Cl1));
    assert_eq!(plant.current_mode(), Mode::ChargeDepleting);
    for _ in 0..50 {
        plant.step(&input);
        let t = plant.clutch_torque_nm(Clutch::Cl1);
        assert!(
            (t - 0.5 * carried).abs() < 1e-9,
            "slipping: passes its capacity, {t}"
        );
        assert!(
            plant.clutch_slip_rad_s(Clutch::Cl1) > 0.0,
            "the engine races ahead"
        );
    }
}
