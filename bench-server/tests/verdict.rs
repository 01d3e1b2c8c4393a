//! Runs you can trust, tried as a user would: outputs of an earlier run are never touched, and a
//! run that lost data, whose controller stalled or whose ECU never answered exits non-zero with
//! the cause named, its verdict matching its counters.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

mod common;
use common::{assert_verdict_matches_counters, exe, json_of, scratch, serial};

fn sha256_of(p: &Path) -> String {
    hil_runtime::trace::sha256_hex(&std::fs::read(p).unwrap())
}

/// Every file of a directory tree with its hash.
fn tree(d: &Path) -> Vec<(String, String)> {
    let mut v = Vec::new();
    let mut stack = vec![d.to_path_buf()];
    while let Some(p) = stack.pop() {
        for e in std::fs::read_dir(&p).unwrap().flatten() {
            let path = e.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                v.push((path.display().to_string(), sha256_of(&path)));
            }
        }
    }
    v.sort();
    v
}

#[test]
fn two_runs_into_one_output_each_get_their_own_directory() {
    let _serial = serial();
    let d = scratch("same-out");
    let out = d.join("out");
    let run = |mode: &str| {
        json_of(
            Command::new(exe("bench-server"))
                .args(["run", "--timing", "lockstep", "--json", "--mode", mode])
                .arg("--out")
                .arg(&out),
        )
    };
    let first = run("cs-series");
    let first_dir = std::fs::canonicalize(out.join("latest")).unwrap();
    let before = tree(&first_dir);
    assert!(before.len() >= 6, "{before:?}");
    let second = run("cd");
    let second_dir = std::fs::canonicalize(out.join("latest")).unwrap();
    assert_ne!(first_dir, second_dir);
    assert_eq!(second_dir.parent(), first_dir.parent(), "both under runs/");
    // The first run's files are exactly as it left them.
    assert_eq!(tree(&first_dir), before);
    // Each report speaks of its own run and trace.
    for (r, dir) in [(&first, &first_dir), (&second, &second_dir)] {
        let csv = Path::new(r["trace_csv"].as_str().unwrap());
        assert_eq!(
            std::fs::canonicalize(csv).unwrap().parent(),
            Some(dir.as_path())
        );
        assert_eq!(r["trace_sha256"], sha256_of(csv).as_str());
        let on_disk: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap())
                .unwrap();
        assert_eq!(on_disk["run_id"], r["run_id"]);
        assert_eq!(r["verdict"]["pass"], true, "{}", r["verdict"]);
    }
    assert_ne!(first["trace_sha256"], second["trace_sha256"]);
    assert_eq!(second["mode"], "cd");
}

/// A realtime run of `seconds` with extra arguments, started; the caller may act on its
/// processes, then waits for it.
fn realtime_run(d: &Path, seconds: &str, extra: &[&str]) -> std::process::Child {
    Command::new(exe("bench-server"))
        .args([
            "run",
            "--timing",
            "realtime",
            "--json",
            "--duration",
            seconds,
        ])
        .args(extra)
        .arg("--out")
        .arg(d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn finish(c: std::process::Child) -> (Option<i32>, Value, String) {
    let out = c.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let r: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("no report on stdout ({e}): {err}"));
    (out.status.code(), r, err)
}

fn kinds(r: &Value) -> Vec<String> {
    r["verdict"]["failures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["kind"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn an_ecu_that_never_answers_makes_the_run_invalid() {
    let _serial = serial();
    let d = scratch("silent-ecu");
    // Nothing listens on this port: every state goes out, no torque request comes back.
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    drop(sock);
    let c = realtime_run(
        &d,
        "1.5",
        &["--ecu", &format!("udp://127.0.0.1:{port}?bind=127.0.0.1:0")],
    );
    let (code, r, err) = finish(c);
    assert_eq!(code, Some(4), "{err}");
    assert_verdict_matches_counters(&r);
    let k = kinds(&r);
    assert!(k.contains(&"ecu_silent".to_string()), "{k:?}");
    assert!(err.contains("never answered"), "{err}");
    // A silent link is a dead one: the run ends 100 ms in (after 20 held steps, the safe state),
    // named, and the verdict says so as a budget failure too.
    assert!(
        err.contains("did not answer") && err.contains("within 100 ms"),
        "{err}"
    );
    assert!(r["steps"].as_u64().unwrap() <= 110, "{}", r["steps"]);
    assert!(r["timing"]["safe_state_steps"].as_u64().unwrap() >= 70);
    assert!(k.contains(&"budget".to_string()), "{k:?}");
    assert!(k.contains(&"process_failed".to_string()), "{k:?}");
}

#[test]
fn a_controller_stalled_by_sigstop_fails_the_run_with_the_cause() {
    let _serial = serial();
    let d = scratch("stalled-controller");
    let c = realtime_run(&d, "2", &[]);
    // Wait for the controller process of this run, stop it for 200 ms at about 1 s.
    let start = std::time::Instant::now();
    let pid = loop {
        if let Some(p) = common::find_process("controller", &d.display().to_string()) {
            break p;
        }
        assert!(start.elapsed() < Duration::from_secs(20), "no controller");
        std::thread::sleep(Duration::from_millis(10));
    };
    common::stall(pid, 200);
    let (code, r, err) = finish(c);
    assert_verdict_matches_counters(&r);
    // 200 ms without answers: the safe state (after 20 late steps), and 136 or so states the
    // controller's buffer of 64 could not hold.
    let t = &r["timing"];
    assert!(t["safe_state_steps"].as_u64().unwrap() >= 100, "{t}");
    assert!(t["samples_lost"]["states"].as_u64().unwrap() > 50, "{t}");
    assert_eq!(code, Some(4), "lost samples make the run invalid: {err}");
    let k = kinds(&r);
    assert!(
        k.contains(&"samples_lost".to_string()) && k.contains(&"budget".to_string()),
        "{k:?}"
    );
    assert!(err.contains("safe_state_steps"), "{err}");
}

/// A tmpfs mounted for a test, unmounted when dropped (a failing assertion too).
struct Mounted(std::path::PathBuf);

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Mounts a 3 MB tmpfs at `d` (root only: the CI and this bench run as root). None, with a
/// message, where the test cannot mount.
fn small_disk(d: &Path) -> Option<Mounted> {
    if !nix::unistd::geteuid().is_root() {
        eprintln!("not root: the full-disk test needs to mount a tmpfs; skipped");
        return None;
    }
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=3m", "tmpfs"])
        .arg(d)
        .status()
        .unwrap()
        .success();
    assert!(ok, "mount tmpfs at {}", d.display());
    Some(Mounted(d.to_path_buf()))
}

/// Writes zeros into `p` until the disk is full (ENOSPC); the bytes written.
fn fill_disk(p: &Path) -> u64 {
    use std::io::Write;
    let mut f = std::fs::File::create(p).unwrap();
    let block = vec![0u8; 4096];
    let mut n = 0u64;
    loop {
        match f.write(&block) {
            Ok(0) => return n,
            Ok(k) => n += k as u64,
            Err(e) if e.raw_os_error() == Some(28) => return n,
            Err(e) => panic!("filling {}: {e}", p.display()),
        }
    }
}

#[test]
fn a_summary_goes_into_the_space_reserved_for_it_whoever_fills_the_disk_at_the_end() {
    // At the end of a run the plant writes its summary while the recorder formats the trace
    // into the same directory: space the plant freed for its summary went to the recorder when
    // the recorder asked first, and the run lost the plant's summary (a flaky CI failure).
    let _serial = serial();
    let d = scratch("reserve");
    let Some(_mounted) = small_disk(&d) else {
        return;
    };
    let summary = vec![b'x'; 20 << 10];
    let reserve = hil_runtime::files::Reserve::take(&d, "plant", 64 << 10);
    assert!(fill_disk(&d.join("trace.csv")) > 0);
    reserve
        .write_atomic(&d.join("plant.summary.json"), &summary)
        .expect("the summary fits in its reserve on a full disk");
    assert_eq!(
        std::fs::read(d.join("plant.summary.json")).unwrap(),
        summary
    );
    assert!(
        !d.join(".plant.reserve").exists(),
        "the placeholder is renamed"
    );
    // The old way, freeing the space first, loses the summary to a writer that asks first.
    std::fs::remove_file(d.join("trace.csv")).unwrap();
    let reserve = hil_runtime::files::Reserve::take(&d, "controller", 64 << 10);
    fill_disk(&d.join("trace.csv"));
    reserve.release();
    fill_disk(&d.join("trace2.csv"));
    let lost = hil_runtime::files::write_atomic(&d.join("controller.summary.json"), &summary);
    assert_eq!(lost.unwrap_err().raw_os_error(), Some(28));
    // A summary longer than its reserve still needs free space, and says so.
    let reserve = hil_runtime::files::Reserve::take(&d, "recorder", 4 << 10);
    assert_eq!(
        reserve
            .write_atomic(&d.join("recorder.summary.json"), &summary)
            .unwrap_err()
            .raw_os_error(),
        Some(28)
    );
    assert!(!d.join("recorder.summary.json").exists(), "no half summary");
}

#[test]
fn a_full_disk_cuts_the_trace_at_its_last_whole_row_and_fails_the_run_saying_so() {
    let _serial = serial();
    for timing in ["realtime", "lockstep"] {
        let d = scratch(&format!("full-disk-{timing}"));
        let Some(_mounted) = small_disk(&d) else {
            return;
        };
        let out = Command::new(exe("bench-server"))
            .args(["run", "--json", "--timing", timing, "--duration"])
            .arg(if timing == "realtime" { "6" } else { "30" })
            .arg("--out")
            .arg(d.join("o"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        let dir = d.join("o/latest");
        let r: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap())
                .unwrap_or_else(|e| panic!("{timing}: report.json ({e}): {err}"));
        assert_eq!(out.status.code(), Some(4), "{timing}: {err}");
        assert_verdict_matches_counters(&r);
        let k = kinds(&r);
        assert!(
            k.contains(&"trace_incomplete".to_string()),
            "{timing}: {k:?}"
        );
        assert!(err.contains("disk full"), "{timing}: {err}");
        let rows = r["timing"]["rows"].as_u64().unwrap();
        assert!(
            rows < r["timing"]["plant_rows"].as_u64().unwrap(),
            "{timing}"
        );
        if timing == "realtime" {
            // The trace holds whole rows only, exactly as many as the report says.
            assert!(rows > 1000, "{timing}: {rows} rows saved");
            let text = String::from_utf8(r_trace(&r)).unwrap();
            assert!(text.ends_with('\n'), "{timing}: a partial row");
            let t = hil_runtime::trace::Table::parse(&text, "trace.csv").unwrap();
            assert_eq!(t.rows() as u64, rows);
            assert!(
                r["trace_error"].as_str().unwrap().contains("whole rows"),
                "{}",
                r["trace_error"]
            );
        } else {
            // Lockstep: the raw spill holds whole rows; what did not fit is said.
            let spill = std::fs::metadata(dir.join("trace.rows")).map_or(0, |m| m.len());
            let row = 8 * r_columns(&dir) as u64;
            assert!(
                spill > 0 && spill.is_multiple_of(row),
                "{spill} bytes of {row}-byte rows"
            );
            assert!(
                r["trace_error"].as_str().unwrap().contains("trace.rows"),
                "{}",
                r["trace_error"]
            );
        }
    }
}

fn r_columns(dir: &Path) -> usize {
    let plan: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("plan.json")).unwrap()).unwrap();
    plan["trace_columns"].as_array().unwrap().len()
}

fn r_trace(r: &Value) -> Vec<u8> {
    std::fs::read(r["trace_csv"].as_str().unwrap()).unwrap()
}

#[test]
fn a_lockstep_recorder_killed_mid_run_leaves_its_rows_in_the_trace() {
    let _serial = serial();
    let d = scratch("kill-lockstep-recorder");
    let run = Command::new(exe("bench-server"))
        .args([
            "run",
            "--json",
            "--timing",
            "lockstep",
            "--duration",
            "3600",
            "--out",
        ])
        .arg(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Under way: the spill holds 20 MB of raw rows (about 60 000 steps).
    let start = std::time::Instant::now();
    while std::fs::metadata(d.join("latest/trace.rows")).map_or(0, |m| m.len()) < 20 << 20 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the run did not start"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let pid = common::find_process("recorder", &d.display().to_string()).unwrap();
    assert!(
        Command::new("kill")
            .args(["-KILL", &pid.to_string()])
            .status()
            .unwrap()
            .success()
    );
    let (code, r, err) = finish(run);
    assert_eq!(code, Some(4), "{err}");
    assert_verdict_matches_counters(&r);
    assert_eq!(
        r["interrupted"], false,
        "stopped by bench-server, not by the user"
    );
    assert!(
        r["trace_error"]
            .as_str()
            .unwrap()
            .contains("bench-server formatted"),
        "{}",
        r["trace_error"]
    );
    // The rows up to the crash are in trace.csv, whole, as many as the report says; the spill
    // was turned into it.
    let text = String::from_utf8(r_trace(&r)).unwrap();
    assert!(text.ends_with('\n'));
    let t = hil_runtime::trace::Table::parse(&text, "trace.csv").unwrap();
    let rows = r["timing"]["rows"].as_u64().unwrap();
    assert_eq!(t.rows() as u64, rows);
    assert!(rows > 50_000, "{rows} rows");
    assert!(!d.join("latest/trace.rows").exists());
    let ts = t.column("t_s").unwrap();
    assert!(
        ts.windows(2).all(|w| w[1] > w[0]),
        "rows in order, none missing"
    );
}
