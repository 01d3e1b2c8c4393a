//! Runs with transitions end to end: a scenario's gear and mode requests drive the switchable
//! plant through the vehicle's control unit in `simulate` and in a lockstep `run` (the same trace,
//! bit for bit), the trace gains the mode, gear and clutch columns, the report and `metrics` rate
//! each transition, a figure per transition is drawn; what cannot run with transitions is refused
//! by name.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

mod common;
use common::{assert_verdict_matches_counters, exe, json_of, scratch, serial};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn example(name: &str) -> PathBuf {
    root().join("examples/scenarios").join(name)
}

fn simulate(dir: &Path, mode: &str, scenario: &Path) -> Value {
    json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--controller", "off", "--json", "--mode", mode])
            .arg("--scenario")
            .arg(scenario)
            .arg("--out")
            .arg(dir),
    )
}

fn table(p: &Path) -> hil_runtime::trace::Table {
    hil_runtime::trace::Table::read_path(p).unwrap()
}

#[test]
fn a_shift_runs_in_simulate_and_lockstep_alike_and_is_rated() {
    let _g = serial();
    let d = scratch("transitions-shift");
    let sim = simulate(&d.join("sim"), "cd", &example("shift-2-3.toml"));
    let tr = &sim["transitions"];
    assert_eq!(tr.as_array().unwrap().len(), 1, "{tr}");
    let t = &tr[0];
    assert_eq!(t["kind"]["type"], "shift");
    assert_eq!(t["kind"]["from_gear"], 2);
    assert_eq!(t["kind"]["to_gear"], 3);
    assert_eq!(t["t_start_s"], 2.0);
    let dur = t["duration_s"].as_f64().unwrap();
    assert!(dur > 0.1 && dur < 1.0, "{t}");
    // Unfilled: the front's share is missing meanwhile.
    let dip = t["torque_interruption_pct"].as_f64().unwrap();
    assert!(dip > 30.0 && dip < 90.0, "{t}");
    assert_eq!(t["lockups"], 1);
    assert!(d.join("sim/transition-1.png").is_file());

    let trace = table(&d.join("sim/trace.csv"));
    let gear = trace.column("gear").unwrap();
    let time = trace.column("t_s").unwrap();
    let first3 = gear.iter().position(|g| *g == 3.0).unwrap();
    assert!(gear[..first3].iter().all(|g| *g == 2.0));
    assert!(gear[first3..].iter().all(|g| *g == 3.0), "no shift back");
    assert!(time[first3] > 2.0 && time[first3] < 2.0 + dur);
    let locked = trace.column("locked_cl2").unwrap();
    assert_eq!(locked[0], 1.0);
    assert!(locked.contains(&0.0), "Cl2 opened");
    assert_eq!(*locked.last().unwrap(), 1.0);
    // The trace of a lockstep run over the processes is the same, bit for bit.
    let out = Command::new(exe("bench-server"))
        .args([
            "run",
            "--timing",
            "lockstep",
            "--controller",
            "off",
            "--json",
            "--mode",
            "cd",
        ])
        .arg("--scenario")
        .arg(example("shift-2-3.toml"))
        .arg("--out")
        .arg(d.join("run"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_verdict_matches_counters(&run);
    assert_eq!(run["trace_sha256"], sim["trace_sha256"]);
    assert_eq!(run["transitions"], sim["transitions"]);

    // `metrics` finds the transition in the trace file by its columns.
    let m = json_of(
        Command::new(exe("bench-server"))
            .args(["metrics", "--json", "--t0", "0", "--trace"])
            .arg(d.join("sim/trace.csv")),
    );
    assert_eq!(m["transitions"], sim["transitions"]);
    // ... and, its TCU phase column removed (a measured trace), by the gear column alone.
    let mut text = String::new();
    let keep: Vec<usize> = trace
        .names
        .iter()
        .enumerate()
        .filter(|(_, n)| n.as_str() != "tcu_phase")
        .map(|(i, _)| i)
        .collect();
    text.push_str(
        &keep
            .iter()
            .map(|&i| trace.names[i].clone())
            .collect::<Vec<_>>()
            .join(","),
    );
    text.push('\n');
    for r in 0..time.len() {
        let row: Vec<String> = keep
            .iter()
            .map(|&i| format!("{:?}", trace.cols[i][r]))
            .collect();
        text.push_str(&row.join(","));
        text.push('\n');
    }
    std::fs::write(d.join("measured.csv"), text).unwrap();
    let m = json_of(
        Command::new(exe("bench-server"))
            .args(["metrics", "--json", "--t0", "0", "--trace"])
            .arg(d.join("measured.csv")),
    );
    let found = m["transitions"].as_array().unwrap();
    assert_eq!(found.len(), 1, "{m}");
    assert_eq!(found[0]["kind"], sim["transitions"][0]["kind"]);

    // The same directory run again without transitions: no figure of the earlier run is left.
    json_of(
        Command::new(exe("bench-server"))
            .args([
                "simulate",
                "--controller",
                "off",
                "--json",
                "--mode",
                "cd",
                "--out",
            ])
            .arg(d.join("sim")),
    );
    assert!(!d.join("sim/transition-1.png").exists());
}

/// In real time the shift happens as in simulate (the trace may differ where a command came
/// late), nothing is lost and the verdict is its counters'.
#[test]
fn a_shift_in_real_time_loses_nothing_and_is_rated() {
    let _g = serial();
    let d = scratch("transitions-realtime");
    let r = common::realtime_report(
        Command::new(exe("bench-server"))
            .args([
                "run",
                "--timing",
                "realtime",
                "--controller",
                "off",
                "--json",
                "--mode",
                "cd",
            ])
            .arg("--scenario")
            .arg(example("shift-2-3.toml"))
            .arg("--out")
            .arg(&d),
    );
    assert_eq!(r["trace_complete"], true, "{r}");
    let t = &r["transitions"];
    assert_eq!(t.as_array().unwrap().len(), 1, "{t}");
    assert_eq!(t[0]["kind"]["to_gear"], 3);
    let trace = table(Path::new(r["trace_csv"].as_str().unwrap()));
    assert_eq!(trace.column("gear").unwrap().last(), Some(&3.0));
    // Every row the run counted is in the file (a realtime run records one per step).
    // (An overrun skipped under the `skip` policy is a step fewer, counted as such.)
    let rows = r["timing"]["rows"].as_u64().unwrap();
    assert_eq!(
        rows,
        r["timing"]["steps"].as_u64().unwrap(),
        "{}",
        r["timing"]
    );
    assert_eq!(trace.column("t_s").unwrap().len() as u64, rows);
}

#[test]
fn mode_switches_and_an_engine_start_end_in_the_mode_asked_for() {
    let d = scratch("transitions-modes");
    for (file, mode, from, to) in [
        (
            "series-to-parallel.toml",
            "cs-series",
            "cs-series",
            "cs-parallel",
        ),
        ("engine-start.toml", "cd", "cd", "cs-parallel"),
    ] {
        let r = simulate(&d.join(file), mode, &example(file));
        let t = &r["transitions"][0];
        assert_eq!(t["kind"]["type"], "mode_switch", "{file}: {t}");
        assert_eq!(t["kind"]["from"], from, "{file}");
        assert_eq!(t["kind"]["to"], to, "{file}");
        let trace = table(&d.join(file).join("trace.csv"));
        let m = trace.column("mode").unwrap();
        assert_eq!(*m.last().unwrap(), 2.0, "{file}: ends in cs-parallel");
        assert!(trace.column("locked_cl1").unwrap().last() == Some(&1.0));
        assert!(trace.column("locked_cl2").unwrap().last() == Some(&1.0));
    }
    // The engine start's heat: Cl1 slipping while it cranks and while it closes.
    let r = simulate(&d.join("again"), "cd", &example("engine-start.toml"));
    let e = r["transitions"][0]["slip_energy_j"].as_f64().unwrap();
    assert!(e > 500.0, "slip energy {e} J");
}

/// The PI controller across a shift: its law is the same in every state, the control unit splits
/// its wheel torque; `simulate` and a lockstep `run` give the same trace, the shift happens and
/// is rated, and the PI's integrator shows the torque interruption it cannot see coming.
#[test]
fn the_pi_controller_drives_a_shift_in_simulate_and_lockstep_alike() {
    let _g = serial();
    let d = scratch("transitions-pi");
    let shift = example("shift-2-3.toml");
    let pi = d.join("pi.toml");
    std::fs::write(
        &pi,
        "kind = \"pi\"\nkp_nm_per_mps2 = 300.0\nki_nm_per_mps2_s = 2000.0\n",
    )
    .unwrap();
    let mut reports = Vec::new();
    for args in [
        vec!["simulate", "--mode", "cd"],
        vec!["run", "--timing", "lockstep", "--mode", "cd"],
    ] {
        let v = json_of(
            Command::new(exe("bench-server"))
                .args(&args)
                .args(["--json", "--controller-config"])
                .arg(&pi)
                .arg("--scenario")
                .arg(&shift)
                .arg("--out")
                .arg(d.join(args[0])),
        );
        reports.push(v);
    }
    let (sim, run) = (&reports[0], &reports[1]);
    assert_eq!(sim["controller"], "pi", "{sim}");
    assert_verdict_matches_counters(run);
    assert_eq!(run["trace_sha256"], sim["trace_sha256"]);
    assert_eq!(run["transitions"], sim["transitions"]);
    let t = &sim["transitions"][0];
    assert_eq!(t["kind"]["type"], "shift", "{t}");
    assert_eq!(t["kind"]["to_gear"], 3, "{t}");
    let trace = table(&d.join("simulate/trace.csv"));
    assert_eq!(trace.column("gear").unwrap().last(), Some(&3.0));
    // While Cl2 is open the front delivers nothing and the PI's integral grows against the dip.
    let (locked, u_i) = (
        trace.column("locked_cl2").unwrap(),
        trace.column("u_i_nm").unwrap(),
    );
    let open = locked.iter().position(|l| *l == 0.0).unwrap();
    let closed = open + locked[open..].iter().position(|l| *l == 1.0).unwrap();
    assert!(
        u_i[closed] > u_i[open] + 10.0,
        "integral {} -> {}",
        u_i[open],
        u_i[closed]
    );
}

#[test]
fn what_cannot_run_with_transitions_is_refused_by_name() {
    let d = scratch("transitions-refused");
    let shift = example("shift-2-3.toml");
    // An external controller commands the machines of one mode and is not told the driveline's
    // state: refused before anything waits for it. A plant FMU has no clutches the control unit
    // could operate: refused offline and as a run.
    let fmu = d.join("plant.fmu");
    let o = Command::new(exe("bench-server"))
        .args(["export-fmu", "--out"])
        .arg(&fmu)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let plant = format!("fmu:{}", fmu.display());
    for (args, needle) in [
        (
            vec!["run", "--timing", "lockstep", "--controller", "external"],
            "an ECU over CAN or an external controller",
        ),
        (vec!["simulate", "--plant", &plant], "not a plant FMU"),
        (
            vec!["run", "--timing", "lockstep", "--plant", &plant],
            "not a plant FMU",
        ),
    ] {
        let out = Command::new(exe("bench-server"))
            .args(&args)
            .args(["--mode", "cd", "--scenario"])
            .arg(&shift)
            .arg("--out")
            .arg(d.join("refused"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    // A bad request names its event; a start gear the AMT does not have, the gears it has.
    for (i, (text, needles)) in [
        (
            "duration_s = 2\n[[event]]\nt_s = 1\nsignal = \"gear_request\"\nvalue = 9\n",
            ["event[0]", "gear_request"],
        ),
        (
            "duration_s = 2\ninitial_gear = 7\n[[event]]\nt_s = 1\nsignal = \"engine_start\"\n",
            ["initial_gear = 7", "6 gears"],
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let bad = d.join(format!("bad{i}.toml"));
        std::fs::write(&bad, text).unwrap();
        let out = Command::new(exe("bench-server"))
            .args(["simulate", "--controller", "off", "--scenario"])
            .arg(&bad)
            .arg("--out")
            .arg(d.join("bad"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{text}");
        assert!(needles.iter().all(|n| err.contains(n)), "{err}");
    }
}

#[test]
fn compare_transitions_puts_each_case_side_by_side_and_its_exit_is_its_targets() {
    // On the paper's vehicle (the defaults' noisy accelerometer: the next test).
    let d = scratch("transitions-compare");
    let paper = d.join("paper.toml");
    std::fs::write(&paper, plant::params::paper_toml()).unwrap();
    let out = Command::new(exe("bench-server"))
        .args([
            "compare",
            "--transitions",
            "--robustness",
            "--json",
            "--params",
        ])
        .arg(&paper)
        .arg("--out")
        .arg(&d)
        .output()
        .unwrap();
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    let all = r["all_targets_met"].as_bool().unwrap();
    assert_eq!(out.status.success(), all, "exit status is the verdict");
    // The grid ran on the machine's cores; one cell at a time judges it the same.
    let serial = Command::new(exe("bench-server"))
        .args([
            "compare",
            "--transitions",
            "--robustness",
            "--json",
            "--jobs",
            "1",
            "--params",
        ])
        .arg(&paper)
        .arg("--out")
        .arg(d.join("serial"))
        .output()
        .unwrap();
    let serial: Value = serde_json::from_slice(&serial.stdout).unwrap();
    assert_eq!(serial["robustness"], r["robustness"]);
    assert_eq!(serial["robustness"].as_array().unwrap().len(), 5);
    let cases = r["transitions"].as_array().unwrap();
    assert_eq!(cases.len(), 5);
    for c in cases {
        let name = c["case"].as_str().unwrap();
        assert!(d.join(format!("transition-{name}.png")).is_file(), "{name}");
        assert!(
            d.join(format!("transition-{name}-controlled.png"))
                .is_file(),
            "{name}"
        );
        for which in ["uncontrolled", "coordinated", "controlled"] {
            assert!(c[which]["transition"].is_object(), "{name} {which}: {c}");
        }
        // The two runs differ only where the coordination acts.
        let targets = c["targets"].as_array().unwrap();
        for which in ["coordinated:", "controlled:"] {
            let clamp = targets.iter().find(|t| {
                let w = t["what"].as_str().unwrap();
                w.starts_with(which) && w.contains("clamped")
            });
            assert_eq!(
                clamp.unwrap()["pass"],
                true,
                "{name} {which} within the machines' limits"
            );
        }
        // The controller's targets decide; the control unit's alone are reported.
        for t in targets {
            let w = t["what"].as_str().unwrap();
            assert_eq!(t["binding"], w.starts_with("controlled:"), "{t}");
        }
        // Every target's verdict is its value against its limit.
        for t in targets {
            let (v, l) = (t["value"].as_f64().unwrap(), t["limit"].as_f64().unwrap());
            let at_least = t["what"].as_str().unwrap().contains("(x)");
            assert_eq!(
                t["pass"],
                if at_least { v >= l } else { v <= l },
                "{name}: {t}"
            );
        }
    }
    // The grid: 81 vehicles per case; a case passes when every cell met every target.
    let grid = r["robustness"].as_array().unwrap();
    assert_eq!(grid.len(), 5);
    let mut grid_pass = true;
    for g in grid {
        assert_eq!(g["cells"], 81, "{g}");
        let cells_ok = g["targets"]
            .as_array()
            .unwrap()
            .iter()
            .all(|t| t["binding"] == false || t["failed_cells"] == 0);
        let pass = cells_ok && g["cells_without_transition"] == 0;
        assert_eq!(g["pass"], pass, "{g}");
        grid_pass &= pass;
    }
    let nominal_pass = cases.iter().all(|c| {
        c["targets"]
            .as_array()
            .unwrap()
            .iter()
            .all(|t| t["pass"] == true || t["binding"] == false)
    });
    assert_eq!(all, nominal_pass && grid_pass);
    // The paper's controller meets the targets on every vehicle of the grid.
    assert!(
        all,
        "{}",
        serde_json::to_string_pretty(&r["robustness"]).unwrap()
    );
    let case = |n: &str| cases.iter().find(|c| c["case"] == n).unwrap();
    // The REM's fill: the shift's peak-to-peak acceleration at least 3x smaller.
    let shift = case("shift-2-3");
    let pp = |w: &str| {
        shift[w]["transition"]["peak_to_peak_mps2"]
            .as_f64()
            .unwrap()
    };
    assert!(pp("uncontrolled") > 3.0 * pp("coordinated"), "{shift}");
    // Series -> parallel at constant pedal within 0.3 m/s2 peak to peak.
    let s2p = case("series-to-parallel");
    let p = s2p["coordinated"]["transition"]["peak_to_peak_mps2"]
        .as_f64()
        .unwrap();
    assert!(p <= 0.3, "{s2p}");
    // ... and the controller's, smoother than the control unit alone in every case.
    for c in cases {
        let pp = |w: &str| c[w]["transition"]["peak_to_peak_mps2"].as_f64().unwrap();
        assert!(pp("controlled") < pp("coordinated"), "{c}");
    }
}

/// On the embedded defaults (typical actuators, the noisy accelerometer, encoders, wheel speeds
/// every 10 ms) the scheduled controller, which cannot follow a copy of the vehicle, closes on
/// the measurement only its 12 Hz observer and carries the wheel speed on between messages
/// (`controller::Scheduled::design_config`): every controlled target of every case is met on
/// the nominal vehicle for three seeds of the noise, and on every vehicle of the grid. (With
/// the fixed-mode design's 150 Hz observer and PD a shift rang at 3.5 m/s2 peak to peak and
/// two transitions never locked up.)
#[test]
fn on_the_defaults_noisy_accelerometer_the_scheduled_controller_meets_every_transition_target() {
    let d = scratch("transitions-defaults");
    let run = |extra: &[&str], dir: &Path| {
        let out = Command::new(exe("bench-server"))
            .args(["compare", "--transitions", "--json"])
            .args(extra)
            .arg("--out")
            .arg(dir)
            .output()
            .unwrap();
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(
            out.status.success(),
            r["all_targets_met"].as_bool().unwrap(),
            "exit status is the verdict"
        );
        (out.status.success(), r)
    };
    let failed = |r: &Value| -> Vec<String> {
        r["transitions"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|c| c["targets"].as_array().unwrap().iter())
            .filter(|t| t["binding"] == true && t["pass"] != true)
            .map(|t| t.to_string())
            .collect()
    };
    let (ok, r) = run(&["--robustness"], &d.join("seed0"));
    let grid_failed: Vec<_> = r["robustness"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|g| g["pass"] != true)
        .collect();
    assert!(ok, "nominal: {:?}\ngrid: {grid_failed:?}", failed(&r));
    for seed in [1, 2] {
        let text =
            plant::params::DEFAULT_PARAMS_TOML.replace("\nseed = 0 ", &format!("\nseed = {seed} "));
        assert_ne!(text, plant::params::DEFAULT_PARAMS_TOML);
        let p = d.join(format!("seed{seed}.toml"));
        std::fs::write(&p, text).unwrap();
        let (ok, r) = run(
            &["--params", p.to_str().unwrap()],
            &d.join(format!("s{seed}")),
        );
        assert!(ok, "seed {seed}: {:?}", failed(&r));
    }
}

#[test]
fn a_shift_map_shifts_up_through_the_gears_where_its_lines_say() {
    let d = scratch("transitions-shift-map");
    let r = simulate(&d, "cd", &example("shift-map.toml"));
    let shifts: Vec<(u64, u64)> = r["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            assert_eq!(t["kind"]["type"], "shift", "{t}");
            (
                t["kind"]["from_gear"].as_u64().unwrap(),
                t["kind"]["to_gear"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(shifts, vec![(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)]);
    // Each up-shift starts in the step the speed the control unit reads (the wheel speeds'
    // message: the defaults' 10 ms cycle, held) crosses the map's line at 60 % pedal.
    let trace = table(&d.join("trace.csv"));
    let (t, v) = (
        trace.column("t_s").unwrap(),
        trace.column("speed_meas_mps").unwrap(),
    );
    // upshift_speed_mps at 60 % pedal: the 50 % value + 0.2 (100 % - 50 %).
    let line = [5.4, 9.6, 13.8, 18.0, 22.2];
    for (i, tr) in r["transitions"].as_array().unwrap().iter().enumerate() {
        let t0 = tr["t_start_s"].as_f64().unwrap();
        let k = t.iter().position(|x| (*x - t0).abs() < 1e-9).unwrap();
        assert!(
            v[k] > line[i] && v[k - 1] <= line[i] + 1e-3,
            "shift {i} at {} m/s",
            v[k]
        );
    }
}

/// The paper's controller across transitions: one design per mode and gear, the commanding one
/// the driveline's (the trace's `design_mode`/`design_gear` follow its `mode`/`gear`); at a
/// lock-up the command does not step (every design tracked the loop: the new one's request
/// differs from the old one's in that step by far less than its observer's share, which a
/// design started cold would lose); the lockstep run over the processes (the driveline in the
/// plant's sample, the controller's trim in its command) gives the same trace, bit for bit.
#[test]
fn the_paper_controller_switches_its_design_with_the_driveline_without_a_bump() {
    let _g = serial();
    let d = scratch("transitions-paper");
    // With the coordinated control unit, as a controller that smooths transitions runs, on the
    // paper's vehicle (ideal actuators, no sensor chain: the scheduled controller does not
    // follow a model, and closing its loops on the default's noisy accelerometer it rings).
    let defaults = Command::new(exe("bench-server"))
        .args(["defaults", "paper"])
        .output()
        .unwrap();
    let params = d.join("coordinated.toml");
    let mut text = String::from_utf8(defaults.stdout).unwrap();
    text.push_str("\n[tcu]\nrem_fill = true\n");
    std::fs::write(&params, text).unwrap();
    for (file, mode, lockups) in [
        ("shift-2-3.toml", "cd", 1),
        ("series-to-parallel.toml", "cs-series", 1),
        ("engine-start.toml", "cd", 1),
        ("parallel-to-series.toml", "cs-parallel", 0),
    ] {
        let dir = d.join(file);
        let out = Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--mode", mode, "--scenario"])
            .arg(example(file))
            .arg("--params")
            .arg(&params)
            .arg("--out")
            .arg(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{file}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let sim: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(sim["transitions"].as_array().unwrap().len(), 1, "{file}");
        let t = table(&dir.join("trace.csv"));
        let col = |n: &str| t.column(n).unwrap();
        let (m, g, dm, dg) = (
            col("mode"),
            col("gear"),
            col("design_mode"),
            col("design_gear"),
        );
        let (u, dob, jump) = (
            col("wheel_torque_req_nm"),
            col("u_dob_nm"),
            col("u_transfer_nm"),
        );
        let mut switches = 0;
        let mut at_lockup = 0;
        for k in 0..m.len() {
            assert_eq!(
                dm[k], m[k],
                "{file} row {k}: the design's mode is the driveline's"
            );
            if m[k] != 0.0 {
                assert_eq!(dg[k], g[k], "{file} row {k}: ... and its gear");
            }
            if k > 0 && (dm[k], dg[k]) != (dm[k - 1], dg[k - 1]) {
                switches += 1;
                // At any switch (a clutch opening too, where the acceleration steps and the
                // two models read the step differently) the transfer ramps.
                assert!(
                    jump[k].abs() <= 0.02 * u[k].abs(),
                    "{file} row {k}: the command stepped by {} Nm at the switch (u {} Nm)",
                    jump[k],
                    u[k]
                );
                // Into a mode with more connected (a clutch locked): bumpless.
                if m[k] > m[k - 1] {
                    at_lockup += 1;
                    assert!(
                        jump[k].abs() <= 0.01 * u[k].abs() && jump[k].abs() <= 0.05 * dob[k].abs(),
                        "{file} row {k}: the command stepped by {} Nm at the switch (u {} Nm, observer {} Nm)",
                        jump[k],
                        u[k],
                        dob[k]
                    );
                }
            } else {
                assert_eq!(jump[k], 0.0, "{file} row {k}");
            }
        }
        assert!(switches >= 1, "{file}: no design switch");
        assert_eq!(at_lockup, lockups, "{file}");
        // Smoother than the control unit alone: its peak-to-peak acceleration in the transition.
        let pp = sim["transitions"][0]["peak_to_peak_mps2"].as_f64().unwrap();
        let alone = simulate(&d.join(format!("{file}-off")), mode, &example(file));
        let pp_off = alone["transitions"][0]["peak_to_peak_mps2"]
            .as_f64()
            .unwrap();
        assert!(
            pp < 0.5 * pp_off,
            "{file}: {pp} vs {pp_off} m/s2 uncontrolled"
        );
    }
    let out = Command::new(exe("bench-server"))
        .args([
            "run",
            "--timing",
            "lockstep",
            "--json",
            "--mode",
            "cd",
            "--scenario",
        ])
        .arg(example("shift-2-3.toml"))
        .arg("--params")
        .arg(&params)
        .arg("--out")
        .arg(d.join("run"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_verdict_matches_counters(&run);
    let sim = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--mode", "cd", "--scenario"])
            .arg(example("shift-2-3.toml"))
            .arg("--params")
            .arg(&params)
            .arg("--out")
            .arg(d.join("sim")),
    );
    assert_eq!(run["trace_sha256"], sim["trace_sha256"]);
    assert_eq!(run["transitions"], sim["transitions"]);
}
