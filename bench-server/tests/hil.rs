//! The HIL runtime: `plant` and `controller` processes over iceoryx2 (lockstep timing).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

/// The tests here start busy-polling process pairs pinned to cores 0 and 1; one pair at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn exe(name: &str) -> PathBuf {
    // Cargo builds every binary of the package for its integration tests, next to each other.
    Path::new(env!("CARGO_BIN_EXE_bench-server")).with_file_name(name)
}

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn json_of(cmd: &mut Command) -> Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn run_id(tag: &str) -> String {
    format!("test-{tag}-{}", std::process::id())
}

#[test]
fn lockstep_processes_equal_offline_simulate_bit_for_bit() {
    let _serial = serial();
    for mode in ["cs-series", "cd", "cs-parallel"] {
        for ctl in ["on", "off"] {
            let d = scratch(&format!("lockstep-{mode}-{ctl}"));
            let run = json_of(
                Command::new(exe("bench-server"))
                    .args([
                        "run",
                        "--timing",
                        "lockstep",
                        "--json",
                        "--mode",
                        mode,
                        "--controller",
                        ctl,
                        "--out",
                    ])
                    .arg(d.join("run")),
            );
            let sim = json_of(
                Command::new(exe("bench-server"))
                    .args([
                        "simulate",
                        "--json",
                        "--mode",
                        mode,
                        "--controller",
                        ctl,
                        "--out",
                    ])
                    .arg(d.join("sim")),
            );
            assert_eq!(run["trace_sha256"], sim["trace_sha256"], "{mode} {ctl}");
            assert_eq!(run["timing"]["samples_lost"], 0);
            assert_eq!(run["timing"]["steps"], 9000);
            assert_eq!(run["tip_in"], sim["tip_in"]);
            let a = std::fs::read(d.join("run/trace.csv")).unwrap();
            let b = std::fs::read(d.join("sim/trace.csv")).unwrap();
            assert!(a == b, "{mode} {ctl}: trace files differ");
        }
    }
}

#[test]
fn two_runs_at_once_do_not_cross() {
    let _serial = serial();
    let d = scratch("concurrent");
    let spawn = |mode: &str, out: &str| {
        Command::new(exe("bench-server"))
            .args(["run", "--json", "--mode", mode, "--out"])
            .arg(d.join(out))
            .stdout(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let a = spawn("cs-series", "a");
    let b = spawn("cd", "b");
    let ra: Value = serde_json::from_slice(&a.wait_with_output().unwrap().stdout).unwrap();
    let rb: Value = serde_json::from_slice(&b.wait_with_output().unwrap().stdout).unwrap();
    assert_ne!(ra["run_id"], rb["run_id"]);
    for (r, mode, out) in [(ra, "cs-series", "sa"), (rb, "cd", "sb")] {
        let sim = json_of(
            Command::new(exe("bench-server"))
                .args(["simulate", "--json", "--mode", mode, "--out"])
                .arg(d.join(out)),
        );
        assert_eq!(r["trace_sha256"], sim["trace_sha256"], "{mode}");
    }
}

#[test]
fn silent_controller_trips_the_watchdog_and_the_partial_trace_is_kept() {
    let _serial = serial();
    use bench_server::shm::Link;
    use hil_samples::{FLAG_END, TorqueCommand};
    let d = scratch("watchdog");
    let id = run_id("watchdog");
    let plant = Command::new(exe("plant"))
        .args([
            "--run-id",
            &id,
            "--mode",
            "cs-series",
            "--timeout-ms",
            "300",
            "--out",
        ])
        .arg(&d)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // This test is the controller: it answers 500 steps with zero torque, then goes silent.
    let link = Link::open(&id).unwrap();
    let mut ports = link.controller_ports().unwrap();
    link.wait_for_peer(false, Duration::from_secs(10)).unwrap();
    let mut answered = 0;
    while answered < 500 {
        if let Some(s) = ports.try_receive().unwrap() {
            assert_eq!(s.flags & FLAG_END, 0);
            assert_eq!(s.k, answered);
            ports
                .send(TorqueCommand {
                    k: s.k,
                    ..Default::default()
                })
                .unwrap();
            answered += 1;
        }
    }
    let out = plant.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("watchdog") && err.contains("step 500"),
        "{err}"
    );
    let trace = bench_server::trace::Table::read_path(&d.join("trace.csv")).unwrap();
    assert_eq!(trace.rows(), 500, "the trace holds every completed step");
    assert_eq!(ports.lost(), 0);
}

#[test]
fn a_run_starts_cleanly_after_a_killed_one_left_its_resources() {
    let _serial = serial();
    let d = scratch("stale");
    let id = run_id("stale");
    // A controller that dies hard (SIGKILL) with its node and services still registered.
    let mut dead = Command::new(exe("controller"))
        .args(["--run-id", &id, "--mode", "cs-series"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    dead.kill().unwrap();
    dead.wait().unwrap();
    // The same run id again: the dead node is cleaned up (Link::open and iceoryx2 itself) and the
    // run is normal.
    let ctl = Command::new(exe("controller"))
        .args(["--run-id", &id, "--mode", "cs-series"])
        .spawn()
        .unwrap();
    let summary = json_of(
        Command::new(exe("plant"))
            .args(["--run-id", &id, "--mode", "cs-series", "--out"])
            .arg(&d),
    );
    let status = ctl.wait_with_output().unwrap().status;
    assert!(status.success());
    let sim = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--mode", "cs-series", "--out"])
            .arg(d.join("sim")),
    );
    assert_eq!(summary["trace_sha256"], sim["trace_sha256"]);
    assert_eq!(summary["samples_lost"], 0);
}

#[test]
fn realtime_run_counts_every_period_and_loses_no_sample() {
    let _serial = serial();
    let d = scratch("realtime");
    let sc = d.join("s.toml");
    std::fs::write(
        &sc,
        "duration_s = 2.0\n[[event]]\nt_s = 0.5\nsignal = \"pedal_pct\"\nvalue = 40.0\n",
    )
    .unwrap();
    let r = json_of(
        Command::new(exe("bench-server"))
            .args(["run", "--timing", "realtime", "--json", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(d.join("out")),
    );
    let t = &r["timing"];
    assert_eq!(t["mode"], "realtime");
    // Counts, not speed: executed steps plus skipped periods are exactly the run's periods.
    let steps = r["steps"].as_u64().unwrap();
    assert_eq!(steps + t["deadline_misses"].as_u64().unwrap(), 2000, "{t}");
    assert_eq!(t["samples_lost"], 0);
    let trace = bench_server::trace::Table::read_path(&d.join("out/trace.csv")).unwrap();
    assert_eq!(trace.rows() as u64, steps);
    for hop in ["wake_up", "plant_compute", "round_trip", "period_jitter"] {
        let c = r["latency"][hop]["count"].as_u64().unwrap();
        assert!(c > 0 && c <= steps, "{hop}: {c}");
        assert!(
            r["latency"][hop]["p50"].as_u64().unwrap()
                <= r["latency"][hop]["max"].as_u64().unwrap()
        );
    }
    assert!(t["degraded"].is_boolean());
}

#[test]
fn bench_reports_the_ipc_floor_and_the_lockstep_ratio() {
    let _serial = serial();
    // Counts and structure only: speed is measured by running the benchmark, not asserted here.
    let d = scratch("bench");
    let r = json_of(
        Command::new(exe("bench-server"))
            .args([
                "bench",
                "--json",
                "--round-trips",
                "2000",
                "--lockstep-seconds",
                "2",
                "--out",
            ])
            .arg(&d),
    );
    let hgrm = std::fs::read_to_string(d.join("ipc_rtt.hgrm")).unwrap();
    assert!(hgrm.contains("Total count    =         2000"), "{hgrm}");
    let ipc = &r["ipc"];
    assert_eq!(ipc["round_trips"], 2000);
    assert_eq!(ipc["rtt_ns"]["count"], 2000);
    let p = |k: &str| ipc["rtt_ns"][k].as_u64().unwrap();
    assert!(p("min") <= p("p50") && p("p50") <= p("p99") && p("p99") <= p("max") && p("min") > 0);
    assert!(ipc["round_trips_per_s"].as_f64().unwrap() > 0.0);
    let l = &r["lockstep"];
    assert_eq!(l["steps"], 2000.0);
    assert_eq!(l["samples_lost"], 0);
    assert!(l["ratio_to_ipc_floor"].as_f64().unwrap() > 0.0);
}

#[test]
fn realtime_plant_goes_to_zero_torque_when_the_controller_falls_silent() {
    use bench_server::shm::Link;
    use hil_samples::TorqueCommand;
    let _serial = serial();
    let d = scratch("safe-state");
    let id = run_id("safe");
    let plant = Command::new(exe("plant"))
        .args([
            "--run-id",
            &id,
            "--mode",
            "cs-series",
            "--timing",
            "realtime",
            "--safe-after",
            "20",
        ])
        .args(["--timeout-ms", "300", "--out"])
        .arg(&d)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // This test is the controller: 300 answers of 100 Nm, then silence.
    let link = Link::open(&id).unwrap();
    let mut ports = link.controller_ports().unwrap();
    link.wait_for_peer(false, Duration::from_secs(10)).unwrap();
    let mut answered = 0;
    while answered < 300 {
        if let Some(s) = ports.try_receive().unwrap() {
            ports
                .send(TorqueCommand {
                    k: s.k,
                    torque_nm: [0.0, 0.0, 100.0],
                    ..Default::default()
                })
                .unwrap();
            answered += 1;
        }
    }
    let out = plant.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("watchdog"), "{err}");
    let trace = bench_server::trace::Table::read_path(&d.join("trace.csv")).unwrap();
    let rem = trace.column("torque_req_rem_nm").unwrap();
    // Timing decides which early commands arrive in time (late ones are held), so the checks are
    // on structure: the controller's torque reached the plant, and once it fell silent the plant
    // held it for fewer than `safe_after` steps, then requested zero until the watchdog (300 steps
    // of silence) ended the run.
    let answered_rows = rem.iter().filter(|&&t| t == 100.0).count();
    assert!(
        answered_rows >= 10,
        "only {answered_rows} rows with the controller's torque"
    );
    let last_100 = rem.iter().rposition(|&t| t == 100.0).unwrap();
    assert!(
        rem[last_100 + 1..].iter().all(|&t| t == 0.0),
        "torque after the safe state"
    );
    let zeros_at_end = rem.len() - 1 - last_100;
    assert!(
        (300 - 20..=300).contains(&zeros_at_end),
        "{zeros_at_end} zero-torque steps at the end (300 silent steps minus at most 20 held)"
    );
}

#[test]
fn budgets_are_judged_and_an_enforced_failure_fails_the_run() {
    let _serial = serial();
    let d = scratch("budgets");
    let sc = d.join("s.toml");
    std::fs::write(
        &sc,
        "duration_s = 1.0\n[[event]]\nt_s = 0.2\nsignal = \"pedal_pct\"\nvalue = 40.0\n",
    )
    .unwrap();
    let run = |budget: Option<&str>| {
        let mut c = Command::new(exe("bench-server"));
        c.args(["run", "--timing", "realtime", "--json", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(d.join("out"));
        if let Some(text) = budget {
            let f = d.join("b.toml");
            std::fs::write(&f, text).unwrap();
            c.arg("--budgets").arg(f);
        }
        c.output().unwrap()
    };
    // Impossible: a round trip under 1 ns. Enforced because given on the command line.
    let out = run(Some(
        "[[budget]]\nname = \"round_trip_p50_ns\"\nlimit = 1\n",
    ));
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("enforced budgets failed: round_trip_p50_ns")
    );
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/report.json")).unwrap()).unwrap();
    assert_eq!(report["budgets"][0]["pass"], false);
    assert!(report["budgets"][0]["value"].as_f64().unwrap() > 1.0);
    // Generous: passes, exit 0.
    let out = run(Some(
        "[[budget]]\nname = \"samples_lost\"\nlimit = 0\n[[budget]]\nname = \"wake_up_max_ns\"\nlimit = 10000000000\n",
    ));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        r["budgets"]
            .as_array()
            .unwrap()
            .iter()
            .all(|b| b["pass"] == true),
        "{}",
        r["budgets"]
    );
    // Embedded defaults: enforced exactly where doctor says the host is real-time capable.
    let out = run(None);
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["budgets_enforced"], r["host"]["realtime_capable"]);
    assert_eq!(r["budgets"].as_array().unwrap().len(), 5);
    // A bad budget file names the key.
    let out = run(Some("[[budget]]\nname = \"rtt\"\nlimit = 1\n"));
    assert!(String::from_utf8_lossy(&out.stderr).contains("budget[0].name"));
}

#[test]
fn doctor_reports_the_host() {
    let r = json_of(Command::new(exe("bench-server")).args(["doctor", "--json"]));
    for k in [
        "kernel_release",
        "preempt_rt",
        "isolated_cpus",
        "clocksource",
        "cpus",
        "realtime_capable",
        "findings",
    ] {
        assert!(!r[k].is_null(), "{k} missing: {r}");
    }
    if r["preempt_rt"] == false {
        assert_eq!(r["realtime_capable"], false);
        assert!(
            r["findings"]
                .as_array()
                .unwrap()
                .iter()
                .any(|f| f.as_str().unwrap().contains("PREEMPT_RT"))
        );
    }
    assert!(r["cpus"].as_u64().unwrap() >= 1);
}
