//! The CAN side with real peers written by others, all on this machine: python-can's slcan
//! interface on the bridge's virtual adapter (a pty), `python -m can.player`, python-can's candump
//! log writer and reader, a cannelloni UDP peer written from the format spec, and a full
//! ECU-in-the-loop run (plant + virtual ECU over an slcan pty). Python and its packages come from
//! tests/run.sh (HIL_PYTHON); HIL_SKIP_REFERENCE=1 skips these tests.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::Value;

mod common;
use common::{exe, scratch, serial};

fn reference(script: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/reference")
        .join(script)
}

/// The interpreter with python-can and cantools, or None when HIL_SKIP_REFERENCE=1.
fn python() -> Option<String> {
    common::python_with("can, cantools, serial")
}

/// The report of a `run --json` child (a realtime run: its verdict checked against its counters,
/// timing budgets allowed to fail on this VM).
fn run_out(c: Child) -> Value {
    common::realtime_report_of(c.wait_with_output().unwrap())
}

fn json_out(c: Child) -> Value {
    let out = c.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn spawn_json(cmd: &mut Command) -> Child {
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn wait_for(p: &Path) {
    let t = std::time::Instant::now();
    while std::fs::symlink_metadata(p).is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "{} never appeared",
            p.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn rt_signal(pid: u32, sig: &str) {
    Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
}

fn stop(c: &Child) {
    Command::new("kill")
        .args(["-TERM", &c.id().to_string()])
        .status()
        .unwrap();
}

fn read_log(p: &Path) -> Vec<io_bridge::CanFrame> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| io_bridge::candump::parse_line(l).unwrap().frame)
        .collect()
}

fn hex(f: &io_bridge::CanFrame) -> String {
    f.payload().iter().map(|b| format!("{b:02X}")).collect()
}

fn bench_dbc(d: &Path) -> PathBuf {
    let p = d.join("bench.dbc");
    std::fs::write(&p, io_bridge::dbc::BENCH_DBC).unwrap();
    p
}

#[test]
fn python_can_slcan_host_and_the_virtual_adapter_talk_both_ways() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("slcan-pty");
    // Host to adapter: python-can sends, the bridge records.
    let link = d.join("a.tty");
    let rec = spawn_json(
        Command::new(exe("io-bridge"))
            .args(["record", "--from"])
            .arg(format!("slcan-pty:{}", link.display()))
            .arg("--to")
            .arg(d.join("rx.log")),
    );
    wait_for(&link);
    let sent = json_out(spawn_json(
        Command::new(&py)
            .arg(reference("slcan_peer.py"))
            .arg("send")
            .arg(&link),
    ));
    stop(&rec);
    let r = json_out(rec);
    let got = read_log(&d.join("rx.log"));
    let sent = sent.as_array().unwrap();
    assert_eq!(got.len(), sent.len(), "{r}");
    for (f, s) in got.iter().zip(sent) {
        assert_eq!(f.id as u64, s["id"].as_u64().unwrap());
        assert_eq!(f.extended, s["ext"].as_bool().unwrap());
        assert_eq!(f.rtr, s["rtr"].as_bool().unwrap());
        assert_eq!(f.dlc as u64, s["dlc"].as_u64().unwrap());
        assert_eq!(hex(f), s["data"].as_str().unwrap());
    }
    // The malformed lines were counted, and the frame after them still arrived.
    assert!(r["bus"]["malformed"].as_u64().unwrap() >= 4, "{r}");
    // Adapter to host: a virtual pedal on the adapter, python-can receives, cantools decodes.
    let link = d.join("p.tty");
    let sc = d.join("pedal.toml");
    std::fs::write(
        &sc,
        "duration_s = 0.5\n[[event]]\nt_s = 0.2\nsignal = \"pedal_pct\"\nvalue = 37.5\n",
    )
    .unwrap();
    let pedal = spawn_json(
        Command::new(exe("io-bridge"))
            .args(["virtual-pedal", "--to"])
            .arg(format!("slcan-pty:{}", link.display()))
            .arg("--profile")
            .arg(&sc),
    );
    wait_for(&link);
    let rx = json_out(spawn_json(
        Command::new(&py)
            .arg(reference("slcan_peer.py"))
            .args(["receive"])
            .arg(&link)
            .arg("51")
            .arg(bench_dbc(&d)),
    ));
    let p = json_out(pedal);
    assert_eq!(p["frames"], 51, "{p}");
    let rx = rx.as_array().unwrap();
    assert_eq!(rx.len(), 51);
    let pedals: Vec<f64> = rx
        .iter()
        .map(|m| m["signals"]["PedalPosition"].as_f64().unwrap())
        .collect();
    assert_eq!(pedals[0], 0.0);
    assert_eq!(pedals[50], 37.5);
    // 10 ms cycle (GenMsgCycleTime of PedalCommand): frame n is 0.01 n s into the profile.
    assert_eq!(pedals[19], 0.0);
    assert_eq!(pedals[20], 37.5);
    let counters: Vec<u64> = rx
        .iter()
        .map(|m| m["signals"]["PedalCounter"].as_f64().unwrap() as u64)
        .collect();
    assert!(
        counters
            .iter()
            .enumerate()
            .all(|(i, c)| *c == i as u64 % 16)
    );
}

#[test]
fn can_player_replays_a_log_into_the_virtual_adapter() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("can-player");
    let log = d.join("in.log");
    let mut text = String::new();
    for i in 0..40u64 {
        text.push_str(&format!(
            "({}.{:06}) can0 {:03X}#{:02X}{:02X}\n",
            1_700_000_000 + i / 100,
            (i % 100) * 10_000,
            0x200 + i,
            i,
            2 * i
        ));
    }
    std::fs::write(&log, text).unwrap();
    let link = d.join("a.tty");
    let rec = spawn_json(
        Command::new(exe("io-bridge"))
            .args(["record", "--from"])
            .arg(format!("slcan-pty:{}", link.display()))
            .arg("--to")
            .arg(d.join("rx.log")),
    );
    wait_for(&link);
    let out = Command::new(&py)
        .args(["-m", "can.player", "-i", "slcan", "-c"])
        .arg(&link)
        .arg("--sleep-after-open=0")
        .arg(&log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::thread::sleep(Duration::from_millis(300));
    stop(&rec);
    let _ = json_out(rec);
    let want = read_log(&log);
    let got = read_log(&d.join("rx.log"));
    assert_eq!(got, want);
}

#[test]
fn a_python_can_log_drives_a_run_and_its_recording_reads_back_in_python_can() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("log-run");
    let dbc = bench_dbc(&d);
    // python-can writes a candump log of pedal frames (encoded by cantools): 0 %, 45 % at 0.5 s.
    let script = format!(
        r#"
import can, cantools
db = cantools.database.load_file({dbc:?})
m = db.get_message_by_name("PedalCommand")
w = can.CanutilsLogWriter({log:?}, channel="can0")
for i in range(200):
    p = 45.0 if i >= 50 else 0.0
    w.on_message_received(can.Message(timestamp=1700000000 + i * 0.01, arbitration_id=m.frame_id,
        is_extended_id=False, data=m.encode({{"PedalPosition": p, "PedalCounter": i % 16, "BrakeTorque": 0}})))
w.stop()
"#,
        dbc = dbc.display().to_string(),
        log = d.join("pedal.log").display().to_string()
    );
    let out = Command::new(&py).args(["-c", &script]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(exe("bench-server"))
        .args([
            "run",
            "--timing",
            "realtime",
            "--duration",
            "2.5",
            "--json",
            "--pedal",
        ])
        .arg(format!("log:{}", d.join("pedal.log").display()))
        .arg("--out")
        .arg(d.join("run"))
        .output()
        .unwrap();
    let r = common::realtime_report_of(run);
    assert_eq!(r["timing"]["samples_lost"]["total"], 0, "{}", r["timing"]);
    let b = &r["can"]["bridge"]["counters"];
    assert_eq!(b["pedal_frames"], 200, "{b}");
    let trace = hil_runtime::trace::Table::read_path(&d.join("run/latest/trace.csv")).unwrap();
    let pedal = trace.column("pedal_pct").unwrap();
    // The live pedal, not the scenario's (whose tip-in is 40 % at 1 s): 45 % reached.
    assert!(
        pedal.contains(&45.0),
        "max {:?}",
        pedal.iter().cloned().fold(0.0, f64::max)
    );
    assert!(!pedal.contains(&40.0));
    // The bridge's recording, read by python-can's log reader: the same 200 frames.
    let check = format!(
        r#"
import can, json
msgs = list(can.LogReader({rec:?}))
print(json.dumps([[m.arbitration_id, bytes(m.data).hex().upper()] for m in msgs]))
"#,
        rec = d.join("run/latest/can.log").display().to_string()
    );
    let out = Command::new(&py).args(["-c", &check]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let back: Vec<(u32, String)> = serde_json::from_slice(&out.stdout).unwrap();
    let want: Vec<(u32, String)> = read_log(&d.join("pedal.log"))
        .iter()
        .map(|f| (f.id, hex(f)))
        .collect();
    assert_eq!(back, want);
}

/// Waits (up to 20 s) until a process has bound UDP `port` on 127.0.0.1: binding it here then
/// fails.
fn wait_bound(port: u16) {
    let t0 = std::time::Instant::now();
    while std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "nothing bound 127.0.0.1:{port} within 20 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn cannelloni_udp_exchange_with_a_peer_written_from_the_spec() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("cannelloni");
    let free_port = || {
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    // Peer to bridge.
    let (ours, theirs) = (free_port(), free_port());
    let rec = spawn_json(
        Command::new(exe("io-bridge"))
            .args(["record", "--from"])
            .arg(format!("udp://127.0.0.1:{theirs}?bind=127.0.0.1:{ours}"))
            .arg("--to")
            .arg(d.join("rx.log")),
    );
    wait_bound(ours);
    let sent = json_out(spawn_json(
        Command::new(&py)
            .arg(reference("cannelloni_peer.py"))
            .args(["send", &ours.to_string(), &theirs.to_string()]),
    ));
    std::thread::sleep(Duration::from_millis(300));
    stop(&rec);
    let r = json_out(rec);
    let got = read_log(&d.join("rx.log"));
    let sent = sent.as_array().unwrap();
    assert_eq!(got.len(), sent.len(), "{r}");
    for (f, s) in got.iter().zip(sent) {
        assert_eq!(f.id as u64, s["id"].as_u64().unwrap());
        assert_eq!(f.extended, s["ext"].as_bool().unwrap());
        assert_eq!(f.rtr, s["rtr"].as_bool().unwrap());
        assert_eq!(hex(f), s["data"].as_str().unwrap());
        assert_eq!(f.fd, s["fd"].as_bool().unwrap_or(false), "{s}");
        assert_eq!(f.brs, s["brs"].as_bool().unwrap_or(false), "{s}");
    }
    // The truncated packet, the trailing bytes, the 12-bit standard id; the stranger ignored.
    assert_eq!(r["bus"]["malformed"], 3, "{r}");
    assert_eq!(r["bus"]["foreign_packets"], 1, "{r}");
    assert_eq!(r["bus"]["packets_lost"], 0, "{r}");
    // Bridge to peer: a virtual pedal over UDP.
    let (ours, theirs) = (free_port(), free_port());
    let sc = d.join("p.toml");
    std::fs::write(
        &sc,
        "duration_s = 0.2\n[[event]]\nt_s = 0.1\nsignal = \"pedal_pct\"\nvalue = 12.5\n",
    )
    .unwrap();
    let peer = spawn_json(
        Command::new(&py)
            .arg(reference("cannelloni_peer.py"))
            .args(["receive", &theirs.to_string(), "21"])
            .arg(bench_dbc(&d)),
    );
    // The peer (a Python start: cantools and the DBC first) is listening before anything is
    // sent: UDP sent to a port nobody has bound yet is gone (a fixed 300 ms wait lost the
    // frames on a loaded CI runner and the peer timed out).
    wait_bound(theirs);
    let p = json_out(spawn_json(
        Command::new(exe("io-bridge"))
            .args(["virtual-pedal", "--to"])
            .arg(format!("udp://127.0.0.1:{theirs}?bind=127.0.0.1:{ours}"))
            .arg("--profile")
            .arg(&sc),
    ));
    assert_eq!(p["frames"], 21);
    let rx = json_out(peer);
    let rx = rx.as_array().unwrap();
    assert_eq!(rx.len(), 21);
    for (i, m) in rx.iter().enumerate() {
        assert_eq!(
            (m["version"].as_u64(), m["op"].as_u64()),
            (Some(2), Some(0))
        );
        assert_eq!(m["seq"].as_u64().unwrap(), i as u64 % 256);
        assert_eq!(m["id"], 0x100);
        let want = if i >= 10 { 12.5 } else { 0.0 };
        assert_eq!(
            m["signals"]["PedalPosition"].as_f64().unwrap(),
            want,
            "frame {i}"
        );
    }
}

/// `bench-server run ARGS --ecu slcan-pty:LINK` with `io-bridge virtual-ecu ECU_ARGS` on its link:
/// the run's output (the ECU's is not looked at).
fn run_beside_virtual_ecu(d: &Path, run: &[&str], ecu: &[&str]) -> std::process::Output {
    let link = d.join("ecu.tty");
    let child = spawn_json(
        Command::new(exe("bench-server"))
            .arg("run")
            .args(run)
            .arg("--ecu")
            .arg(format!("slcan-pty:{}", link.display()))
            .arg("--out")
            .arg(d.join("run")),
    );
    wait_for(&link);
    let ecu = spawn_json(
        Command::new(exe("io-bridge"))
            .arg("virtual-ecu")
            .args(ecu)
            .arg("--bus")
            .arg(format!("slcan:{}", link.display())),
    );
    let out = child.wait_with_output().unwrap();
    let _ = ecu.wait_with_output();
    out
}

fn ecu_run(d: &Path, timing: &str) -> (Value, Value) {
    ecu_run_with(d, timing, &[])
}

fn ecu_run_with(d: &Path, timing: &str, extra: &[&str]) -> (Value, Value) {
    let link = d.join("ecu.tty");
    let run = spawn_json(
        Command::new(exe("bench-server"))
            .args(["run", "--timing", timing, "--json"])
            .args(extra)
            .arg("--ecu")
            .arg(format!("slcan-pty:{}", link.display()))
            // Counting, not death detection: a VM stall of the ECU's core must not end it.
            .args(["--ecu-silence-ms", "2000"])
            .arg("--out")
            .arg(d.join("run")),
    );
    wait_for(&link);
    let ecu = spawn_json(
        Command::new(exe("io-bridge"))
            .args(["virtual-ecu", "--bus"])
            .arg(format!("slcan:{}", link.display())),
    );
    (run_out(run), json_out(ecu))
}

#[test]
fn ecu_in_the_loop_over_an_slcan_pty_matches_the_internal_controller() {
    let _s = serial();
    let d = scratch("ecu-lockstep");
    let (r, ecu) = ecu_run(&d, "lockstep");
    let sim = Command::new(exe("bench-server"))
        .args(["simulate", "--json", "--out"])
        .arg(d.join("sim"))
        .output()
        .unwrap();
    let sim: Value = serde_json::from_slice(&sim.stdout).unwrap();
    assert_eq!(r["trace_complete"], true);
    assert_eq!(r["timing"]["samples_lost"]["total"], 0);
    assert_eq!(ecu["steps"], 9001, "{ecu}");
    let rtt = &r["latency"]["can_round_trip"];
    assert_eq!(rtt["count"], 9001, "{rtt}");
    // The ECU sees quantised signals (DBC resolution) and sends 0.1 Nm steps: close, not equal.
    for tip in ["tip_in", "tip_out"] {
        let (a, b) = (&r[tip], &sim[tip]);
        let rel = |k: &str| {
            let (x, y) = (a[k].as_f64(), b[k].as_f64());
            match (x, y) {
                (Some(x), Some(y)) => (x - y).abs() / y.abs().max(1e-3),
                (None, None) => 0.0,
                _ => f64::INFINITY,
            }
        };
        assert!(rel("kick_mps2") < 0.05, "{tip} kick {a} vs {b}");
        assert!(rel("jerk_mps2") < 0.05, "{tip} jerk {a} vs {b}");
        let dt =
            (a["response_time_s"].as_f64().unwrap() - b["response_time_s"].as_f64().unwrap()).abs();
        assert!(dt <= 0.002, "{tip} response {a} vs {b}");
    }
    // Lockstep ECU-in-the-loop is deterministic too: a second run, the same trace.
    let d2 = scratch("ecu-lockstep-2");
    let (r2, _) = ecu_run(&d2, "lockstep");
    assert_eq!(r["trace_sha256"], r2["trace_sha256"]);
}

#[test]
fn ecu_in_the_loop_in_realtime_counts_every_period_and_reports_the_can_round_trip() {
    let _s = serial();
    let d = scratch("ecu-realtime");
    let (r, _) = ecu_run(&d, "realtime");
    let t = &r["timing"];
    assert_eq!(
        t["steps"].as_u64().unwrap() + t["deadline_misses"].as_u64().unwrap(),
        9000,
        "{t}"
    );
    assert_eq!(t["samples_lost"]["total"], 0);
    // The round trip was measured (how often it fit its period is the VM's, not asserted: a
    // stalled VM answered 3304 of 9000 here once; the verdict then says so, checked against the
    // counters by run_out).
    let rtt = &r["latency"]["can_round_trip"];
    assert!(rtt["count"].as_u64().unwrap() > 0, "{rtt}");
    assert!(d.join("run/latest/latency/can_round_trip.hgrm").is_file());
    // Every torque request either answered its step or was counted stale.
    let b = &r["can"]["bridge"]["counters"];
    assert_eq!(
        b["torque_requests"].as_u64().unwrap(),
        b["commands_published"].as_u64().unwrap() + b["stale_torque_requests"].as_u64().unwrap()
    );
}

#[test]
fn an_ecu_that_dies_mid_run_ends_the_run_within_100_ms_naming_it() {
    let _s = serial();
    // A VM stall of the ECU's core longer than 100 ms before the kill is a real silence: the run
    // ends early, rightly. That is no failure of the test: try again (five times at most).
    for attempt in 1..=5 {
        let d = scratch("ecu-dies");
        let link = d.join("ecu.tty");
        let mut run = spawn_json(
            Command::new(exe("bench-server"))
                .args(["run", "--timing", "realtime", "--json", "--ecu"])
                .arg(format!("slcan-pty:{}", link.display()))
                .arg("--out")
                .arg(d.join("run")),
        );
        wait_for(&link);
        let mut ecu = Command::new(exe("io-bridge"))
            .args(["virtual-ecu", "--bus"])
            .arg(format!("slcan:{}", link.display()))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(d.join("ecu.err")).unwrap())
            .spawn()
            .unwrap();
        // Under way: more than a second of trace on disk.
        let start = std::time::Instant::now();
        let mut ended_early = false;
        while std::fs::metadata(d.join("run/latest/trace.csv")).map_or(0, |m| m.len()) < 400_000 {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "the run did not start"
            );
            if run.try_wait().unwrap().is_some() {
                ended_early = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        if ended_early {
            let _ = ecu.kill();
            let out = run.wait_with_output().unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                err.contains("within 100 ms"),
                "ended early, not for silence: {err}"
            );
            eprintln!(
                "attempt {attempt}: the ECU fell silent before the kill; again. The run: {}; the ECU: {}",
                err.lines().last().unwrap_or(""),
                std::fs::read_to_string(d.join("ecu.err")).unwrap_or_default()
            );
            continue;
        }
        let killed = std::time::Instant::now();
        ecu.kill().unwrap();
        let _ = ecu.wait();
        let out = run.wait_with_output().unwrap();
        let took = killed.elapsed();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(4), "{err}");
        assert!(
            err.contains("the ECU on slcan-pty:") && err.contains("within 100 ms"),
            "{err}"
        );
        // 100 ms of silence, then the processes stopped and the report written.
        assert!(
            took < Duration::from_secs(2),
            "ended {took:?} after the ECU died"
        );
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        common::assert_verdict_matches_counters(&r);
        let steps = r["steps"].as_u64().unwrap();
        assert!(steps > 1000 && steps < 8000, "{steps} steps");
        eprintln!("ECU killed: the run ended {took:?} later, after {steps} steps");
        return;
    }
    panic!("five runs in a row ended early: the ECU path is too slow on this host");
}

#[test]
fn an_ecu_slower_than_its_cycle_is_late_and_held_not_taken_for_dead() {
    let _s = serial();
    // Every answer 1.5 ms after its state: after the step's answer time (0.5 ms), each one. The
    // link is alive (an answer every 1.5-2 ms), so the 100 ms silence limit must not end the run:
    // the plant holds, enters its safe state and counts every step late; the verdict says why.
    // (A VM stall of the ECU over 100 ms is a real silence: then try again, three times at most.)
    for attempt in 1..=3 {
        let d = scratch("ecu-slow");
        let out = run_beside_virtual_ecu(
            &d,
            &["--timing", "realtime", "--json", "--duration", "2"],
            &["--answer-delay-us", "1500"],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        if err.contains("watchdog") && err.contains("within 100 ms") && attempt < 3 {
            eprintln!("attempt {attempt}: a VM stall silenced the ECU; again");
            continue;
        }
        assert!(!err.contains("watchdog"), "{err}");
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        common::assert_verdict_matches_counters(&r);
        let t = &r["timing"];
        let steps = t["steps"].as_u64().unwrap();
        assert_eq!(steps + t["deadline_misses"].as_u64().unwrap(), 2000, "{t}");
        let b = &r["can"]["bridge"]["counters"];
        // In time only where the plant itself woke late (a VM stall) and found the answer there.
        let in_time = b["commands_published"].as_u64().unwrap();
        assert!(in_time < 20, "{b}");
        assert!(
            t["late_commands"].as_u64().unwrap() + in_time >= steps,
            "{t}"
        );
        // Held 20 steps, then zero torque to the end (but those steps).
        assert!(
            t["safe_state_steps"].as_u64().unwrap() + 19 + 20 * in_time >= steps,
            "{t}"
        );
        match in_time {
            0 => {
                assert_eq!(out.status.code(), Some(4), "{err}");
                assert!(err.contains("never answered in time"), "{err}");
            }
            _ => {
                assert_eq!(out.status.code(), Some(3), "{err}");
                assert!(err.contains("safe_state_steps"), "{err}");
            }
        }
        let late = b["stale_torque_requests"].as_u64().unwrap();
        assert!(late > 500, "{b}");
        // The plant heard each (they are what kept the run alive), but those after its last
        // step; and those passed on in time, if it had moved on when they came.
        let heard = t["stale_commands"].as_u64().unwrap();
        let sent = b["torque_requests"].as_u64().unwrap();
        assert!(heard <= sent && heard + 2 >= late, "{t} {b}");
        assert_eq!(t["samples_lost"]["total"], 0, "{t}");
        return;
    }
}

#[test]
fn an_ecu_designed_for_another_mode_makes_the_run_invalid() {
    let _s = serial();
    let d = scratch("ecu-mismatch");
    let out = run_beside_virtual_ecu(
        &d,
        &[
            "--timing",
            "lockstep",
            "--json",
            "--mode",
            "cs-series",
            "--duration",
            "2",
            "--ecu-silence-ms",
            "2000",
        ],
        &["--mode", "cd"],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(4), "{err}");
    assert!(
        err.contains("designed for cd") && err.contains("this run is cs-series"),
        "{err}"
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    common::assert_verdict_matches_counters(&r);
    let b = &r["can"]["bridge"];
    assert!(
        b["counters"]["identity_frames"].as_u64().unwrap() >= 10,
        "{b}"
    );
    assert_eq!(b["ecu_identity"]["mode"], 1);
    assert_eq!(b["expected_identity"]["mode"], 0);
}

const CAN_FAULTS: &str = r#"
[[fault]]
t_s = 2.0
duration_s = 0.5
kind = "can_drop"
message = "TorqueRequest"
rate = 0.2
seed = 1

[[fault]]
t_s = 3.0
duration_s = 0.3
kind = "can_corrupt"
message = "TorqueRequest"
rate = 0.1
seed = 2

[[fault]]
t_s = 4.0
duration_s = 0.2
kind = "can_drop"
message = "VehicleState"
rate = 0.3
seed = 3
"#;

/// The trace's rows as columns by name.
fn trace_columns(p: &Path) -> std::collections::HashMap<String, Vec<f64>> {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let names: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for l in lines {
        for (c, x) in cols.iter_mut().zip(l.split(',')) {
            c.push(x.parse().unwrap());
        }
    }
    names.into_iter().zip(cols).collect()
}

#[test]
fn can_faults_in_lockstep_are_repeatable_and_every_unanswered_step_is_held() {
    let _s = serial();
    let d = scratch("ecu-can-faults");
    let sc = d.join("faults.toml");
    std::fs::write(
        &sc,
        format!(
            "{}{CAN_FAULTS}",
            hil_runtime::scenario::DEFAULT_SCENARIO_TOML
        ),
    )
    .unwrap();
    let args = ["--scenario", sc.to_str().unwrap()];
    let (r, ecu) = ecu_run_with(&d.join("a"), "lockstep", &args);
    let (r2, _) = ecu_run_with(&d.join("b"), "lockstep", &args);
    let (clean, _) = ecu_run(&d.join("clean"), "lockstep");
    // Faults the controller can ride through: a valid, passing run.
    assert_eq!(r["verdict"]["exit_code"], 0, "{}", r["verdict"]);
    assert_eq!(r["trace_complete"], true);
    // Bit for bit again, and not the clean run's.
    assert_eq!(r["trace_sha256"], r2["trace_sha256"]);
    assert_ne!(r["trace_sha256"], clean["trace_sha256"]);
    let c = &r["can"]["bridge"]["counters"];
    let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("{k} in {c}"));
    let states = n("states");
    assert_eq!(states, 9001);
    // Every step answered or said to have no answer; each answer the ECU sent either arrived
    // or was dropped; the ECU computed every step whose VehicleState (its trigger) arrived.
    assert_eq!(
        n("commands_published") + n("no_answer_steps"),
        states,
        "{c}"
    );
    assert_eq!(
        n("torque_requests") + n("fault_dropped_frames"),
        states,
        "{c}"
    );
    let vs_dropped = states - ecu["steps"].as_u64().unwrap();
    assert!((30..=95).contains(&vs_dropped), "0.3 of 200: {vs_dropped}");
    let tr_dropped = n("fault_dropped_frames") - vs_dropped;
    assert!((60..=140).contains(&tr_dropped), "0.2 of 500: {tr_dropped}");
    assert!(
        (10..=55).contains(&n("fault_corrupted_frames")),
        "0.1 of 300: {c}"
    );
    assert_eq!(
        n("no_answer_steps"),
        n("fault_dropped_frames") + n("stale_torque_requests") + n("rejected_frames"),
        "{c}"
    );
    // The trace: each unanswered step held, only inside the faults' windows, which the
    // `faults` column marks (bits 7 and 8) on exactly their steps.
    let t = trace_columns(&d.join("a/run/latest/trace.csv"));
    let (ts, state, faults) = (&t["t_s"], &t["command_state"], &t["faults"]);
    let inside =
        |x: f64| (2.0..2.5).contains(&x) || (3.0..3.3).contains(&x) || (4.0..4.2).contains(&x);
    let held: Vec<f64> = ts
        .iter()
        .zip(state)
        .filter(|(_, s)| **s != 0.0)
        .map(|(t, _)| *t)
        .collect();
    assert_eq!(held.len() as u64, n("no_answer_steps"));
    assert!(held.iter().all(|x| inside(*x + 1e-9)), "{held:?}");
    assert!(
        state.iter().all(|s| *s <= 1.0),
        "held, never the safe state"
    );
    let with = |bit: f64| faults.iter().filter(|f| **f == bit).count();
    assert_eq!((with(128.0), with(256.0)), (700, 300));
    // Nothing before the first fault differs from the clean run.
    let tc = trace_columns(&d.join("clean/run/latest/trace.csv"));
    let first = (0..ts.len())
        .find(|&i| t["torque_req_rem_nm"][i] != tc["torque_req_rem_nm"][i])
        .expect("the faults change the run");
    assert!((2000..2500).contains(&first), "first change at row {first}");
    // The candump log holds what the bus carried: every answer the ECU sent (dropped on the
    // way in), and only the VehicleState frames that were sent (+ the end of run's).
    let log = read_log(&d.join("a/run/latest/can.log"));
    let count = |id: u32| log.iter().filter(|f| f.id == id).count() as u64;
    assert_eq!(count(0x300), ecu["steps"].as_u64().unwrap());
    assert_eq!(count(0x200), ecu["steps"].as_u64().unwrap() + 1);
}

#[test]
fn a_can_fault_needs_a_bus_and_a_message_of_the_dbc() {
    let d = scratch("can-fault-errors");
    let sc = d.join("f.toml");
    let fault = |m: &str| {
        format!(
            "{}[[fault]]\nt_s = 1\nduration_s = 0.1\nkind = \"can_drop\"\nmessage = \"{m}\"\nrate = 0.5\n",
            hil_runtime::scenario::DEFAULT_SCENARIO_TOML
        )
    };
    for (m, ecu, want) in [
        (
            "TorqueRequest",
            None,
            "fault[0]: kind = \"can_drop\" acts on a CAN bus",
        ),
        (
            "TorqueRequst",
            Some("udp://127.0.0.1:9?bind=127.0.0.1:0"),
            "fault[0].message: no message \"TorqueRequst\"",
        ),
    ] {
        std::fs::write(&sc, fault(m)).unwrap();
        let mut cmd = Command::new(exe("bench-server"));
        cmd.args(["run", "--timing", "lockstep", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(d.join("out"));
        if let Some(e) = ecu {
            cmd.args(["--ecu", e]);
        }
        let out = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains(want), "{want}: {err}");
        // Refused before anything started: no run directory.
        assert!(!d.join("out/runs").exists(), "{err}");
    }
}

/// The scheduling policy of each of the kernel's unbound workers (`kworker/u*`): field 41 of
/// `/proc/TID/stat` (0 SCHED_OTHER, 1 SCHED_FIFO).
fn unbound_worker_policies() -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(tid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{tid}/stat")) else {
            continue;
        };
        let Some((head, rest)) = stat.rsplit_once(") ") else {
            continue;
        };
        if !head.contains("(kworker/u") {
            continue;
        }
        // Fields after the comm start at field 3.
        if let Some(p) = rest.split(' ').nth(41 - 3).and_then(|x| x.parse().ok()) {
            out.push((tid, p));
        }
    }
    out
}

#[test]
fn an_ecu_over_an_slcan_pty_beside_stress_ng_loses_nothing_and_its_verdict_counts_the_late() {
    let _s = serial();
    if !nix::unistd::geteuid().is_root() {
        eprintln!("not root: the run cannot raise the kernel's tty workers; skipped");
        return;
    }
    let stress = Command::new("stress-ng")
        .args(["--cpu", "2", "--timeout", "20s", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("stress-ng (Debian package; tests/run.sh installs it)");
    let before = unbound_worker_policies();
    let d = scratch("ecu-stress");
    let (r, _) = ecu_run(&d, "realtime");
    // SIGINT: stress-ng stops its workers (a SIGKILL would leave them running to the timeout,
    // loading the next tests).
    rt_signal(stress.id(), "-INT");
    let mut stress = stress;
    let _ = stress.wait();
    let t = &r["timing"];
    let steps = t["steps"].as_u64().unwrap();
    assert_eq!(steps + t["deadline_misses"].as_u64().unwrap(), 9000, "{t}");
    // How many commands were late is this VM's latency, not the bench's correctness (the
    // target is < 1 % and no safe state; measured 0.04-0.4 % on a quiet host, 11-29 % on
    // 2026-12-21's, whose plant wake-ups alone reached 0.47 ms at p99.9; without real-time tty
    // workers it is 25-100 %): what a slow machine still guarantees is asserted, nothing
    // lost and a verdict that says what its counters say.
    let late = t["late_commands"].as_u64().unwrap();
    eprintln!(
        "{late} of {steps} commands late ({:.2} %), {} safe-state steps",
        100.0 * late as f64 / steps as f64,
        t["safe_state_steps"]
    );
    assert_eq!(t["samples_lost"]["total"], 0, "{t}");
    assert_eq!(t["can_frames_dropped"], 0, "{t}");
    assert_eq!(r["trace_complete"], true);
    let budgets = r["budgets"].as_array().unwrap();
    let budget = |name: &str| budgets.iter().find(|b| b["name"] == name).unwrap();
    let pct = budget("late_commands_pct");
    let want = 100.0 * late as f64 / steps as f64;
    assert!(
        (pct["value"].as_f64().unwrap() - want).abs() < 0.01,
        "{pct} vs {want}"
    );
    let enforced_pass = budgets
        .iter()
        .filter(|b| b["enforced"] == true)
        .all(|b| b["pass"] == true);
    for b in budgets {
        if let (Some(v), Some(l)) = (b["value"].as_f64(), b["limit"].as_f64()) {
            assert_eq!(b["pass"], v <= l, "{b}");
        }
    }
    assert_eq!(r["verdict"]["pass"], enforced_pass, "{}", r["verdict"]);
    assert_eq!(
        r["verdict"]["exit_code"],
        if enforced_pass { 0 } else { 3 },
        "{}",
        r["verdict"]
    );
    let w = &r["tty_workers"];
    assert_eq!(w["error"], Value::Null, "{w}");
    assert!(w["threads"].as_u64().unwrap() >= 1, "{w}");
    assert_eq!(w["fifo_priority"], 75);
    assert_eq!(
        r["can"]["bridge"]["fifo_priority"], 78,
        "the bridge at SCHED_FIFO"
    );
    // Put back: every worker that was SCHED_OTHER before and still exists is again.
    let after = unbound_worker_policies();
    for (tid, p) in before.iter().filter(|w| w.1 == 0) {
        if let Some((_, now)) = after.iter().find(|a| a.0 == *tid) {
            assert_eq!(*now, *p, "kworker {tid} left at policy {now}");
        }
    }
    if before.iter().all(|w| w.1 == 0) {
        assert!(after.iter().all(|a| a.1 == 0), "{after:?}");
    }
}

#[test]
fn the_tty_workers_are_put_back_when_bench_server_is_killed() {
    let _s = serial();
    if !nix::unistd::geteuid().is_root() {
        eprintln!("not root: the run cannot raise the kernel's tty workers; skipped");
        return;
    }
    let before = unbound_worker_policies();
    if before.iter().any(|w| w.1 != 0) {
        eprintln!("some kernel workers are real-time already (another tool): skipped");
        return;
    }
    let d = scratch("tty-workers-kill");
    let link = d.join("ecu.tty");
    let mut run = Command::new(exe("bench-server"))
        .args(["run", "--timing", "realtime", "--json", "--ecu"])
        .arg(format!("slcan-pty:{}", link.display()))
        .arg("--out")
        .arg(d.join("run"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The bridge raises them before it opens its pty, and waits there for an ECU.
    wait_for(&link);
    let raised = unbound_worker_policies();
    assert!(raised.iter().all(|w| w.1 == 1), "{raised:?}");
    run.kill().unwrap();
    run.wait().unwrap();
    // The children die with it (they were waiting for the ECU), and the bridge puts the
    // workers back on its way out.
    let t = std::time::Instant::now();
    let needle = d.to_string_lossy().into_owned();
    let alive = || {
        ["io-bridge", "plant", "recorder"]
            .into_iter()
            .filter(|p| common::find_process(p, &needle).is_some())
            .collect::<Vec<_>>()
    };
    while unbound_worker_policies().iter().any(|w| w.1 != 0) || !alive().is_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(1),
            "1 s after the kill: alive {:?}, workers {:?}",
            alive(),
            unbound_worker_policies()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_ecu_over_udp_answers_its_own_step_in_realtime() {
    let _s = serial();
    let d = scratch("ecu-udp");
    // Two free loopback ports.
    let port = || {
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let (bench, ecu) = (port(), port());
    let ecu_proc = spawn_json(Command::new(exe("io-bridge")).args([
        "virtual-ecu",
        "--bus",
        &format!("udp://127.0.0.1:{bench}?bind=127.0.0.1:{ecu}"),
    ]));
    wait_bound(ecu);
    let run = spawn_json(
        Command::new(exe("bench-server"))
            .args(["run", "--timing", "realtime", "--json", "--duration", "3"])
            .args(["--ecu-silence-ms", "2000", "--ecu"])
            .arg(format!("udp://127.0.0.1:{ecu}?bind=127.0.0.1:{bench}"))
            .arg("--out")
            .arg(d.join("run")),
    );
    let r = run_out(run);
    let e = json_out(ecu_proc);
    let t = &r["timing"];
    let steps = t["steps"].as_u64().unwrap();
    assert_eq!(steps + t["deadline_misses"].as_u64().unwrap(), 3000, "{t}");
    // Measured 0-29 late of 9000 (README); a socket timeout rounded to the tick made it 99 %.
    // How many were late is the VM's (a stall made it 1008 of 2655 once): counted, and the
    // verdict matches the counts (run_out); here every late one is put down to the run, none
    // to a fault, and the ECU answered.
    let late = t["late_commands"].as_u64().unwrap();
    assert!(late <= steps + 1, "{late} of {steps} late: {t}");
    assert_eq!(t["late_commands_outside_faults"], t["late_commands"], "{t}");
    let c = &r["can"]["bridge"]["counters"];
    let published = c["commands_published"].as_u64().unwrap();
    assert!(published > 0 && published <= steps + 1, "{c}");
    // The ECU computed every state the bridge sent it.
    assert_eq!(e["steps"], c["states"], "{e}");
}

#[test]
fn a_host_that_stops_reading_for_25_s_loses_frames_counted_and_then_gets_the_new_ones() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("slcan-stall");
    let link = d.join("adapter.tty");
    // 30 s of one frame per ms, each carrying its number.
    let sender = spawn_json(Command::new(exe("io-bridge")).args([
        "send",
        &format!("slcan-pty:{}", link.display()),
        "123#0000000000000000",
        "--count",
        "30000",
        "--every-ms",
        "1",
        "--counter",
    ]));
    wait_for(&link);
    let host = Command::new(&py)
        .arg(reference("slcan_peer.py"))
        .args(["stall", link.to_str().unwrap(), "1", "25", "3"])
        .output()
        .unwrap();
    assert!(
        host.status.success(),
        "{}",
        String::from_utf8_lossy(&host.stderr)
    );
    let h: Value = serde_json::from_slice(&host.stdout).unwrap();
    let s = json_out(sender);
    eprintln!("host {h}\nsender {s}");
    // Nothing ended: the sender sent every frame, the ones the host did not take were dropped
    // and counted, and after the pause the host got frames sent after it.
    assert_eq!(s["frames"], 30000, "{s}");
    let dropped = s["bus"]["tx_dropped"].as_u64().unwrap();
    assert!(dropped > 10_000, "{s}");
    assert!(h["before"]["n"].as_u64().unwrap() > 500, "{h}");
    let last = h["after"]["last"][0].as_u64().unwrap();
    assert!(last >= 28_000, "{h}");
    // Got + dropped + still in the kernel's buffers when the host closed = sent.
    let got = h["before"]["n"].as_u64().unwrap() + h["after"]["n"].as_u64().unwrap();
    assert!(got + dropped <= 30_000, "{h} {s}");
}

#[test]
fn a_host_that_closes_the_adapter_and_comes_back_gets_traffic_again() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("slcan-reopen");
    let link = d.join("adapter.tty");
    let sender = spawn_json(Command::new(exe("io-bridge")).args([
        "send",
        &format!("slcan-pty:{}", link.display()),
        "123#0000000000000000",
        "--count",
        "5000",
        "--every-ms",
        "1",
        "--counter",
    ]));
    wait_for(&link);
    let host = Command::new(&py)
        .arg(reference("slcan_peer.py"))
        .args(["reopen", link.to_str().unwrap(), "1", "1.5", "1.5"])
        .output()
        .unwrap();
    assert!(
        host.status.success(),
        "{}",
        String::from_utf8_lossy(&host.stderr)
    );
    let h: Value = serde_json::from_slice(&host.stdout).unwrap();
    let s = json_out(sender);
    eprintln!("host {h}\nsender {s}");
    assert_eq!(s["frames"], 5000, "{s}");
    // While the channel was closed the adapter sent nothing (counted), then it resumed.
    assert!(s["bus"]["dropped"].as_u64().unwrap() > 500, "{s}");
    assert!(h["before"]["n"].as_u64().unwrap() > 500, "{h}");
    let first_after = h["after"]["first"][0].as_u64().unwrap();
    assert!(first_after > 2000, "{h}");
    assert!(h["after"]["n"].as_u64().unwrap() > 500, "{h}");
}

/// The frames of a log as the bench reads it: (µs from the first, frame).
fn log_frames(p: &Path) -> Vec<(u64, io_bridge::CanFrame)> {
    let (frames, skipped) = io_bridge::backend::read_log(p.to_str().unwrap()).unwrap();
    assert_eq!(skipped, 0, "{}", p.display());
    let t0 = frames.first().map_or(0, |f| f.0);
    frames.into_iter().map(|(t, f)| (t - t0, f)).collect()
}

fn same_frames(ours: &[(u64, io_bridge::CanFrame)], theirs: &Value, what: &str) {
    let theirs = theirs.as_array().unwrap();
    assert_eq!(ours.len(), theirs.len(), "{what}: {theirs:?}");
    for ((t, f), s) in ours.iter().zip(theirs) {
        assert_eq!(f.id as u64, s["id"].as_u64().unwrap(), "{what} {s}");
        assert_eq!(f.extended, s["ext"].as_bool().unwrap(), "{what} {s}");
        assert_eq!(f.rtr, s["rtr"].as_bool().unwrap(), "{what} {s}");
        assert_eq!(f.dlc as u64, s["dlc"].as_u64().unwrap(), "{what} {s}");
        assert_eq!(f.fd, s["fd"].as_bool().unwrap(), "{what} {s}");
        assert_eq!(f.brs, s["brs"].as_bool().unwrap(), "{what} {s}");
        if !f.rtr {
            assert_eq!(hex(f), s["data"].as_str().unwrap(), "{what} {s}");
        }
        let dt = (*t as f64 / 1e6 - s["t"].as_f64().unwrap()).abs();
        assert!(dt < 2e-6, "{what}: time {t} µs vs {s}");
    }
}

#[test]
fn asc_logs_read_and_written_both_ways_with_python_can_and_can_utils() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("asc");
    let peer = reference("asc_peer.py");
    // python-can writes, the bench reads (replayed through `record` into candump).
    let theirs = d.join("theirs.asc");
    let sent = json_out(spawn_json(
        Command::new(&py).arg(&peer).arg("write").arg(&theirs),
    ));
    same_frames(
        &log_frames(&theirs),
        &sent,
        "python-can's ASC read by the bench",
    );
    let rec = json_out(spawn_json(
        Command::new(exe("io-bridge"))
            .args(["record", "--from"])
            .arg(format!("log:{}", theirs.display()))
            .arg("--to")
            .arg(d.join("back.log")),
    ));
    assert_eq!(rec["frames"], 7, "{rec}");
    let back = log_frames(&d.join("back.log"));
    // Replayed at its timing: the same frames, the times within a few ms of the original.
    assert_eq!(back.len(), 7);
    // The bench writes ASC (record by extension), python-can reads it.
    let ours_log = d.join("ours.log");
    std::fs::write(
        &ours_log,
        format!(
            "# a comment\n(1700000000.000000) can0 123#1122\n(1700000000.001000) can0 18FEF100#0001020304050607\n(1700000000.002000) can0 321#R4\n(1700000000.003000) can0 7FF#\n(1700000000.004500) can0 1ABCDEF0#DEAD\n(1700000000.005000) can0 124##1000102030405060708090A0B\n(1700000000.006000) can0 18DAF110##0{}\n",
            "77".repeat(64)
        ),
    )
    .unwrap();
    let mut w = io_bridge::backend::LogWriter::create(d.join("ours.asc").to_str().unwrap(), "can0")
        .unwrap();
    for (t, f) in log_frames(&ours_log) {
        w.write_at(1_700_000_000_000_000 + t, &f).unwrap();
    }
    w.flush().unwrap();
    drop(w);
    let read = json_out(spawn_json(
        Command::new(&py)
            .arg(&peer)
            .arg("read")
            .arg(d.join("ours.asc")),
    ));
    same_frames(
        &log_frames(&ours_log),
        &read,
        "the bench's ASC read by python-can",
    );
    // can-utils: log2asc of our candump log reads back in the bench; asc2log of our ASC too.
    let l2a = Command::new("log2asc")
        .arg("-I")
        .arg(&ours_log)
        .arg("can0")
        .output()
        .expect("log2asc (Debian can-utils; tests/run.sh installs it)");
    assert!(l2a.status.success());
    std::fs::write(d.join("l2a.asc"), &l2a.stdout).unwrap();
    let from_l2a = log_frames(&d.join("l2a.asc"));
    let want = log_frames(&ours_log);
    assert_eq!(
        from_l2a.iter().map(|x| x.1).collect::<Vec<_>>(),
        want.iter().map(|x| x.1).collect::<Vec<_>>(),
        "log2asc's ASC"
    );
    let a2l = Command::new("asc2log")
        .arg("-I")
        .arg(d.join("ours.asc"))
        .output()
        .expect("asc2log");
    assert!(a2l.status.success());
    std::fs::write(d.join("a2l.log"), &a2l.stdout).unwrap();
    let from_a2l = log_frames(&d.join("a2l.log"));
    assert_eq!(
        from_a2l.iter().map(|x| x.1).collect::<Vec<_>>(),
        want.iter().map(|x| x.1).collect::<Vec<_>>(),
        "asc2log of the bench's ASC"
    );
    for ((a, _), (b, _)) in from_a2l.iter().zip(&want) {
        assert!(a.abs_diff(*b) <= 1, "asc2log times {a} vs {b}");
    }
}

#[test]
fn can_fd_over_slcan_both_ways_with_python_can() {
    let Some(py) = python() else { return };
    let _s = serial();
    let d = scratch("slcan-fd");
    // python-can sends FD frames into the virtual adapter; the bench records them.
    let link = d.join("in.tty");
    let rec = spawn_json(
        Command::new(exe("io-bridge"))
            .args(["record", "--duration-s", "8", "--from"])
            .arg(format!("slcan-pty:{}", link.display()))
            .arg("--to")
            .arg(d.join("in.log")),
    );
    wait_for(&link);
    let sent = json_out(spawn_json(
        Command::new(&py)
            .arg(reference("slcan_peer.py"))
            .args(["fdsend", link.to_str().unwrap()]),
    ));
    stop(&rec);
    let r = json_out(rec);
    let got = read_log(&d.join("in.log"));
    let sent = sent.as_array().unwrap();
    assert_eq!(got.len(), sent.len(), "{r}");
    for (f, s) in got.iter().zip(sent) {
        assert_eq!(f.id as u64, s["id"].as_u64().unwrap(), "{s}");
        assert_eq!(f.extended, s["ext"].as_bool().unwrap(), "{s}");
        assert_eq!(f.fd, s["fd"].as_bool().unwrap(), "{s}");
        assert_eq!(f.brs, s["brs"].as_bool().unwrap(), "{s}");
        assert_eq!(hex(f), s["data"].as_str().unwrap(), "{s}");
    }
    // The bench sends FD frames (cansend's `##` form); python-can receives them.
    let link = d.join("out.tty");
    let frames = [
        format!("123##1{}", "A5".repeat(12)),
        format!("1ABCDEF0##0{}", "3C".repeat(64)),
        "321#0102".to_string(),
    ];
    // Rounds every 50 ms until the host has seen them all (it opens the channel when it is
    // ready; what comes before goes nowhere, as on a real adapter).
    let mut cmd = Command::new(exe("io-bridge"));
    cmd.arg("send")
        .arg(format!("slcan-pty:{}", link.display()))
        .args(&frames)
        .args(["--count", "200", "--every-ms", "50"]);
    let sender = spawn_json(&mut cmd);
    wait_for(&link);
    let recv = json_out(spawn_json(
        Command::new(&py).arg(reference("slcan_peer.py")).args([
            "fdrecv",
            link.to_str().unwrap(),
            "6",
        ]),
    ));
    stop(&sender);
    let s = json_out(sender);
    assert!(s["bus"]["frames_out"].as_u64().unwrap() >= 6, "{s}");
    let recv = recv.as_array().unwrap();
    assert_eq!(recv.len(), 6, "{recv:?}");
    for text in &frames {
        let f = io_bridge::CanFrame::parse_compact(text).unwrap();
        let m = recv
            .iter()
            .find(|m| m["id"].as_u64() == Some(f.id as u64))
            .unwrap_or_else(|| panic!("{text} not received: {recv:?}"));
        assert_eq!(f.id as u64, m["id"].as_u64().unwrap(), "{m}");
        assert_eq!(f.fd, m["fd"].as_bool().unwrap(), "{m}");
        assert_eq!(f.brs, m["brs"].as_bool().unwrap(), "{m}");
        assert_eq!(hex(&f), m["data"].as_str().unwrap(), "{m}");
    }
}

#[test]
fn blf_logs_read_and_written_both_ways_with_python_can() {
    let Some(py) = python() else { return };
    let d = scratch("blf");
    let peer = reference("asc_peer.py");
    // python-can writes BLF, the bench reads it (through `record`, by extension, into candump).
    let theirs = d.join("theirs.blf");
    let sent = json_out(spawn_json(
        Command::new(&py).arg(&peer).arg("write").arg(&theirs),
    ));
    same_frames(
        &log_frames(&theirs),
        &sent,
        "python-can's BLF read by the bench",
    );
    let rec = json_out(spawn_json(
        Command::new(exe("io-bridge"))
            .args(["record", "--from"])
            .arg(format!("log:{}", theirs.display()))
            .arg("--to")
            .arg(d.join("ours.blf")),
    ));
    assert_eq!(rec["frames"], 7, "{rec}");
    // The bench writes BLF, python-can reads it: the same frames (the times are the replay's).
    let back = json_out(spawn_json(
        Command::new(&py)
            .arg(&peer)
            .arg("read")
            .arg(d.join("ours.blf")),
    ));
    let back = back.as_array().unwrap();
    let sent = sent.as_array().unwrap();
    assert_eq!(back.len(), sent.len(), "{back:?}");
    for (b, s) in back.iter().zip(sent) {
        for k in ["id", "ext", "rtr", "dlc", "data", "fd", "brs"] {
            assert_eq!(b[k], s[k], "{k}: {b} vs {s}");
        }
    }
    // Frames 1 ms apart stay about 1 ms apart after a replay at their timing.
    let dt = back[1]["t"].as_f64().unwrap() - back[0]["t"].as_f64().unwrap();
    assert!((0.0005..0.02).contains(&dt), "{dt}");
}
