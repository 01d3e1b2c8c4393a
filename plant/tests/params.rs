//! Parameter files: defaults, the paper's formulas, and errors that name the key.

use plant::params::{DEFAULT_PARAMS_TOML, disc_inertia_kgm2, shaft_stiffness_nm_per_rad};
use plant::{Mode, Params, ParamsError};

fn with(replace: &str, by: &str) -> Result<Params, ParamsError> {
    assert!(
        DEFAULT_PARAMS_TOML.contains(replace),
        "test edits a line that exists: {replace}"
    );
    Params::from_toml_str(&DEFAULT_PARAMS_TOML.replacen(replace, by, 1))
}

fn message(r: Result<Params, ParamsError>) -> String {
    r.expect_err("must be rejected").to_string()
}

#[test]
fn default_uses_table_1_through_eq_14_and_eq_13() {
    let p = Params::default();
    assert_eq!(p.mode, Mode::CsSeries);
    assert!((p.fem_shaft.stiffness_nm_per_rad - 191_490.0).abs() < 10.0);
    assert!((p.clutch_shaft.stiffness_nm_per_rad - 15_400.0).abs() < 5.0);
    assert_eq!(p.fem_shaft.damping_nm_s_per_rad, 6684.0);
    assert_eq!(p.clutch_shaft.damping_nm_s_per_rad, 538.0);
    assert_eq!(p.fem.rotor_inertia_kgm2, disc_inertia_kgm2(13.0, 0.075));
    assert_eq!(
        shaft_stiffness_nm_per_rad(0.04, 0.105, 80e9),
        p.fem_shaft.stiffness_nm_per_rad
    );
    assert!((p.mass_kg - 1900.0).abs() < 1.0 && (p.tyre_radius_m - 0.32).abs() < 0.01);
    assert_eq!(p.fem.peak_power_w, 80_000.0);
    assert_eq!(p.rem.peak_power_w, 80_000.0);
}

#[test]
fn errors_name_the_offending_key() {
    let m = message(with(
        "stiffness_nm_per_rad = 9500.0",
        "stiffness_nm_per_rad = -9500.0",
    ));
    assert!(
        m.contains("rear.half_shaft.stiffness_nm_per_rad must be > 0"),
        "{m}"
    );
    let m = message(with("inertia_kgm2 = 0.14", "inertia_kgm2 = 0.0"));
    assert!(m.contains("ice.inertia_kgm2 must be > 0"), "{m}");
    let m = message(with("mode = \"cs-series\"", "mode = \"eco\""));
    assert!(m.contains("mode: unknown mode \"eco\""), "{m}");
    let m = message(with("gear = 1 ", "gear = 9 "));
    assert!(m.contains("front.gear must be within 1..=6"), "{m}");
    let m = message(with("parallel_ice_share = 0.4", "parallel_ice_share = 0.5"));
    assert!(m.contains("must be 1"), "{m}");
    let m = message(with(
        "mass_kg = 13.0, radius_m = 0.075 }",
        "mass_kg = -13.0, radius_m = 0.075 }",
    ));
    assert!(m.contains("fem.rotor_inertia_kgm2.mass_kg"), "{m}");
    let m = message(with(
        "[rear.tyre]\nstiffness_nm_per_rad",
        "[rear.tyre]\nbacklash_rad = 0.1\nstiffness_nm_per_rad",
    ));
    assert!(m.contains("rear.tyre.backlash_rad"), "{m}");
}

#[test]
fn several_errors_are_reported_together() {
    let text = DEFAULT_PARAMS_TOML
        .replacen("mass_kg = 1900.0", "mass_kg = -1.0", 1)
        .replacen("tyre_radius_m = 0.32", "tyre_radius_m = 0.0", 1);
    let m = message(Params::from_toml_str(&text));
    assert!(
        m.contains("vehicle.mass_kg") && m.contains("vehicle.tyre_radius_m"),
        "{m}"
    );
}

#[test]
fn unknown_keys_and_syntax_errors_name_line_and_key() {
    let m = message(with(
        "mass_kg = 1900.0",
        "mass_kg = 1900.0\nmass_lb = 4200.0",
    ));
    assert!(m.contains("mass_lb") && m.contains("line"), "{m}");
    let m = message(with("drag_coefficient = 0.30", "drag_coefficient = = 0.30"));
    assert!(m.contains("line"), "{m}");
    let m = message(with(
        "length_m = 0.11",
        "stiffness_nm_per_rad = 1.0\nlength_m = 0.11",
    ));
    assert!(
        m.contains("front.clutch_shaft: give either stiffness_nm_per_rad or"),
        "{m}"
    );
    let m = message(Params::from_toml_str("mode = \"cd\"\n"));
    assert!(m.contains("missing field"), "{m}");
}

#[test]
fn the_amt_input_node_has_friction_when_given_and_none_when_absent() {
    // Issue 13's fidelity point: the AMT input node's friction was fixed at 0; it is a parameter.
    let base = Params::default();
    let without = DEFAULT_PARAMS_TOML
        .lines()
        .filter(|l| !l.starts_with("input_viscous_friction") && !l.starts_with("input_coulomb"))
        .collect::<Vec<_>>()
        .join("\n");
    // A file written before the keys existed is the same vehicle.
    let old = Params::from_toml_str(&without).unwrap();
    assert_eq!(format!("{old:?}"), format!("{base:?}"));
    let rubbing = with(
        "input_viscous_friction_nm_s_per_rad = 0.0",
        "input_viscous_friction_nm_s_per_rad = 0.05",
    )
    .unwrap();
    let m = message(with(
        "input_coulomb_friction_nm = 0.0",
        "input_coulomb_friction_nm = -1.0",
    ));
    assert!(m.contains("front.input_coulomb_friction_nm"), "{m}");
    // The node exists in cd and cs-parallel; coasting from 20 m/s, its losses slow the car.
    for mode in [Mode::ChargeDepleting, Mode::CsParallel] {
        let coast = |p: &Params| {
            let mut plant = plant::Plant::new(p, mode, 0.001).unwrap();
            plant.set_initial_speed(20.0);
            for _ in 0..3000 {
                plant.step(&plant::PlantInput::default());
            }
            plant.measure().speed_mps
        };
        let (v0, v1) = (coast(&base), coast(&rubbing));
        assert!(v1 < v0 - 1e-3, "{mode}: {v1} vs {v0}");
    }
}

#[test]
fn the_split_basis_divides_the_wheel_torque_or_the_papers_machine_request() {
    // Issue 13's fidelity point: the shares k, b divide the wheel torque (the default, as
    // before); `basis = "machine"` is the paper's eq. (10), k T_req at the REM, (1 - k) T_req at
    // the FEM, with T_req the machine-level request that gives the same wheel torque.
    let wheel = plant::Topology::new(&Params::default(), Mode::ChargeDepleting);
    let t = wheel.split_wheel_torque(1400.0);
    assert!((t.rem_nm - 100.0).abs() < 1e-9, "{t:?}");
    assert!((t.fem_nm - 34.0).abs() < 1.0, "{t:?}");
    let p = with("basis = \"wheel\"", "basis = \"machine\"").unwrap();
    let machine = plant::Topology::new(&p, Mode::ChargeDepleting);
    let m = machine.split_wheel_torque(1400.0);
    assert!(
        (m.rem_nm - m.fem_nm).abs() < 1e-9,
        "k = 0.5 at the machines: {m:?}"
    );
    let ratio = machine.wheel_ratios();
    let at_wheels = m.rem_nm * ratio.rem + m.fem_nm * ratio.fem;
    assert!((at_wheels - 1400.0).abs() < 1e-9, "{at_wheels}");
    // cs-parallel: b = (0.4, 0.2, 0.4) of the machine request, the same wheel torque.
    let par = plant::Topology::new(&p, Mode::CsParallel).split_wheel_torque(1000.0);
    assert!((par.ice_nm / par.fem_nm - 2.0).abs() < 1e-9 && (par.ice_nm - par.rem_nm).abs() < 1e-9);
    // cs-series has one machine: the same either way.
    let s0 = plant::Topology::new(&Params::default(), Mode::CsSeries).split_wheel_torque(700.0);
    let s1 = plant::Topology::new(&p, Mode::CsSeries).split_wheel_torque(700.0);
    assert_eq!(s0, s1);
    let e = message(with("basis = \"wheel\"", "basis = \"axle\""));
    assert!(e.contains("axle") || e.contains("basis"), "{e}");
}

#[test]
fn clutch_and_control_unit_keys_are_optional_checked_and_named() {
    // A file without [clutch] and [tcu] (written before they existed) is the same vehicle.
    let base = Params::default();
    let mut skip = false;
    let without = DEFAULT_PARAMS_TOML
        .lines()
        .filter(|l| {
            if l.starts_with('[') {
                skip = l.starts_with("[clutch]");
            }
            !skip
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert!(!without.contains("cl1_max_capacity_nm"));
    let old = Params::from_toml_str(&without).unwrap();
    assert_eq!(format!("{old:?}"), format!("{base:?}"));
    let m = message(with(
        "cl2_max_capacity_nm = 600.0",
        "cl2_max_capacity_nm = 0.0",
    ));
    assert!(m.contains("clutch.cl2_max_capacity_nm"), "{m}");
    let tcu =
        |extra: &str| Params::from_toml_str(&format!("{DEFAULT_PARAMS_TOML}\n[tcu]\n{extra}\n"));
    let p = tcu("rem_fill = true\ntorque_ramp_s = 0.2").unwrap();
    assert!(p.tcu.rem_fill);
    assert_eq!(p.tcu.torque_ramp_s, 0.2);
    assert_eq!(p.tcu.close_rate_nm_per_s, base.tcu.close_rate_nm_per_s);
    let m = message(tcu("torque_ramp_s = 0"));
    assert!(m.contains("tcu.torque_ramp_s"), "{m}");
    let m = message(tcu("sync_tolerance_rad_s = 5.0"));
    assert!(
        m.contains("tcu.sync_tolerance_rad_s") && m.contains("lead"),
        "{m}"
    );
    let m = message(tcu("shift_speed = 3"));
    assert!(m.contains("shift_speed"), "{m}");
    // The defaults file's commented [tcu] block, uncommented, is the embedded calibration.
    let mut on = false;
    let text: Vec<String> = DEFAULT_PARAMS_TOML
        .lines()
        .map(|l| {
            if l.starts_with("# [tcu]") {
                on = true;
                return "[tcu]".to_string();
            }
            match (on, l.strip_prefix("# ")) {
                (true, Some(rest)) => rest.to_string(),
                _ => l.to_string(),
            }
        })
        .collect();
    let p = Params::from_toml_str(&text.join("\n")).unwrap();
    assert!(text.iter().any(|l| l.starts_with("coordinated_blend_s")));
    assert_eq!(p.tcu, base.tcu);
}

/// The defaults are issue 14's design point: the typical actuators and the design point's sensor
/// chain.
#[test]
fn the_defaults_are_the_design_point() {
    let p = Params::default();
    assert_eq!(p, p.at_design_point());
    assert!(!p.ideal_actuators());
    assert_eq!(p.sensors, plant::sensor::SensorSpec::DESIGN_POINT);
}

/// `bench-server defaults paper`: the default file with every actuator ideal and without its
/// `[sensors]`, parsing to exactly that, comments kept.
#[test]
fn the_paper_file_is_the_defaults_with_ideal_actuators_and_no_sensors() {
    let text = plant::params::paper_toml();
    let p = Params::from_toml_str(&text).unwrap();
    assert_eq!(p, Params::paper());
    assert_ne!(p, Params::default());
    assert!(p.ideal_actuators());
    assert!(p.sensors.is_off());
    assert_eq!(
        p.with_typical_actuators().at_design_point(),
        Params::default()
    );
    assert!(!text.contains("[sensors]"), "{text}");
    let line = |t: &str, key: &str| {
        t.lines()
            .find(|l| l.starts_with(key))
            .unwrap_or_else(|| panic!("{key} missing"))
            .to_string()
    };
    for key in ["torque_delay_s", "torque_rate_limit_nm_per_s"] {
        let (ideal, real) = (line(&text, key), line(DEFAULT_PARAMS_TOML, key));
        assert!(ideal.starts_with(&format!("{key} = 0.0 ")), "{ideal}");
        assert_eq!(ideal.find('#'), real.find('#'), "{ideal}\n{real}");
    }
    let sensors = DEFAULT_PARAMS_TOML
        .lines()
        .skip_while(|l| !l.starts_with("[sensors]"))
        .count();
    assert!(sensors >= 8);
    assert_eq!(
        text.lines().count(),
        DEFAULT_PARAMS_TOML.lines().count() + 3 - sensors
    );
}
