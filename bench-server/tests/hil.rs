//! The HIL runtime: `plant`, `controller` and `recorder` processes over iceoryx2, in lockstep and
//! realtime timing. Counts and correctness only, never wall-clock speed.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

mod common;
use common::{child, exe, find_process, json_of, scratch, serial, stall, summary, write_plan};
use hil_runtime::plan::{OverrunPolicy, Timing};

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
            assert_eq!(run["timing"]["samples_lost"]["total"], 0);
            assert_eq!(run["timing"]["steps"], 9000);
            assert_eq!(run["timing"]["rows"], 9001);
            assert_eq!(run["trace_complete"], true);
            assert_eq!(run["tip_in"], sim["tip_in"]);
            let a = std::fs::read(d.join("run/latest/trace.csv")).unwrap();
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
            .args([
                "run", "--timing", "lockstep", "--json", "--mode", mode, "--out",
            ])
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
    use hil_runtime::shm::Link;
    use hil_samples::{FLAG_END, TorqueCommand};
    let d = scratch("watchdog");
    let (plan, pp) = write_plan(&d, |a| a.timeout_ms = 300);
    let id = plan.run_id.clone();
    let rec = child("recorder", &pp).spawn().unwrap();
    let plant = child("plant", &pp)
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
    assert!(rec.wait_with_output().unwrap().status.success());
    let r = summary(&d, "recorder");
    let trace = hil_runtime::trace::Table::read_path(&d.join("trace.csv")).unwrap();
    assert_eq!(trace.rows(), 500, "the trace holds every completed step");
    assert_eq!(r["rows"], 500);
    assert_eq!(r["aborted"], true, "{r}");
    assert_eq!(r["complete"], false);
    assert_eq!(r["rows_lost"], 0);
    let p = summary(&d, "plant");
    assert!(p["error"].as_str().unwrap().contains("watchdog"), "{p}");
    assert_eq!(ports.lost(), 0);
}

#[test]
fn a_run_starts_cleanly_after_a_killed_one_left_its_resources() {
    let _serial = serial();
    let d = scratch("stale");
    let (_plan, pp) = write_plan(&d, |_| {});
    // A controller that dies hard (SIGKILL) with its node and services still registered.
    let mut dead = child("controller", &pp)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    dead.kill().unwrap();
    dead.wait().unwrap();
    // The same run id again: the dead node is cleaned up (Link::open and iceoryx2 itself) and the
    // run is normal.
    let ctl = child("controller", &pp).spawn().unwrap();
    let rec = child("recorder", &pp).spawn().unwrap();
    assert!(child("plant", &pp).status().unwrap().success());
    let plant = summary(&d, "plant");
    let status = ctl.wait_with_output().unwrap().status;
    assert!(status.success());
    assert!(rec.wait_with_output().unwrap().status.success());
    assert_eq!(plant["commands_lost"], 0);
    let summary = summary(&d, "recorder");
    let sim = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--mode", "cs-series", "--out"])
            .arg(d.join("sim")),
    );
    assert_eq!(summary["trace_sha256"], sim["trace_sha256"]);
    assert_eq!(summary["rows_lost"], 0);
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
    let r = common::realtime_report(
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
    assert_eq!(t["samples_lost"]["total"], 0);
    let trace = hil_runtime::trace::Table::read_path(&d.join("out/latest/trace.csv")).unwrap();
    assert_eq!(trace.rows() as u64, steps);
    assert_eq!(r["trace_complete"], true);
    for hop in [
        "wake_up",
        "period_jitter",
        "plant_to_controller",
        "controller_compute",
        "controller_to_plant",
        "round_trip",
        "plant_compute",
    ] {
        let p = &r["latency"][hop];
        let c = p["count"].as_u64().unwrap();
        assert!(c > 0 && c <= steps, "{hop}: {c}");
        let g = |k: &str| p[k].as_u64().unwrap();
        assert!(g("min") <= g("p50") && g("p50") <= g("p99") && g("p99") <= g("max"));
        // Both standard files, and the .hgrm's total is the hop's count.
        let hgrm =
            std::fs::read_to_string(d.join(format!("out/latest/latency/{hop}.hgrm"))).unwrap();
        assert!(
            hgrm.contains(&format!("Total count    = {c:>12}")),
            "{hop}: {hgrm}"
        );
        let hlog =
            std::fs::read_to_string(d.join(format!("out/latest/latency/{hop}.hlog"))).unwrap();
        assert!(hlog.contains(&format!("Tag={hop},")), "{hop}");
    }
    assert!(d.join("out/latest/latency.png").is_file());
    // The overrun log: one line per logged event, its count in the report.
    let log = std::fs::read_to_string(d.join("out/latest/overruns.csv")).unwrap();
    assert!(log.starts_with("k,t_s,kind,late_ns,periods_skipped,stage\n"));
    let events = log.lines().count() - 1;
    let late = log.lines().filter(|l| l.contains(",late-command,")).count() as u64;
    assert_eq!(late, t["late_commands"].as_u64().unwrap());
    assert_eq!(events as u64, late + t["overruns"].as_u64().unwrap());
    assert!(t["degraded"].is_boolean());
    // The loops' own code allocates nothing in steady state (iceoryx2's loans are counted apart).
    for who in ["plant", "controller"] {
        let s = &r["memory"][who]["steady_state"];
        assert_eq!(s["own_allocations_per_step"], 0.0, "{who}: {s}");
        assert!(r["memory"][who]["peak_rss_kib"].as_u64().unwrap() > 0);
    }
}

/// Spawns recorder, controller and plant of a 2 s realtime run by hand (the test needs the
/// plant's pid); returns (plant, controller, recorder).
fn realtime_trio(
    d: &Path,
    f: impl FnOnce(&mut bench_server::hil::PlanArgs),
) -> (
    std::process::Child,
    std::process::Child,
    std::process::Child,
) {
    let (_plan, pp) = write_plan(d, |a| {
        a.timing = Timing::Realtime;
        a.duration_s = Some(2.0);
        f(a);
    });
    let rec = child("recorder", &pp).spawn().unwrap();
    let ctl = child("controller", &pp)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let plant = child("plant", &pp)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (plant, ctl, rec)
}

#[test]
fn overrun_policies_skip_catch_up_and_halt() {
    let _serial = serial();
    for policy in ["skip", "catch-up", "halt:1"] {
        let d = scratch(&format!("overrun-{}", policy.replace(':', "-")));
        let (plant, ctl, rec) =
            realtime_trio(&d, |a| a.overrun = policy.parse::<OverrunPolicy>().unwrap());
        stall(plant.id(), 40);
        let out = plant.wait_with_output().unwrap();
        let _ = ctl.wait_with_output();
        let _ = rec.wait_with_output();
        let r = summary(&d, "recorder");
        let p = summary(&d, "plant");
        let t = &p["timing"];
        let log = std::fs::read_to_string(d.join("overruns.csv")).unwrap();
        let misses: Vec<&str> = log
            .lines()
            .filter(|l| l.contains(",deadline-miss,"))
            .collect();
        assert!(
            !misses.is_empty(),
            "{policy}: no overrun logged after a 40 ms stall\n{log}"
        );
        assert_eq!(
            misses.len() as u64,
            t["overruns"].as_u64().unwrap(),
            "{policy}"
        );
        let rows = p["rows"].as_u64().unwrap();
        assert_eq!(r["rows"].as_u64().unwrap(), rows, "{policy}: recorder rows");
        assert_eq!(r["rows_lost"], 0);
        match policy {
            "skip" => {
                // A 40 ms stall skips about 40 periods; executed + skipped = all periods.
                assert!(out.status.success());
                let skipped = t["deadline_misses"].as_u64().unwrap();
                assert!(skipped >= 30, "{skipped} skipped");
                assert_eq!(rows + skipped, 2000);
                assert_eq!(r["complete"], true);
            }
            "catch-up" => {
                // Every period is executed, the late ones back to back.
                assert!(out.status.success());
                assert_eq!(rows, 2000);
                // One 40 ms stall is one overrun event however many late periods follow it.
                let dm = t["deadline_misses"].as_u64().unwrap();
                let ov = t["overruns"].as_u64().unwrap();
                assert!(dm >= 10 && ov < dm, "{t}");
                assert!(misses.iter().all(|l| l.ends_with(",0,wake-up")
                    || l.ends_with(",0,controller")
                    || l.ends_with(",0,plant-compute")));
            }
            _ => {
                // The first overrun ends the run with an error naming the step and the stage.
                assert!(!out.status.success());
                let err = String::from_utf8_lossy(&out.stderr);
                assert!(
                    err.contains("overrun policy halt:1") && err.contains("stage"),
                    "{err}"
                );
                assert_eq!(misses.len(), 1);
                assert_eq!(r["aborted"], true);
                assert!(rows < 2000);
            }
        }
    }
}

#[test]
fn sigterm_stops_a_run_cleanly_with_files_flushed() {
    let _serial = serial();
    let d = scratch("sigterm");
    let child = Command::new(exe("bench-server"))
        .args([
            "run",
            "--timing",
            "realtime",
            "--duration",
            "60",
            "--json",
            "--out",
        ])
        .arg(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the run is under way (the recorder flushes every 64 KiB).
    let start = std::time::Instant::now();
    while std::fs::metadata(d.join("latest/trace.csv")).map_or(0, |m| m.len()) < 100_000 {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the run did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    let out = child.wait_with_output().unwrap();
    assert!(
        start.elapsed() < Duration::from_secs(50),
        "did not stop on SIGTERM"
    );
    assert_eq!(
        out.status.code(),
        Some(4),
        "an interrupted run is not a success"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("interrupted"), "{err}");
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("latest/report.json")).unwrap())
            .unwrap();
    assert_eq!(r["interrupted"], true);
    // The trace on disk is whole: every executed step, and the recorder saw the plant's end.
    let trace = hil_runtime::trace::Table::read_path(&d.join("latest/trace.csv")).unwrap();
    let rows = r["timing"]["rows"].as_u64().unwrap();
    assert_eq!(trace.rows() as u64, rows);
    assert!(rows > 100 && rows < 60_000);
    assert_eq!(r["trace_complete"], true);
    assert_eq!(r["timing"]["samples_lost"]["total"], 0);
    assert!(d.join("latest/latency/wake_up.hgrm").is_file());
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
                "ipc",
                "lockstep",
                "realtime",
                "memory",
                "--json",
                "--round-trips",
                "2000",
                "--lockstep-seconds",
                "2",
                "--realtime-seconds",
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
    assert_eq!(l["steps"], 2000);
    assert_eq!(l["samples_lost"]["total"], 0);
    assert!(l["ratio_to_ipc_floor"].as_f64().unwrap() > 0.0);
    let rt = &r["realtime"];
    assert_eq!(rt["samples_lost"]["total"], 0);
    let steps = rt["steps"].as_u64().unwrap();
    assert_eq!(steps + rt["deadline_misses"].as_u64().unwrap(), 2000);
    assert!(rt["latency_ns"]["wake_up"]["count"].as_u64().unwrap() > 0);
    // cyclictest beside it where installed (tests/run.sh installs rt-tests when it can).
    match rt["cyclictest"].get("wake_up_ns").filter(|c| !c.is_null()) {
        Some(c) => {
            assert!(c["count"].as_u64().unwrap() >= 1900, "{c}");
            assert!(rt["wake_up_p99_ratio_to_cyclictest"].as_f64().unwrap() > 0.0);
        }
        None => assert!(
            rt["cyclictest"]["error"]
                .as_str()
                .unwrap()
                .contains("cyclictest"),
            "{rt}"
        ),
    }
    let m = &r["memory"];
    for who in ["plant", "controller", "recorder"] {
        assert!(
            m[format!("peak_rss_kib_{who}")].as_u64().unwrap() > 0,
            "{who}"
        );
    }
    for who in ["plant", "controller"] {
        let s = &m[format!("steady_state_{who}")];
        assert_eq!(s["own_allocations_per_step"], 0.0, "{who}: {s}");
    }
}

#[test]
fn realtime_plant_goes_to_zero_torque_when_the_controller_falls_silent() {
    use hil_runtime::shm::Link;
    use hil_samples::TorqueCommand;
    let _serial = serial();
    let d = scratch("safe-state");
    let (plan, pp) = write_plan(&d, |a| {
        a.timing = Timing::Realtime;
        a.safe_after_steps = 20;
        a.timeout_ms = 300;
    });
    let id = plan.run_id.clone();
    let rec = child("recorder", &pp).spawn().unwrap();
    let plant = child("plant", &pp)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // This test is the controller: 300 answers of 100 Nm, then silence. It answers from a
    // thread set up as the controller process sets itself up (its core, SCHED_FIFO at its
    // priority where permitted): a test thread at normal priority, sharing a core with other
    // tests' work, misses every 0.5 ms answer time of a loaded 2-core machine (seen in CI: 0 of
    // 300 on time), and the run then never had the torque this test follows down.
    let core = plan.cores.controller;
    let answerer = std::thread::spawn(move || {
        if let Some(c) = core {
            hil_runtime::rt::pin_to_core(c);
        }
        let fifo = hil_runtime::rt::set_fifo(hil_runtime::plan::CONTROLLER_PRIORITY);
        let link = Link::open(&id).unwrap();
        let mut ports = link.controller_ports().unwrap();
        link.wait_for_peer(false, Duration::from_secs(10)).unwrap();
        // Bounded: a plant that died early must not leave a real-time thread spinning.
        let until = std::time::Instant::now() + Duration::from_secs(20);
        let mut answered = 0;
        while answered < 300 && std::time::Instant::now() < until {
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
        (answered, fifo)
    });
    let (answered, fifo) = answerer.join().unwrap();
    assert_eq!(answered, 300, "the plant stopped sending states");
    let out = plant.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("watchdog"), "{err}");
    let _ = rec.wait_with_output();
    let trace = hil_runtime::trace::Table::read_path(&d.join("trace.csv")).unwrap();
    let rem = trace.column("torque_req_rem_nm").unwrap();
    // Timing decides which early commands arrive in time (late ones are held), so the checks are
    // on structure: the controller's torque reached the plant, and once it fell silent the plant
    // held it for fewer than `safe_after` steps, then requested zero until the watchdog (300 steps
    // of silence) ended the run.
    let answered_rows = rem.iter().filter(|&&t| t == 100.0).count();
    assert!(
        answered_rows >= 10,
        "only {answered_rows} rows with the controller's torque (SCHED_FIFO: {fifo:?})"
    );
    // Then down to zero at the ramp's rate (5 Nm per step: 20 steps), and zero to the end.
    let last_100 = rem.iter().rposition(|&t| t == 100.0).unwrap();
    let down = &rem[last_100..];
    for w in down.windows(2) {
        assert!(w[1] <= w[0] && w[0] - w[1] <= 5.0 + 1e-9, "{w:?}");
    }
    let first_zero = down.iter().position(|&t| t == 0.0).unwrap();
    assert_eq!(first_zero, 20, "100 Nm to zero at 5 Nm per step");
    assert!(
        down[first_zero..].iter().all(|&t| t == 0.0),
        "torque after the safe state"
    );
    let zeros_at_end = down.len() - first_zero;
    assert!(
        (300 - 40..=300 - 20).contains(&zeros_at_end),
        "{zeros_at_end} zero-torque steps at the end (300 silent steps minus at most 20 held, minus 20 ramping down)"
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
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("failed its budgets") && err.contains("round_trip_p50_ns = "),
        "{err}"
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    common::assert_verdict_matches_counters(&r);
    // Recorded whole and only its timing failed: exit 3 (4 would mean the data is invalid).
    assert_eq!(out.status.code(), Some(3), "{err}");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/latest/report.json")).unwrap())
            .unwrap();
    assert_eq!(report["budgets"][0]["pass"], false);
    assert!(report["budgets"][0]["value"].as_f64().unwrap() > 1.0);
    // Generous: passes, exit 0.
    let out = run(Some(
        "[[budget]]\nname = \"samples_lost\"\nlimit = 0\n[[budget]]\nname = \"wake_up_max_ns\"\nlimit = 10000000000\n",
    ));
    let r = common::realtime_report_of(out);
    let budgets = r["budgets"].as_array().unwrap();
    assert!(
        budgets[..2].iter().all(|b| b["pass"] == true),
        "the file's budgets pass: {}",
        r["budgets"]
    );
    // The limits every run is held to follow the file's.
    let names: Vec<&str> = budgets
        .iter()
        .map(|b| b["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "samples_lost",
            "wake_up_max_ns",
            "late_commands_pct",
            "safe_state_steps",
            "can_frames_dropped"
        ]
    );
    // Embedded defaults: enforced exactly where doctor says the host is real-time capable.
    let out = run(None);
    let r = common::realtime_report_of(out);
    assert_eq!(r["budgets_enforced"], r["host"]["realtime_capable"]);
    let b = r["budgets"].as_array().unwrap();
    // 4 PREEMPT_RT defaults, then the 3 limits of every host.
    assert_eq!(b.len(), 7);
    for x in &b[..4] {
        assert_eq!(x["enforced"], r["host"]["realtime_capable"], "{x}");
    }
    for x in &b[4..] {
        assert_eq!(x["enforced"], true, "enforced on every host: {x}");
    }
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

/// Starts a 30 s realtime run into `d`, waits until it is past the tip-in (the trace holds more
/// than a second), returns it.
fn run_under_way(d: &Path) -> std::process::Child {
    let run = Command::new(exe("bench-server"))
        .args([
            "run",
            "--timing",
            "realtime",
            "--duration",
            "30",
            "--json",
            "--out",
        ])
        .arg(d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    // A row is about 400 bytes; the recorder writes 64 KiB at a time.
    while std::fs::metadata(d.join("latest/trace.csv")).map_or(0, |m| m.len()) < 800_000 {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the run did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    run
}

fn kill9(pid: u32) {
    assert!(
        Command::new("kill")
            .args(["-KILL", &pid.to_string()])
            .status()
            .unwrap()
            .success()
    );
}

#[test]
fn a_killed_controller_or_recorder_fails_the_run_at_once_naming_it() {
    let _serial = serial();
    for who in ["controller", "recorder", "plant"] {
        let d = scratch(&format!("kill-{who}"));
        let run = run_under_way(&d);
        let pid = find_process(who, &d.display().to_string()).expect("the process runs");
        let killed = std::time::Instant::now();
        kill9(pid);
        let out = run.wait_with_output().unwrap();
        // Detected and stopped long before any watchdog (2 s) or timeout (10-15 s) would.
        let took = killed.elapsed();
        assert!(
            took < Duration::from_secs(2),
            "{who}: the run ended {took:?} after the kill"
        );
        assert_eq!(
            out.status.code(),
            Some(4),
            "{who}: a run with a dead process is invalid"
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            (err.contains(&format!("the {who} process failed"))
                || err.contains(&format!("the {who} process died")))
                && err.contains("signal 9"),
            "{who}: {err}"
        );
        let r: Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("latest/report.json")).unwrap())
                .unwrap();
        common::assert_verdict_matches_counters(&r);
        let failures = r["failures"].as_array().unwrap();
        assert!(
            failures.iter().any(|f| f.as_str().unwrap().contains(who)),
            "{who}: {failures:?}"
        );
        // No process of the run is left.
        std::thread::sleep(Duration::from_millis(300));
        for p in ["plant", "controller", "recorder"] {
            assert!(
                find_process(p, &d.display().to_string()).is_none(),
                "{who}: {p} still runs"
            );
        }
        // The trace on disk: whole rows only, as far as the dead recorder got (or every
        // executed step, when the controller died).
        let text = std::fs::read_to_string(d.join("latest/trace.csv")).unwrap();
        assert!(text.ends_with('\n'), "{who}: a partial row");
        let trace = hil_runtime::trace::Table::parse(&text, "trace.csv").unwrap();
        assert!(trace.rows() > 1000, "{who}: {} rows", trace.rows());
        if who == "controller" {
            assert_eq!(trace.rows() as u64, r["timing"]["rows"].as_u64().unwrap());
        }
        if who == "recorder" {
            // Flushed every 100 ms: at most a few hundred rows (at 1 kHz) short of the plant's.
            let plant = summary(&d.join("latest"), "plant");
            let sent = plant["rows_sent"].as_u64().unwrap();
            assert!(
                sent - (trace.rows() as u64) < 400,
                "{} rows on disk of {sent} sent",
                trace.rows()
            );
        }
    }
}

#[test]
fn children_die_with_a_killed_bench_server() {
    let _serial = serial();
    let d = scratch("kill-supervisor");
    let run = run_under_way(&d);
    let dir = d.display().to_string();
    for p in ["plant", "controller", "recorder"] {
        assert!(find_process(p, &dir).is_some(), "{p} runs");
    }
    kill9(run.id());
    let _ = run.wait_with_output();
    std::thread::sleep(Duration::from_secs(1));
    for p in ["plant", "controller", "recorder"] {
        assert!(
            find_process(p, &dir).is_none(),
            "{p} outlived its supervisor by 1 s"
        );
    }
}
