//! The measurement chain (issue 14 item 2) as a user meets it: a `[sensors]` table in the
//! parameter file puts noise, offset, delay, encoder counts and held wheel speeds between the
//! plant and the controller; the trace keeps the truth (`accel_mps2`) beside what the controller
//! got (`accel_meas_mps2`); runs repeat bit for bit by seed, in one process or across processes;
//! drivability is computed on the truth, validation on the measurement, and both say so.

use std::process::Command;

use serde_json::Value;

mod common;
use common::{exe, json_of, scratch, serial};

use bench_server::offline::{Drive, RunSpec, run};
use hil_runtime::scenario::Scenario;
use plant::sensor::SensorSpec;
use plant::{Mode, Params};

const DT: f64 = 0.001;

fn chain(seed: u64) -> SensorSpec {
    SensorSpec {
        accel_noise_rms_mps2: 0.03,
        accel_offset_mps2: 0.02,
        accel_filter_time_constant_s: 0.0,
        accel_delay_samples: 1,
        encoder_counts_per_rev: 2048,
        wheel_speed_cycle_s: 0.01,
        seed,
    }
}

fn with(sensors: SensorSpec) -> Params {
    Params {
        sensors,
        ..Params::paper()
    }
}

fn drive(params: Params, drive: Drive) -> bench_server::offline::Run {
    run(&RunSpec {
        params,
        mode: Mode::CsSeries,
        scenario: Scenario::default_scenario(),
        drive,
    })
    .unwrap()
}

#[test]
fn an_open_loop_run_keeps_its_truth_and_records_each_sensor_as_specified() {
    // Torques that do not depend on the measurement: the truth cannot change with the sensors.
    let tq: Vec<[f64; 3]> = (0..9001)
        .map(|k| [0.0, 0.0, if k < 1000 { 0.0 } else { 300.0 }])
        .collect();
    let off = drive(Params::paper(), Drive::MachineTorques(tq.clone()));
    let on = drive(with(chain(7)), Drive::MachineTorques(tq));
    assert!(off.trace.column("accel_meas_mps2").is_err());
    let col = |r: &bench_server::offline::Run, c: &str| r.trace.column(c).unwrap().to_vec();
    for c in ["accel_mps2", "speed_mps", "speed_rem_rad_s"] {
        let (a, b) = (col(&off, c), col(&on, c));
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{c} changed"
        );
    }
    let a = col(&on, "accel_mps2");
    let m = col(&on, "accel_meas_mps2");
    // One sample late, offset, white noise of the RMS given.
    let e: Vec<f64> = (1..a.len()).map(|k| m[k] - a[k - 1] - 0.02).collect();
    let n = e.len() as f64;
    let mean = e.iter().sum::<f64>() / n;
    let rms = (e.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 3.0 * 0.03 / n.sqrt() + 1e-12, "mean {mean}");
    assert!((rms - 0.03).abs() < 0.03 * 0.05, "rms {rms}");
    let lag1 = (1..e.len()).map(|k| e[k] * e[k - 1]).sum::<f64>() / n / (rms * rms);
    assert!(
        lag1.abs() < 0.05,
        "the noise is not white: lag-1 correlation {lag1}"
    );
    // The vehicle speed a message every 10 ms, held in between; each message the true speed of
    // its sample.
    let v = col(&on, "speed_mps");
    let vm = col(&on, "speed_meas_mps");
    for k in 0..v.len() {
        let sent = k - k % 10;
        assert_eq!(vm[k].to_bits(), v[sent].to_bits(), "row {k}");
    }
    // The REM's speed from 2048 counts a revolution: its resolution, never more than one count
    // plus the speed's change over the step off.
    let res = 2.0 * std::f64::consts::PI / 2048.0 / DT;
    let w = col(&on, "speed_rem_rad_s");
    let wm = col(&on, "speed_rem_meas_rad_s");
    let mut quantised = 0;
    for k in 1..w.len() {
        let counts = wm[k] / res;
        assert!((counts - counts.round()).abs() < 1e-6, "row {k}: {}", wm[k]);
        let mean_w = 0.5 * (w[k] + w[k - 1]);
        assert!(
            (wm[k] - mean_w).abs() <= res + 1e-9,
            "row {k}: {} vs {mean_w}",
            wm[k]
        );
        quantised += usize::from(wm[k] != w[k]);
    }
    assert!(quantised > w.len() / 2);
}

#[test]
fn the_controller_sees_the_measurement_and_a_seed_repeats_it_bit_for_bit() {
    let ctl = || Drive::Scenario(controller::ControllerSpec::default());
    let off = drive(Params::paper(), ctl());
    let a = drive(with(chain(7)), ctl());
    let b = drive(with(chain(7)), ctl());
    let c = drive(with(chain(8)), ctl());
    assert_eq!(a.trace_sha256, b.trace_sha256);
    assert_ne!(a.trace_sha256, c.trace_sha256);
    // Closed loop: the controller acted on the noisy, late measurement, so the truth moved.
    let truth = |r: &bench_server::offline::Run| r.trace.column("accel_mps2").unwrap().to_vec();
    assert_ne!(truth(&off), truth(&a));
    // Drivability is the truth's, and says so.
    let m = a.tip_in.as_ref().unwrap();
    assert_eq!(m.accel_signal, bench_server::metrics::AccelSignal::True);
}

#[test]
fn lockstep_and_offline_runs_with_sensors_agree_and_validation_uses_the_measurement() {
    let _serial = serial();
    let d = scratch("sensors-lockstep");
    let params = format!(
        "{}\n[sensors]\naccel_noise_rms_mps2 = 0.03\naccel_delay_samples = 1\nencoder_counts_per_rev = 2048\nwheel_speed_cycle_s = 0.01\nseed = 3\n",
        plant::params::paper_toml()
    );
    let pf = d.join("params.toml");
    std::fs::write(&pf, &params).unwrap();
    let lock = json_of(
        Command::new(exe("bench-server"))
            .args([
                "run",
                "--timing",
                "lockstep",
                "--json",
                "--mode",
                "cs-series",
            ])
            .arg("--params")
            .arg(&pf)
            .arg("--out")
            .arg(d.join("lock")),
    );
    let sim = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--mode", "cs-series"])
            .arg("--params")
            .arg(&pf)
            .arg("--out")
            .arg(d.join("sim")),
    );
    assert_eq!(lock["trace_sha256"], sim["trace_sha256"]);
    assert_eq!(lock["verdict"]["pass"], true, "{}", lock["verdict"]);
    let csv = lock["trace_csv"].as_str().unwrap();
    let tr = hil_runtime::trace::Table::read_path(std::path::Path::new(csv)).unwrap();
    assert!(tr.column("accel_meas_mps2").is_ok());
    // Validated against the model driven by its own torques: the measured acceleration is the
    // truth plus the chain, so |a|rms is the chain's (noise and the delay), not 0.
    let v: Value = json_of(
        Command::new(exe("bench-server"))
            .args(["validate", "--json", "--measured", csv])
            .arg("--params")
            .arg(&pf),
    );
    assert_eq!(v["measured_signal"], "accel_meas_mps2", "{v}");
    assert_eq!(v["simulated_signal"], "accel_mps2", "{v}");
    let rms = v["a_rms_mps2"].as_f64().unwrap();
    assert!((0.028..0.06).contains(&rms), "{v}");
    // The same trace's metrics are the truth's.
    let m: Value = json_of(Command::new(exe("bench-server")).args([
        "metrics", "--json", "--t0", "1.0", "--t-end", "4.0", "--trace", csv,
    ]));
    assert_eq!(m["tip_in"]["accel_signal"], "accel_mps2", "{m}");
}

#[test]
fn a_bad_sensor_key_is_refused_naming_it() {
    let d = scratch("sensors-bad");
    for (table, key) in [
        ("accel_delay_samples = 100", "sensors.accel_delay_samples"),
        (
            "accel_noise_rms_mps2 = -1.0",
            "sensors.accel_noise_rms_mps2",
        ),
        ("noise = 0.1", "noise"),
    ] {
        let pf = d.join("params.toml");
        std::fs::write(
            &pf,
            format!("{}\n[sensors]\n{table}\n", plant::params::paper_toml()),
        )
        .unwrap();
        let out = Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--params"])
            .arg(&pf)
            .arg("--out")
            .arg(d.join("out"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{table}: accepted");
        assert!(err.contains(key), "{table}: {err}");
    }
}
