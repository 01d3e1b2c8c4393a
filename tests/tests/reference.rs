//! The fixed-step integrator against independent references:
//! - scipy `solve_ivp` (Radau, rtol 1e-10, event location at every lash switch) rebuilding the
//!   equations from the model structure (`tests/reference/reference.py`);
//! - classical RK4 at a 2 us step on the plant's continuous right-hand side, in Rust.
//!
//! - an independent closed loop in scipy (`tests/reference/closed_loop.py`): the PI controller on
//!   the same equations with the machines' actuators as continuous ODE states (issue 14 item 5).
//!
//! Targets (issue 2): on a tip-in the maximum acceleration error stays below 1 % of the step's
//! steady acceleration, and over a whole tip-in/tip-out run the RMS error stays below 1 % of it,
//! in every mode.

use std::process::Command;

use bench_server::offline::{DT_S, Drive, RunSpec, run};
use controller::ControllerSpec;
use hil_runtime::scenario::Scenario;
use hil_runtime::trace::Table;
use hil_tests::{reference_python, scratch_dir, workspace_root};
use plant::{Mode, Params, Plant, PlantInput, Topology};

struct Errors {
    steady: f64,
    tip_in_max: f64,
    run_max: f64,
    run_rms: f64,
}

fn errors(t: &[f64], a: &[f64], reference: &[f64], tip_in: (f64, f64), t_end: f64) -> Errors {
    let steady_window: Vec<f64> = t
        .iter()
        .zip(a)
        .filter(|(ti, _)| **ti >= tip_in.1 - 0.5 && **ti < tip_in.1)
        .map(|(_, ai)| *ai)
        .collect();
    let steady = steady_window.iter().sum::<f64>() / steady_window.len() as f64;
    let mut tip_in_max: f64 = 0.0;
    let mut run_max: f64 = 0.0;
    let mut sq = 0.0;
    let mut count = 0;
    for i in 0..t.len() {
        if t[i] > t_end {
            break;
        }
        let e = (a[i] - reference[i]).abs();
        if t[i] >= tip_in.0 && t[i] < tip_in.1 {
            tip_in_max = tip_in_max.max(e);
        }
        run_max = run_max.max(e);
        sq += e * e;
        count += 1;
    }
    Errors {
        steady,
        tip_in_max,
        run_max,
        run_rms: (sq / count as f64).sqrt(),
    }
}

/// The run of the uncontrolled `scenario` on `params` in `mode`, and the scipy reference's
/// solution of the same inputs (written under the scratch directory `name`).
fn with_reference(
    py: &str,
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    name: &str,
) -> (bench_server::offline::Run, Table) {
    let r = run(&RunSpec {
        params: params.clone(),
        mode,
        scenario: scenario.clone(),
        drive: Drive::Scenario(ControllerSpec::Uncontrolled {}),
    })
    .unwrap();
    let dir = scratch_dir(name);
    let model = serde_json::json!({ "topology": Topology::new(params, mode) });
    std::fs::write(dir.join("model.json"), model.to_string()).unwrap();
    std::fs::write(dir.join("trace.csv"), &r.csv).unwrap();
    let out = dir.join("reference.csv");
    let status = Command::new(py)
        .arg(workspace_root().join("tests/reference/reference.py"))
        .arg(dir.join("model.json"))
        .arg(dir.join("trace.csv"))
        .arg(&out)
        .status()
        .expect("run reference.py");
    assert!(status.success(), "{name}: reference.py failed");
    (r, Table::read_path(&out).unwrap())
}

#[test]
fn integrator_matches_scipy_radau_reference_in_every_mode() {
    let Some(py) = reference_python() else { return };
    // Both backlash contact rules (issue 13: the no-tension contact and the textbook dead zone)
    // and both standstill rules (the regularised one, the default, and stick), each
    // against the reference solving the same rules.
    use plant::params::{BacklashContact, Standstill};
    for (mode, contact, standstill) in Mode::ALL.into_iter().flat_map(|m| {
        [
            (BacklashContact::NoTension, Standstill::Stick),
            (BacklashContact::DeadZone, Standstill::Stick),
            (BacklashContact::NoTension, Standstill::Regularized),
            (BacklashContact::DeadZone, Standstill::Regularized),
        ]
        .map(|(c, s)| (m, c, s))
    }) {
        let params = Params {
            backlash_contact: contact,
            standstill_model: standstill,
            ..Params::paper()
        };
        let mode_name = format!("{mode} {contact:?} {standstill:?}");
        let scenario = Scenario::default_scenario();
        let (r, reference) = with_reference(
            &py,
            &params,
            mode,
            &scenario,
            &format!("reference-{mode}-{contact:?}-{standstill:?}"),
        );
        let t = r.trace.column("t_s").unwrap();
        let a = r.trace.column("accel_mps2").unwrap();
        let a_ref = reference.column("accel_mps2").unwrap();
        assert_eq!(t.len(), a_ref.len());
        let tip_in = scenario.tip_windows().0.unwrap();
        let e = errors(t, a, a_ref, tip_in, scenario.duration_s);
        eprintln!(
            "{mode_name}: steady {:.4} m/s2; tip-in max error {:.2e} ({:.3} %); run max {:.2e} ({:.3} %), rms {:.2e} ({:.4} %)",
            e.steady,
            e.tip_in_max,
            100.0 * e.tip_in_max / e.steady,
            e.run_max,
            100.0 * e.run_max / e.steady,
            e.run_rms,
            100.0 * e.run_rms / e.steady
        );
        assert!(
            e.steady > 1.0,
            "{mode_name}: the tip-in did not accelerate the vehicle"
        );
        assert!(
            e.tip_in_max < 0.01 * e.steady,
            "{mode_name}: tip-in max error too large"
        );
        assert!(
            e.run_rms < 0.01 * e.steady,
            "{mode_name}: run RMS error too large"
        );
        // Speeds agree too (the integral of the acceleration).
        let v = r.trace.column("speed_mps").unwrap();
        let v_ref = reference.column("speed_mps").unwrap();
        let v_err = v
            .iter()
            .zip(v_ref)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(v_err < 1e-3, "{mode_name}: speed error {v_err}");
    }
}

/// RK4 at 2 us on `Plant::derivatives`, holding the same inputs the plant applied.
#[test]
fn integrator_matches_fine_rk4_on_a_tip_in_and_out() {
    let params = Params::paper();
    for mode in [Mode::CsSeries, Mode::ChargeDepleting] {
        let mut plant = Plant::new(&params, mode, DT_S).unwrap();
        let mut probe = plant.clone(); // evaluates derivatives with the same held input
        let ns = plant.state().len();
        let mut x = vec![0.0; ns];
        let sub = 500; // 2 us
        let h = DT_S / sub as f64;
        let (mut k1, mut k2, mut k3, mut k4) =
            (vec![0.0; ns], vec![0.0; ns], vec![0.0; ns], vec![0.0; ns]);
        let mut tmp = vec![0.0; ns];
        let mut max_err: f64 = 0.0;
        let mut steady = 0.0;
        for k in 0..1600 {
            let wheel = if (200..1100).contains(&k) {
                1400.0
            } else {
                0.0
            };
            let u = PlantInput {
                torque_request: plant.topology().split_wheel_torque(wheel),
                ..Default::default()
            };
            // Same held input in the probe: step it once from the reference state.
            probe.set_state(&x);
            probe.step(&u);
            plant.step(&u);
            for _ in 0..sub {
                probe.derivatives(&x, &mut k1);
                for i in 0..ns {
                    tmp[i] = x[i] + 0.5 * h * k1[i];
                }
                probe.derivatives(&tmp, &mut k2);
                for i in 0..ns {
                    tmp[i] = x[i] + 0.5 * h * k2[i];
                }
                probe.derivatives(&tmp, &mut k3);
                for i in 0..ns {
                    tmp[i] = x[i] + h * k3[i];
                }
                probe.derivatives(&tmp, &mut k4);
                for i in 0..ns {
                    x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
            }
            probe.set_state(&x);
            let a_ref = probe.measure().accel_mps2;
            let a = plant.measure().accel_mps2;
            max_err = max_err.max((a - a_ref).abs());
            if k == 1090 {
                steady = a_ref;
            }
        }
        eprintln!(
            "{mode}: RK4 2 us reference: max accel error {max_err:.2e} m/s2, steady {steady:.3}"
        );
        assert!(steady > 1.0);
        assert!(max_err < 0.01 * steady, "{mode}: {max_err}");
    }
}

/// The two backlash contact rules: a tip-in loads the lash without tension (the same kick); at
/// the tip-out the no-tension flank opens where the dead zone's damper pulls (kicks differ).
#[test]
fn the_backlash_contact_rules_agree_at_tip_in_and_differ_at_tip_out() {
    let kicks = |contact| {
        let r = run(&RunSpec {
            params: Params {
                backlash_contact: contact,
                ..Params::paper()
            },
            mode: Mode::CsSeries,
            scenario: Scenario::default_scenario(),
            drive: Drive::Scenario(ControllerSpec::Uncontrolled {}),
        })
        .unwrap();
        (
            r.tip_in.unwrap().kick_mps2.unwrap(),
            r.tip_out.unwrap().kick_mps2.unwrap(),
        )
    };
    let (in_nt, out_nt) = kicks(plant::params::BacklashContact::NoTension);
    let (in_dz, out_dz) = kicks(plant::params::BacklashContact::DeadZone);
    assert!((in_nt - in_dz).abs() < 1e-3 * in_nt, "{in_nt} vs {in_dz}");
    assert!(
        (out_nt - out_dz).abs() > 0.02 * out_nt,
        "{out_nt} vs {out_dz}"
    );
    // The file key selects it, named in errors when wrong.
    let text = plant::params::DEFAULT_PARAMS_TOML.replacen(
        "backlash_contact = \"no-tension\"",
        "backlash_contact = \"dead-zone\"",
        1,
    );
    assert_eq!(
        Params::from_toml_str(&text).unwrap().backlash_contact,
        plant::params::BacklashContact::DeadZone
    );
    let bad = plant::params::DEFAULT_PARAMS_TOML.replacen(
        "backlash_contact = \"no-tension\"",
        "backlash_contact = \"loose\"",
        1,
    );
    let e = Params::from_toml_str(&bad).unwrap_err().to_string();
    assert!(e.contains("backlash_contact") || e.contains("loose"), "{e}");
}

/// The stick model (issue 13: a braked car held still) against the reference solving the same
/// Coulomb-with-stick friction with break-away and stop events: the default tip-in from rest (held,
/// then breaking away), and a run braked to a stop and held there against a creeping drive.
#[test]
fn the_stick_model_matches_the_scipy_reference_from_rest_and_braked_to_a_stop() {
    let Some(py) = reference_python() else { return };
    let braked = Scenario::from_toml_str(
        "duration_s = 6.0\n\
         [[event]]\nt_s = 1.0\nsignal = \"pedal_pct\"\nvalue = 40.0\n\
         [[event]]\nt_s = 2.5\nsignal = \"pedal_pct\"\nvalue = 0.0\n\
         [[event]]\nt_s = 2.5\nsignal = \"brake_torque_nm\"\nvalue = 3000.0\n\
         [[event]]\nt_s = 4.5\nsignal = \"pedal_pct\"\nvalue = 5.0\n",
        None,
    )
    .unwrap();
    for (name, scenario) in [
        ("tip-in-tip-out", Scenario::default_scenario()),
        ("braked", braked),
    ] {
        let params = Params {
            standstill_model: plant::params::Standstill::Stick,
            ..Params::paper()
        };
        let (r, reference) = with_reference(
            &py,
            &params,
            Mode::CsSeries,
            &scenario,
            &format!("reference-stick-{name}"),
        );
        let t = r.trace.column("t_s").unwrap();
        let a = r.trace.column("accel_mps2").unwrap();
        let a_ref = reference.column("accel_mps2").unwrap();
        let e = errors(t, a, a_ref, (1.0, 2.5), scenario.duration_s);
        eprintln!(
            "stick {name}: steady {:.4} m/s2; tip-in max error {:.2e} ({:.3} %); run max {:.2e}, rms {:.2e} ({:.4} %)",
            e.steady,
            e.tip_in_max,
            100.0 * e.tip_in_max / e.steady,
            e.run_max,
            e.run_rms,
            100.0 * e.run_rms / e.steady
        );
        assert!(e.tip_in_max < 0.01 * e.steady, "{name}: tip-in max error");
        assert!(e.run_rms < 0.01 * e.steady, "{name}: run RMS error");
        let v = r.trace.column("speed_mps").unwrap();
        let v_ref = reference.column("speed_mps").unwrap();
        let v_err = v
            .iter()
            .zip(v_ref)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(v_err < 1e-3, "{name}: speed error {v_err}");
        if name == "braked" {
            // Stopped and held against the 5 % pedal's drive (175 Nm at the wheels), in both.
            let last = v.len() - 1;
            assert_eq!(v[last], 0.0, "the bench holds it");
            assert!(
                v_ref[last].abs() < 1e-9,
                "the reference holds it: {}",
                v_ref[last]
            );
        }
    }
}

/// Peak |x| of a column.
fn peak(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// The bench's closed loop (PI controller, typical electric actuators: 1.5 ms lag, 50 kNm/s;
/// optionally the acceleration through the sensor chain without noise: offset, filter, delay)
/// against `closed_loop.py`, where the controller is rewritten and each actuator is a continuous
/// state in the Radau ODE (`dz/dt = clamp((r - z)/tau, -R, R)`, events where the limit holds),
/// while the plant samples it per step (exact lag at the step, the step's mean torque held).
/// Returns (max, RMS) of the acceleration error, the max request error and the max error of the
/// measured acceleration, each over its peak.
fn closed_loop_errors(
    py: &str,
    mode: Mode,
    sensors: Option<(f64, f64, u32)>,
    model_edit: &dyn Fn(&mut serde_json::Value),
    name: &str,
) -> [f64; 4] {
    let mut params = Params::paper().with_typical_actuators();
    let (offset, tau, delay) = sensors.unwrap_or((0.0, 0.0, 0));
    params.sensors.accel_offset_mps2 = offset;
    params.sensors.accel_filter_time_constant_s = tau;
    params.sensors.accel_delay_samples = delay;
    let scenario = Scenario::from_toml_str(
        "duration_s = 1.5\n[[event]]\nt_s = 0.1\nsignal = \"pedal_pct\"\nvalue = 40.0\n",
        None,
    )
    .unwrap();
    let r = run(&RunSpec {
        params: params.clone(),
        mode,
        scenario,
        drive: Drive::Scenario(ControllerSpec::Pi(controller::pi::PiConfig {
            kp_nm_per_mps2: 300.0,
            ki_nm_per_mps2_s: 3000.0,
        })),
    })
    .unwrap();
    let dir = scratch_dir(name);
    let mut model = serde_json::json!({ "topology": Topology::new(&params, mode) });
    model_edit(&mut model);
    std::fs::write(dir.join("model.json"), model.to_string()).unwrap();
    std::fs::write(dir.join("trace.csv"), &r.csv).unwrap();
    let out = dir.join("closed_loop.csv");
    let status = Command::new(py)
        .arg(workspace_root().join("tests/reference/closed_loop.py"))
        .args([dir.join("model.json"), dir.join("trace.csv")])
        .args(["300", "3000"])
        .arg(&out)
        .args([offset.to_string(), tau.to_string(), delay.to_string()])
        .status()
        .expect("run closed_loop.py");
    assert!(status.success(), "{name}: closed_loop.py failed");
    let reference = Table::read_path(&out).unwrap();
    let max_err = |x: &[f64], y: &[f64]| {
        assert_eq!(x.len(), y.len(), "{name}: samples");
        x.iter()
            .zip(y)
            .fold(0.0f64, |d, (a, b)| d.max((a - b).abs()))
    };
    let a = r.trace.column("accel_mps2").unwrap();
    let a_ref = reference.column("accel_mps2").unwrap();
    let e: Vec<f64> = a.iter().zip(a_ref).map(|(x, y)| (x - y).abs()).collect();
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    let mut req_err: f64 = 0.0;
    for m in ["fem", "rem"] {
        let col = format!("torque_req_{m}_nm");
        if let Ok(q_ref) = reference.column(&col) {
            let q = r.trace.column(&col).unwrap();
            req_err = req_err.max(max_err(q, q_ref) / peak(q));
        }
    }
    // What the controller got: the trace's measured column where the chain is on.
    let meas = r.trace.column("accel_meas_mps2").unwrap_or(a);
    let meas_err = max_err(meas, reference.column("accel_meas_mps2").unwrap()) / peak(meas);
    [
        max_err(a, a_ref) / peak(a),
        rms / peak(a),
        req_err,
        meas_err,
    ]
}

#[test]
fn the_closed_loop_with_real_actuators_matches_an_independent_scipy_simulation() {
    let Some(py) = reference_python() else { return };
    // Measured (stick standstill): see the eprintln lines; before it (regularised) cs-series max
    // 0.149 % / RMS 0.022 % of the peak acceleration (4.29 m/s2, the PI overshoots through the
    // lash), cd 0.053 % / 0.009 %. What is left is the plant's per-step sampling of the actuator
    // (its mean torque held over the step, a ramp over the whole step when the rate limit lets
    // go inside it).
    const MAX: f64 = 0.003;
    const RMS: f64 = 0.0005;
    const REQ: f64 = 0.005;
    // The sensor chain as the design point has it, noise aside: 0.02 m/s2 offset, a
    // 1 ms anti-alias filter, one sample of delay.
    let chain = Some((0.02, 0.001, 1));
    // cs-parallel adds the engine: 15 ms delay, 50 ms manifold lag, 50 Nm spark path.
    for (mode, sensors) in [
        (Mode::CsSeries, None),
        (Mode::ChargeDepleting, None),
        (Mode::CsParallel, None),
        (Mode::CsSeries, chain),
    ] {
        let [max, rms, req, meas] = closed_loop_errors(
            &py,
            mode,
            sensors,
            &|_| {},
            &format!("closed-loop-{mode}-{}", sensors.is_some()),
        );
        eprintln!(
            "{mode}, sensors {sensors:?}: acceleration max error {:.3} %, RMS {:.4} % of the peak; requests {:.3} %; measured {:.3} %",
            100.0 * max,
            100.0 * rms,
            100.0 * req,
            100.0 * meas
        );
        assert!(
            max < MAX && rms < RMS && req < REQ && meas < MAX,
            "{mode}: {max} {rms} {req} {meas}"
        );
    }
    // The check discriminates: the reference with the REM's time constant 10 % longer (1.65 ms)
    // or its rate limit 10 % lower misses the same bounds (measured 0.81 % / 1.44 % max with the
    // regularised standstill).
    // So does the engine's delay one step longer.
    for (what, mode, source, kind, key, factor) in [
        (
            "REM time constant",
            Mode::CsSeries,
            "rem",
            "Machine",
            "time_constant_s",
            1.1,
        ),
        (
            "REM rate limit",
            Mode::CsSeries,
            "rem",
            "Machine",
            "rate_limit_nm_per_s",
            0.9,
        ),
        (
            "ICE delay",
            Mode::CsParallel,
            "ice",
            "Engine",
            "delay_s",
            16.0 / 15.0,
        ),
    ] {
        let [max, rms, _, _] = closed_loop_errors(
            &py,
            mode,
            None,
            &|m| {
                let v = &mut m["topology"]["actuators"][source][kind][key];
                *v = serde_json::json!(v.as_f64().unwrap() * factor);
            },
            &format!("closed-loop-{key}"),
        );
        eprintln!(
            "{what} x {factor} in the reference: max {:.3} %, RMS {:.4} %",
            100.0 * max,
            100.0 * rms
        );
        assert!(
            max > MAX || rms > RMS,
            "the reference with the {what} off by 10 % still matched: {max} {rms}"
        );
    }
}
