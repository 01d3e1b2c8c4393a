//! The drivability controller in closed loop with the plant.

use bench_server::compare::compare_mode;
use bench_server::offline::{ControllerKind, Drive, RunSpec, run};
use bench_server::scenario::Scenario;
use controller::{Controller, ControllerConfig, ControllerInput};
use plant::{Mode, Params, Plant, PlantInput};

fn cfg_with(edit: impl Fn(&mut ControllerConfig)) -> ControllerConfig {
    let mut c = ControllerConfig::default();
    edit(&mut c);
    c
}

/// Closed loop of `Controller` and `Plant` for `steps`, pedal 40 % from step 100; returns
/// (a_meas, a_model) where a_model is what the design promises, Q[a_ref].
fn closed_loop(
    params: &Params,
    mode: Mode,
    cfg: &ControllerConfig,
    grade_rad: f64,
    steps: usize,
) -> Vec<(f64, f64, f64)> {
    let mut plant = Plant::new(params, mode, 0.001).unwrap();
    let mut ctl = Controller::new(params, mode, cfg, 0.001).unwrap();
    let mut q = ctl.q_filter().clone();
    let mut out = Vec::new();
    for k in 0..steps {
        let y = plant.measure();
        let o = ctl.step(&ControllerInput {
            k: k as u64,
            pedal_pct: if k >= 100 { 40.0 } else { 0.0 },
            accel_mps2: y.accel_mps2,
            speed_mps: y.speed_mps,
            machine_speed_rad_s: y.machine_speed_rad_s,
        });
        let model = q.process(o.accel_ref_mps2);
        out.push((y.accel_mps2, model, o.accel_ref_mps2));
        plant.step(&PlantInput {
            torque_request: o.torque,
            brake_torque_nm: 0.0,
            grade_rad,
        });
    }
    out
}

#[test]
fn feedforward_alone_tracks_the_shaped_reference_on_the_design_model() {
    // Plant = design model: no lash, no Coulomb friction, no road loads; limits out of the way.
    let mut p = Params::default().linearised();
    for m in [&mut p.fem, &mut p.rem] {
        m.peak_torque_nm = 1e6;
        m.peak_power_w = 1e12;
    }
    p.ice.map_max_torque_nm.iter_mut().for_each(|t| *t = 1e6);
    let ff_only = cfg_with(|c| {
        c.dob.enabled = false;
        c.pd.enabled = false;
        c.dob.desired_damping = 0.0; // invert Gn itself
    });
    for mode in Mode::ALL {
        let tr = closed_loop(&p, mode, &ff_only, 0.0, 1500);
        let step = tr[1499].2;
        assert!(step > 1.0, "{mode}: reference {step}");
        let worst = tr.iter().map(|(a, m, _)| (a - m).abs()).fold(0.0, f64::max);
        // The design removes the stiff poles and the slow rigid-body pair: the residual is the
        // reduction error times the reference, a few percent at most.
        assert!(
            worst < 0.05 * step,
            "{mode}: max |a - Q a_ref| = {worst} for a step of {step}"
        );
        // Without feedforward (static inverse) the driveline shuffles: the test can fail.
        let static_only = cfg_with(|c| {
            c.feedforward.enabled = false;
            c.shaping.enabled = false;
            c.dob.enabled = false;
            c.pd.enabled = false;
        });
        let tr2 = closed_loop(&p, mode, &static_only, 0.0, 1500);
        let worst2 = tr2
            .iter()
            .map(|(a, m, _)| (a - m).abs())
            .fold(0.0, f64::max);
        assert!(
            worst2 > 4.0 * worst,
            "{mode}: static {worst2} vs dynamic {worst}"
        );
    }
}

#[test]
fn disturbance_observer_removes_the_steady_error_of_a_grade() {
    let p = Params::default();
    let grade = (4.0f64 / 100.0).atan(); // 4 % uphill, ~750 N
    for mode in Mode::ALL {
        let with = closed_loop(&p, mode, &ControllerConfig::default(), grade, 3000);
        let without = closed_loop(&p, mode, &cfg_with(|c| c.dob.enabled = false), grade, 3000);
        let err = |tr: &[(f64, f64, f64)]| (tr[2999].0 - tr[2999].1).abs();
        assert!(err(&with) < 0.02, "{mode}: DOB leaves {} m/s2", err(&with));
        assert!(
            err(&without) > 0.2,
            "{mode}: the grade should show without DOB: {}",
            err(&without)
        );
    }
}

#[test]
fn closed_loop_runs_are_bit_identical() {
    for mode in Mode::ALL {
        let spec = RunSpec {
            params: Params::default(),
            mode,
            scenario: Scenario::default_scenario(),
            drive: Drive::Scenario(ControllerKind::On(Box::default())),
        };
        let a = run(&spec).unwrap();
        let b = run(&spec).unwrap();
        assert_eq!(a.trace_sha256, b.trace_sha256);
        for (x, y) in a.trace.cols.iter().zip(&b.trace.cols) {
            assert!(x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()));
        }
    }
}

#[test]
fn controlled_series_and_parallel_meet_the_issue_targets_within_limits() {
    let p = Params::default();
    let sc = Scenario::default_scenario();
    let cfg = ControllerConfig::default();
    let series = compare_mode(&p, Mode::CsSeries, &sc, &cfg).unwrap();
    for t in &series.targets {
        assert!(
            t.pass,
            "series target {} = {:?} (limit {})",
            t.name, t.value, t.limit
        );
    }
    let par = compare_mode(&p, Mode::CsParallel, &sc, &cfg).unwrap();
    for t in &par.targets {
        assert!(
            t.pass,
            "parallel target {} = {:?} (limit {})",
            t.name, t.value, t.limit
        );
    }
    // Charge depleting: jerk, bump and response targets are met; the 10x kick is not yet (see
    // the issue note); guard what is reached so it does not regress.
    let cd = compare_mode(&p, Mode::ChargeDepleting, &sc, &cfg).unwrap();
    assert!(
        cd.jerk_ratio.unwrap() >= 5.0 && cd.kick_ratio.unwrap() >= 4.0,
        "{cd:?}"
    );
    assert!(cd.peak_torque_fraction <= 1.0);
}

#[test]
fn torque_sent_never_exceeds_the_limits() {
    let p = Params::default();
    for mode in Mode::ALL {
        let ctl = Controller::new(&p, mode, &ControllerConfig::default(), 0.001).unwrap();
        for u in [-1e5, -3000.0, -100.0, 0.0, 500.0, 2500.0, 1e5] {
            for w in [0.0, 100.0, 400.0, 900.0] {
                let (t, applied) = ctl.allocate(u, &[w, w, w]);
                assert!(t.rem_nm.abs() <= p.rem.peak_torque_nm + 1e-9);
                assert!(t.fem_nm.abs() <= p.fem.peak_torque_nm + 1e-9);
                assert!(t.ice_nm <= 174.0 + 1e-9 && t.ice_nm >= -p.ice.max_drag_torque_nm - 1e-9);
                assert!(applied.abs() <= u.abs() + 1e-9);
                if mode == Mode::CsSeries {
                    assert_eq!(t.fem_nm, 0.0);
                    assert_eq!(t.ice_nm, 0.0);
                }
            }
        }
        // Redistribution: in parallel, a request above the ICE's share limit still gets through.
        if mode == Mode::CsParallel {
            let (_, applied) = ctl.allocate(3000.0, &[100.0, 140.0, 200.0]);
            assert!((applied - 3000.0).abs() < 1e-6, "{applied}");
        }
    }
}

#[test]
fn bad_controller_config_is_rejected_with_the_key() {
    let p = Params::default();
    let e = Controller::new(
        &p,
        Mode::CsSeries,
        &cfg_with(|c| c.feedforward.q_order = 1),
        0.001,
    )
    .unwrap_err();
    assert!(e.to_string().contains("relative degree"), "{e}");
    let e = Controller::new(
        &p,
        Mode::CsSeries,
        &cfg_with(|c| c.feedforward.q_cutoff_hz = 600.0),
        0.001,
    )
    .unwrap_err();
    assert!(e.to_string().contains("Nyquist"), "{e}");
    let e = Controller::new(
        &p,
        Mode::CsSeries,
        &cfg_with(|c| c.pd.kp_nm_per_mps2 = -1.0),
        0.001,
    )
    .unwrap_err();
    assert!(e.to_string().contains("pd.kp_nm_per_mps2"), "{e}");
    let e =
        ControllerConfig::from_toml_str("[feedforward]\nenabled = true\nbogus = 1\n").unwrap_err();
    assert!(e.to_string().contains("bogus"), "{e}");
}
