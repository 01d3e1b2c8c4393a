//! The machines' actuators in the plant (issue 14): ideal ones change no bit; real ones shape
//! the torque the driveline gets (the lag's mean over each step, the engine's delay, the rate
//! limit, the speed-dependent limit still on top) and the driveline answers the torque it got.

use plant::{MachineTorques, Mode, Params, Plant, PlantInput};

fn input(ice_nm: f64, fem_nm: f64, rem_nm: f64) -> PlantInput {
    PlantInput {
        torque_request: MachineTorques {
            ice_nm,
            fem_nm,
            rem_nm,
        },
        brake_torque_nm: 0.0,
        grade_rad: 0.0,
    }
}

/// The applied torques and accelerations of `steps` steps of a request of `u` from rolling at
/// 10 m/s.
fn run(p: &Params, mode: Mode, u: &PlantInput, steps: usize) -> (Vec<MachineTorques>, Vec<f64>) {
    let (t, a, _) = run_bounded(p, mode, u, steps);
    (t, a)
}

/// [`run`], and the FEM's upper limit at each step's start.
fn run_bounded(
    p: &Params,
    mode: Mode,
    u: &PlantInput,
    steps: usize,
) -> (Vec<MachineTorques>, Vec<f64>, Vec<f64>) {
    let mut plant = Plant::new(p, mode, 0.001).unwrap();
    plant.set_initial_speed(10.0);
    let (mut t, mut a, mut hi) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        hi.push(plant.torque_bounds().fem.1);
        t.push(plant.step(u));
        a.push(plant.measure().accel_mps2);
    }
    (t, a, hi)
}

#[test]
fn ideal_actuators_written_out_give_the_paper_plant_bit_for_bit() {
    // The paper's file has every actuator key at 0; a file that leaves them out is the same.
    let text = plant::params::paper_toml()
        .lines()
        .filter(|l| {
            ![
                "torque_time_constant_s",
                "torque_rate_limit_nm_per_s",
                "torque_delay_s",
            ]
            .iter()
            .chain(&["manifold_time_constant_s", "spark_reduction_limit_nm"])
            .any(|k| l.starts_with(k))
        })
        .collect::<Vec<_>>()
        .join("\n");
    let without = Params::from_toml_str(&text).unwrap();
    assert_eq!(without, Params::paper());
    // A spark limit alone (no delay, no manifold) is still ideal.
    let mut spark = Params::paper();
    spark.ice.spark_reduction_limit_nm = 50.0;
    for mode in Mode::ALL {
        let u = input(80.0, 60.0, 120.0);
        let (ta, aa) = run(&Params::paper(), mode, &u, 300);
        let (tb, ab) = run(&spark, mode, &u, 300);
        assert!(aa.iter().zip(&ab).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert_eq!(ta, tb);
    }
}

#[test]
fn a_machine_lag_gives_the_driveline_the_lags_mean_over_each_step() {
    let tau = 0.0015;
    let mut p = Params::paper();
    p.rem.torque_time_constant_s = tau;
    let (t, _) = run(&p, Mode::CsSeries, &input(0.0, 0.0, 100.0), 20);
    let int = |t: f64| 100.0 * (t - tau * (1.0 - (-t / tau).exp()));
    for (k, tq) in t.iter().enumerate() {
        let t1 = (k + 1) as f64 * 1e-3;
        let want = (int(t1) - int(t1 - 1e-3)) / 1e-3;
        assert!(
            (tq.rem_nm - want).abs() < 1e-9,
            "{k}: {} vs {want}",
            tq.rem_nm
        );
    }
}

#[test]
fn an_engine_delay_holds_its_torque_back_and_the_driveline_waits_for_it() {
    let mut p = Params::paper();
    p.ice.torque_delay_s = 0.015;
    p.ice.manifold_time_constant_s = 0.05;
    let u = input(100.0, 0.0, 0.0);
    let (_, a0) = run(
        &Params::paper(),
        Mode::CsParallel,
        &input(0.0, 0.0, 0.0),
        200,
    );
    let (ti, ai) = run(&Params::paper(), Mode::CsParallel, &u, 200);
    let (tr, ar) = run(&p, Mode::CsParallel, &u, 200);
    assert!(tr[..15].iter().all(|t| t.ice_nm == 0.0));
    assert!(tr[15].ice_nm > 0.0 && tr[15].ice_nm < 5.0, "{:?}", tr[15]);
    assert!(ti.iter().all(|t| t.ice_nm == 100.0));
    // The acceleration leaves the no-torque run's when the ideal engine's torque has crossed
    // the front's lash (40 ms from the lash's centre), the real one's 15 steps later at the
    // earliest (its delay; then its lag is slower through the lash); then the lag keeps it
    // behind.
    let first = |a: &[f64]| {
        a.iter()
            .zip(&a0)
            .position(|(x, y)| x.to_bits() != y.to_bits())
    };
    let (fi, fr) = (first(&ai).unwrap(), first(&ar).unwrap());
    assert!(fi > 0 && fr >= fi + 15, "{fi} {fr}");
    assert!(
        ar[100] - a0[100] < 0.8 * (ai[100] - a0[100]),
        "{} {}",
        ar[100],
        ai[100]
    );
}

#[test]
fn a_rate_limit_holds_under_the_machines_speed_dependent_limit() {
    let mut p = Params::paper();
    p.fem.torque_rate_limit_nm_per_s = 20_000.0;
    // Asked for far more than the FEM can give at its speed (its power limit, about 124 Nm in
    // 1st at 10 m/s): its torque ramps at 20 Nm per step, never above the limit, and ends on it.
    let (t, _, hi) = run_bounded(&p, Mode::ChargeDepleting, &input(0.0, 1000.0, 0.0), 30);
    for k in 1..30 {
        assert!(
            t[k].fem_nm - t[k - 1].fem_nm <= 20.0 + 1e-9,
            "{k}: {:?}",
            &t[k - 1..=k]
        );
    }
    assert!(t.iter().zip(&hi).all(|(t, h)| t.fem_nm <= h + 1e-9));
    assert!((t[0].fem_nm - 10.0).abs() < 1e-9, "{:?}", t[0]);
    assert!(
        hi[29] < 200.0 && (t[29].fem_nm - hi[29]).abs() < 1e-9,
        "{:?} {}",
        t[29],
        hi[29]
    );
}

#[test]
fn bad_actuator_values_are_refused_naming_the_key() {
    let text = plant::params::paper_toml().replacen(
        "\ntorque_time_constant_s = 0.0 ",
        "\ntorque_time_constant_s = -0.001 ",
        1,
    );
    let e = Params::from_toml_str(&text).unwrap_err().to_string();
    assert!(e.contains("fem.torque_time_constant_s"), "{e}");
    let text = plant::params::paper_toml().replacen(
        "\ntorque_delay_s = 0.0 ",
        "\ntorque_delay_s = 0.5 ",
        1,
    );
    let e = Params::from_toml_str(&text).unwrap_err().to_string();
    assert!(e.contains("ice.torque_delay_s"), "{e}");
}
