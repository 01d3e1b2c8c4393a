//! The linear model: consistency with the nonlinear equations, analytic cases, and the paper's
//! reported frequencies for the default vehicle.

use plant::model::{Limit, Node, RoadLoad, Spring, Topology, TopologyParts};
use plant::nalgebra::{DMatrix, DVector};
use plant::{Axle, Axles, PerSource, Source};
use plant::{LinearModel, MachineTorques, Mode, Params, Plant, PlantInput};

/// Deterministic pseudo-random numbers in [-1, 1) (xorshift), so the tests need no crate.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

#[test]
fn nonlinear_rhs_equals_a_x_plus_b_u_without_nonlinearities() {
    let p = Params::paper().linearised();
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    for mode in Mode::ALL {
        let lin = LinearModel::new(&p, mode);
        let mut plant = Plant::new(&p, mode, 0.001).unwrap();
        let ns = lin.a.nrows();
        for _ in 0..50 {
            let x: Vec<f64> = (0..ns).map(|_| rng.next() * 5.0).collect();
            // Small torques stay inside every machine limit, so the plant applies them as asked.
            let u = [rng.next() * 20.0, rng.next() * 20.0, rng.next() * 20.0];
            plant.set_state(&x);
            plant.step(&PlantInput {
                torque_request: MachineTorques::from_array(u),
                ..Default::default()
            });
            plant.set_state(&x); // derivatives at x with u held
            let mut xdot = vec![0.0; ns];
            plant.derivatives(&x, &mut xdot);
            let uv =
                DVector::from_iterator(lin.inputs.len(), lin.inputs.iter().map(|s| u[*s as usize]));
            let lin_xdot = &lin.a * DVector::from_column_slice(&x) + &lin.b * &uv;
            for i in 0..ns {
                let scale = 1.0 + lin_xdot[i].abs();
                assert!(
                    (xdot[i] - lin_xdot[i]).abs() <= 1e-9 * scale,
                    "{mode} state {i}: {} vs {}",
                    xdot[i],
                    lin_xdot[i]
                );
            }
            let acc = plant.measure().accel_mps2;
            let y = &lin.c * DVector::from_column_slice(&x) + &lin.d * &uv;
            assert!(
                (acc - y[0]).abs() <= 1e-9 * (1.0 + acc.abs()),
                "{mode}: accel {acc} vs {}",
                y[0]
            );
        }
    }
}

#[test]
fn nonlinear_trajectory_equals_discretised_linear_model() {
    let p = Params::paper().linearised();
    for mode in Mode::ALL {
        let lin = LinearModel::new(&p, mode);
        let (ad, bd) = lin.discretise(0.001);
        let mut plant = Plant::new(&p, mode, 0.001).unwrap();
        let mut x = DVector::zeros(lin.a.nrows());
        let mut max_err: f64 = 0.0;
        let mut max_acc: f64 = 0.0;
        for k in 0..3000 {
            let wheel = if (500..2000).contains(&k) {
                1500.0
            } else {
                -300.0
            };
            let req = plant.topology().split_wheel_torque(wheel);
            plant.step(&PlantInput {
                torque_request: req,
                ..Default::default()
            });
            let ra = req.to_array();
            let u = DVector::from_iterator(
                lin.inputs.len(),
                lin.inputs.iter().map(|s| ra[*s as usize]),
            );
            x = &ad * &x + &bd * &u;
            let y = &lin.c * &x + &lin.d * &u;
            let acc = plant.measure().accel_mps2;
            max_err = max_err.max((acc - y[0]).abs());
            max_acc = max_acc.max(acc.abs());
        }
        assert!(max_acc > 1.0, "{mode}: the test did not excite the model");
        assert!(max_err < 1e-8 * max_acc, "{mode}: max error {max_err}");
    }
}

fn two_mass(c: f64, d: f64, ratio: f64, j1: f64, j2: f64) -> Topology {
    let base = Topology::new(&Params::paper(), Mode::CsSeries);
    let node = |name, j| Node {
        name,
        inertia_kgm2: j,
        viscous_nm_s_per_rad: 0.0,
        coulomb_nm: 0.0,
        coulomb_speed_rad_s: 1.0,
    };
    let electric = Limit::Electric {
        peak_torque_nm: 1e9,
        peak_power_w: 1e12,
        max_speed_rad_s: 1e9,
    };
    Topology::from_parts(TopologyParts {
        mode: Mode::CsSeries,
        nodes: vec![node("a", j1), node("body", j2)],
        springs: vec![Spring {
            name: "s",
            a: 0,
            b: 1,
            ratio,
            stiffness_nm_per_rad: c,
            damping_nm_s_per_rad: d,
            backlash_half_rad: 0.0,
            contact: plant::params::BacklashContact::NoTension,
            clutch: None,
        }],
        body: 1,
        axles: Axles {
            front: None,
            rear: Axle {
                wheels: 1,
                machine: Source::Rem,
                machine_node: 0,
                half_shaft: 0,
            },
        },
        source_node: PerSource {
            ice: None,
            fem: None,
            rem: Some(0),
        },
        limits: PerSource {
            ice: base.limits().ice.clone(),
            fem: electric.clone(),
            rem: electric,
        },
        wheel_ratio: *base.wheel_ratios(),
        tyre_radius_m: base.tyre_radius_m(),
        road: RoadLoad {
            mass_kg: 1.0,
            drag_n_s2_per_m2: 0.0,
            rolling_coefficient: 0.0,
            standstill_speed_mps: 1.0,
            stick: false,
        },
        split: *base.split(),
    })
    .unwrap()
}

#[test]
fn parts_with_indices_out_of_range_are_refused() {
    let base = Topology::new(&Params::paper(), Mode::CsSeries);
    let parts = |body: usize, rem: usize| TopologyParts {
        mode: Mode::CsSeries,
        nodes: base.nodes().to_vec(),
        springs: base.springs().to_vec(),
        body,
        axles: *base.axles(),
        source_node: PerSource {
            ice: None,
            fem: None,
            rem: Some(rem),
        },
        limits: base.limits().clone(),
        wheel_ratio: *base.wheel_ratios(),
        tyre_radius_m: base.tyre_radius_m(),
        road: *base.road(),
        split: *base.split(),
    };
    assert!(Topology::from_parts(parts(base.body(), 0)).is_ok());
    let e = Topology::from_parts(parts(7, 0)).unwrap_err();
    assert!(e.to_string().contains("body node 7"), "{e}");
    let e = Topology::from_parts(parts(base.body(), 9)).unwrap_err();
    assert!(e.to_string().contains("rem"), "{e}");
}

#[test]
fn geared_two_mass_matches_analytic_frequency_and_damping() {
    let (c, d, i, j1, j2) = (9500.0, 30.0, 7.0, 0.0366, 190.0);
    let lin = LinearModel::from_topology(&two_mass(c, d, i, j1, j2));
    let modes = lin.oscillating_modes();
    assert_eq!(modes.len(), 1);
    // Reflected to the b side: J1' = i^2 J1; w^2 = c (1/J1' + 1/J2), 2 zeta w = d (1/J1' + 1/J2).
    let s = 1.0 / (i * i * j1) + 1.0 / j2;
    let wn = (c * s).sqrt();
    let zeta = d * s / (2.0 * wn);
    assert!((modes[0].freq_hz - wn / (2.0 * std::f64::consts::PI)).abs() < 1e-9 * wn);
    assert!((modes[0].damping_ratio - zeta).abs() < 1e-9);
    // Frequency response at DC-ish: the free pair accelerates as one body of inertia J1' + J2.
    let bu = lin.b.column(0).into_owned();
    let g = lin.response(0, &bu, lin.d[(0, 0)], 1e-3).unwrap();
    let r = lin.c[(1, 3)]; // speed output gain = tyre radius
    let expect = r * i / (i * i * j1 + j2);
    assert!(
        (g.norm() - expect).abs() < 1e-6 * expect,
        "{} vs {expect}",
        g.norm()
    );
    // Far above resonance the motor side decouples: |accel| ~ (c/J2) / (J1 w^2) i-scaled -> 0.
    let hi = lin.response(0, &bu, 0.0, 1000.0).unwrap().norm();
    assert!(hi < 0.05 * expect);
}

#[test]
fn gn_matches_hand_evaluated_transfer_function() {
    // Gn(s) = C (sI - A)^-1 B: compare the LU path against the explicit 2-mass transfer function
    //   a_body / T = r (d s + c)/i / (J1' J2 s^2 + (J1' + J2)(d s + c))   (times 1/J1 i scaling).
    let (c, d, i, j1, j2) = (5000.0, 20.0, 3.0, 0.05, 100.0);
    let lin = LinearModel::from_topology(&two_mass(c, d, i, j1, j2));
    let r = lin.c[(1, 3)];
    let bu = lin.b.column(0).into_owned();
    for f in [0.5, 3.0, 10.0, 40.0] {
        let s = plant::nalgebra::Complex::new(0.0, 2.0 * std::f64::consts::PI * f);
        let j1p = i * i * j1;
        let k = s * d + c;
        // Motor torque T acts as i T on the reflected side.
        let h = k * (i * r) * s / ((s * s * (j1p * j2) + k * (j1p + j2)) * s);
        let g = lin.response(0, &bu, 0.0, f).unwrap();
        assert!((g - h).norm() < 1e-9 * h.norm(), "f {f}: {g} vs {h}");
    }
}

#[test]
fn default_vehicle_reproduces_the_papers_frequencies() {
    let p = Params::paper();
    let series = LinearModel::new(&p, Mode::CsSeries).oscillating_modes();
    assert!(
        (9.0..12.0).contains(&series[0].freq_hz),
        "series dominant mode {:?}",
        series[0]
    );
    assert!(series[0].damping_ratio > 0.05 && series[0].damping_ratio < 0.2);
    let par = LinearModel::new(&p, Mode::CsParallel).oscillating_modes();
    assert!(
        (4.0..5.0).contains(&par[0].freq_hz),
        "parallel low front mode {:?}",
        par[0]
    );
    assert!(
        par.iter().any(|m| (10.0..12.0).contains(&m.freq_hz)),
        "parallel ~11 Hz mode {par:?}"
    );
    // The stiff FEM shaft of Table 1 gives a pole of order -4e5 1/s (the reason for the scheme).
    let cd = LinearModel::new(&p, Mode::ChargeDepleting);
    let fastest = cd.real_poles()[0];
    assert!(fastest < -1e5, "fastest pole {fastest}");
}

#[test]
fn machine_limits_clamp_torque_and_power() {
    let p = Params::paper();
    let mut plant = Plant::new(&p, Mode::CsSeries, 0.001).unwrap();
    let ask = PlantInput {
        torque_request: MachineTorques {
            rem_nm: 10_000.0,
            ice_nm: 500.0,
            fem_nm: 500.0,
        },
        ..Default::default()
    };
    let applied = plant.step(&ask);
    assert_eq!(applied.rem_nm, p.rem.peak_torque_nm);
    assert_eq!(applied.ice_nm, 0.0, "ICE is declutched in series mode");
    assert_eq!(applied.fem_nm, 0.0, "FEM is declutched in series mode");
    // At speed, the power limit takes over: T <= P / w.
    plant.set_initial_speed(25.0);
    let applied = plant.step(&ask);
    let w = plant.measure().machine_speed_rad_s[2];
    assert!(
        (applied.rem_nm - p.rem.peak_power_w / w).abs() / applied.rem_nm < 0.02,
        "{applied:?} at {w}"
    );
    let _ = DMatrix::<f64>::zeros(1, 1);
}

/// With actuators, each input's transfer function is the driveline's times the actuator's:
/// `1 / (1 + s tau)` for an electric machine, the delay's Padé approximant times the manifold's
/// lag for the engine (and the approximant's phase within 0.3 % of the delay's up to 10 Hz).
#[test]
fn actuator_states_multiply_each_input_by_its_actuators_transfer_function() {
    use plant::nalgebra::{Complex, DVector};
    let mut p = plant::Params::paper();
    p.fem.torque_time_constant_s = 0.0015;
    p.rem.torque_time_constant_s = 0.002;
    p.rem.torque_rate_limit_nm_per_s = 50_000.0; // not linear: not in the model
    p.ice.torque_delay_s = 0.015;
    p.ice.manifold_time_constant_s = 0.05;
    let (t_d, tau_m) = (0.015, 0.05);
    for mode in plant::Mode::ALL {
        let ideal = plant::LinearModel::new_ideal(&p, mode);
        let real = plant::LinearModel::new(&p, mode);
        assert_eq!(real.driveline_states, ideal.a.nrows());
        assert_eq!(real.states[..ideal.states.len()], ideal.states[..]);
        let extra: Vec<&str> = real.states[ideal.states.len()..]
            .iter()
            .map(|s| s.as_str())
            .collect();
        let want: Vec<&str> = ideal
            .inputs
            .iter()
            .flat_map(|s| match s {
                plant::Source::Ice => vec!["delay_ice_1", "delay_ice_2", "tq_ice_nm"],
                plant::Source::Fem => vec!["tq_fem_nm"],
                plant::Source::Rem => vec!["tq_rem_nm"],
            })
            .collect();
        assert_eq!(extra, want, "{mode:?}");
        for (col, src) in ideal.inputs.iter().enumerate() {
            for f in [0.5, 3.0, 9.0, 40.0] {
                let s = Complex::new(0.0, 2.0 * std::f64::consts::PI * f);
                let g = |lin: &plant::LinearModel| {
                    let bu: DVector<f64> = lin.b.column(col).into_owned();
                    lin.transfer(0, &bu, lin.d[(0, col)], s).unwrap()
                };
                let act = match src {
                    plant::Source::Fem => 1.0 / (1.0 + s * 0.0015),
                    plant::Source::Rem => 1.0 / (1.0 + s * 0.002),
                    plant::Source::Ice => {
                        let x = s * t_d;
                        (1.0 - x / 2.0 + x * x / 12.0)
                            / (1.0 + x / 2.0 + x * x / 12.0)
                            / (1.0 + s * tau_m)
                    }
                };
                let (gr, gi) = (g(&real), g(&ideal) * act);
                assert!(
                    (gr - gi).norm() <= 1e-8 * gi.norm(),
                    "{mode:?} {src:?} {f} Hz: {gr} vs {gi}"
                );
            }
        }
    }
    // The approximant's phase against the delay's.
    let w = 2.0 * std::f64::consts::PI * 10.0;
    let x = Complex::new(0.0, w * t_d);
    let pade: Complex<f64> = (1.0 - x / 2.0 + x * x / 12.0) / (1.0 + x / 2.0 + x * x / 12.0);
    assert!(
        (pade.arg() + w * t_d).abs() < 0.003 * w * t_d,
        "{}",
        pade.arg()
    );
}
