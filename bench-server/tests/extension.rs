//! The typed run protocol and the extension points, from the outside: a controller added as one
//! file (`controller/src/pi.rs`) runs offline and in the HIL processes with its own signals in
//! the trace; `report.json` matches its published JSON Schema under a third-party validator;
//! budgets name only hops a run can measure.

use std::process::Command;

use serde_json::Value;

mod common;
use common::{exe, json_of, scratch, serial};

const PI_TOML: &str = "kind = \"pi\"\nkp_nm_per_mps2 = 400.0\nki_nm_per_mps2_s = 4000.0\n";

#[test]
fn a_pi_controller_from_one_file_runs_offline_and_in_lockstep_processes() {
    let _serial = serial();
    let d = scratch("pi");
    let cfg = d.join("pi.toml");
    std::fs::write(&cfg, PI_TOML).unwrap();
    let sim = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--controller-config"])
            .arg(&cfg)
            .arg("--out")
            .arg(d.join("sim")),
    );
    assert_eq!(sim["controller"], "pi");
    let trace = hil_runtime::trace::Table::read_path(&d.join("sim/trace.csv")).unwrap();
    let n = trace.names.len();
    assert_eq!(
        trace.names[n - 4..],
        ["accel_desired_mps2", "u_p_nm", "u_i_nm", "u_total_nm"],
        "the PI's own signals end the trace"
    );
    assert!(
        !trace.has("u_dob_nm"),
        "no paper-controller column for another controller"
    );
    // It controls: at 4 s (steady, 3 s after the tip-in) the acceleration is on its target.
    let a = trace.column("accel_mps2").unwrap();
    let a_d = trace.column("accel_desired_mps2").unwrap();
    let k = 4000;
    assert!(a_d[k] > 0.5, "a tip-in target: {}", a_d[k]);
    assert!(
        (a[k] - a_d[k]).abs() < 0.05 * a_d[k],
        "a {} vs desired {}",
        a[k],
        a_d[k]
    );
    assert!(
        trace.column("u_i_nm").unwrap()[k] != 0.0,
        "the integrator works"
    );
    let run = json_of(
        Command::new(exe("bench-server"))
            .args([
                "run",
                "--timing",
                "lockstep",
                "--json",
                "--controller-config",
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(d.join("run")),
    );
    assert_eq!(run["commanded_by"]["kind"], "pi");
    assert_eq!(
        run["trace_sha256"], sim["trace_sha256"],
        "lockstep equals offline bit for bit"
    );
    assert_eq!(run["timing"]["samples_lost"]["total"], 0);
    let plan: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("run/latest/plan.json")).unwrap())
            .unwrap();
    assert_eq!(plan["signals"].as_array().unwrap().len(), 4);
    assert_eq!(plan["commands"]["spec"]["kind"], "pi");
    // A bad key of the kind is named before anything starts.
    std::fs::write(&cfg, format!("{PI_TOML}kd = 1\n")).unwrap();
    let out = Command::new(exe("bench-server"))
        .args(["run", "--timing", "lockstep", "--controller-config"])
        .arg(&cfg)
        .arg("--out")
        .arg(d.join("bad"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("kd") && err.contains("pi.toml"),
        "{err}"
    );
    assert!(!d.join("bad").exists(), "nothing started");
}

#[test]
fn reports_validate_against_the_published_schema() {
    let _serial = serial();
    let d = scratch("schema");
    let schema = Command::new(exe("bench-server"))
        .arg("schema")
        .output()
        .unwrap();
    assert!(schema.status.success());
    let published = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/report.schema.json"),
    )
    .unwrap();
    assert!(
        String::from_utf8_lossy(&schema.stdout) == published,
        "docs/report.schema.json is stale: bench-server schema > docs/report.schema.json"
    );
    let sc = d.join("s.toml");
    std::fs::write(
        &sc,
        "duration_s = 1.5\n[[event]]\nt_s = 0.5\nsignal = \"pedal_pct\"\nvalue = 40.0\n",
    )
    .unwrap();
    for timing in ["lockstep", "realtime"] {
        let out = d.join(timing);
        common::realtime_report(
            Command::new(exe("bench-server"))
                .args(["run", "--json", "--timing", timing, "--scenario"])
                .arg(&sc)
                .arg("--out")
                .arg(&out),
        );
        let Some(py) = common::python_with("jsonschema") else {
            return;
        };
        let check = Command::new(&py)
            .args([
                "-c",
                "import json, sys, jsonschema\n\
                 s = json.load(open(sys.argv[1])); r = json.load(open(sys.argv[2]))\n\
                 jsonschema.validators.validator_for(s).check_schema(s)\n\
                 jsonschema.validate(r, s)\n\
                 bad = dict(r); bad['timing'] = dict(r['timing']); bad['timing']['samples_lost'] = 0\n\
                 try:\n    jsonschema.validate(bad, s)\n    sys.exit('a wrong samples_lost validated')\n\
                 except jsonschema.ValidationError:\n    print('ok')\n",
            ])
            .arg(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/report.schema.json"))
            .arg(out.join("latest/report.json"))
            .output()
            .unwrap();
        assert!(
            check.status.success() && String::from_utf8_lossy(&check.stdout).contains("ok"),
            "{timing}: {}{}",
            String::from_utf8_lossy(&check.stdout),
            String::from_utf8_lossy(&check.stderr)
        );
        // The verdict recomputed from the counters by CI's independent checker.
        let report = out.join("latest/report.json");
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        let check = Command::new(&py)
            .arg(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/check_report.py"))
            .arg(&report)
            .arg(r["verdict"]["exit_code"].to_string())
            .args(["--require", "valid"])
            .output()
            .unwrap();
        assert!(
            check.status.success(),
            "{timing}: {}",
            String::from_utf8_lossy(&check.stderr)
        );
    }
}

#[test]
fn a_budget_on_a_hop_the_run_cannot_measure_is_refused_before_the_run() {
    let d = scratch("budget-hops");
    let b = d.join("b.toml");
    std::fs::write(
        &b,
        "[[budget]]\nname = \"can_round_trip_p99_ns\"\nlimit = 100000\n",
    )
    .unwrap();
    for timing in ["lockstep", "realtime"] {
        let out = Command::new(exe("bench-server"))
            .args(["run", "--timing", timing, "--budgets"])
            .arg(&b)
            .arg("--out")
            .arg(d.join(timing))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("can_round_trip") && err.contains("b.toml"),
            "{err}"
        );
        assert!(!d.join(timing).exists(), "{timing}: nothing started");
    }
    // Every hop of the report is accepted where it exists: controller_compute in realtime.
    std::fs::write(
        &b,
        "[[budget]]\nname = \"controller_compute_max_ns\"\nlimit = 1e12\n",
    )
    .unwrap();
    let _serial = serial();
    let sc = d.join("s.toml");
    std::fs::write(&sc, "duration_s = 0.5\n").unwrap();
    let r = common::realtime_report(
        Command::new(exe("bench-server"))
            .args(["run", "--json", "--timing", "realtime", "--budgets"])
            .arg(&b)
            .arg("--scenario")
            .arg(&sc)
            .arg("--out")
            .arg(d.join("ok")),
    );
    assert_eq!(r["budgets"][0]["name"], "controller_compute_max_ns");
    assert_eq!(r["budgets"][0]["pass"], true, "{}", r["budgets"]);
}

#[test]
fn progress_shows_on_a_terminal_and_nowhere_else() {
    let _serial = serial();
    let d = scratch("progress");
    // On a pseudo-terminal (util-linux `script`): elapsed, steps done of the total, counters.
    let typescript = d.join("typescript");
    let cmd = format!(
        "{} run --duration 1 --out {}",
        exe("bench-server").display(),
        d.join("tty").display()
    );
    let st = Command::new("script")
        .args(["-qec", &cmd])
        .arg(&typescript)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    // A realtime run on this shared VM may fail its timing budgets (exit 3), never its data.
    assert!(matches!(st.code(), Some(0) | Some(3)), "{st}");
    let shown = String::from_utf8_lossy(&std::fs::read(&typescript).unwrap()).to_string();
    assert!(
        shown.contains("/1000 steps") && shown.contains("late "),
        "{shown}"
    );
    // Piped (not a terminal), and with --json: nothing but the report.
    for json in [false, true] {
        let mut c = Command::new(exe("bench-server"));
        c.args(["run", "--duration", "1", "--out"])
            .arg(d.join("pipe"));
        if json {
            c.arg("--json");
        }
        let out = c.output().unwrap();
        let code = out.status.code();
        assert!(matches!(code, Some(0) | Some(3)), "{}", out.status);
        let err = String::from_utf8_lossy(&out.stderr);
        // No progress bar; on exit 3 only the verdict's one line.
        assert!(!err.contains("/1000 steps") && !err.contains('\r'), "{err}");
        if code == Some(0) {
            assert!(err.is_empty(), "{err}");
        } else {
            assert_eq!(err.lines().count(), 1, "{err}");
        }
        assert!(!String::from_utf8_lossy(&out.stdout).contains("/1000 steps"));
    }
}
