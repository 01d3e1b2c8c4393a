//! FMUs in the loop, checked against tools this project did not write: a PythonFMU-built
//! controller (FMI 2.0) closes the loop and fmpy, replaying it on the run's trace, gives the same
//! commands; the exported plant FMU (FMI 3.0 and 2.0) passes fmpy's model-description checks and
//! gives `simulate`'s trace bit for bit; the exported plant under the native controller is the
//! native run. Misbehaving FMUs hold the command, enter the safe state and fail the run, named.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

mod common;
use common::{assert_verdict_matches_counters, exe, json_of, python_with, scratch, serial};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The PythonFMU controller of tests/fmu/pi_controller.py, built by pythonfmu into `dir`.
fn pi_controller_fmu(py: &str, dir: &Path) -> PathBuf {
    let pythonfmu = Path::new(py).with_file_name("pythonfmu");
    let out = Command::new(&pythonfmu)
        .args(["build", "-f"])
        .arg(root().join("tests/fmu/pi_controller.py"))
        .arg("--dest")
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let f = dir.join("PiController.fmu");
    assert!(f.is_file());
    f
}

/// bench-server with the PythonFMU's interpreter set.
fn bench(py: &str) -> Command {
    let mut c = Command::new(exe("bench-server"));
    c.env("HIL_FMU_PYTHON", py);
    c
}

fn column(trace: &Path, name: &str) -> Vec<f64> {
    let t = hil_runtime::trace::Table::read_path(trace).unwrap();
    t.column(name).unwrap().to_vec()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_pythonfmu_controller_closes_the_loop_and_fmpy_replaying_it_gives_the_same_commands() {
    let Some(py) = python_with("fmpy, pythonfmu") else {
        return;
    };
    let _serial = serial();
    let d = scratch("fmu-pi");
    let fmu = pi_controller_fmu(&py, &d);
    let spec = format!("fmu:{}", fmu.display());
    let sim = json_of(
        bench(&py)
            .args(["simulate", "--json", "--controller", &spec, "--out"])
            .arg(d.join("sim")),
    );
    let run = json_of(
        bench(&py)
            .args([
                "run",
                "--timing",
                "lockstep",
                "--json",
                "--controller",
                &spec,
                "--out",
            ])
            .arg(d.join("run")),
    );
    assert_eq!(run["verdict"]["pass"], true, "{}", run["verdict"]);
    assert_verdict_matches_counters(&run);
    assert_eq!(run["commanded_by"]["source"], "fmu");
    assert_eq!(run["commanded_by"]["path"], fmu.display().to_string());
    // One process or three, the same trace bit for bit.
    assert_eq!(sim["trace_sha256"], run["trace_sha256"]);
    let trace = PathBuf::from(run["trace_csv"].as_str().unwrap());
    // The FMU's internal outputs are trace columns under their own names.
    let desired = column(&trace, "accel_desired_mps2");
    assert!(desired.iter().any(|&a| a > 1.0), "the pedal map's output");
    let integrator = column(&trace, "u_i_nm");
    assert!(integrator.iter().any(|&u| u != 0.0));
    // It drove the car: the PI followed the pedal.
    let speed = column(&trace, "speed_mps");
    assert!(*speed.last().unwrap() > 1.0, "{}", speed.last().unwrap());
    // fmpy, on its own, fed the trace's plant outputs: the same commands, bit for bit.
    let out = Command::new(&py)
        .arg(root().join("tests/reference/fmu_controller.py"))
        .arg(&fmu)
        .arg(&trace)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["differing_values"], 0, "{r}");
    assert_eq!(r["rows"], 9001);
    assert_eq!(r["outputs"][0], "wheel_torque_req_nm");
}

/// A controller FMU that asks for a wheel torque drives a run with a gear shift (the vehicle's
/// control unit splits its request), in one process or three alike, and reads the driveline's
/// mode and gear as the plant reports them each step; one that commands a machine's torque is
/// refused on such a run, named.
#[test]
fn a_wheel_torque_controller_fmu_drives_a_shift_and_reads_the_driveline() {
    let Some(py) = python_with("fmpy, pythonfmu, pythonfmu3") else {
        return;
    };
    let _serial = serial();
    let d = scratch("fmu-shift");
    let fmu = pi_controller_fmu(&py, &d);
    let spec = format!("fmu:{}", fmu.display());
    let shift = root().join("examples/scenarios/shift-2-3.toml");
    let sim = json_of(
        bench(&py)
            .args(["simulate", "--json", "--mode", "cd", "--controller", &spec])
            .arg("--scenario")
            .arg(&shift)
            .arg("--out")
            .arg(d.join("sim")),
    );
    let run = json_of(
        bench(&py)
            .args(["run", "--timing", "lockstep", "--json", "--mode", "cd"])
            .args(["--controller", &spec, "--scenario"])
            .arg(&shift)
            .arg("--out")
            .arg(d.join("run")),
    );
    assert_verdict_matches_counters(&run);
    assert_eq!(sim["trace_sha256"], run["trace_sha256"]);
    assert_eq!(sim["transitions"][0]["kind"]["type"], "shift", "{sim}");
    let trace = d.join("sim/trace.csv");
    let (mode, gear, seen) = (
        column(&trace, "mode"),
        column(&trace, "gear"),
        column(&trace, "driveline_seen"),
    );
    assert_eq!(*gear.last().unwrap(), 3.0);
    // What the FMU was told at step k is the state the plant reported with sample k: the
    // trace's row k (cd in gear 2, the front open through the shift: cs-series, then gear 3).
    for k in 0..seen.len() {
        assert_eq!(seen[k], 10.0 * mode[k] + gear[k], "row {k}");
    }
    for want in [12.0, 3.0, 13.0] {
        assert!(seen.contains(&want), "{want} never seen");
    }
    // The FMI 3.0 PI commands the REM's torque: refused on the shift, the reason named.
    let fmi3 = pi_controller_fmi3_fmu(&py, &d);
    let o = bench(&py)
        .args(["simulate", "--mode", "cd", "--controller"])
        .arg(format!("fmu:{}", fmi3.display()))
        .arg("--scenario")
        .arg(&shift)
        .arg("--out")
        .arg(d.join("fmi3"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("commands machine torques") && e.contains("wheel_torque_req_nm"),
        "{e}"
    );
}

#[test]
fn a_controller_fmu_that_fails_or_writes_nan_is_held_then_safe_and_fails_the_run_by_name() {
    let Some(py) = python_with("fmpy, pythonfmu") else {
        return;
    };
    let _serial = serial();
    let d = scratch("fmu-fail");
    let fmu = pi_controller_fmu(&py, &d);
    let spec = format!("fmu:{}", fmu.display());
    for (key, at_s, says) in [
        ("fail_at_s", 2.0, "fmi2DoStep returned Discard at step 2000"),
        (
            "nan_at_s",
            3.0,
            "fmi2GetReal gave wheel_torque_req_nm = NaN at step 3000",
        ),
    ] {
        let mapping = d.join(format!("{key}.toml"));
        std::fs::write(&mapping, format!("[parameters]\n{key} = {at_s:?}\n")).unwrap();
        let out_dir = d.join(key);
        let o = bench(&py)
            .args(["simulate", "--controller", &spec, "--fmu-mapping"])
            .arg(&mapping)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap();
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(e.contains("PiController.fmu") && e.contains(says), "{e}");
        // The trace is whole: the command held, then the safe state, to the end.
        let state = column(&out_dir.join("trace.csv"), "command_state");
        let k = (at_s * 1000.0) as usize;
        assert_eq!(state.len(), 9001);
        assert!(state[..k].iter().all(|&s| s == 0.0));
        assert_eq!(state[k], 1.0, "held");
        assert!(state[k + 100..9000].iter().all(|&s| s == 2.0), "safe state");
        // As a HIL run: invalid (exit 4), the FMU and its call named.
        let o = bench(&py)
            .args([
                "run",
                "--timing",
                "lockstep",
                "--json",
                "--controller",
                &spec,
            ])
            .arg("--fmu-mapping")
            .arg(&mapping)
            .arg("--out")
            .arg(d.join(format!("{key}-run")))
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
        let r: Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_verdict_matches_counters(&r);
        let failures = r["verdict"]["failures"].to_string();
        assert!(
            failures.contains("process_failed") && failures.contains(says),
            "{failures}"
        );
    }
}

#[test]
fn bad_fmus_and_mappings_are_refused_before_the_run_naming_what_is_wrong() {
    let _serial = serial();
    let d = scratch("fmu-bad");
    let plant = d.join("plant.fmu");
    let o = Command::new(exe("bench-server"))
        .args(["export-fmu", "--out"])
        .arg(&plant)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let not_fmu = d.join("x.fmu");
    std::fs::write(&not_fmu, "not a zip").unwrap();
    let cases: Vec<(Vec<String>, &str, &str)> = vec![
        (
            vec![format!("--controller=fmu:{}", not_fmu.display())],
            "",
            "not an FMU archive",
        ),
        (
            vec![format!(
                "--controller=fmu:{}",
                d.join("missing.fmu").display()
            )],
            "",
            "missing.fmu",
        ),
        // The plant FMU as a controller: it commands no torque.
        (
            vec![format!("--controller=fmu:{}", plant.display())],
            "",
            "has causality Output, the bench needs Input",
        ),
        (
            vec![format!("--plant=fmu:{}", plant.display())],
            "[variables]\naccel_mps2 = \"a_body\"\n",
            "no output \"a_body\"",
        ),
        (
            vec![format!("--plant=fmu:{}", plant.display())],
            "[variables]\nspeed_mps = \"accel_mps2\"\n",
            "has unit \"m/s2\"",
        ),
        (
            vec![format!("--plant=fmu:{}", plant.display())],
            "[parameters]\n\"vehicle.mass\" = 1.0\n",
            "\"vehicle.mass\" is not a variable",
        ),
        (
            vec![format!("--plant=fmu:{}", plant.display())],
            "[variables]\nspeed = \"v\"\n",
            "not a bench variable",
        ),
        (
            vec![format!("--plant=fmu:{}", plant.display())],
            "check_units = true\n[variables\n",
            "line 2",
        ),
    ];
    for (args, mapping, says) in cases {
        let mut c = Command::new(exe("bench-server"));
        c.args(["run", "--timing", "lockstep"]).args(&args);
        if !mapping.is_empty() {
            let m = d.join("m.toml");
            std::fs::write(&m, mapping).unwrap();
            let flag = if args[0].starts_with("--plant") {
                "--plant-mapping"
            } else {
                "--fmu-mapping"
            };
            c.arg(flag).arg(&m);
        }
        let o = c.arg("--out").arg(d.join("out")).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
    // Refused before anything ran: no run directory.
    assert!(!d.join("out").join("runs").exists());
}

#[test]
fn the_exported_plant_fmu_passes_fmpy_and_gives_the_simulate_trace_bit_for_bit() {
    let Some(py) = python_with("fmpy, numpy") else {
        return;
    };
    let _serial = serial();
    let d = scratch("fmu-export");
    // A vehicle of its own: 2100 kg, in charge-depleting mode (FMI 2.0), and the default in
    // series mode (FMI 3.0).
    let heavy = d.join("heavy.toml");
    std::fs::write(
        &heavy,
        plant::params::DEFAULT_PARAMS_TOML.replacen("mass_kg = 1900", "mass_kg = 2100", 1),
    )
    .unwrap();
    assert_ne!(
        std::fs::read_to_string(&heavy).unwrap(),
        plant::params::DEFAULT_PARAMS_TOML
    );
    for (fmi, mode, params) in [("3", "cs-series", None), ("2", "cd", Some(&heavy))] {
        let fmu = d.join(format!("plant{fmi}.fmu"));
        let mut c = Command::new(exe("bench-server"));
        c.args(["export-fmu", "--fmi", fmi, "--mode", mode, "--out"])
            .arg(&fmu);
        let mut s = Command::new(exe("bench-server"));
        s.args([
            "simulate",
            "--controller",
            "off",
            "--json",
            "--mode",
            mode,
            "--out",
        ])
        .arg(d.join(format!("sim{fmi}")));
        if let Some(p) = params {
            c.arg("--params").arg(p);
            s.arg("--params").arg(p);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let sim = json_of(&mut s);
        let out = Command::new(&py)
            .arg(root().join("tests/reference/fmu_plant.py"))
            .arg(&fmu)
            .arg(sim["trace_csv"].as_str().unwrap())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(r["fmi_version"], format!("{fmi}.0"));
        assert_eq!(r["validation_problems"], serde_json::json!([]), "{r}");
        assert_eq!(r["rows"], 9001);
        assert_eq!(r["differing_values"], 0, "{r}");
        // fmpy's own master (input table, its time grid): within 1e-12 of the scale.
        let scale = r["scale"].as_f64().unwrap();
        assert!(scale > 1.0);
        assert!(
            r["simulate_fmu_max_abs_difference"].as_f64().unwrap() <= 1e-12 * scale,
            "{r}"
        );
        // The parameter file's numbers are the FMU's parameters, with their start values.
        let xml = hil_fmu::read_model_description(&fmu).unwrap();
        let info = hil_fmu::ModelInfo::parse(&xml).unwrap();
        let mass = info.variable("vehicle.mass_kg").unwrap();
        assert_eq!(mass.causality, hil_fmu::Causality::Parameter);
        assert_eq!(
            mass.start,
            Some(if params.is_some() { 2100.0 } else { 1900.0 })
        );
    }
}

#[test]
fn the_exported_plant_fmu_under_the_native_controller_is_the_native_run() {
    let _serial = serial();
    let d = scratch("fmu-plant-loop");
    let fmu = d.join("plant.fmu");
    let o = Command::new(exe("bench-server"))
        .args(["export-fmu", "--out"])
        .arg(&fmu)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let plant = format!("fmu:{}", fmu.display());
    let native = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--out"])
            .arg(d.join("native")),
    );
    let sim = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--plant", &plant, "--out"])
            .arg(d.join("sim")),
    );
    let run = json_of(
        Command::new(exe("bench-server"))
            .args([
                "run", "--timing", "lockstep", "--json", "--plant", &plant, "--out",
            ])
            .arg(d.join("run")),
    );
    assert_eq!(run["verdict"]["pass"], true, "{}", run["verdict"]);
    assert_eq!(sim["trace_sha256"], run["trace_sha256"]);
    let a = hil_runtime::trace::Table::read_path(Path::new(native["trace_csv"].as_str().unwrap()))
        .unwrap();
    let b = hil_runtime::trace::Table::read_path(Path::new(sim["trace_csv"].as_str().unwrap()))
        .unwrap();
    // Every column the FMU run has (all but the twists, which it does not report), bit for bit;
    // but the last row's applied torques: no step follows it, and where the native plant says
    // what its actuators would give next, an FMU can only repeat the request.
    assert_eq!(b.names.len() + 2, a.names.len(), "{:?}", b.names);
    for name in &b.names {
        let (x, y) = (a.column(name).unwrap(), b.column(name).unwrap());
        assert_eq!(x.len(), y.len());
        let applied = ["torque_ice_nm", "torque_fem_nm", "torque_rem_nm"].contains(&name.as_str());
        let rows = if applied { x.len() - 1 } else { x.len() };
        for (k, (p, q)) in x[..rows].iter().zip(y).enumerate() {
            assert_eq!(p.to_bits(), q.to_bits(), "{name} row {k}: {p} vs {q}");
        }
    }
    assert_eq!(native["tip_in"], sim["tip_in"]);
    // A parameter set through FMI (the mapping's start value) is the parameter file's: the FMU
    // at 2100 kg is the native plant of a 2100 kg file.
    let heavy = d.join("heavy.toml");
    std::fs::write(
        &heavy,
        plant::params::DEFAULT_PARAMS_TOML.replacen("mass_kg = 1900", "mass_kg = 2100", 1),
    )
    .unwrap();
    let m = d.join("mass.toml");
    std::fs::write(&m, "[parameters]\n\"vehicle.mass_kg\" = 2100.0\n").unwrap();
    let fmu_heavy = json_of(
        Command::new(exe("bench-server"))
            .args([
                "simulate",
                "--json",
                "--controller",
                "off",
                "--plant",
                &plant,
            ])
            .arg("--plant-mapping")
            .arg(&m)
            .arg("--out")
            .arg(d.join("fmu-heavy")),
    );
    let native_heavy = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--controller", "off", "--params"])
            .arg(&heavy)
            .arg("--out")
            .arg(d.join("native-heavy")),
    );
    let (a, b) = (
        PathBuf::from(fmu_heavy["trace_csv"].as_str().unwrap()),
        PathBuf::from(native_heavy["trace_csv"].as_str().unwrap()),
    );
    let (va, vb) = (column(&a, "speed_mps"), column(&b, "speed_mps"));
    assert!(va.iter().zip(&vb).all(|(x, y)| x.to_bits() == y.to_bits()));
    let light = column(Path::new(sim["trace_csv"].as_str().unwrap()), "speed_mps");
    assert_ne!(va.last(), light.last(), "the mass changed the run");
    // Realtime on the plant FMU: nothing lost, the verdict its counters'.
    let r = common::realtime_report(
        Command::new(exe("bench-server"))
            .args([
                "run",
                "--json",
                "--duration",
                "2",
                "--plant",
                &plant,
                "--out",
            ])
            .arg(d.join("rt")),
    );
    assert_eq!(r["timing"]["samples_lost"]["total"], 0, "{}", r["timing"]);
    assert_eq!(r["trace_complete"], true);
}

#[test]
fn a_pythonfmu_controller_in_realtime_loses_nothing_and_its_verdict_matches_its_counters() {
    let Some(py) = python_with("pythonfmu") else {
        return;
    };
    let _serial = serial();
    let d = scratch("fmu-rt");
    let fmu = pi_controller_fmu(&py, &d);
    let r = common::realtime_report(
        bench(&py)
            .args(["run", "--json", "--duration", "3", "--controller"])
            .arg(format!("fmu:{}", fmu.display()))
            .arg("--out")
            .arg(d.join("out")),
    );
    assert_eq!(r["timing"]["samples_lost"]["total"], 0, "{}", r["timing"]);
    assert_eq!(r["trace_complete"], true);
    // Counts, not speed: executed steps plus periods skipped after a VM stall are the run's 3000.
    let t = &r["timing"];
    let steps = t["steps"].as_u64().unwrap();
    assert_eq!(steps + t["deadline_misses"].as_u64().unwrap(), 3000, "{t}");
    assert_eq!(t["rows"].as_u64().unwrap(), steps, "{t}");
    // An FMU that overruns the period from 1.5 s on: its answers come late, the plant holds,
    // then enters the safe state; the controller, three times too slow, loses states from its
    // buffer: the run is invalid (exit 4), every count in its verdict, the trace whole.
    let slow = d.join("slow.toml");
    std::fs::write(&slow, "[parameters]\nslow_at_s = 1.5\n").unwrap();
    let o = bench(&py)
        .args(["run", "--json", "--duration", "3", "--controller"])
        .arg(format!("fmu:{}", fmu.display()))
        .arg("--fmu-mapping")
        .arg(&slow)
        .arg("--out")
        .arg(d.join("slow"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_verdict_matches_counters(&r);
    let t = &r["timing"];
    assert!(t["late_commands"].as_u64().unwrap() > 500, "{t}");
    assert!(t["safe_state_steps"].as_u64().unwrap() > 500, "{t}");
    assert!(t["samples_lost"]["states"].as_u64().unwrap() > 0, "{t}");
    assert_eq!(t["samples_lost"]["commands"], 0, "{t}");
    assert_eq!(r["trace_complete"], true);
}

/// `bench-server run --controller external` beside examples/external_controller.py.
fn external_run(py: &str, d: &Path, id: &str, timing: &str, duration: &str) -> (Value, String) {
    let bench = Command::new(exe("bench-server"))
        .args(["run", "--json", "--controller", "external", "--run-id", id])
        .args(["--timing", timing, "--duration", duration, "--out"])
        .arg(d.join(id))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let ctl = Command::new(py)
        .arg(root().join("examples/external_controller.py"))
        .args(["--run-id", id])
        .output()
        .unwrap();
    let out = bench.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&ctl.stdout).into_owned();
    assert!(ctl.status.success(), "{said} {}", stderr(&ctl));
    if timing == "realtime" {
        (common::realtime_report_of(out), said)
    } else {
        assert!(out.status.success(), "{}", stderr(&out));
        (serde_json::from_slice(&out.stdout).unwrap(), said)
    }
}

#[test]
fn a_python_controller_over_iceoryx2_closes_the_loop_as_the_bench_s_own() {
    let Some(py) = python_with("iceoryx2") else {
        return;
    };
    let _serial = serial();
    let d = scratch("external");
    let id = format!("ext-{}", std::process::id());
    let (r, said) = external_run(&py, &d, &id, "lockstep", "9");
    assert_eq!(r["commanded_by"]["source"], "external");
    assert_eq!(r["verdict"]["pass"], true, "{}", r["verdict"]);
    assert!(said.contains("9001 states answered, 0 lost"), "{said}");
    // Its control law is the uncontrolled pedal map, in the same floating-point operations:
    // the trace of the bench's own pass-through, bit for bit (every field of both samples read
    // and written where the ABI says).
    let off = json_of(
        Command::new(exe("bench-server"))
            .args([
                "run",
                "--timing",
                "lockstep",
                "--json",
                "--controller",
                "off",
                "--out",
            ])
            .arg(d.join("off")),
    );
    assert_eq!(r["trace_sha256"], off["trace_sha256"]);
    // Realtime: nothing lost, a verdict that matches its counters.
    let rid = format!("{id}-rt");
    let (r, said) = external_run(&py, &d, &rid, "realtime", "2");
    assert_eq!(r["timing"]["samples_lost"]["total"], 0, "{}", r["timing"]);
    assert!(said.contains("0 lost"), "{said}");
}

#[test]
fn an_external_controller_that_never_comes_fails_the_run_saying_so() {
    let _serial = serial();
    let d = scratch("external-none");
    let o = Command::new(exe("bench-server"))
        .args([
            "run",
            "--timing",
            "lockstep",
            "--json",
            "--controller",
            "external",
        ])
        .args(["--external-wait-s", "1", "--out"])
        .arg(&d)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_verdict_matches_counters(&r);
    assert!(
        r["verdict"]["failures"]
            .to_string()
            .contains("did not connect within 1000 ms"),
        "{}",
        r["verdict"]
    );
    assert!(
        stderr(&o).contains("waiting up to 1 s for an external controller"),
        "{}",
        stderr(&o)
    );
    let o = Command::new(exe("bench-server"))
        .args([
            "run",
            "--controller",
            "external",
            "--run-id",
            "a/b",
            "--out",
        ])
        .arg(&d)
        .output()
        .unwrap();
    assert!(stderr(&o).contains("--run-id \"a/b\""), "{}", stderr(&o));
    let o = Command::new(exe("bench-server"))
        .args(["simulate", "--controller", "external", "--out"])
        .arg(&d)
        .output()
        .unwrap();
    assert!(stderr(&o).contains("use `run`"), "{}", stderr(&o));
}

/// The FMI 3.0 PI of tests/fmu/pi_controller_fmi3.py, built by pythonfmu3 into `dir`.
fn pi_controller_fmi3_fmu(py: &str, dir: &Path) -> PathBuf {
    let out = Command::new(Path::new(py).with_file_name("pythonfmu3"))
        .args(["build", "-f"])
        .arg(root().join("tests/fmu/pi_controller_fmi3.py"))
        .arg("--dest")
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir.join("PiControllerFmi3.fmu")
}

#[test]
fn an_fmi3_controller_from_pythonfmu3_with_units_commands_the_rem_as_its_fmi2_twin() {
    let Some(py) = python_with("fmpy, pythonfmu, pythonfmu3") else {
        return;
    };
    let _serial = serial();
    let d = scratch("fmu-fmi3");
    let v2 = pi_controller_fmu(&py, &d);
    let v3 = pi_controller_fmi3_fmu(&py, &d);
    let xml = hil_fmu::read_model_description(&v3).unwrap();
    let info = hil_fmu::ModelInfo::parse(&xml).unwrap();
    assert_eq!(info.version, hil_fmu::FmiVersion::V3);
    assert_eq!(
        info.variable("accel_mps2").unwrap().unit.as_deref(),
        Some("m/s2")
    );
    let sim = |fmu: &Path, name: &str| {
        json_of(
            bench(&py)
                .args(["simulate", "--json", "--controller"])
                .arg(format!("fmu:{}", fmu.display()))
                .arg("--out")
                .arg(d.join(name)),
        )
    };
    let s2 = sim(&v2, "sim2");
    let s3 = sim(&v3, "sim3");
    // The same law through FMI 2.0 (wheel torque, split by the bench) and FMI 3.0 (REM torque):
    // the same requests and integrator, bit for bit.
    let (t2, t3) = (
        PathBuf::from(s2["trace_csv"].as_str().unwrap()),
        PathBuf::from(s3["trace_csv"].as_str().unwrap()),
    );
    for c in ["torque_req_rem_nm", "u_i_nm", "accel_mps2"] {
        let (a, b) = (column(&t2, c), column(&t3, c));
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{c}"
        );
    }
    assert!(column(&t3, "torque_req_rem_nm").iter().any(|&t| t > 50.0));
    let run = json_of(
        bench(&py)
            .args(["run", "--timing", "lockstep", "--json", "--controller"])
            .arg(format!("fmu:{}", v3.display()))
            .arg("--out")
            .arg(d.join("run3")),
    );
    assert_eq!(run["trace_sha256"], s3["trace_sha256"]);
    let out = Command::new(&py)
        .arg(root().join("tests/reference/fmu_controller.py"))
        .arg(&v3)
        .arg(run["trace_csv"].as_str().unwrap())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["differing_values"], 0, "{r}");
    assert_eq!(r["outputs"][0], "torque_req_rem_nm");
    // Its units are checked: the pedal bound to a variable in m/s2 is refused.
    let m = d.join("m.toml");
    std::fs::write(
        &m,
        "[variables]\npedal_pct = \"accel_mps2\"\naccel_mps2 = \"pedal_pct\"\n",
    )
    .unwrap();
    let o = bench(&py)
        .args(["simulate", "--controller"])
        .arg(format!("fmu:{}", v3.display()))
        .arg("--fmu-mapping")
        .arg(&m)
        .arg("--out")
        .arg(d.join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains(
            "variable \"pedal_pct\" has unit \"%\", the bench's accel_mps2 is in \"m/s2\""
        ),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_third_party_plant_fmu_behind_a_mapping_drives_and_its_failure_mid_run_ends_the_run_named() {
    let Some(py) = python_with("pythonfmu") else {
        return;
    };
    let _serial = serial();
    let d = scratch("fmu-point-mass");
    let out = Command::new(Path::new(&py).with_file_name("pythonfmu"))
        .args(["build", "-f"])
        .arg(root().join("tests/fmu/point_mass_plant.py"))
        .arg("--dest")
        .arg(&d)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let fmu = format!("fmu:{}", d.join("PointMassPlant.fmu").display());
    let names = "[variables]\ntorque_req_rem_nm = \"T_rem\"\nbrake_torque_nm = \"T_brake\"\naccel_mps2 = \"a\"\nspeed_mps = \"v\"\nspeed_rem_rad_s = \"w_rem\"\n";
    let map = d.join("map.toml");
    std::fs::write(&map, names).unwrap();
    let sim = json_of(
        bench(&py)
            .args(["simulate", "--json", "--controller", "off", "--plant", &fmu])
            .arg("--plant-mapping")
            .arg(&map)
            .arg("--out")
            .arg(d.join("sim")),
    );
    let trace = PathBuf::from(sim["trace_csv"].as_str().unwrap());
    // The uncontrolled pedal map: 40 % of 3500 Nm at the wheels from 1 s, 200 Nm at the REM
    // through its 7:1 gear; the point mass: a = T i / r / m, v its Euler integral.
    let a = column(&trace, "accel_mps2");
    let v = column(&trace, "speed_mps");
    let want = 200.0 * 7.0 / 0.33 / 1900.0;
    assert!(
        (a[2000] - want).abs() < 1e-9 * want,
        "{} vs {want}",
        a[2000]
    );
    assert!((v[6000] - 5.0 * want).abs() < 1e-6, "{}", v[6000]);
    assert!(column(&trace, "speed_rem_rad_s")[6000] > 0.0);
    // Failing from 2 s on: the run ends there, the FMU and its call named, the trace kept.
    let fail = d.join("fail.toml");
    std::fs::write(&fail, format!("{names}[parameters]\nfail_at_s = 2.0\n")).unwrap();
    let o = bench(&py)
        .args([
            "simulate",
            "--controller",
            "off",
            "--plant",
            &fmu,
            "--plant-mapping",
        ])
        .arg(&fail)
        .arg("--out")
        .arg(d.join("simf"))
        .output()
        .unwrap();
    let says = "plant FMU PointMassPlant.fmu: fmi2DoStep returned Discard at step 2000";
    assert!(
        !o.status.success() && stderr(&o).contains(says),
        "{}",
        stderr(&o)
    );
    let o = bench(&py)
        .args([
            "run",
            "--timing",
            "lockstep",
            "--json",
            "--controller",
            "off",
        ])
        .args(["--plant", &fmu, "--plant-mapping"])
        .arg(&fail)
        .arg("--out")
        .arg(d.join("runf"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_verdict_matches_counters(&r);
    let failures = r["verdict"]["failures"].to_string();
    assert!(failures.contains(says), "{failures}");
    assert_eq!(failures.matches(says).count(), 1, "said once: {failures}");
    let rows = column(Path::new(r["trace_csv"].as_str().unwrap()), "t_s");
    assert_eq!(rows.len(), 2000, "every step before the failure");
}
