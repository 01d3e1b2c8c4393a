//! The command line, as a user runs it: outputs, exit codes and error messages.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bench-server"))
}

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "command failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn run_err(cmd: &mut Command) -> String {
    let out: Output = cmd.output().unwrap();
    assert!(
        !out.status.success(),
        "command should fail: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8(out.stderr).unwrap()
}

/// `validate --json`: its JSON, with the exit code checked against the verdict (non-zero and
/// "NOT VALID" on stderr exactly when the model is not valid).
fn json_of_validate(cmd: &mut Command) -> Value {
    let out: Output = cmd.output().unwrap();
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let valid = v["valid"].as_bool().unwrap();
    assert_eq!(out.status.success(), valid, "{v}");
    assert_eq!(
        String::from_utf8_lossy(&out.stderr).contains("NOT VALID"),
        !valid
    );
    v
}

/// The paper's vehicle (`defaults paper`: ideal actuators, no sensor chain) written into `dir`.
fn paper(dir: &Path) -> PathBuf {
    let f = dir.join("paper.toml");
    std::fs::write(&f, run_ok(bin().args(["defaults", "paper"]))).unwrap();
    f
}

fn simulate(dir: &Path, extra: &[&str]) -> Value {
    let s = run_ok(
        bin()
            .args(["simulate", "--json", "--out"])
            .arg(dir)
            .args(extra),
    );
    serde_json::from_str(&s).unwrap()
}

#[test]
fn simulate_reports_metrics_and_a_reproducible_trace_across_processes() {
    let d1 = scratch("sim1");
    let d2 = scratch("sim2");
    let r1 = simulate(&d1, &["--mode", "cd", "--controller", "off"]);
    let r2 = simulate(&d2, &["--mode", "cd", "--controller", "off"]);
    assert_eq!(r1["controller"], "uncontrolled");
    for tip in ["tip_in", "tip_out"] {
        for key in ["kick_mps2", "jerk_mps2", "bump_deg", "response_time_s"] {
            assert!(
                r1[tip][key].as_f64().is_some(),
                "{tip}.{key} missing in {r1}"
            );
        }
    }
    let sha = r1["trace_sha256"].as_str().unwrap();
    assert_eq!(sha.len(), 64);
    assert_eq!(
        sha,
        r2["trace_sha256"].as_str().unwrap(),
        "two processes differ"
    );
    // The hash is the hash of the file written.
    let bytes = std::fs::read(d1.join("trace.csv")).unwrap();
    assert_eq!(hil_runtime::trace::sha256_hex(&bytes), sha);
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(d1.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["trace_sha256"], r1["trace_sha256"]);
    // And it equals an in-process run of the same scenario.
    let inproc = bench_server::offline::run(&bench_server::offline::RunSpec {
        params: plant::Params::default(),
        mode: plant::Mode::ChargeDepleting,
        scenario: hil_runtime::scenario::Scenario::default_scenario(),
        drive: bench_server::offline::Drive::Scenario(controller::ControllerSpec::Uncontrolled {}),
    })
    .unwrap();
    assert_eq!(inproc.trace_sha256, sha);
    // Another mode gives another trace.
    let r3 = simulate(&scratch("sim3"), &["--mode", "cs-series"]);
    assert_ne!(r3["trace_sha256"], r1["trace_sha256"]);
}

#[test]
fn metrics_of_the_written_trace_equal_the_simulate_report() {
    let d = scratch("metrics");
    let r = simulate(&d, &[]);
    let trace = d.join("trace.csv");
    let m: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["metrics", "--json", "--t0", "1", "--t-end", "6", "--trace"])
            .arg(&trace),
    ))
    .unwrap();
    assert_eq!(m["tip_in"], r["tip_in"]);
    let m: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["metrics", "--json", "--tip", "out", "--t0", "6", "--trace"])
            .arg(&trace),
    ))
    .unwrap();
    assert_eq!(m["tip_out"]["kick_mps2"], r["tip_out"]["kick_mps2"]);
    let table = run_ok(
        bin()
            .args(["metrics", "--t0", "1", "--t-end", "6", "--trace"])
            .arg(&trace),
    );
    assert!(
        table.contains("tip-in") && table.contains("kick"),
        "{table}"
    );
}

#[test]
fn metrics_errors_name_the_problem() {
    let d = scratch("metrics-errors");
    let f = d.join("t.csv");
    std::fs::write(&f, "t_s,speed_mps\n0,0\n0.1,0\n0.2,0\n").unwrap();
    let e = run_err(bin().args(["metrics", "--t0", "0", "--trace"]).arg(&f));
    assert!(e.contains("missing column `accel_mps2`"), "{e}");
    std::fs::write(&f, "t_s,accel_mps2\n0,0\n0.1,nan\n0.2,0\n").unwrap();
    let e = run_err(bin().args(["metrics", "--t0", "0", "--trace"]).arg(&f));
    assert!(e.contains("line 3") && e.contains("accel_mps2"), "{e}");
    std::fs::write(&f, "t_s,accel_mps2\n0,0\n0.2,1\n0.1,0\n").unwrap();
    let e = run_err(bin().args(["metrics", "--t0", "0", "--trace"]).arg(&f));
    assert!(e.contains("backwards"), "{e}");
    std::fs::write(&f, "t_s,accel_mps2\n0,0\n0.1,1\n").unwrap();
    let e = run_err(bin().args(["metrics", "--t0", "0", "--trace"]).arg(&f));
    assert!(e.contains("too short"), "{e}");
    let e = run_err(bin().args(["metrics", "--t0", "0", "--trace", "/nonexistent/x.csv"]));
    assert!(e.contains("/nonexistent/x.csv"), "{e}");
}

#[test]
fn validate_own_trace_is_exact_and_a_changed_model_is_detected() {
    let d = scratch("validate");
    let pp = paper(&d);
    let pp = pp.to_str().unwrap();
    simulate(&d, &["--controller", "off", "--params", pp]);
    let trace = d.join("trace.csv");
    // Driven by its own applied torques, the model reproduces its trace.
    let v: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["validate", "--json", "--params", pp, "--measured"])
            .arg(&trace),
    ))
    .unwrap();
    assert!(v["a_rms_mps2"].as_f64().unwrap() < 1e-9, "{v}");
    assert!(v["v_rel_pct"].as_f64().unwrap() < 1e-6, "{v}");
    assert_eq!(v["valid"], Value::Bool(true));
    let f = v["measured_freq_hz"].as_f64().unwrap();
    assert!((9.0..12.5).contains(&f), "dominant frequency {f}");
    // On the defaults (real actuators, a noisy accelerometer) validation reads the measured
    // acceleration and the model, driven by the torques that acted, is off by the noise (0.03
    // m/s^2 RMS) and the chain's lag (1 ms filter, 1 sample: ~0.025 RMS over the tip-in's jerk).
    let dd = scratch("validate-defaults");
    simulate(&dd, &["--controller", "off"]);
    let v0: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["validate", "--json", "--measured"])
            .arg(dd.join("trace.csv")),
    ))
    .unwrap();
    assert_eq!(v0["measured_signal"], "accel_meas_mps2", "{v0}");
    assert_eq!(v0["simulated_signal"], "accel_mps2", "{v0}");
    let rms = v0["a_rms_mps2"].as_f64().unwrap();
    assert!((0.028..0.05).contains(&rms), "{v0}");
    assert_eq!(v0["valid"], Value::Bool(true));
    // A softer rear half-shaft moves the frequency and raises |a|rms.
    let params = plant::params::paper_toml().replacen(
        "stiffness_nm_per_rad = 9500.0",
        "stiffness_nm_per_rad = 4000.0",
        1,
    );
    let pf = d.join("soft.toml");
    std::fs::write(&pf, params).unwrap();
    let v2 = json_of_validate(
        bin()
            .args(["validate", "--json", "--measured"])
            .arg(&trace)
            .arg("--params")
            .arg(&pf),
    );
    assert!(v2["a_rms_mps2"].as_f64().unwrap() > 0.05, "{v2}");
    assert!(v2["simulated_freq_hz"].as_f64().unwrap() < f - 1.0, "{v2}");
    // --simulated compares two files directly.
    let d2 = scratch("validate-other");
    simulate(&d2, &["--mode", "cd"]);
    let v3 = json_of_validate(
        bin()
            .args(["validate", "--json", "--measured"])
            .arg(&trace)
            .arg("--simulated")
            .arg(d2.join("trace.csv")),
    );
    assert!(v3["a_rms_mps2"].as_f64().unwrap() > 0.01, "{v3}");
    // A model far off the measurement is NOT VALID, and the command says so by its exit code.
    let mut t = hil_runtime::trace::Table::read_path(&trace).unwrap();
    let i = t.names.iter().position(|n| n == "accel_mps2").unwrap();
    for a in &mut t.cols[i] {
        *a += 1.0;
    }
    let shifted = d.join("shifted.csv");
    std::fs::write(&shifted, t.to_csv()).unwrap();
    let v4 = json_of_validate(
        bin()
            .args(["validate", "--json", "--measured"])
            .arg(&shifted),
    );
    assert_eq!(v4["valid"], false, "{v4}");
    // Without torque columns and without --simulated there is nothing to drive the model.
    let f = d.join("no-torque.csv");
    std::fs::write(&f, "t_s,accel_mps2\n0,0\n0.1,1\n0.2,1\n0.3,1\n").unwrap();
    let e = run_err(bin().args(["validate", "--measured"]).arg(&f));
    assert!(e.contains("no torque column"), "{e}");
}

/// A bad `[follow]` table in a controller file: refused before the run, naming the file, the
/// line and the key (serde for the variant and an unknown key, the design for the cutoff).
#[test]
fn a_bad_follow_table_is_refused_naming_its_file_line_and_key() {
    let d = scratch("bad-follow");
    let text = run_ok(bin().args(["defaults", "controller"]));
    for (from, to, needles) in [
        (
            "when = \"auto\"",
            "when = \"sometimes\"",
            &["line ", "sometimes", "auto"][..],
        ),
        (
            "[follow]",
            "[follow]\ngain = 3",
            &["line ", "unknown field `gain`"][..],
        ),
        (
            "q_cutoff_hz = 8.0",
            "q_cutoff_hz = -1.0",
            &["follow.q_cutoff_hz", "-1"][..],
        ),
        (
            "residual_speed_limit_rad_s = 2.0",
            "residual_speed_limit_rad_s = -2.0",
            &["follow.residual_speed_limit_rad_s", "-2"][..],
        ),
        (
            "twist_forget_hz = 0.0",
            "twist_forget_hz = 600.0",
            &["follow.twist_forget_hz", "600"][..],
        ),
    ] {
        assert_eq!(text.matches(from).count(), 1, "{from}");
        let f = d.join("follow.toml");
        std::fs::write(&f, text.replacen(from, to, 1)).unwrap();
        let e = run_err(
            bin()
                .args(["simulate", "--controller-config"])
                .arg(&f)
                .arg("--out")
                .arg(d.join("out")),
        );
        assert!(e.contains("follow.toml"), "{e}");
        for n in needles {
            assert!(e.contains(n), "{to}: {e}");
        }
        assert!(
            !d.join("out").join("trace.csv").exists(),
            "{to}: nothing ran"
        );
    }
}

#[test]
fn model_json_has_matrices_and_modes() {
    let d = scratch("model-json");
    let pp = paper(&d);
    // The defaults' actuators add their states: one a machine's lag, three the engine's (its
    // delay's 2nd-order Padé and the manifold); the paper's vehicle has the driveline's alone.
    for (mode, n, act) in [("cs-series", 3, 1), ("cd", 6, 2), ("cs-parallel", 7, 5)] {
        let ideal: Value = serde_json::from_str(&run_ok(
            bin()
                .args(["model", "--json", "--mode", mode, "--params"])
                .arg(&pp),
        ))
        .unwrap();
        assert_eq!(ideal["states"].as_array().unwrap().len(), 2 * n, "{mode}");
        assert_eq!(ideal["A"].as_array().unwrap().len(), 2 * n);
        let v: Value =
            serde_json::from_str(&run_ok(bin().args(["model", "--json", "--mode", mode]))).unwrap();
        let m = 2 * n + act;
        assert_eq!(v["states"].as_array().unwrap().len(), m, "{mode}");
        let a = v["A"].as_array().unwrap();
        assert_eq!(a.len(), m);
        assert!(a.iter().all(|r| r.as_array().unwrap().len() == m));
        assert_eq!(v["B"].as_array().unwrap().len(), m);
        assert!(
            v["topology"]["actuators"]["rem"]["Machine"]["time_constant_s"].as_f64() > Some(0.0)
        );
        assert_eq!(v["C"].as_array().unwrap().len(), 2);
        assert_eq!(v["D"].as_array().unwrap().len(), 2);
        let modes = v["modes"].as_array().unwrap();
        assert!(!modes.is_empty());
        for m in modes {
            assert!(m["freq_hz"].as_f64().unwrap() > 0.0);
            assert!(m["damping_ratio"].as_f64().unwrap() > 0.0);
        }
    }
    let text = run_ok(bin().args(["model", "--mode", "cs-parallel"]));
    assert!(text.contains("freq Hz"), "{text}");
}

#[test]
fn bad_files_and_flags_fail_with_a_clear_message() {
    let d = scratch("bad");
    let p = d.join("p.toml");
    std::fs::write(
        &p,
        plant::params::DEFAULT_PARAMS_TOML.replacen("mass_kg = 1900.0", "mass_kg = -3", 1),
    )
    .unwrap();
    let e = run_err(
        bin()
            .args(["simulate", "--out"])
            .arg(&d)
            .arg("--params")
            .arg(&p),
    );
    assert!(e.contains("p.toml") && e.contains("vehicle.mass_kg"), "{e}");
    let s = d.join("s.toml");
    std::fs::write(
        &s,
        "duration_s = 2\n[[event]]\nt_s = 1\nsignal = \"pedal_pct\"\nvalue = 50\nramp = 1\n",
    )
    .unwrap();
    let e = run_err(
        bin()
            .args(["simulate", "--out"])
            .arg(&d)
            .arg("--scenario")
            .arg(&s),
    );
    assert!(e.contains("s.toml") && e.contains("ramp"), "{e}");
    let e = run_err(bin().args(["simulate", "--scenario", "/nonexistent/s.toml"]));
    assert!(e.contains("/nonexistent/s.toml"), "{e}");
    let e = run_err(bin().args(["simulate", "--mode", "eco"]));
    assert!(e.contains("eco"), "{e}");
    let c = d.join("c.toml");
    std::fs::write(
        &c,
        controller::DEFAULT_CONTROLLER_TOML.replacen("q_order = 2", "q_order = 1", 1),
    )
    .unwrap();
    let e = run_err(
        bin()
            .args(["simulate", "--out"])
            .arg(&d)
            .arg("--controller-config")
            .arg(&c),
    );
    assert!(e.contains("c.toml") && e.contains("relative degree"), "{e}");
}

#[test]
fn scenario_csv_and_defaults_round_trip() {
    let d = scratch("csv-scenario");
    std::fs::write(
        d.join("in.csv"),
        "t_s,wheel_torque_nm\n0,0\n0.5,0\n0.5001,1500\n1.5,1500\n1.5001,0\n",
    )
    .unwrap();
    std::fs::write(
        d.join("s.toml"),
        "name = \"csv\"\nduration_s = 2.5\ninput_csv = \"in.csv\"\n",
    )
    .unwrap();
    let e = run_err(
        bin()
            .args(["simulate", "--out"])
            .arg(&d)
            .arg("--scenario")
            .arg(d.join("s.toml")),
    );
    assert!(e.contains("--controller off"), "{e}");
    let r: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["simulate", "--controller", "off", "--json", "--out"])
            .arg(&d)
            .arg("--scenario")
            .arg(d.join("s.toml")),
    ))
    .unwrap();
    let t0 = r["tip_in"]["t0_s"].as_f64().unwrap();
    assert!((t0 - 0.5).abs() < 1e-9, "{r}");
    assert!(r["tip_in"]["kick_mps2"].as_f64().unwrap() > 0.5);
    // The printed defaults are valid files.
    let params = run_ok(bin().args(["defaults", "params"]));
    plant::Params::from_toml_str(&params).unwrap();
    assert_eq!(
        plant::Params::from_toml_str(&params).unwrap(),
        plant::Params::default().at_design_point()
    );
    let paper = run_ok(bin().args(["defaults", "paper"]));
    assert_eq!(
        plant::Params::from_toml_str(&paper).unwrap(),
        plant::Params::paper()
    );
    let sc = run_ok(bin().args(["defaults", "scenario"]));
    hil_runtime::scenario::Scenario::from_toml_str(&sc, None).unwrap();
    // The CAN files too: the DBC parses without a warning, the mapping maps it.
    let dbc = run_ok(bin().args(["defaults", "dbc"]));
    let (db, warnings) = io_bridge::dbc::Database::parse(&dbc).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    let mapping = run_ok(bin().args(["defaults", "mapping"]));
    let m = io_bridge::mapping::Mapping::from_toml(&mapping, db).unwrap();
    assert_eq!(m.counter_modulus(), 16);
}

#[test]
fn compare_prints_both_sides_and_writes_json() {
    let d = scratch("compare");
    let v: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["compare", "--json", "--mode", "cs-series", "--out"])
            .arg(&d),
    ))
    .unwrap();
    let m = &v["modes"][0];
    assert_eq!(m["mode"], "cs-series");
    let off = m["off_tip_in"]["kick_mps2"].as_f64().unwrap();
    // Controlled: no oscillation at the default prominence, the kick measured again finer.
    assert!(m["on_tip_in"]["kick_mps2"].is_null(), "{m}");
    let on = m["on_kick_mps2"].as_f64().unwrap();
    assert!((bench_server::compare::FINE_PROMINENCE_MPS2..0.05).contains(&on));
    assert!(off > 10.0 * on, "kick off {off} on {on}");
    // (Within an ulp or two: serde_json's default float parsing is not always correctly
    // rounded, so the parsed `off` and `on` need not be the written ones to the last bit.)
    let ratio = m["kick_ratio"].as_f64().unwrap();
    assert!(
        (ratio - off / on).abs() <= 1e-12 * ratio,
        "{ratio} vs {}",
        off / on
    );
    assert!(d.join("compare.json").exists() && d.join("trace-cs-series-on.csv").exists());
    let on_sim = simulate(&scratch("compare-sim"), &["--mode", "cs-series"]);
    assert_eq!(on_sim["controller"], "paper");
    assert_eq!(on_sim["tip_in"], m["on_tip_in"]);
}

/// `compare --robustness`: the grid's verdict in compare.json, every case in grid-MODE.csv, and its
/// worst-kick vehicle's traces and figure written beside it, the controlled trace's kick the one
/// the verdict names (on the
/// paper's vehicle: its 81 plants; the defaults' 729 are `tests/tests/controller.rs`'s).
#[test]
fn compare_robustness_writes_the_worst_case_it_judged() {
    let d = scratch("compare-robust");
    let pp = paper(&d);
    let v: Value = serde_json::from_str(&run_ok(
        bin()
            .args([
                "compare",
                "--json",
                "--robustness",
                "--mode",
                "cs-series",
                "--params",
            ])
            .arg(&pp)
            .arg("--out")
            .arg(&d),
    ))
    .unwrap();
    let r = &v["robustness"][0];
    assert_eq!(r["cases"], 81, "{r}");
    assert_eq!(r["pass"], true, "{r}");
    let worst = &r["worst_kick_case"];
    let kick = worst["kick_mps2"].as_f64().unwrap();
    assert!(kick > 0.0, "{worst}");
    for f in [
        "trace-cs-series-off-worst.csv",
        "trace-cs-series-on-worst.csv",
        "compare-cs-series-worst.png",
    ] {
        assert!(d.join(f).exists(), "{f} not written");
    }
    let m: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["metrics", "--json", "--t0", "1", "--t-end", "6", "--trace"])
            .arg(d.join("trace-cs-series-on-worst.csv")),
    ))
    .unwrap();
    let again = m["tip_in"]["kick_mps2"].as_f64().unwrap();
    assert!(
        (again - kick).abs() <= 1e-12 * kick,
        "worst case's trace kick {again}, verdict's {kick}"
    );
    // Every case in grid-MODE.csv, the verdict's worst among them bit for bit.
    let rows: Vec<bench_server::compare::GridRow> =
        csv::Reader::from_path(d.join("grid-cs-series.csv"))
            .unwrap()
            .deserialize()
            .collect::<Result<_, _>>()
            .unwrap();
    assert_eq!(rows.len(), 81);
    assert!(
        rows.iter()
            .all(|c| c.design == bench_server::compare::GridDesign::Nominal)
    );
    let top = rows
        .iter()
        .max_by(|a, b| {
            a.kick_vs_nominal_uncontrolled
                .total_cmp(&b.kick_vs_nominal_uncontrolled)
        })
        .unwrap();
    assert_eq!(
        top.kick_mps2.to_bits(),
        kick.to_bits(),
        "{top:?} vs {worst}"
    );
    let factors: Vec<f64> = serde_json::from_value(worst["factors"].clone()).unwrap();
    assert_eq!(
        factors,
        [
            top.stiffness_factor,
            top.damping_factor,
            top.inertia_factor,
            top.mass_factor
        ]
    );
    assert!(rows.iter().all(|c| c.stable), "the verdict says all stable");
    let lowest_jerk = rows
        .iter()
        .map(|c| c.jerk_ratio)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(lowest_jerk, r["worst_jerk_ratio"].as_f64().unwrap());
    // The count over the kick limit is the CSV's.
    let over = rows
        .iter()
        .filter(|c| c.kick_vs_nominal_uncontrolled >= bench_server::compare::GRID_KICK_LIMIT)
        .count();
    assert_eq!(r["over_kick_limit"].as_u64(), Some(over as u64), "{r}");
    // Without the actuator and sensor extension the design point's grid is the whole one.
    let dp = &r["design_point"];
    assert_eq!(dp["cases"].as_u64(), Some(81), "{r}");
    assert_eq!(dp["over_kick_limit"], r["over_kick_limit"], "{r}");
    assert_eq!(
        dp["worst_kick_vs_nominal_uncontrolled"], r["worst_kick_vs_nominal_uncontrolled"],
        "{r}"
    );
    assert_eq!(dp["worst_jerk_ratio"], r["worst_jerk_ratio"], "{r}");
    assert_eq!(dp["pass"], r["pass"], "{r}");
    // The worst vehicle is a perturbed one: its uncontrolled trace differs from the nominal's.
    let nominal = std::fs::read(d.join("trace-cs-series-off.csv")).unwrap();
    assert_ne!(
        std::fs::read(d.join("trace-cs-series-off-worst.csv")).unwrap(),
        nominal
    );
}

/// `compare --seeds N` under sensor noise: every seed's result per mode, the worst one reported
/// (the same as a single run with that seed), the verdict met only if every seed met every
/// target; without noise the flag is refused, saying why.
#[test]
fn compare_over_noise_seeds_reports_the_worst_and_judges_them_all() {
    let d = scratch("compare-seeds");
    let params = d.join("noisy.toml");
    let text = run_ok(bin().args(["defaults", "paper"]));
    let noisy = |seed: u64| {
        format!(
            "{text}\n[sensors]\naccel_noise_rms_mps2 = 0.003\naccel_delay_samples = 1\nseed = {seed}\n"
        )
    };
    std::fs::write(&params, noisy(1)).unwrap();
    let out = bin()
        .args(["compare", "--json", "--seeds", "3", "--params"])
        .arg(&params)
        .arg("--out")
        .arg(d.join("sweep"))
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let sweeps = v["seeds"].as_array().unwrap();
    assert_eq!(sweeps.len(), 3, "one per mode");
    let mut every_seed_passed = true;
    for (sweep, mode) in sweeps.iter().zip(v["modes"].as_array().unwrap()) {
        assert_eq!(sweep["mode"], mode["mode"]);
        let seeds = sweep["seeds"].as_array().unwrap();
        let numbers: Vec<u64> = seeds.iter().map(|s| s["seed"].as_u64().unwrap()).collect();
        assert_eq!(numbers, [1, 2, 3]);
        let worst = sweep["worst_seed"].as_u64().unwrap();
        let w = &seeds[(worst - 1) as usize];
        assert_eq!(
            w["kick_ratio"], mode["kick_ratio"],
            "the reported comparison is the worst seed's"
        );
        let failed = |s: &Value| s["failed"].as_array().unwrap().len();
        assert!(seeds.iter().all(|s| failed(s) <= failed(w)), "{sweep}");
        let passed = seeds.iter().filter(|s| failed(s) == 0).count();
        assert_eq!(sweep["passed"], passed);
        every_seed_passed &= passed == seeds.len();
        // The worst seed alone gives the same comparison.
        if mode["mode"] == "cd" {
            let alone = d.join("alone.toml");
            std::fs::write(&alone, noisy(worst)).unwrap();
            let a: Value = serde_json::from_slice(
                &bin()
                    .args(["compare", "--json", "--mode", "cd", "--params"])
                    .arg(&alone)
                    .arg("--out")
                    .arg(d.join("alone"))
                    .output()
                    .unwrap()
                    .stdout,
            )
            .unwrap();
            assert_eq!(a["modes"][0]["kick_ratio"], mode["kick_ratio"]);
        }
    }
    // Seeds differ: noise is a sample, not a constant.
    let cd = &sweeps[1]["seeds"];
    assert_ne!(cd[0]["kick_ratio"], cd[1]["kick_ratio"]);
    assert_eq!(v["all_targets_met"], every_seed_passed);
    assert_eq!(out.status.success(), every_seed_passed);
    // The seeds ran on the machine's cores; one at a time gives the same sweep, to the bit.
    let serial: Value = serde_json::from_slice(
        &bin()
            .args([
                "compare", "--json", "--seeds", "3", "--jobs", "1", "--params",
            ])
            .arg(&params)
            .arg("--out")
            .arg(d.join("serial"))
            .output()
            .unwrap()
            .stdout,
    )
    .unwrap();
    assert_eq!(serial["seeds"], v["seeds"]);
    assert_eq!(serial["modes"], v["modes"]);
    let e = run_err(bin().args(["compare", "--jobs", "0", "--mode", "cd"]));
    assert!(e.contains("--jobs must be at least 1"), "{e}");
    // Without noise every seed is the same run: refused.
    let e = run_err(
        bin()
            .args(["compare", "--seeds", "2", "--params"])
            .arg(paper(&d))
            .arg("--out")
            .arg(d.join("quiet")),
    );
    assert!(e.contains("no acceleration noise"), "{e}");
}

/// `compare --actuators`: the paper's controller with ideal actuators (as `compare`) and with
/// typical real ones side by side; the real machines never change their torque faster than
/// their rate limit, the torque rate the controller asks is reported against it, and a
/// controller that asks faster fails (exit non-zero, the target named).
#[test]
fn compare_with_actuators_puts_ideal_and_real_side_by_side_and_judges_the_rate_asked() {
    // On the paper's vehicle (ideal, no sensors): the typical actuators come in beside it.
    let d = scratch("compare-actuators");
    let pp = paper(&d);
    let o = bin()
        .args([
            "compare",
            "--json",
            "--actuators",
            "--mode",
            "cs-series",
            "--params",
        ])
        .arg(&pp)
        .arg("--out")
        .arg(&d)
        .output()
        .unwrap();
    // The controller keeps the REM within its rate limit, and cs-series meets every target with
    // the typical actuators.
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["actuators"], "ideal");
    assert_eq!(v["all_targets_met"], true);
    let ideal = &v["modes"][0];
    let plain: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["compare", "--json", "--mode", "cs-series", "--params"])
            .arg(&pp)
            .arg("--out")
            .arg(scratch("compare-plain")),
    ))
    .unwrap();
    assert_eq!(ideal["on_tip_in"], plain["modes"][0]["on_tip_in"]);
    assert!(
        ideal["targets"]
            .as_array()
            .unwrap()
            .iter()
            .all(|t| t["pass"] == true)
    );
    let rate = &ideal["torque_rates"][0];
    assert_eq!(rate["source"], "rem");
    assert!(rate["limit_nm_per_s"].is_null());
    let real = &v["real_actuators"];
    assert_eq!(real["source"], "typical");
    assert_eq!(real["rem"]["Machine"]["rate_limit_nm_per_s"], 50000.0);
    let m = &real["modes"][0];
    let r = &m["torque_rates"][0];
    let limit = r["limit_nm_per_s"].as_f64().unwrap();
    assert_eq!(limit, 50000.0);
    assert!(
        r["applied_max_nm_per_s"].as_f64().unwrap() <= limit * (1.0 + 1e-9),
        "{r}"
    );
    // Asked up to the limit, not beyond (the ideal run asks 342 kNm/s).
    let asked = r["requested_max_nm_per_s"].as_f64().unwrap();
    assert!(asked <= limit * (1.0 + 1e-9) && asked > 0.8 * limit, "{r}");
    assert!(
        ideal["torque_rates"][0]["requested_max_nm_per_s"]
            .as_f64()
            .unwrap()
            > limit
    );
    let t = m["targets"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "rem_requested_rate_max_nm_per_s <=")
        .unwrap();
    assert_eq!(t["pass"], true);
    assert_eq!(t["value"].as_f64().unwrap(), asked);
    // The real run's trace: the REM's applied torque within the limit between any two rows.
    let trace = std::fs::read_to_string(d.join("trace-cs-series-on-real.csv")).unwrap();
    let mut lines = trace.lines().filter(|l| !l.starts_with('#'));
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = head.iter().position(|h| *h == "torque_rem_nm").unwrap();
    let tq: Vec<f64> = lines
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect();
    assert!(tq.windows(2).all(|w| (w[1] - w[0]).abs() <= 50.0 + 1e-9));
    assert!(tq.iter().any(|t| *t > 100.0));
}

#[test]
fn bad_run_flags_are_named_before_anything_starts() {
    let e = run_err(bin().args(["run", "--ecu", "can0"]));
    assert!(e.contains("--ecu") && e.contains("socketcan:IFACE"), "{e}");
    let e = run_err(bin().args(["run", "--pedal", "udp://"]));
    assert!(e.contains("--pedal"), "{e}");
    let e = run_err(bin().args(["run", "--overrun", "sometimes"]));
    assert!(e.contains("--overrun") && e.contains("halt:N"), "{e}");
    let e = run_err(bin().args(["run", "--duration=-1"]));
    assert!(e.contains("--duration"), "{e}");
}

#[test]
fn a_closed_stdout_ends_a_command_quietly() {
    for args in [
        &["model", "--json"][..],
        &["schema"][..],
        &["defaults", "params"][..],
    ] {
        let mut child = bin()
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // The reader is gone before the command writes (as `| head -0` does).
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.is_empty(), "{args:?}: {err}");
        assert_ne!(out.status.code(), Some(101), "{args:?}: a panic");
    }
}

#[test]
fn an_impossible_duration_is_refused_before_anything_runs() {
    let d = scratch("impossible");
    let sc = d.join("long.toml");
    std::fs::write(&sc, "duration_s = 1e9\n").unwrap();
    let e = run_err(bin().args(["simulate", "--scenario"]).arg(&sc));
    assert!(e.contains("duration_s") && e.contains("86400"), "{e}");
    // Within the limit but too large to hold in memory offline: said, with what to do instead.
    std::fs::write(&sc, "duration_s = 80000\n").unwrap();
    let e = run_err(
        bin()
            .args(["simulate", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(d.join("o")),
    );
    assert!(e.contains("GiB") && e.contains("lockstep"), "{e}");
    let e = run_err(
        bin()
            .args(["run", "--duration", "1e7", "--out"])
            .arg(d.join("r")),
    );
    assert!(e.contains("--duration"), "{e}");
    assert!(!d.join("r").exists(), "nothing started");
}

/// Issue 14's design point, the embedded defaults, as the README runs it (`compare --seeds`):
/// every target in every mode on every seed, exit 0, and the controlled traces carry the
/// model-following controller's signals (it follows its copy of the vehicle with noise).
#[test]
fn compare_at_the_design_point_passes_every_target_on_every_seed() {
    let d = scratch("compare-design-point");
    let v: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["compare", "--json", "--seeds", "2", "--out"])
            .arg(d.join("out")),
    ))
    .unwrap();
    let sweeps = v["seeds"].as_array().unwrap();
    assert_eq!(sweeps.len(), 3);
    for s in sweeps {
        assert_eq!(s["passed"], 2, "{s}");
    }
    for mode in ["cs-series", "cd", "cs-parallel"] {
        let csv =
            std::fs::read_to_string(d.join("out").join(format!("trace-{mode}-on.csv"))).unwrap();
        let header = csv.lines().next().unwrap();
        for col in [
            "u_follow_nm",
            "accel_model_mps2",
            "accel_residual_mps2",
            "accel_meas_mps2",
        ] {
            assert!(
                header.split(',').any(|c| c == col),
                "{mode}: no {col} in {header}"
            );
        }
    }
}

/// `compare --robustness --design-on vehicle`: each case's controller designed on the case's
/// vehicle, said in compare.json and on the screen as a diagnostic; asked without the grid,
/// refused naming what it needs.
#[test]
fn compare_design_on_is_a_diagnostic_of_the_grid_and_needs_it() {
    let d = scratch("compare-design-on");
    let pp = paper(&d);
    let err = run_err(bin().args(["compare", "--design-on", "mass", "--mode", "cs-series"]));
    assert!(err.contains("--robustness"), "{err}");
    let err = run_err(bin().args(["compare", "--robustness", "--design-on", "exact"]));
    assert!(err.contains("nominal") && err.contains("vehicle"), "{err}");
    let text = run_ok(
        bin()
            .args([
                "compare",
                "--robustness",
                "--design-on",
                "vehicle",
                "--mode",
                "cs-series",
                "--params",
            ])
            .arg(&pp)
            .arg("--out")
            .arg(&d),
    );
    assert!(
        text.contains("designed on the case's vehicle (a diagnostic"),
        "{text}"
    );
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("compare.json")).unwrap()).unwrap();
    let r = &v["robustness"][0];
    assert_eq!(r["design"], "vehicle", "{r}");
    assert_eq!(r["worst_kick_case"]["design"], "vehicle", "{r}");
    assert_eq!(r["cases"], 81, "{r}");
    // Every row of grid-MODE.csv says what its controller was designed on.
    let grid = std::fs::read_to_string(d.join("grid-cs-series.csv")).unwrap();
    let mut lines = grid.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "design").unwrap();
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 81);
    assert!(
        rows.iter()
            .all(|l| l.split(',').nth(col) == Some("vehicle")),
        "{grid}"
    );
    // The verdict word of a diagnostic grid is a report, not PASS / FAIL.
    let line = text
        .lines()
        .find(|l| l.starts_with("robustness cs-series") && l.contains("cases, all stable"))
        .unwrap();
    assert!(
        line.ends_with(if r["pass"] == true {
            "met (reported)"
        } else {
            "missed (reported)"
        }),
        "{line}"
    );
}

/// `compare --case`: one vehicle of the robustness grid, judged as the grid judges it, its
/// traces and figure written; its numbers those of the grid's own row and of the library.
#[test]
fn compare_case_runs_one_vehicle_of_the_grid_as_the_grid_judges_it() {
    use bench_server::compare::{GridDesign, GridPoint};
    // On the default vehicle (real actuators, sensors): the light, stiff corner of cd with
    // slower actuators and no delay, against the library's own judgement of that case.
    let d = scratch("compare-case");
    let out = bin()
        .args([
            "compare",
            "--mode",
            "cd",
            "--case",
            "1.2, 1.2,1.2,0.8,2,0",
            "--json",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &v["case"][0];
    let lib = bench_server::compare::robust_case(
        &plant::Params::default(),
        plant::Mode::ChargeDepleting,
        &hil_runtime::scenario::Scenario::default_scenario(),
        &controller::ControllerConfig::default(),
        GridPoint {
            factors: [1.2, 1.2, 1.2, 0.8],
            actuator_time_factor: 2.0,
            sensor_delay_samples: 0,
        },
        GridDesign::Nominal,
    )
    .unwrap();
    assert_eq!(c["factors"], serde_json::json!([1.2, 1.2, 1.2, 0.8]), "{c}");
    assert_eq!(c["actuator_time_factor"], 2.0);
    assert_eq!(c["sensor_delay_samples"], 0);
    assert_eq!(c["design"], "nominal");
    for (key, want) in [
        ("kick_mps2", lib.kick_mps2),
        (
            "kick_vs_nominal_uncontrolled",
            lib.kick_vs_nominal_uncontrolled,
        ),
        ("jerk_ratio", lib.jerk_ratio),
    ] {
        assert_eq!(
            c[key].as_f64().unwrap().to_bits(),
            want.to_bits(),
            "{key}: {c}"
        );
    }
    assert_eq!(c["stable"], lib.stable);
    // The verdict is the grid's targets on its numbers, and the exit code follows it.
    let meets = lib.stable && lib.kick_vs_nominal_uncontrolled < 0.25 && lib.jerk_ratio >= 4.0;
    assert_eq!(c["meets_targets"], meets, "{c}");
    assert_eq!(c["binding"], true);
    let nominal_met = v["modes"][0]["targets"]
        .as_array()
        .unwrap()
        .iter()
        .all(|t| t["pass"] == true);
    assert_eq!(v["all_targets_met"], nominal_met && meets, "{v}");
    assert_eq!(out.status.success(), nominal_met && meets, "{v}");
    for f in [
        "trace-cd-off-case.csv",
        "trace-cd-on-case.csv",
        "compare-cd-case.png",
    ] {
        assert!(std::fs::metadata(d.join(f)).unwrap().len() > 1000, "{f}");
    }
    // The nominal vehicle as a case is the nominal comparison's controlled kick, and the
    // defaults are the vehicle's own actuators and delay (1 sample).
    let v: Value = serde_json::from_str(&run_ok(
        bin()
            .args([
                "compare", "--mode", "cd", "--case", "1,1,1,1", "--json", "--out",
            ])
            .arg(scratch("compare-case-nominal")),
    ))
    .unwrap();
    let c = &v["case"][0];
    assert_eq!(c["actuator_time_factor"], 1.0);
    assert_eq!(c["sensor_delay_samples"], 1);
    assert_eq!(
        c["kick_mps2"].as_f64().unwrap().to_bits(),
        v["modes"][0]["on_kick_mps2"].as_f64().unwrap().to_bits(),
        "{v}"
    );

    // On the paper's vehicle a case is the row of the grid run whole.
    let d = scratch("compare-case-grid");
    let pp = paper(&d);
    let _ = bin()
        .args(["compare", "--robustness", "--mode", "cs-series", "--params"])
        .arg(&pp)
        .arg("--out")
        .arg(&d)
        .output()
        .unwrap();
    let grid = std::fs::read_to_string(d.join("grid-cs-series.csv")).unwrap();
    let header: Vec<&str> = grid.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let row: Vec<&str> = grid
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .find(|r| r[..4] == ["1.2", "0.8", "1.2", "0.8"])
        .unwrap();
    let out = bin()
        .args([
            "compare",
            "--mode",
            "cs-series",
            "--case",
            "1.2,0.8,1.2,0.8",
            "--json",
            "--params",
        ])
        .arg(&pp)
        .arg("--out")
        .arg(scratch("compare-case-paper"))
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(out.status.success(), v["all_targets_met"] == true, "{v}");
    let c = &v["case"][0];
    for key in ["kick_mps2", "kick_vs_nominal_uncontrolled", "jerk_ratio"] {
        let from_grid: f64 = row[col(key)].parse().unwrap();
        assert_eq!(
            c[key].as_f64().unwrap().to_bits(),
            from_grid.to_bits(),
            "{key}: {c}"
        );
    }
    assert_eq!(c["stable"].to_string(), row[col("stable")]);

    // Wrong cases are refused by name; the grid and one case are either, not both.
    let err = run_err(bin().args(["compare", "--case", "1,1,1"]));
    assert!(err.contains("KS,KD,KJ,KM"), "{err}");
    let err = run_err(bin().args(["compare", "--case", "1,1,1,0"]));
    assert!(err.contains("KM") && err.contains("> 0"), "{err}");
    let err = run_err(bin().args(["compare", "--case", "1,1,1,1,1,1.5"]));
    assert!(err.contains("DELAY"), "{err}");
    let err = run_err(bin().args(["compare", "--case", "1,1,1,1", "--robustness"]));
    assert!(err.contains("cannot be used with"), "{err}");
    let err = run_err(
        bin()
            .args([
                "compare",
                "--mode",
                "cs-series",
                "--case",
                "1,1,1,1,2",
                "--params",
            ])
            .arg(&pp),
    );
    assert!(err.contains("ideal"), "{err}");
}

/// `compare --robustness --grid design-point`: the 81 vehicles at the vehicle's own actuators
/// and delay alone (on the default vehicle, whose extended grid is 729 a mode), said so, and
/// judged: the exit code follows its verdict.
#[test]
fn compare_grid_design_point_runs_the_81_alone_and_says_so() {
    let d = scratch("compare-grid-design-point");
    let out = bin()
        .args([
            "compare",
            "--robustness",
            "--grid",
            "design-point",
            "--mode",
            "cd",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("(--grid design-point)"), "{text}");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("compare.json")).unwrap()).unwrap();
    let r = &v["robustness"][0];
    assert_eq!(r["extent"], "design-point", "{r}");
    assert_eq!(r["cases"], 81, "{r}");
    assert_eq!(r["design_point"]["cases"], 81, "{r}");
    assert_eq!(r["design_point"]["sensor_delay_samples"], 1, "{r}");
    assert_eq!(r["pass"], r["design_point"]["pass"], "{r}");
    let grid = std::fs::read_to_string(d.join("grid-cd.csv")).unwrap();
    assert_eq!(grid.lines().count(), 1 + 81);
    assert!(
        grid.lines()
            .next()
            .unwrap()
            .ends_with(",tip_out_kick_mps2,tip_out_kick_vs_nominal_uncontrolled,largest_drop_mps2,largest_drop_vs_nominal_uncontrolled"),
        "{grid}"
    );
    // The largest drop is at least the kick (its first drop) on every row, and the report's
    // count of cases within the kick limit whose largest drop is not is the CSV's.
    let header: Vec<&str> = grid.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (kick, drop) = (
        col("kick_vs_nominal_uncontrolled"),
        col("largest_drop_vs_nominal_uncontrolled"),
    );
    let mut hidden = 0;
    let mut worst_drop = 0.0_f64;
    for line in grid.lines().skip(1) {
        let f: Vec<f64> = line
            .split(',')
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        assert!(f[drop] >= f[kick], "{line}");
        worst_drop = worst_drop.max(f[drop]);
        hidden += usize::from(f[kick] < 0.25 && f[drop] >= 0.25);
    }
    assert_eq!(r["drop_over_kick_limit"], hidden, "{r}");
    assert_eq!(
        r["worst_largest_drop_vs_nominal_uncontrolled"]
            .as_f64()
            .unwrap()
            .to_bits(),
        worst_drop.to_bits(),
        "{r}"
    );
    assert!(
        text.contains("robustness cd           largest tip-in drop (reported, not judged"),
        "{text}"
    );
    assert!(
        text.contains("robustness cd           tip-out (reported, not judged)"),
        "{text}"
    );
    assert!(
        r["worst_tip_out_kick_vs_nominal_uncontrolled"]
            .as_f64()
            .unwrap()
            > 0.0,
        "{r}"
    );
    assert_eq!(out.status.success(), v["all_targets_met"] == true, "{v}");
    let err = run_err(bin().args(["compare", "--grid", "design-point", "--mode", "cd"]));
    assert!(err.contains("--robustness"), "{err}");
    let err = run_err(bin().args(["compare", "--robustness", "--grid", "81"]));
    assert!(
        err.contains("design-point") && err.contains("extended"),
        "{err}"
    );
}

/// `compare --robustness --seeds N` (the embedded defaults' cd, its design point): every seed's
/// grid judged and each written as `grid-MODE-seed-S.csv`, the one reported (compare.json's
/// `robustness`, `grid-MODE.csv`, the worst case's traces) the worst seed's, each seed's grid the
/// same bit for bit as a run with that seed alone, and the exit code met only if every seed met
/// the grid's targets (a kick near the limit is over on some seeds, not on others).
#[test]
fn compare_robustness_over_noise_seeds_judges_every_seeds_grid() {
    let d = scratch("compare-grid-seeds");
    let out = bin()
        .args([
            "compare",
            "--json",
            "--robustness",
            "--grid",
            "design-point",
            "--mode",
            "cd",
            "--seeds",
            "2",
            "--out",
        ])
        .arg(d.join("sweep"))
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let sweep = &v["robustness_seeds"][0];
    assert_eq!(sweep["mode"], "cd", "{v}");
    let seeds = sweep["seeds"].as_array().unwrap();
    let numbers: Vec<u64> = seeds.iter().map(|s| s["seed"].as_u64().unwrap()).collect();
    assert_eq!(numbers, [0, 1], "from the file's seed on");
    let grid_of = |f: &Path| -> Vec<bench_server::compare::GridRow> {
        csv::Reader::from_path(f)
            .unwrap()
            .deserialize()
            .collect::<Result<_, _>>()
            .unwrap()
    };
    let worst_kick = |rows: &[bench_server::compare::GridRow]| {
        rows.iter()
            .map(|r| r.kick_vs_nominal_uncontrolled)
            .fold(f64::MIN, f64::max)
    };
    for s in seeds {
        assert_eq!(s["cases"], 81, "{s}");
        let rows = grid_of(
            &d.join("sweep")
                .join(format!("grid-cd-seed-{}.csv", s["seed"])),
        );
        assert_eq!(rows.len(), 81);
        let over = rows
            .iter()
            .filter(|r| r.kick_vs_nominal_uncontrolled >= 0.25)
            .count();
        assert_eq!(s["over_kick_limit"], over, "{s}");
        assert_eq!(
            s["worst_kick_vs_nominal_uncontrolled"]
                .as_f64()
                .unwrap()
                .to_bits(),
            worst_kick(&rows).to_bits(),
            "{s}"
        );
        assert_eq!(s["pass"], over == 0 && rows.iter().all(|r| r.stable), "{s}");
        // The largest drop's figures, reported per seed, are that seed's grid's.
        let hidden = rows
            .iter()
            .filter(|r| {
                r.kick_vs_nominal_uncontrolled < 0.25
                    && r.largest_drop_vs_nominal_uncontrolled >= 0.25
            })
            .count();
        assert_eq!(s["drop_over_kick_limit"], hidden, "{s}");
        let worst_drop = rows
            .iter()
            .map(|r| r.largest_drop_vs_nominal_uncontrolled)
            .fold(f64::MIN, f64::max);
        assert!(worst_drop >= worst_kick(&rows), "{s}");
        assert_eq!(
            s["worst_largest_drop_vs_nominal_uncontrolled"]
                .as_f64()
                .unwrap()
                .to_bits(),
            worst_drop.to_bits(),
            "{s}"
        );
    }
    // Noise is a sample: the seeds' grids differ.
    assert_ne!(
        seeds[0]["worst_kick_vs_nominal_uncontrolled"],
        seeds[1]["worst_kick_vs_nominal_uncontrolled"]
    );
    let passed = seeds.iter().filter(|s| s["pass"] == true).count();
    assert_eq!(sweep["passed"], passed);
    assert_eq!(
        sweep["design_point_passed"], passed,
        "the grid is its design point"
    );
    // The worst seed is reported: a failed one before a passed one, then the most over, then
    // the largest kick.
    let worst = sweep["worst_seed"].as_u64().unwrap();
    let w = &seeds[worst as usize];
    let rank = |s: &Value| {
        (
            s["pass"] == false,
            s["over_kick_limit"].as_u64().unwrap(),
            s["worst_kick_vs_nominal_uncontrolled"].as_f64().unwrap(),
        )
    };
    let other = &seeds[1 - worst as usize];
    assert!(rank(w) >= rank(other), "{sweep}");
    let r = &v["robustness"][0];
    assert_eq!(
        r["worst_kick_vs_nominal_uncontrolled"], w["worst_kick_vs_nominal_uncontrolled"],
        "{r}"
    );
    assert_eq!(r["pass"], w["pass"]);
    assert_eq!(
        std::fs::read(d.join("sweep").join("grid-cd.csv")).unwrap(),
        std::fs::read(d.join("sweep").join(format!("grid-cd-seed-{worst}.csv"))).unwrap(),
        "grid-cd.csv is the worst seed's"
    );
    // The worst case's traces are of the seed it was judged on: their kick is the verdict's.
    let m: Value = serde_json::from_str(&run_ok(
        bin()
            .args(["metrics", "--json", "--t0", "1", "--t-end", "6", "--trace"])
            .arg(d.join("sweep").join("trace-cd-on-worst.csv")),
    ))
    .unwrap();
    assert_eq!(
        m["tip_in"]["kick_mps2"].as_f64().unwrap().to_bits(),
        r["worst_kick_case"]["kick_mps2"]
            .as_f64()
            .unwrap()
            .to_bits(),
        "{r}"
    );
    // Every seed's verdict decides the exit code.
    assert_eq!(v["all_targets_met"] == true, passed == 2, "{v}");
    assert_eq!(out.status.success(), passed == 2);
    // Seed 1 alone (the file's seed): the sweep's second grid, to the bit.
    let params = run_ok(bin().args(["defaults", "params"]));
    assert!(params.contains("\nseed = 0 "), "the defaults' seed line");
    let one = d.join("seed1.toml");
    std::fs::write(&one, params.replacen("\nseed = 0 ", "\nseed = 1 ", 1)).unwrap();
    let _ = bin()
        .args([
            "compare",
            "--robustness",
            "--grid",
            "design-point",
            "--mode",
            "cd",
            "--params",
        ])
        .arg(&one)
        .arg("--out")
        .arg(d.join("alone"))
        .output()
        .unwrap();
    assert_eq!(
        std::fs::read(d.join("alone").join("grid-cd.csv")).unwrap(),
        std::fs::read(d.join("sweep").join("grid-cd-seed-1.csv")).unwrap(),
        "seed 1's grid in the sweep is a run with seed 1"
    );
}

/// `compare` reuses its directory: a run that writes fewer files than the one before it leaves
/// none of the earlier run's beside its report, a user's own file survives, and a second
/// `compare` into a directory another one is writing is refused before it touches anything.
#[test]
fn compare_leaves_no_earlier_runs_files_beside_its_report() {
    let d = scratch("compare-owns-its-files");
    let mine = d.join("notes.txt");
    std::fs::write(&mine, b"a user's file").unwrap();
    run_ok(
        bin()
            .args([
                "compare",
                "--mode",
                "cs-series",
                "--case",
                "1.2,1,1,1",
                "--out",
            ])
            .arg(&d),
    );
    let case_files = [
        "trace-cs-series-off-case.csv",
        "trace-cs-series-on-case.csv",
        "compare-cs-series-case.png",
    ];
    for f in case_files {
        assert!(d.join(f).exists(), "{f}");
    }
    let manifest = std::fs::read_to_string(d.join(".compare-files")).unwrap();
    for f in case_files
        .iter()
        .chain(&["compare.json", "trace-cs-series-on.csv"])
    {
        assert!(manifest.lines().any(|l| l == *f), "{f} not in\n{manifest}");
    }
    // The nominal comparison alone, into the same directory: the case's files are gone, its
    // own are there, compare.json is the new run's (no `case`).
    run_ok(
        bin()
            .args(["compare", "--mode", "cs-series", "--out"])
            .arg(&d),
    );
    for f in case_files {
        assert!(!d.join(f).exists(), "{f} of the earlier run is still there");
    }
    for f in [
        "compare.json",
        "trace-cs-series-off.csv",
        "trace-cs-series-on.csv",
        "compare-cs-series.png",
    ] {
        assert!(d.join(f).exists(), "{f}");
    }
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("compare.json")).unwrap()).unwrap();
    assert!(v.get("case").is_none_or(Value::is_null), "{v}");
    assert_eq!(std::fs::read(&mine).unwrap(), b"a user's file");

    // Another compare holds the directory: refused, nothing of the earlier run removed.
    let lock = std::fs::File::options()
        .create(true)
        .truncate(false)
        .write(true)
        .open(d.join(".compare.lock"))
        .unwrap();
    lock.try_lock().unwrap();
    let err = run_err(
        bin()
            .args(["compare", "--mode", "cs-series", "--out"])
            .arg(&d),
    );
    assert!(err.contains("another `compare` is writing into"), "{err}");
    assert!(d.join("compare.json").exists() && d.join("compare-cs-series.png").exists());
    drop(lock);
    run_ok(
        bin()
            .args(["compare", "--mode", "cs-series", "--out"])
            .arg(&d),
    );
}
