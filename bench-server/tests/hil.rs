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
fn realtime_timing_is_refused_until_it_exists() {
    let _serial = serial();
    let out = Command::new(exe("bench-server"))
        .args(["run", "--timing", "realtime"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not implemented yet"));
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
