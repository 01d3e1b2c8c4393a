//! The drivability controller in closed loop with the plant.

use bench_server::compare::compare_mode;
use bench_server::offline::{Drive, RunSpec, run};
use controller::ControllerSpec;
use controller::{Controller, ControllerConfig, ControllerInput};
use hil_runtime::scenario::Scenario;
use plant::{Mode, Params, Plant, PlantInput};

fn cfg_with(edit: impl Fn(&mut ControllerConfig)) -> ControllerConfig {
    let mut c = ControllerConfig::default();
    edit(&mut c);
    c
}

/// The copy's front active damping (`[damping] front_nm_s_per_rad`) the follower's loops were
/// calibrated at before it became 1500 (2026-12-24): the tests of those calibrations measure
/// what they measured then.
const FRONT_DAMPING_BEFORE: f64 = 1200.0;

/// The share of a tip-in's rise the fast residual observer acted through (`[follow]
/// tip_rise_fraction`) before it became 0.7 (2026-12-24), the front damping's calibration's.
const RISE_FRACTION_BEFORE: f64 = 0.6;

/// How long the fast residual observer took to fade in after a tip while the vehicle leads its
/// copy (`[follow] tip_release_lead_s`) before it became 3 s (2026-12-25): `tip_release_s`'s
/// 1.5, every calibration before it measured at that.
const LEAD_RELEASE_BEFORE: f64 = 1.5;

/// The lead's fade as the calibrations before it measured it.
fn lead_fade_before(c: &mut ControllerConfig) {
    c.follow.tip_release_lead_s = LEAD_RELEASE_BEFORE;
}

/// cd's residual observer (`[follow.q_cutoff_hz_by_mode] cd`) and rear residual gain
/// (`[follow.rear_damping_factor_by_mode] cd`) before they became 10 Hz and 1.15 (2026-12-25):
/// `[follow]`'s 8 Hz and 1, every calibration before them measured at those.
fn cd_observer_before(c: &mut ControllerConfig) {
    c.follow.q_cutoff_hz_by_mode.cd = None;
    c.follow.rear_damping_factor_by_mode.cd = None;
}

/// What the rise held before it held the fast observer's trend (`[follow] tip_hold_trend_hz`
/// 20 since 2026-12-25, fifth session): its last sample, 0. The calibrations before it measure
/// at that.
fn hold_before(c: &mut ControllerConfig) {
    c.follow.tip_hold_trend_hz = 0.0;
}

/// The controller as the earlier calibrations measured it: the copy's front damping, the held
/// rise, the lead's fade, cd's residual observer and the rise's hold of then (the tests of
/// those calibrations measure what they measured then).
fn as_calibrated_before(c: &mut ControllerConfig) {
    c.damping.front_nm_s_per_rad = FRONT_DAMPING_BEFORE;
    c.follow.tip_rise_fraction = RISE_FRACTION_BEFORE;
    lead_fade_before(c);
    cd_observer_before(c);
    hold_before(c);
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
            brake_torque_nm: 0.0,
            accel_mps2: y.accel_mps2,
            speed_mps: y.speed_mps,
            machine_speed_rad_s: y.machine_speed_rad_s,
            wheel_torque_req_nm: None,
            applied: None,
            driveline: None,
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
    let mut p = Params::paper().linearised();
    for m in [&mut p.fem, &mut p.rem] {
        m.peak_torque_nm = 1e6;
        m.peak_power_w = 1e12;
    }
    p.ice.map_max_torque_nm.iter_mut().for_each(|t| *t = 1e6);
    let ff_only = cfg_with(|c| {
        c.dob.enabled = false;
        c.pd.enabled = false;
        c.damping.enabled = false;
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
            c.damping.enabled = false;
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
    let p = Params::paper();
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
            params: Params::paper(),
            mode,
            scenario: Scenario::default_scenario(),
            drive: Drive::Scenario(ControllerSpec::default()),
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
fn controlled_runs_meet_the_issue_targets_within_limits() {
    let p = Params::paper();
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
    let cd = compare_mode(&p, Mode::ChargeDepleting, &sc, &cfg).unwrap();
    for t in &cd.targets {
        assert!(
            t.pass,
            "cd target {} = {:?} (limit {})",
            t.name, t.value, t.limit
        );
    }
    assert!(cd.peak_torque_fraction <= 1.0);
}

#[test]
fn torque_sent_never_exceeds_the_limits() {
    let p = Params::paper();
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
    let p = Params::paper();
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
    let e = Controller::new(
        &p,
        Mode::CsSeries,
        &cfg_with(|c| c.shaping.order = 9),
        0.001,
    )
    .unwrap_err();
    assert!(e.to_string().contains("shaping.order"), "{e}");
    let e =
        ControllerConfig::from_toml_str("[feedforward]\nenabled = true\nbogus = 1\n").unwrap_err();
    assert!(e.to_string().contains("bogus"), "{e}");
    // A mode's own residual observer cutoff: a misspelt mode is named, a bad value names its key.
    let file = controller::DEFAULT_CONTROLLER_TOML;
    let e = ControllerConfig::from_toml_str(&file.replace("\ncs-parallel =", "\ncs_parallel ="))
        .unwrap_err();
    assert!(e.to_string().contains("cs_parallel"), "{e}");
    // The follower's error for the file `toml` in `mode`.
    let follow_error = |toml: &str, mode: Mode| {
        let mut c = ControllerConfig::from_toml_str(toml).unwrap();
        c.follow.when = controller::follow::FollowWhen::On;
        controller::PaperController::new(&p, mode, &c, 0.001)
            .unwrap_err()
            .to_string()
    };
    let e = follow_error(
        &file.replace("\ncd = 10.0", "\ncd = 600.0"),
        Mode::ChargeDepleting,
    );
    assert!(e.contains("follow.q_cutoff_hz_by_mode.cd"), "{e}");
    // The tip trim's table (the file's last) and its fade likewise.
    let e = follow_error(&format!("{file}cd = 600.0\n"), Mode::ChargeDepleting);
    assert!(e.contains("follow.tip_trim_hz_by_mode.cd"), "{e}");
    let e = follow_error(
        &file.replace("\ntip_release_s = 1.5", "\ntip_release_s = 0.0"),
        Mode::CsSeries,
    );
    assert!(e.contains("follow.tip_release_s"), "{e}");
    let e = follow_error(
        &file.replace(
            "
tip_release_lead_s = 3.0",
            "
tip_release_lead_s = -1.0",
        ),
        Mode::ChargeDepleting,
    );
    assert!(e.contains("follow.tip_release_lead_s"), "{e}");
    // The residual angle's corner: negative and NaN are refused with the key.
    for bad in ["-1.0", "nan"] {
        let toml = file.replace(
            "\ntwist_corner_hz = 3.0",
            &format!("\ntwist_corner_hz = {bad}"),
        );
        let e = follow_error(&toml, Mode::CsSeries);
        assert!(e.contains("follow.twist_corner_hz"), "{bad}: {e}");
    }
    // The residual loop's own gains: zero, negative and NaN refused with the key (the file's
    // rear factor in a mode its table does not name, the table's in one it names).
    for (line, key, mode) in [
        (
            "\nfront_damping_factor = 1.5",
            "follow.front_damping_factor",
            Mode::ChargeDepleting,
        ),
        (
            "\nrear_damping_factor = 1.0",
            "follow.rear_damping_factor",
            Mode::CsSeries,
        ),
        (
            "\ncd = 1.15",
            "follow.rear_damping_factor_by_mode.cd",
            Mode::ChargeDepleting,
        ),
    ] {
        assert!(file.contains(line), "{line}");
        for bad in ["0.0", "-1.0", "nan"] {
            let name = key.rsplit('.').next().unwrap();
            let toml = file.replace(line, &format!("\n{name} = {bad}"));
            let e = follow_error(&toml, mode);
            assert!(e.contains(key), "{key} = {bad}: {e}");
        }
    }
}

/// The discrete closed loop of the linear plant (exact ZOH) and the controller as implemented
/// (its matrices obtained by probing `step`), without limits: eigenvalues inside the unit circle,
/// with the bench's timing (the measurement at k answers the input of k - 1) and with one more
/// sample of measurement delay. The only eigenvalue on the circle is the rigid-body position.
#[test]
fn discrete_closed_loop_is_stable_with_zero_and_one_sample_delay() {
    use plant::nalgebra::DMatrix;
    let mut p = Params::paper();
    for m in [&mut p.fem, &mut p.rem] {
        m.peak_torque_nm = 1e9;
        m.peak_power_w = 1e15;
        m.max_speed_rad_s = 1e9;
    }
    p.ice.map_max_torque_nm.iter_mut().for_each(|t| *t = 1e9);
    p.ice.max_drag_torque_nm = 1e9;
    let zero_map = controller::control::PedalMapSpec {
        pedal_pct: vec![0.0, 100.0],
        speed_mps: vec![0.0, 100.0],
        accel_mps2: vec![vec![0.0, 0.0], vec![0.0, 0.0]],
    };
    let cfg = cfg_with(|c| c.pedal_map = Some(zero_map.clone()));
    for mode in Mode::ALL {
        let lin = plant::LinearModel::new(&p.linearised(), mode);
        let (ad, bd) = lin.discretise(0.001);
        let topo = plant::Topology::new(&p, mode);
        let n = topo.n();
        let nx = ad.nrows();
        let mut ctl = Controller::new(&p, mode, &cfg, 0.001).unwrap();
        let ns = ctl.state_vector().len();
        // Controller inputs w = [a, v, w_ice, w_fem, w_rem] as linear functions of x: w = M x.
        let mut m = DMatrix::<f64>::zeros(5, nx);
        for j in 0..nx {
            m[(0, j)] = lin.c[(0, j)];
            m[(1, j)] = lin.c[(1, j)];
        }
        for (s, node) in topo.source_nodes().iter() {
            if let Some(node) = node {
                m[(2 + s as usize, n + node)] = 1.0;
            }
        }
        let probe = |ctl: &mut Controller, state: &[f64], w: [f64; 5]| {
            ctl.set_state_vector(state);
            let o = ctl.step(&ControllerInput {
                k: 0,
                pedal_pct: 0.0,
                brake_torque_nm: 0.0,
                accel_mps2: w[0],
                speed_mps: w[1],
                machine_speed_rad_s: [w[2], w[3], w[4]],
                wheel_torque_req_nm: None,
                applied: None,
                driveline: None,
            });
            (ctl.state_vector(), o.torque.to_array())
        };
        let (mut ac, mut bc) = (DMatrix::<f64>::zeros(ns, ns), DMatrix::<f64>::zeros(ns, 5));
        let (mut cc, mut dc) = (DMatrix::<f64>::zeros(3, ns), DMatrix::<f64>::zeros(3, 5));
        for i in 0..ns {
            let mut e = vec![0.0; ns];
            e[i] = 1.0;
            let (s1, u) = probe(&mut ctl, &e, [0.0; 5]);
            for r in 0..ns {
                ac[(r, i)] = s1[r];
            }
            for r in 0..3 {
                cc[(r, i)] = u[r];
            }
        }
        for j in 0..5 {
            let mut w = [0.0; 5];
            w[j] = 1.0;
            let (s1, u) = probe(&mut ctl, &vec![0.0; ns], w);
            for r in 0..ns {
                bc[(r, j)] = s1[r];
            }
            for r in 0..3 {
                dc[(r, j)] = u[r];
            }
        }
        // Linearity check of the probe: a combined probe equals the sum of its parts.
        let mut mix = vec![0.0; ns];
        mix[0] = 0.3;
        mix[ns - 1] = -2.0;
        let (s_mix, u_mix) = probe(&mut ctl, &mix, [0.5, 2.0, 0.0, 10.0, 20.0]);
        let wv = plant::nalgebra::DVector::from_vec(vec![0.5, 2.0, 0.0, 10.0, 20.0]);
        let sv = plant::nalgebra::DVector::from_vec(mix.clone());
        let s_lin = &ac * &sv + &bc * &wv;
        let u_lin = &cc * &sv + &dc * &wv;
        assert!(
            (0..ns).all(|r| (s_mix[r] - s_lin[r]).abs() < 1e-9 * (1.0 + s_lin[r].abs())),
            "{mode}: controller not linear"
        );
        assert!((0..3).all(|r| (u_mix[r] - u_lin[r]).abs() < 1e-6 * (1.0 + u_lin[r].abs())));
        // Plant input columns of bd follow lin.inputs; map controller outputs (ICE, FEM, REM).
        let mut sel = DMatrix::<f64>::zeros(lin.inputs.len(), 3);
        for (col, s) in lin.inputs.iter().enumerate() {
            sel[(col, *s as usize)] = 1.0;
        }
        let bu = &bd * &sel; // nx x 3
        for delay in [0usize, 1] {
            let dim = nx * (1 + delay) + ns;
            let mut a = DMatrix::<f64>::zeros(dim, dim);
            // Measured x: x_k (delay 0) or x_{k-1} (delay 1, stored in the block after x).
            let mcol = if delay == 0 { 0 } else { nx };
            a.view_mut((0, 0), (nx, nx)).copy_from(&ad);
            let bdm = &bu * &dc * &m;
            let cur = a.view((0, mcol), (nx, nx)).into_owned();
            a.view_mut((0, mcol), (nx, nx)).copy_from(&(cur + bdm));
            a.view_mut((0, nx * (1 + delay)), (nx, ns))
                .copy_from(&(&bu * &cc));
            if delay == 1 {
                a.view_mut((nx, 0), (nx, nx))
                    .copy_from(&DMatrix::identity(nx, nx));
            }
            a.view_mut((nx * (1 + delay), mcol), (ns, nx))
                .copy_from(&(&bc * &m));
            a.view_mut((nx * (1 + delay), nx * (1 + delay)), (ns, ns))
                .copy_from(&ac);
            let eig = a.complex_eigenvalues();
            // At z = 1 only the rigid body: its absolute position (seen by nothing), and its
            // speed, which the DOB turns into an integrator of the regulated acceleration by
            // cancelling the viscous losses (the torque that balances them grows with the speed:
            // a continuum of equilibria). These form a Jordan chain at 1 of length up to four,
            // which the eigen-solver splits by up to eps^(1/4) ~ 1e-4 to either side. Everything
            // else must be strictly inside the unit circle.
            let one = plant::nalgebra::Complex::new(1.0, 0.0);
            let near: Vec<_> = eig
                .iter()
                .filter(|l| (*l - one).norm() < 1e-4)
                .map(|l| (l.re - 1.0, l.im))
                .collect();
            assert!(
                (1..=4).contains(&near.len()),
                "{mode}, delay {delay}: at z = 1: {near:?}"
            );
            let mut mags: Vec<f64> = eig
                .iter()
                .filter(|l| (*l - one).norm() >= 1e-4)
                .map(|l| l.norm())
                .collect();
            mags.sort_by(|x, y| y.total_cmp(x));
            assert!(
                mags[0] < 1.0 - 1e-7,
                "{mode}, delay {delay}: |lambda| = {} is not inside the unit circle",
                mags[0]
            );
            let at_one = near.len();
            eprintln!(
                "{mode}, measurement delay {delay}: spectral radius without the rigid body {:.6} ({at_one} at z = 1)",
                mags[0]
            );
        }
    }
}

/// Plant stiffness, damping, inertia and mass each off by +-20 % (81 combinations per mode), the
/// controller designed on the nominal vehicle: every loop settles, and jerk stays at least 4x
/// smaller than the uncontrolled jerk of the same perturbed plant, and the controlled kick stays
/// below a quarter of the nominal uncontrolled kick.
#[test]
fn robust_to_twenty_percent_parameter_errors() {
    let p = Params::paper();
    let sc = Scenario::default_scenario();
    let cfg = ControllerConfig::default();
    for mode in Mode::ALL {
        let r = bench_server::compare::robustness(&p, mode, &sc, &cfg, 0.2).unwrap();
        assert_eq!(r.cases, 81);
        assert!(r.all_stable, "{mode}: unsettled cases {:?}", r.unsettled);
        assert!(
            r.worst_jerk_ratio >= 4.0,
            "{mode}: worst jerk ratio {}",
            r.worst_jerk_ratio
        );
        assert!(
            r.worst_kick_vs_nominal_uncontrolled < 0.25,
            "{mode}: worst kick ratio {} at {:?}",
            r.worst_kick_vs_nominal_uncontrolled,
            r.worst_kick_case.factors
        );
    }
}

/// Issue 14 item 3, the lag-aware design (`design.actuators`: `Gn` behind the machines' common
/// torque lag, a third-order Q for the added relative degree): with a 1.5 ms lag on both machines
/// it meets every target in series and charge-depleting mode, as the default design does (with
/// the paper's design the lag cost cd its kick target: 4.27x, hence this design). A lag the
/// machines do not share, or an engine's delay, is refused naming why.
#[test]
fn a_design_with_the_machines_lag_meets_the_targets_too() {
    let mut p = Params::paper();
    p.fem.torque_time_constant_s = 0.0015;
    p.rem.torque_time_constant_s = 0.0015;
    let sc = Scenario::default_scenario();
    let ideal = compare_mode(&p, Mode::ChargeDepleting, &sc, &ControllerConfig::default()).unwrap();
    let with_lag = cfg_with(|c| {
        c.design.actuators = true;
        c.feedforward.q_order = 3;
    });
    let cd = compare_mode(&p, Mode::ChargeDepleting, &sc, &with_lag).unwrap();
    let series = compare_mode(&p, Mode::CsSeries, &sc, &with_lag).unwrap();
    let kick = |m: &bench_server::compare::ModeComparison| m.kick_ratio.unwrap();
    assert!(kick(&cd) >= 10.0, "cd: {}", kick(&cd));
    for m in [&ideal, &cd, &series] {
        let failed: Vec<_> = m.targets.iter().filter(|t| !t.pass).collect();
        assert!(failed.is_empty(), "{}: {failed:?}", m.mode);
    }
    // Third-order Q is needed for the added pole.
    let low = cfg_with(|c| c.design.actuators = true);
    assert!(Controller::new(&p, Mode::ChargeDepleting, &low, 0.001).is_err());
    // Different lags, or an engine delay: refused, saying why.
    let mut q = p.clone();
    q.rem.torque_time_constant_s = 0.003;
    let e = Controller::new(&q, Mode::ChargeDepleting, &with_lag, 0.001).unwrap_err();
    assert!(e.to_string().contains("lags differ"), "{e}");
    let r = p.with_typical_actuators();
    let e = Controller::new(&r, Mode::CsParallel, &with_lag, 0.001).unwrap_err();
    assert!(e.to_string().contains("delay"), "{e}");
}

/// Issue 14 item 3: the default design (the cascade: `Gn` with the active-damping loop closed,
/// the DOB with the actuators and the accelerometer as the plant has them) meets every target
/// in every mode with the typical actuators (1.5 ms and 50 kNm/s machines; the engine's 15 ms
/// delay, 50 ms manifold, 50 Nm spark path), with a 1 ms filtered accelerometer one sample late,
/// and with both plus 4096-count encoders and 10 ms wheel speeds; the paper's design (the bare
/// driveline in `Gn`, `Gn_des` damped to 0.7) missed cd with the actuators (1.8x).
#[test]
fn the_default_design_meets_the_targets_with_real_actuators_and_sensors() {
    let sc = Scenario::default_scenario();
    let cfg = ControllerConfig::default();
    let real = Params::paper().with_typical_actuators();
    let mut late = Params::paper();
    late.sensors.accel_filter_time_constant_s = 0.001;
    late.sensors.accel_delay_samples = 1;
    let mut both = real.clone();
    both.sensors = late.sensors;
    both.sensors.encoder_counts_per_rev = 4096;
    both.sensors.wheel_speed_cycle_s = 0.01;
    for (what, p) in [
        ("typical actuators", &real),
        ("late sensor", &late),
        ("actuators and sensors", &both),
    ] {
        for mode in [Mode::CsSeries, Mode::ChargeDepleting, Mode::CsParallel] {
            let m = compare_mode(p, mode, &sc, &cfg).unwrap();
            let failed: Vec<_> = m.targets.iter().filter(|t| !t.pass).collect();
            assert!(failed.is_empty(), "{what}, {mode}: {failed:?}");
        }
    }
}

/// What the observer's models are for (`dob.actuator_model`, `dob.sensor_model`): on the
/// charge-depleting grid extended by the actuators' time constants (x0.5/1/2, 243 plants; the
/// controller designed on the nominal 1.5 ms) every run settles with the actuator model and 13
/// do not without it (the observer reads the lag as a disturbance and rings). With a 2 ms
/// filter and a 2-sample delay on the accelerometer the cd kick ratio is 105x with the sensor
/// model and 3.1x < 10x without (with a 1 ms filter 57x and 14.5x; at the front damping before,
/// 1200, 69x and 5.1x).
#[test]
fn the_observers_models_of_the_actuators_and_the_sensor_keep_the_loop_robust() {
    let sc = Scenario::default_scenario();
    let real = Params::paper().with_typical_actuators();
    let with = ControllerConfig::default();
    let without = cfg_with(|c| c.dob.actuator_model = false);
    let grid = |cfg: &ControllerConfig| {
        bench_server::compare::robustness(&real, Mode::ChargeDepleting, &sc, cfg, 0.2).unwrap()
    };
    let (a, b) = (grid(&with), grid(&without));
    assert_eq!(a.cases, 243);
    assert!(a.all_stable, "with the model: {:?}", a.unsettled);
    assert!(
        b.unsettled.len() >= 5,
        "without: {} unsettled",
        b.unsettled.len()
    );
    let mut late = real.clone();
    late.sensors.accel_filter_time_constant_s = 0.002;
    late.sensors.accel_delay_samples = 2;
    let kick = |cfg: &ControllerConfig| {
        compare_mode(&late, Mode::ChargeDepleting, &sc, cfg)
            .unwrap()
            .kick_ratio
            .unwrap()
    };
    let (on, off) = (kick(&with), kick(&cfg_with(|c| c.dob.sensor_model = false)));
    assert!(on >= 10.0 && off < 10.0, "sensor model on {on}, off {off}");
}

/// The controller keeps each machine's torque within its actuator's rate limit (issue 14: a
/// design that asks for more has failed): with a 50 kNm/s limit the REM is never asked faster,
/// the series targets still hold, and without a limit nothing changes (the default traces).
#[test]
fn the_controller_asks_no_machine_for_a_faster_torque_than_its_rate_limit() {
    let mut p = Params::paper();
    for m in [&mut p.fem, &mut p.rem] {
        m.torque_time_constant_s = 0.0015;
        m.torque_rate_limit_nm_per_s = 50_000.0;
    }
    let sc = Scenario::default_scenario();
    for cfg in [
        ControllerConfig::default(),
        cfg_with(|c| {
            c.design.actuators = true;
            c.feedforward.q_order = 3;
        }),
    ] {
        let series = compare_mode(&p, Mode::CsSeries, &sc, &cfg).unwrap();
        let failed: Vec<_> = series.targets.iter().filter(|t| !t.pass).collect();
        assert!(failed.is_empty(), "{failed:?}");
        let rem = series
            .torque_rates
            .iter()
            .find(|r| r.source == "rem")
            .unwrap();
        assert!(
            rem.requested_max_nm_per_s <= 50_000.0 * (1.0 + 1e-9),
            "{rem:?}"
        );
        assert!(
            rem.requested_max_nm_per_s > 40_000.0,
            "the limit was reached: {rem:?}"
        );
        // And cd (where the rate limit costs the lag-aware design its kick target, 2.2x):
        // asked within the limit all the same.
        let cd = compare_mode(&p, Mode::ChargeDepleting, &sc, &cfg).unwrap();
        for r in &cd.torque_rates {
            assert!(r.requested_max_nm_per_s <= 50_000.0 * (1.0 + 1e-9), "{r:?}");
        }
    }
}

/// Issue 14's design point, the embedded defaults: typical actuators, accelerometer noise 0.03
/// m/s^2 RMS behind a 1 ms filter and one sample of delay, 4096-count encoders, wheel speeds
/// every 10 ms.
fn design_point(seed: u64) -> Params {
    let mut p = Params::paper().at_design_point();
    assert_eq!(p, Params::default());
    p.sensors.seed = seed;
    p
}

/// With the noisy accelerometer the default controller follows its copy of the vehicle
/// (`[follow] when = "auto"`) and meets every target in every mode on every seed tried; closing
/// the fast loops on the measurement instead (`when = "off"`, the design that meets them without
/// noise) fails them: the noise reaches the vehicle through the 150 Hz observer.
#[test]
fn with_a_noisy_accelerometer_the_follower_meets_the_targets_on_every_seed() {
    let sc = Scenario::default_scenario();
    let follow = ControllerConfig::default();
    let direct = cfg_with(|c| c.follow.when = controller::follow::FollowWhen::Off);
    let mut direct_failed = 0;
    for seed in 0..4 {
        let p = design_point(seed);
        assert!(follow.follow.active(&p));
        for mode in [Mode::CsSeries, Mode::ChargeDepleting, Mode::CsParallel] {
            let m = compare_mode(&p, mode, &sc, &follow).unwrap();
            let failed: Vec<_> = m.targets.iter().filter(|t| !t.pass).collect();
            assert!(failed.is_empty(), "seed {seed}, {mode}: {failed:?}");
            let d = compare_mode(&p, mode, &sc, &direct).unwrap();
            direct_failed += d.targets.iter().any(|t| !t.pass) as usize;
        }
    }
    assert!(
        direct_failed >= 6,
        "the direct design failed only {direct_failed} of 12 runs"
    );
}

/// Less noise is no harder: on the paper's vehicle (ideal actuators, no filter or delay) with
/// only the accelerometer's noise, at 0.003, 0.01 and 0.03 m/s^2 RMS, the follower meets every
/// charge-depleting target. (At 0.01 the kick once read 5.4x: with nothing above the default
/// prominence, `compare` looks again at 0.002 m/s^2, where the operating point's decline over
/// the next second, 0.08 m/s^2, turned at last into a confirmed minimum and was taken for the
/// kick; a drop now counts only on the oscillation's time scale, `bench_server::metrics`.)
#[test]
fn the_follower_meets_the_targets_at_every_noise_level() {
    let sc = Scenario::default_scenario();
    let cfg = ControllerConfig::default();
    for noise in [0.003, 0.01, 0.03] {
        let mut p = Params::paper();
        p.sensors.accel_noise_rms_mps2 = noise;
        assert!(cfg.follow.active(&p));
        let m = compare_mode(&p, Mode::ChargeDepleting, &sc, &cfg).unwrap();
        let failed: Vec<_> = m.targets.iter().filter(|t| !t.pass).collect();
        assert!(failed.is_empty(), "noise {noise}: {failed:?}");
    }
}

/// The design point's robustness grid (stiffness, damping, inertia, mass x0.8/1/1.2, the
/// actuators' time constants x0.5/1/2, accelerometer delay 0/1/2 samples: 729 plants a mode,
/// the controller designed on the nominal one): with the follower every run settles in every
/// mode (closing the loops on the measurement, 30 to 47 a mode did not even without noise).
#[test]
fn with_a_noisy_accelerometer_every_plant_of_the_extended_grid_settles() {
    let sc = Scenario::default_scenario();
    let p = design_point(0);
    for mode in [Mode::CsSeries, Mode::ChargeDepleting, Mode::CsParallel] {
        let r = bench_server::compare::robustness(&p, mode, &sc, &ControllerConfig::default(), 0.2)
            .unwrap();
        assert_eq!(r.cases, 729, "{mode}");
        assert!(r.all_stable, "{mode}: {:?}", r.unsettled);
        // The verdict is its counters': every case stable, none over the kick limit, the
        // smallest jerk ratio at the limit or above.
        let over = r
            .grid
            .iter()
            .filter(|c| c.kick_vs_nominal_uncontrolled >= bench_server::compare::GRID_KICK_LIMIT)
            .count();
        assert_eq!(r.over_kick_limit, over, "{mode}");
        // The tip-out, reported beside: every case has one, measured as a controlled kick is
        // (at least the fine prominence), and the worst reported is the grid's largest.
        assert!(
            r.grid
                .iter()
                .all(|c| c.tip_out_kick_mps2 >= bench_server::compare::FINE_PROMINENCE_MPS2),
            "{mode}"
        );
        let worst_out = r
            .grid
            .iter()
            .map(|c| c.tip_out_kick_vs_nominal_uncontrolled)
            .fold(f64::MIN, f64::max);
        assert_eq!(
            r.worst_tip_out_kick_vs_nominal_uncontrolled.to_bits(),
            worst_out.to_bits(),
            "{mode}"
        );
        assert_eq!(
            r.worst_tip_out_case
                .tip_out_kick_vs_nominal_uncontrolled
                .to_bits(),
            worst_out.to_bits()
        );
        assert_eq!(
            r.pass,
            r.unsettled.is_empty()
                && over == 0
                && r.worst_jerk_ratio >= bench_server::compare::GRID_JERK_RATIO_LIMIT,
            "{mode}"
        );
        // The controller issue's 81 vehicles at the design point's own actuators and delay,
        // judged apart: its counters are the grid's cases there.
        let d = r
            .design_point
            .as_ref()
            .expect("the design point's 1-sample delay is on the grid");
        let at: Vec<_> = r
            .grid
            .iter()
            .filter(|c| c.actuator_time_factor == 1.0 && c.sensor_delay_samples == 1)
            .collect();
        assert_eq!(d.cases, 81, "{mode}");
        assert_eq!(at.len(), 81, "{mode}");
        assert_eq!(
            d.over_kick_limit,
            at.iter()
                .filter(|c| c.kick_vs_nominal_uncontrolled >= bench_server::compare::GRID_KICK_LIMIT)
                .count(),
            "{mode}"
        );
        assert!(d.worst_kick_vs_nominal_uncontrolled <= r.worst_kick_vs_nominal_uncontrolled);
        assert!(d.worst_jerk_ratio >= r.worst_jerk_ratio);
        assert!(!d.pass || d.over_kick_limit == 0, "{mode}");
        // `--grid design-point` runs those 81 alone: the same cases bit for bit, the same
        // verdict.
        let alone = bench_server::compare::robustness_with(
            &p,
            mode,
            &sc,
            &ControllerConfig::default(),
            &bench_server::compare::GridSpec {
                extent: bench_server::compare::GridExtent::DesignPoint,
                ..bench_server::compare::GridSpec::new(0.2)
            },
            &mut |_, _| {},
        )
        .unwrap();
        assert_eq!(alone.cases, 81, "{mode}");
        let bits = |c: &bench_server::compare::RobustCase| {
            (
                c.factors.map(f64::to_bits),
                c.actuator_time_factor.to_bits(),
                c.sensor_delay_samples,
                c.kick_mps2.to_bits(),
                c.kick_vs_nominal_uncontrolled.to_bits(),
                c.jerk_ratio.to_bits(),
                c.stable,
            )
        };
        assert_eq!(
            alone.grid.iter().map(bits).collect::<Vec<_>>(),
            at.iter().map(|c| bits(c)).collect::<Vec<_>>(),
            "{mode}"
        );
        assert_eq!(alone.design_point.as_ref(), Some(d), "{mode}");
        assert_eq!(
            (alone.pass, alone.over_kick_limit),
            (d.pass, d.over_kick_limit),
            "{mode}"
        );
        // cs-series and cs-parallel also keep every kick below a quarter of the nominal
        // uncontrolled one and every jerk ratio >= 4, on the design point's 81 too; cd does
        // not (its 81: worst 0.469, 20 over; the 729: worst 0.485, 163
        // over: lighter vehicles with a stiffer shaft or slower actuators, README "Model
        // following"; issue 14 open).
        if mode != Mode::ChargeDepleting {
            assert!(d.pass, "{mode}: {d:?}");
            assert!(
                r.pass,
                "{mode}: worst kick {:.3} at {:?}, worst jerk ratio {:.2}",
                r.worst_kick_vs_nominal_uncontrolled, r.worst_kick_case, r.worst_jerk_ratio
            );
        }
    }
}

/// `[follow] tip_rise_fraction`: through the rise of a tip the fast residual observer still
/// acts, its correction held after; cd's design-point grid has fewer vehicles over the kick
/// limit and a smaller worst than with the trim from the tip's start (0, the earlier
/// behaviour), the nominal cd keeps its kick target, and cs-parallel, which has no trim, is
/// not touched (bit for bit). Measured with the share of the rise and the copy's front damping
/// of then (0.6 and 1200; with 1500 the tip-out's kick in the light, stiff corner is 0.070
/// held, 0.041 from the start: reported by the grid, README "The copy's front damping"; 0.7,
/// the default since, is the next test's).
#[test]
fn holding_the_rises_correction_takes_cds_lighter_vehicles_closer_to_the_limit() {
    use bench_server::compare::{GridExtent, GridSpec, robustness_with};
    assert_eq!(RISE_FRACTION_BEFORE, 0.6);
    let default = cfg_with(as_calibrated_before);
    let from_start = cfg_with(|c| {
        as_calibrated_before(c);
        c.follow.tip_rise_fraction = 0.0;
    });
    let sc = Scenario::default_scenario();
    let p = design_point(0);
    let grid = |cfg: &ControllerConfig| {
        let spec = GridSpec {
            extent: GridExtent::DesignPoint,
            ..GridSpec::new(0.2)
        };
        robustness_with(&p, Mode::ChargeDepleting, &sc, cfg, &spec, &mut |_, _| {}).unwrap()
    };
    let (held, trimmed) = (grid(&default), grid(&from_start));
    assert_eq!((held.cases, trimmed.cases), (81, 81));
    assert!(held.all_stable && trimmed.all_stable);
    assert!(
        held.over_kick_limit < trimmed.over_kick_limit
            && held.worst_kick_vs_nominal_uncontrolled < trimmed.worst_kick_vs_nominal_uncontrolled,
        "held: {} over (worst {:.3}); from the start: {} ({:.3})",
        held.over_kick_limit,
        held.worst_kick_vs_nominal_uncontrolled,
        trimmed.over_kick_limit,
        trimmed.worst_kick_vs_nominal_uncontrolled
    );
    let nominal =
        bench_server::compare::compare_mode(&p, Mode::ChargeDepleting, &sc, &default).unwrap();
    assert!(
        nominal.targets.iter().all(|t| t.pass),
        "{:?}",
        nominal.targets
    );
    // Only a tip-in's rise is held: at the tip-out the correction a lighter vehicle needed
    // while it accelerated is stale, and held it brakes the vehicle (the light, stiff corner:
    // 0.148 m/s^2 of kick and 0.4 m/s^2 of deceleration against a 0.1 reference when the
    // tip-out held it too). The tip-out's kick there, measured as compare measures a
    // controlled one (at the fine prominence), stays as small as with the trim from the start.
    let tip_out_kick = |cfg: &ControllerConfig| {
        let (_, on) = bench_server::compare::case_runs(
            &p,
            Mode::ChargeDepleting,
            &sc,
            cfg,
            [1.2, 1.2, 1.2, 0.8],
            1.0,
            1,
            bench_server::compare::GridDesign::Nominal,
        )
        .unwrap();
        let (_, Some((t0, t1))) = sc.tip_windows() else {
            panic!("the default scenario has a tip-out")
        };
        let fine = bench_server::metrics::MetricsConfig {
            prominence_mps2: bench_server::compare::FINE_PROMINENCE_MPS2,
            ..Default::default()
        };
        let m = bench_server::metrics::tip_metrics(
            on.trace.column("t_s").unwrap(),
            on.trace.column("accel_mps2").unwrap(),
            t0,
            t1,
            bench_server::metrics::Tip::Out,
            &fine,
        )
        .unwrap();
        m.kick_mps2.unwrap_or(0.0)
    };
    let (out_held, out_trimmed) = (tip_out_kick(&default), tip_out_kick(&from_start));
    assert!(
        out_held < 0.05 && out_held < 2.0 * out_trimmed.max(0.01),
        "tip-out kick {out_held} (from the start: {out_trimmed})"
    );
    let [a, b] = [&default, &from_start].map(|c| {
        bench_server::compare::run_pair(&p, Mode::CsParallel, &sc, c)
            .unwrap()
            .1
            .trace_sha256
    });
    assert_eq!(a, b, "cs-parallel has no trim through the tip");
    for bad in [-0.1, 1.5, f64::NAN] {
        let e = controller::PaperController::new(
            &p,
            Mode::ChargeDepleting,
            &cfg_with(|c| {
                c.follow.tip_rise_fraction = bad;
                c.follow.when = controller::follow::FollowWhen::On;
            }),
            0.001,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("follow.tip_rise_fraction"), "{e}");
    }
}

/// The copy's front active damping (`[damping] front_nm_s_per_rad` = 1500, 1200 before) and
/// then the share of a tip-in's rise the fast residual observer acts through (`[follow]
/// tip_rise_fraction` = 0.7, 0.6 before), both calibrated on cd's extended grid (729 vehicles,
/// seed 0; README "The copy's front damping", "The rise's share"). With the rise's correction
/// held, a copy whose front axle is damped more (its 5.6 Hz mode at ζ 0.83 instead of 0.68)
/// gives the vehicle a reference it follows better when it is lighter: 72 -> 34 over the kick
/// limit; the fast observer acting through 0.7 of the rise instead of 0.6 corrects the lighter
/// vehicle's lead further before it is held: 34 -> 24, and none of the 81 at the vehicle's own
/// actuators and delay over (3 before). Every one settled; the cost of the damping is the
/// tip-out's, reported and not judged (cd's worst 0.044 -> 0.072 -> 0.070 of the nominal
/// uncontrolled one). Then the lead's slower fade (`tip_release_lead_s` 3 s instead of 1.5):
/// 24 -> 17, the design point still passing (README "The lead's slower fade"). All measured
/// at the fade of their time.
#[test]
fn the_copys_front_damping_and_the_rises_share_take_cds_extended_grid_from_72_to_24_over() {
    let default = ControllerConfig::default();
    assert_eq!(default.damping.front_nm_s_per_rad, 1500.0);
    assert_eq!(default.follow.tip_rise_fraction, 0.7);
    assert_eq!(default.follow.tip_release_lead_s, 3.0);
    // Each at cd's residual observer and the rise's hold of then (the step after these, below,
    // is its own test).
    let lead_fade = cfg_with(|c| {
        cd_observer_before(c);
        hold_before(c);
    });
    let faded = cfg_with(|c| {
        lead_fade_before(c);
        cd_observer_before(c);
        hold_before(c);
    });
    let rise_before = cfg_with(|c| {
        c.follow.tip_rise_fraction = RISE_FRACTION_BEFORE;
        lead_fade_before(c);
        cd_observer_before(c);
        hold_before(c);
    });
    let before = cfg_with(as_calibrated_before);
    let sc = Scenario::default_scenario();
    let p = design_point(0);
    let grid = |cfg: &ControllerConfig| {
        bench_server::compare::robustness(&p, Mode::ChargeDepleting, &sc, cfg, 0.2).unwrap()
    };
    let [lead, now, damped, then] = [&lead_fade, &faded, &rise_before, &before].map(grid);
    for g in [&lead, &now, &damped, &then] {
        assert_eq!(g.cases, 729);
        assert!(g.all_stable, "{:?}", g.unsettled);
        assert!(
            g.worst_tip_out_kick_vs_nominal_uncontrolled < 0.1,
            "tip-out {:.3}",
            g.worst_tip_out_kick_vs_nominal_uncontrolled
        );
    }
    let over = |g: &bench_server::compare::Robustness| {
        format!(
            "{} over (worst {:.3}, at the design point {})",
            g.over_kick_limit,
            g.worst_kick_vs_nominal_uncontrolled,
            g.design_point
                .as_ref()
                .map_or(usize::MAX, |d| d.over_kick_limit)
        )
    };
    assert!(
        2 * damped.over_kick_limit <= then.over_kick_limit,
        "1500: {}; 1200: {}",
        over(&damped),
        over(&then)
    );
    let dp = now
        .design_point
        .as_ref()
        .expect("an extended grid judges its design point");
    assert!(
        now.over_kick_limit < damped.over_kick_limit && dp.pass && dp.over_kick_limit == 0,
        "0.7: {}; 0.6: {}",
        over(&now),
        over(&damped)
    );
    let dp = lead
        .design_point
        .as_ref()
        .expect("an extended grid judges its design point");
    assert!(
        lead.over_kick_limit + 5 <= now.over_kick_limit && dp.pass,
        "the lead's fade 3 s: {}; 1.5 s: {}",
        over(&lead),
        over(&now)
    );
}

/// The lead's slower fade (`[follow] tip_release_lead_s` = 3 s, `tip_release_s` 1.5 s):
/// after a tip-in a lighter vehicle leads its copy, and the fast observer that fades in takes
/// the lead out, a decline after the first peak the kick counts. Faded in over 3 s while it
/// takes torque away, the lighter vehicle's drop is a sixth smaller (cd, 20 % lighter with 20 %
/// less inertia, fast actuators, two samples' delay: 0.271 -> 0.225 of the nominal uncontrolled
/// kick, over the limit before), while a heavier one (its fast observer adding torque) is corrected as fast as
/// before (`the_follower_takes_the_vehicle_to_its_copy`, controller/tests/follow.rs).
#[test]
fn the_leads_slower_fade_takes_a_lighter_vehicles_decline_below_the_kick_limit() {
    let lighter = [1.0, 1.0, 0.8, 0.8];
    // At cd's residual observer of then (8 Hz, rear gain 1: the faster one and the stronger
    // rear gain take this vehicle to 0.201 even with the fade of 1.5 s).
    let [now, before] = [
        cfg_with(cd_observer_before),
        cfg_with(|c| {
            lead_fade_before(c);
            cd_observer_before(c);
        }),
    ]
    .map(|c| grid_corner(Mode::ChargeDepleting, &c, lighter, 0.5, 2));
    for c in [&now, &before] {
        assert!(c.stable, "{c:?}");
    }
    assert!(before.kick_vs_nominal_uncontrolled > 0.25, "{before:?}");
    assert!(
        now.kick_vs_nominal_uncontrolled < 0.25
            && now.kick_vs_nominal_uncontrolled + 0.04 < before.kick_vs_nominal_uncontrolled,
        "3 s: {now:?}; 1.5 s: {before:?}"
    );
}

/// cd's residual observer at 10 Hz with the residual loop's rear gain 1.15 (`[follow.q_cutoff_hz_by_mode]
/// cd`, `[follow.rear_damping_factor_by_mode] cd`; 8 Hz and 1 before): the controller issue's 81 vehicles at
/// the design point meet the quarter-kick limit on the noise seeds where the 8 Hz observer had
/// one over it (seed 6: `1.2,0.8,1.2,0.8`, 0.266 of the nominal uncontrolled kick; seed 12,
/// 0.255), the worst kick lower on each (README "The design point on every seed": 63 of 64 seeds
/// against 10 of 16). On seed 24 both settle everywhere: the accelerometer's noise the loops
/// pass makes a late half-second noisier than the one before, which is not an oscillation
/// (`compare::SETTLED_FLOOR_P2P_MPS2`; 17 of the 81 read unsettled without it).
#[test]
fn cds_faster_observer_meets_the_design_point_on_the_seeds_the_8_hz_one_failed() {
    use bench_server::compare::{GridExtent, GridSpec, robustness_with};
    let default = ControllerConfig::default();
    assert_eq!(default.follow.q_cutoff_hz(Mode::ChargeDepleting), 10.0);
    assert_eq!(default.follow.q_cutoff_hz(Mode::CsSeries), 8.0);
    assert_eq!(
        default.follow.rear_damping_factor(Mode::ChargeDepleting),
        1.15
    );
    assert_eq!(default.follow.rear_damping_factor(Mode::CsSeries), 1.0);
    let before = cfg_with(cd_observer_before);
    assert_eq!(before.follow.q_cutoff_hz(Mode::ChargeDepleting), 8.0);
    assert_eq!(
        before.follow.rear_damping_factor(Mode::ChargeDepleting),
        1.0
    );
    let spec = GridSpec {
        extent: GridExtent::DesignPoint,
        ..GridSpec::new(0.2)
    };
    let sc = Scenario::default_scenario();
    let grid = |seed: u64, cfg: &ControllerConfig| {
        let g = robustness_with(
            &design_point(seed),
            Mode::ChargeDepleting,
            &sc,
            cfg,
            &spec,
            &mut |_, _| {},
        )
        .unwrap();
        assert_eq!(g.cases, 81);
        g
    };
    for seed in [6, 12] {
        let [now, then] = [&default, &before].map(|c| grid(seed, c));
        assert!(now.all_stable && then.all_stable, "seed {seed}");
        assert!(
            then.over_kick_limit >= 1 && now.over_kick_limit == 0 && now.pass,
            "seed {seed}: 10 Hz {} over (worst {:.3}), 8 Hz {} ({:.3})",
            now.over_kick_limit,
            now.worst_kick_vs_nominal_uncontrolled,
            then.over_kick_limit,
            then.worst_kick_vs_nominal_uncontrolled
        );
        assert!(
            now.worst_kick_vs_nominal_uncontrolled < then.worst_kick_vs_nominal_uncontrolled,
            "seed {seed}"
        );
    }
    for cfg in [&default, &before] {
        let g = grid(24, cfg);
        assert!(g.all_stable, "seed 24: {:?}", g.unsettled);
    }
}

/// One corner of the design point's extended grid (seed 0, the default scenario), judged as
/// `compare --robustness` judges it: stiffness, damping, inertia, mass factors, the actuators'
/// time factor and the acceleration's delay in samples.
fn grid_corner(
    mode: Mode,
    cfg: &ControllerConfig,
    factors: [f64; 4],
    actuator_time_factor: f64,
    sensor_delay_samples: u32,
) -> bench_server::compare::RobustCase {
    let at = bench_server::compare::GridPoint {
        factors,
        actuator_time_factor,
        sensor_delay_samples,
    };
    bench_server::compare::robust_case(
        &design_point(0),
        mode,
        &Scenario::default_scenario(),
        cfg,
        at,
        bench_server::compare::GridDesign::Nominal,
    )
    .unwrap()
}

/// The damping on the residual also acts on the residual machine-to-wheel angle (`[follow]
/// twist_corner_hz`): at two corners of cd's extended grid with slow actuators and two samples
/// of sensor delay (one a lighter vehicle, one the nominal mass) the speed difference alone
/// leaves a kick of over a third of the nominal uncontrolled one (0.99 and 0.41; at the copy's
/// front gain, `front_damping_factor` = 1, 0.95 and 0.53), the angle term keeps it under a
/// quarter (0.12 and 0.12; both with the 8 Hz observer through the tip too, `tip_trim_hz` = 0,
/// and the copy's front damping of then, 1200, where the angle loop was calibrated).
#[test]
fn the_residual_angle_loop_takes_cds_slow_actuator_corners_under_a_quarter_kick() {
    assert_eq!(ControllerConfig::default().follow.twist_corner_hz, 3.0);
    let default = cfg_with(|c| {
        as_calibrated_before(c);
        c.follow.tip_trim_hz = 0.0;
    });
    let speed_only = cfg_with(|c| {
        as_calibrated_before(c);
        c.follow.tip_trim_hz = 0.0;
        c.follow.twist_corner_hz = 0.0;
    });
    for factors in [[1.2, 1.0, 1.0, 0.8], [1.2, 0.8, 1.0, 1.0]] {
        let angle = grid_corner(Mode::ChargeDepleting, &default, factors, 2.0, 2);
        let speed = grid_corner(Mode::ChargeDepleting, &speed_only, factors, 2.0, 2);
        assert!(angle.stable && speed.stable, "{angle:?} {speed:?}");
        assert!(angle.kick_vs_nominal_uncontrolled < 0.25, "{angle:?}");
        assert!(speed.kick_vs_nominal_uncontrolled > 0.35, "{speed:?}");
    }
}

/// A residual observer slow enough to be a trim of the level leaves a lighter vehicle its first
/// peak: a vehicle 20 % lighter than its copy accelerates 25 % more from the first millisecond
/// of the launch, and an 8 Hz observer takes that lead back to the copy's level right after the
/// first peak, a drop of 0.2 m/s^2 (0.45 of the nominal uncontrolled kick). The default trims
/// through the tip (`tip_trim_hz` = 0.1) and fades the 8 Hz observer in over 1.5 s after it:
/// 0.244; a trim throughout (`q_cutoff_hz_by_mode` cd = 0.1) 0.17. (A trim throughout corrects
/// an offset over seconds: README "Model following".) All three at the copy's own residual
/// gains (`front_damping_factor` = 1) and the copy's front damping of then (1200), where the
/// trim was calibrated: with the default's stronger front loop (1.5) this vehicle reads 0.262,
/// just over the limit, while the design point's grid has half as many over it (README, "The
/// residual loop's own front gain").
#[test]
fn a_slow_trim_leaves_a_lighter_vehicles_first_peak_no_kick() {
    let at_copys_gain = |edit: &dyn Fn(&mut ControllerConfig)| {
        cfg_with(|c| {
            as_calibrated_before(c);
            c.follow.front_damping_factor = 1.0;
            edit(c);
        })
    };
    let default = at_copys_gain(&|_| {});
    assert_eq!(default.follow.q_cutoff_hz(Mode::ChargeDepleting), 8.0);
    assert_eq!(default.follow.tip_trim_hz(Mode::ChargeDepleting), 0.1);
    let eight = at_copys_gain(&|c| c.follow.tip_trim_hz = 0.0);
    let trim = at_copys_gain(&|c| c.follow.q_cutoff_hz_by_mode.cd = Some(0.1));
    let lighter = [1.0, 1.0, 1.0, 0.8];
    let [fast, tip, slow] =
        [&eight, &default, &trim].map(|c| grid_corner(Mode::ChargeDepleting, c, lighter, 1.0, 0));
    for c in [&fast, &tip, &slow] {
        assert!(c.stable, "{c:?}");
    }
    assert!(fast.kick_vs_nominal_uncontrolled > 0.4, "{fast:?}");
    assert!(tip.kick_vs_nominal_uncontrolled < 0.25, "{tip:?}");
    assert!(slow.kick_vs_nominal_uncontrolled < 0.2, "{slow:?}");
}

/// The residual loop's own front gain (`[follow] front_damping_factor` = 1.5, the copy's inner
/// loop keeping `[damping]`'s): on cd's 81 vehicles of the controller issue's grid at the
/// design point's own actuators and delay it takes the cases over the kick limit from 20 to 9
/// and the worst kick down (0.469 -> 0.410 of the nominal uncontrolled one); cs-series has no
/// front machine, so nothing changes there. Measured, as then, with the trim from the tip's
/// start (`tip_rise_fraction` = 0; with the rise's correction held, the default since, 13 -> 5)
/// and the copy's front damping of then (1200).
#[test]
fn the_residual_loops_stronger_front_gain_halves_cds_design_point_kicks_over_the_limit() {
    assert_eq!(ControllerConfig::default().follow.front_damping_factor, 1.5);
    assert_eq!(ControllerConfig::default().follow.rear_damping_factor, 1.0);
    let default = cfg_with(|c| {
        as_calibrated_before(c);
        c.follow.tip_rise_fraction = 0.0;
    });
    let copys = cfg_with(|c| {
        as_calibrated_before(c);
        c.follow.tip_rise_fraction = 0.0;
        c.follow.front_damping_factor = 1.0;
    });
    let levels = [0.8, 1.0, 1.2];
    let judge = |cfg: &ControllerConfig| {
        let mut over = 0;
        let mut worst: f64 = 0.0;
        for ks in levels {
            for kd in levels {
                for kj in levels {
                    for km in levels {
                        let c = grid_corner(Mode::ChargeDepleting, cfg, [ks, kd, kj, km], 1.0, 1);
                        assert!(c.stable, "{c:?}");
                        let k = c.kick_vs_nominal_uncontrolled;
                        assert!(k.is_finite(), "{c:?}");
                        over += (k >= bench_server::compare::GRID_KICK_LIMIT) as usize;
                        worst = worst.max(k);
                    }
                }
            }
        }
        (over, worst)
    };
    let (over_1, worst_1) = judge(&copys);
    let (over_15, worst_15) = judge(&default);
    assert!(
        over_1 >= 15,
        "the copy's gain: {over_1} over, worst {worst_1}"
    );
    assert!(
        2 * over_15 <= over_1 && worst_15 < worst_1,
        "x1.5: {over_15} over (worst {worst_15}) against {over_1} ({worst_1})"
    );
    // No front machine in cs-series: the factor changes nothing there, bit for bit.
    let corner = [1.2, 1.2, 1.2, 0.8];
    let [a, b] = [&default, &copys].map(|c| grid_corner(Mode::CsSeries, c, corner, 1.0, 1));
    assert_eq!(a.kick_mps2.to_bits(), b.kick_mps2.to_bits());
}

/// cs-parallel's residual observer is faster than the other modes' (`[follow.q_cutoff_hz_by_mode]`
/// cs-parallel = 10): at the 8 Hz grid's worst corner (stiffness x1.2, damping, inertia and mass
/// x0.8, actuators x0.5, two samples of delay) its kick is 0.13 of the nominal uncontrolled
/// one (0.22 at the copy's own front gain, `front_damping_factor` = 1), at 10 Hz 0.04.
#[test]
fn cs_parallels_faster_residual_observer_takes_its_8_hz_worst_grid_corner_down() {
    let corner = [1.2, 0.8, 0.8, 0.8];
    let default = ControllerConfig::default();
    assert_eq!(default.follow.q_cutoff_hz(Mode::CsParallel), 10.0);
    let fast = grid_corner(Mode::CsParallel, &default, corner, 0.5, 2);
    // The file's table emptied: every mode at `[follow] q_cutoff_hz`.
    let eight = ControllerConfig::from_toml_str(
        &controller::DEFAULT_CONTROLLER_TOML
            .replace("\ncs-parallel = 10.0", "\n")
            .replace("\ncd = 10.0", "\n"),
    )
    .unwrap();
    assert_eq!(eight.follow.q_cutoff_hz(Mode::CsParallel), 8.0);
    let slow = grid_corner(Mode::CsParallel, &eight, corner, 0.5, 2);
    assert!(fast.stable && slow.stable, "{fast:?} {slow:?}");
    assert!(fast.kick_vs_nominal_uncontrolled < 0.1, "{fast:?}");
    assert!(slow.kick_vs_nominal_uncontrolled > 0.12, "{slow:?}");
}

/// `compare --robustness --design-on`: the grid with each case's controller designed on the
/// nominal vehicle (the target), on the nominal with the case's mass, or on the case's vehicle.
/// At the nominal vehicle the three are one design (bit for bit); a vehicle that differs in its
/// mass only gets the same design from `mass` and `vehicle`, another than the nominal one. And
/// cd's lighter, stiffer corner at the design point is a limit of the design (its 8 Hz
/// shaping), not of its robustness: designed on that very vehicle its kick stays over the
/// grid's quarter (0.531 of the nominal uncontrolled kick, 0.410 designed on the nominal;
/// README "What the lighter vehicles' kick is").
#[test]
fn a_grid_designed_on_each_vehicle_tells_a_limit_of_the_design_from_one_of_robustness() {
    use bench_server::compare::{GRID_KICK_LIMIT, GridDesign, GridPoint, robust_case};
    let (p, sc, cfg) = (
        design_point(0),
        Scenario::default_scenario(),
        ControllerConfig::default(),
    );
    let case = |factors: [f64; 4], design: GridDesign| {
        let at = GridPoint {
            factors,
            actuator_time_factor: 1.0,
            sensor_delay_samples: 1,
        };
        robust_case(&p, Mode::ChargeDepleting, &sc, &cfg, at, design).unwrap()
    };
    let bits =
        |c: &bench_server::compare::RobustCase| (c.kick_mps2.to_bits(), c.jerk_ratio.to_bits());
    let nominal = case([1.0; 4], GridDesign::Nominal);
    for d in [GridDesign::Mass, GridDesign::Vehicle] {
        assert_eq!(bits(&case([1.0; 4], d)), bits(&nominal), "{d:?}");
    }
    let light = [1.0, 1.0, 1.0, 0.8];
    let (n, m, v) = (
        case(light, GridDesign::Nominal),
        case(light, GridDesign::Mass),
        case(light, GridDesign::Vehicle),
    );
    assert_eq!(bits(&m), bits(&v));
    assert_ne!(bits(&m), bits(&n));
    let corner = [1.2, 1.0, 1.2, 0.8];
    let (n, v) = (
        case(corner, GridDesign::Nominal),
        case(corner, GridDesign::Vehicle),
    );
    assert!(n.stable && v.stable);
    assert!(
        v.kick_vs_nominal_uncontrolled > GRID_KICK_LIMIT
            && v.kick_vs_nominal_uncontrolled > n.kick_vs_nominal_uncontrolled,
        "designed on the vehicle {:.3}, on the nominal {:.3}",
        v.kick_vs_nominal_uncontrolled,
        n.kick_vs_nominal_uncontrolled
    );
}

/// The robustness grid on several threads gives the grid of one thread, case for case and bit for
/// bit (each case is a run of its own; they come back in grid order).
#[test]
fn the_robustness_grid_on_several_threads_is_the_grid_of_one() {
    use bench_server::compare::{GridSpec, robustness_with};
    let p = Params::paper();
    let sc = Scenario::default_scenario();
    let cfg = ControllerConfig::default();
    let grid = |jobs| {
        let spec = GridSpec {
            jobs,
            ..GridSpec::new(0.2)
        };
        robustness_with(&p, Mode::CsSeries, &sc, &cfg, &spec, &mut |_, _| {}).unwrap()
    };
    let (one, three) = (grid(1), grid(3));
    assert_eq!(one.grid.len(), 81);
    let bits = |r: &bench_server::compare::Robustness| {
        r.grid
            .iter()
            .map(|c| {
                (
                    c.factors,
                    c.kick_mps2.to_bits(),
                    c.jerk_ratio.to_bits(),
                    c.stable,
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&one), bits(&three));
    assert_eq!(
        one.worst_kick_vs_nominal_uncontrolled.to_bits(),
        three.worst_kick_vs_nominal_uncontrolled.to_bits()
    );
}
