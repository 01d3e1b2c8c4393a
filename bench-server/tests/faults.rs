//! Fault injection and the plant's fallback: a stalled controller, dropped and delayed commands,
//! falsified sensors and a derated machine, each applied at its step by the process that owns the
//! signal, repeatable bit for bit in lockstep, shown in the trace and the report; and the way back
//! from the safe state without a torque step (bumpless recovery).

use std::process::Command;

use serde_json::Value;

mod common;
use common::{exe, json_of, scratch, serial};

use bench_server::offline::{Drive, RunSpec, run};
use hil_runtime::scenario::Scenario;
use plant::{Mode, Params, Source};

fn scenario(faults: &str) -> Scenario {
    Scenario::from_toml_str(
        &format!(
            "name = \"fault\"\nduration_s = 4.0\n[[event]]\nt_s = 1.0\nsignal = \"pedal_pct\"\nvalue = 40.0\n{faults}"
        ),
        None,
    )
    .unwrap()
}

fn stall(t_s: f64, duration_s: f64) -> String {
    format!("[[fault]]\nt_s = {t_s}\nduration_s = {duration_s}\nkind = \"stall_controller\"\n")
}

fn simulate(mode: Mode, sc: &Scenario) -> bench_server::offline::Run {
    simulate_with(&Params::default(), mode, sc)
}

fn simulate_with(params: &Params, mode: Mode, sc: &Scenario) -> bench_server::offline::Run {
    run(&RunSpec {
        params: params.clone(),
        mode,
        scenario: sc.clone(),
        drive: Drive::Scenario(controller::ControllerSpec::default()),
    })
    .unwrap()
}

/// On the paper's vehicle (ideal actuators, no sensor chain).
#[test]
fn a_50_ms_controller_stall_recovers_without_a_bump_in_every_mode() {
    stall_recovers(&Params::paper(), true);
}

/// The same on the defaults: the noisy accelerometer of issue 14's design point and the typical actuators:
/// the controller follows its copy of the vehicle ([`controller::follow`]); after the gap the
/// copy is put where the vehicle is (rolling, its shafts loaded: `Plant::set_loaded`). The ramp,
/// the limits and the bounds hold as above, for the follower with noise and for the designed
/// controller with the same actuators and chain and no noise (which does not follow); the
/// follower within 0.1 of the designed one's peak and 0.25 of its value at +250 ms. (Before the
/// observer and the PD were held through the ramp, the designed one overshot by 0.36 m/s^2 in
/// cs-series and was 0.21 short at +250 ms in cd: a ~15 Hz limit cycle against the gate's
/// 5 Nm/step ramp for its whole 250 ms window.)
#[test]
fn a_50_ms_stall_of_the_model_following_controller_recovers_without_a_bump() {
    let p = Params::default();
    assert!(controller::ControllerConfig::default().follow.active(&p));
    let mut quiet = p.clone();
    quiet.sensors.accel_noise_rms_mps2 = 0.0;
    assert!(
        !controller::ControllerConfig::default()
            .follow
            .active(&quiet)
    );
    let noisy = stall_recovers(&p, true);
    let designed = stall_recovers(&quiet, true);
    for (mode, (n, d)) in Mode::ALL.iter().zip(noisy.iter().zip(&designed)) {
        assert!(
            n.0 <= d.0 + 0.1,
            "{mode}: peak {} after the stall, designed {}",
            n.0,
            d.0
        );
        assert!(
            (n.1 - d.1).abs() <= 0.25,
            "{mode}: {} at +250 ms, designed {}",
            n.1,
            d.1
        );
    }
}

/// The stall of 3.0-3.05 s in every mode: the fallback sequence, the ramp and the limits, no
/// swing below zero torque's; with `bounded`, the overshoot, the value 250 ms after and the
/// 300 ms after the ramp's window ends (the observer taking over again) within 0.1 m/s^2 of the
/// acceleration before. Returns each mode's peak and value at +250 ms.
fn stall_recovers(params: &Params, bounded: bool) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let (t0, t1) = (3.0, 3.05);
    let ramp = hil_runtime::plan::DEFAULT_RAMP_NM_PER_STEP;
    for mode in Mode::ALL {
        let r = simulate_with(params, mode, &scenario(&stall(t0, t1 - t0)));
        // What zero torque gives: the same stall, never ended.
        let z = simulate_with(params, mode, &scenario(&stall(t0, 0.99)));
        let tr = &r.trace;
        let t = tr.column("t_s").unwrap();
        let a = tr.column("accel_mps2").unwrap();
        let state = tr.column("command_state").unwrap();
        let i = |x: f64| t.iter().position(|&v| v >= x - 1e-9).unwrap();
        let (i0, i1, i2) = (i(t0), i(t1), i(t1 + 0.25));
        let pre = a[i0 - 100..i0].iter().sum::<f64>() / 100.0;
        // The plant held, then went to its safe state, then ramped back.
        assert_eq!(state[i0 - 1], 0.0, "{mode}");
        assert!(
            state[i0..i1].contains(&1.0) && state[i0..i1].contains(&2.0),
            "{mode}"
        );
        assert_eq!(
            state[i1], 3.0,
            "{mode}: ramping once the controller answers again"
        );
        let topo = plant::Topology::new(params, mode);
        for s in Source::ALL.into_iter().filter(|&s| topo.connected(s)) {
            let q = tr.column(&format!("torque_{}_nm", s.as_str())).unwrap();
            let w = tr.column(&format!("speed_{}_rad_s", s.as_str())).unwrap();
            for k in i1..=i2 {
                let step = (q[k] - q[k - 1]).abs();
                assert!(
                    step <= ramp + 1e-9,
                    "{mode} {s:?}: a {step} Nm step at {}",
                    t[k]
                );
                let (lo, hi) = topo.limits()[s].bounds(w[k]);
                assert!(
                    q[k] > lo + 1.0 && q[k] < hi - 1.0,
                    "{mode} {s:?}: {} Nm at a limit ({lo}, {hi}) at {} s",
                    q[k],
                    t[k]
                );
            }
        }
        let after = &a[i1..=i2];
        let max = after.iter().cloned().fold(f64::MIN, f64::max);
        let min = after.iter().cloned().fold(f64::MAX, f64::min);
        let zero_min = z.trace.column("accel_mps2").unwrap()[i1..=i2]
            .iter()
            .cloned()
            .fold(f64::MAX, f64::min);
        eprintln!(
            "{mode}: pre {pre:.3} m/s2, after the stall max {max:.3} min {min:.3} (zero torque: {zero_min:.3}), at +250 ms {:.3}",
            a[i2]
        );
        assert!(
            min >= zero_min,
            "{mode}: a swing to {min}, below zero torque's {zero_min}"
        );
        if bounded {
            assert!(max <= pre + 0.1, "{mode}: overshoot to {max} from {pre}");
            assert!(
                (a[i2] - pre).abs() <= 0.1,
                "{mode}: {} 250 ms after the stall, {pre} before",
                a[i2]
            );
            let end = state.iter().rposition(|&s| s == 3.0).unwrap();
            let off = a[end..end + 300]
                .iter()
                .map(|x| (x - pre).abs())
                .fold(0.0, f64::max);
            assert!(
                off <= 0.1,
                "{mode}: {off} off the acceleration before within 300 ms of the ramp's end at {} s",
                t[end]
            );
        }
        out.push((max, a[i2]));
    }
    out
}

/// A scenario file with `faults` for the processes.
fn scenario_file(d: &std::path::Path, faults: &str) -> std::path::PathBuf {
    let p = d.join("s.toml");
    std::fs::write(
        &p,
        format!(
            "name = \"fault\"\nduration_s = 4.0\n[[event]]\nt_s = 1.0\nsignal = \"pedal_pct\"\nvalue = 40.0\n{faults}"
        ),
    )
    .unwrap();
    p
}

const MANY: &str = r#"
[[fault]]
t_s = 1.5
duration_s = 0.03
kind = "stall_controller"
[[fault]]
t_s = 2.0
duration_s = 0.01
kind = "drop_commands"
[[fault]]
t_s = 2.2
duration_s = 0.05
kind = "delay_commands"
delay_ms = 4
[[fault]]
t_s = 2.5
duration_s = 0.1
kind = "sensor_noise"
signal = "accel_mps2"
rms = 0.2
seed = 42
[[fault]]
t_s = 2.7
duration_s = 0.1
kind = "sensor_bias"
signal = "speed_mps"
value = 1.0
[[fault]]
t_s = 2.9
duration_s = 0.1
kind = "sensor_stuck"
signal = "speed_rem_rad_s"
[[fault]]
t_s = 3.2
duration_s = 0.2
kind = "torque_derate"
machine = "rem"
pct = 30
"#;

#[test]
fn injected_faults_repeat_bit_for_bit_and_show_in_trace_and_report() {
    let _serial = serial();
    let d = scratch("faults-lockstep");
    let sc = scenario_file(&d, MANY);
    let lockstep = |out: &str| {
        json_of(
            Command::new(exe("bench-server"))
                .args([
                    "run",
                    "--timing",
                    "lockstep",
                    "--json",
                    "--mode",
                    "cs-series",
                ])
                .arg("--scenario")
                .arg(&sc)
                .arg("--out")
                .arg(d.join(out)),
        )
    };
    let a = lockstep("a");
    let b = lockstep("b");
    let sim = json_of(
        Command::new(exe("bench-server"))
            .args(["simulate", "--json", "--mode", "cs-series", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(d.join("sim")),
    );
    assert_eq!(a["trace_sha256"], b["trace_sha256"]);
    assert_eq!(a["trace_sha256"], sim["trace_sha256"]);
    // Without the faults the trace differs: they acted.
    let clean = simulate(Mode::CsSeries, &scenario(""));
    assert_ne!(a["trace_sha256"], clean.trace_sha256.as_str());
    // Faults in the report, and the verdict: what the faults did is the test, not a failure.
    assert_eq!(a["faults"].as_array().unwrap().len(), 7);
    assert_eq!(a["faults"][2]["kind"], "delay_commands");
    assert_eq!(a["verdict"]["pass"], true, "{}", a["verdict"]);
    let c = &a["commands"];
    assert_eq!(c["dropped_by_fault"], 10, "{c}");
    assert_eq!(c["delayed_by_fault"], 50, "{c}");
    assert!(c["held_steps"].as_u64().unwrap() >= 19 + 10, "{c}");
    assert!(c["safe_state_steps"].as_u64().unwrap() >= 10, "{c}");
    assert_eq!(c["safe_state_steps_outside_faults"], 0, "{c}");
    // The trace's faults column: each fault's bit on its steps only.
    let csv = a["trace_csv"].as_str().unwrap();
    let tr = hil_runtime::trace::Table::read_path(std::path::Path::new(csv)).unwrap();
    let t = tr.column("t_s").unwrap();
    let f = tr.column("faults").unwrap();
    let bits_at = |x: f64| f[t.iter().position(|&v| v >= x - 1e-9).unwrap()] as u32;
    assert_eq!(bits_at(1.49), 0);
    assert_eq!(bits_at(1.5), 1 << 2);
    assert_eq!(bits_at(2.0), 1 << 0);
    assert_eq!(bits_at(2.2), 1 << 1);
    assert_eq!(bits_at(2.55), 1 << 4);
    assert_eq!(bits_at(3.3), 1 << 6);
    assert_eq!(bits_at(3.45), 0);
    assert_eq!(
        f.iter().filter(|&&x| x != 0.0).count(),
        30 + 10 + 50 + 100 + 100 + 100 + 200
    );
    // The derating cut the REM's request to 30 % of its limit; its torque follows within the
    // actuator's lag and rate limit (never up while above the cut, at most 50 Nm a step down),
    // and is there within 10 ms.
    let q = tr.column("torque_rem_nm").unwrap();
    let w = tr.column("speed_rem_rad_s").unwrap();
    let topo = plant::Topology::new(&Params::default(), Mode::CsSeries);
    let start = t.iter().position(|&v| v >= 3.2 - 1e-9).unwrap();
    assert!(q[start - 1] > 0.4 * topo.limits()[Source::Rem].bounds(w[start]).1);
    for k in start..t.len() {
        if f[k] as u32 & (1 << 6) != 0 {
            let (_, hi) = topo.limits()[Source::Rem].bounds(w[k]);
            let cut = 0.3 * hi;
            if q[k - 1] > cut {
                assert!(q[k] <= q[k - 1] + 1e-9, "{} Nm at {} s", q[k], t[k]);
                // (A step's mean torque: where the ramp at the limit gives way to the lag, the
                // two steps' means may differ by up to 5.4 % more than the limit's step, as the
                // sampled model checks the limit at the step's end: plant/src/actuator.rs.)
                assert!(q[k - 1] - q[k] <= 50.0 * 1.055, "{} Nm at {} s", q[k], t[k]);
            } else {
                assert!(q[k] <= cut + 1e-9, "{} Nm at {} s", q[k], t[k]);
            }
            if k >= start + 10 {
                assert!(q[k] <= cut + 1e-3 * hi, "{} Nm at {} s", q[k], t[k]);
            }
        }
    }
}

#[test]
fn a_bad_fault_entry_is_refused_naming_its_key() {
    let d = scratch("faults-bad");
    for (text, key) in [
        (
            "[[fault]]\nt_s = 1\nduration_s = 0.1\nkind = \"delay_commands\"\n",
            "fault[0].delay_ms",
        ),
        (
            "[[fault]]\nt_s = 1\nduration_s = 0.1\nkind = \"melt\"\n",
            "fault[0].kind",
        ),
        (
            "[[fault]]\nt_s = 1\nduration_s = 0.1\nkind = \"sensor_bias\"\nsignal = \"accel_mps2\"\nvalue = 1\nrate = 0.5\n",
            "fault[0].rate",
        ),
        (
            "[[fault]]\nt_s = 9\nduration_s = 0.1\nkind = \"drop_commands\"\n",
            "fault[0].t_s",
        ),
        // A CAN fault needs a bus: simulate has none.
        (
            "[[fault]]\nt_s = 1\nduration_s = 0.1\nkind = \"can_drop\"\nmessage = \"TorqueRequest\"\nrate = 0.5\n",
            "fault[0]: kind = \"can_drop\" acts on a CAN bus",
        ),
        (
            "[[fault]]\nt_s = 1\nduration_s = 0.1\nkind = \"can_corrupt\"\nmessage = \"TorqueRequest\"\nrate = 1.5\n",
            "fault[0].rate",
        ),
    ] {
        let sc = scenario_file(&d, text);
        let out = Command::new(exe("bench-server"))
            .args(["simulate", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(d.join("o"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains(key) && err.contains("s.toml"), "{key}: {err}");
    }
}

#[test]
fn a_realtime_stall_is_a_real_one_and_the_plant_recovers_from_it() {
    let _serial = serial();
    let d = scratch("faults-realtime");
    let sc = scenario_file(&d, &stall(2.0, 0.05));
    let r: Value = common::realtime_report(
        Command::new(exe("bench-server"))
            .args(["run", "--timing", "realtime", "--json", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(d.join("out")),
    );
    let t = &r["timing"];
    // The controller slept 50 ms: the plant saw the answers late, held, went safe, ramped back.
    assert!(t["late_commands"].as_u64().unwrap() >= 40, "{t}");
    let c = &r["commands"];
    assert!(c["safe_state_steps"].as_u64().unwrap() >= 20, "{c}");
    assert!(c["ramp_steps"].as_u64().unwrap() >= 200, "{c}");
    // ... which the verdict puts down to the fault, not to the bench.
    assert!(
        t["late_commands_outside_faults"].as_u64().unwrap()
            < t["late_commands"].as_u64().unwrap() - 40,
        "{t}"
    );
    // The fault's own safe-state steps are put down to it (at least the 20 above); a VM stall
    // elsewhere in the run may add safe-state steps of its own, counted outside the faults (the
    // run then fails its budgets, as `realtime_report` checks against the counters): what a slow
    // machine still guarantees is the attribution, not that no other stall happened.
    let outside = c["safe_state_steps_outside_faults"].as_u64().unwrap();
    assert!(
        c["safe_state_steps"].as_u64().unwrap() >= outside + 20,
        "{c}"
    );
    assert_eq!(
        r["states_lost_in_faults"], 0,
        "50 ms fit the controller's buffer"
    );
    let tr = hil_runtime::trace::Table::read_path(std::path::Path::new(
        r["trace_csv"].as_str().unwrap(),
    ))
    .unwrap();
    let state = tr.column("command_state").unwrap();
    assert!(state.contains(&2.0) && state.contains(&3.0));
    let ramp = hil_runtime::plan::DEFAULT_RAMP_NM_PER_STEP;
    let q = tr.column("torque_rem_nm").unwrap();
    for k in 1..q.len() {
        if state[k] == 2.0 || state[k] == 3.0 {
            assert!((q[k] - q[k - 1]).abs() <= ramp + 1e-9, "step {k}");
        }
    }
}

/// A slow trim as the residual observer (`[follow] q_cutoff_hz` = 0.1, which halves cd's grid
/// cases over the kick limit, README "Model following") would take a torque the vehicle could
/// not apply, or what a speed sensor's fault put into the residual angle, out only over
/// seconds. So the plant reports a derating as the torque it applied (`command_state` 4, the
/// copy gets it), a residual speed beyond what the lashes make is not taken
/// (`residual_speed_limit_rad_s` = 2, the default), and with the trim the residual angle
/// forgets (`twist_forget_hz` = 0.5). Four faults in one cs-series run, each followed by a
/// window before the next: the REM's encoder stuck for 0.1 s (1.5 s), a wheel-speed message 1
/// m/s off (2.7 s) and 0.3 m/s off (4.0 s) for 0.1 s, the REM derated to 30 % for 0.2 s (3.2
/// s). With the trim the vehicle is within 0.1 m/s^2 of its copy in every window; on the
/// defaults (8 Hz, trimming through the tip) within 0.1 after the derating and the 0.3 m/s
/// fault on six noise seeds, and within 0.25 / 0.15 in the stuck encoder's two windows (which
/// count it sticks at decides: below); the trim without the gate is 0.5 off after the 1 m/s
/// fault, without the forgetting 0.3-0.45 after the stuck encoder and the 0.3 m/s fault.
#[test]
fn after_a_sensor_fault_or_a_derating_the_follower_takes_the_vehicle_back_to_its_copy() {
    let sc = Scenario::from_toml_str(
        "name = \"fault\"\nduration_s = 5.5\n[[event]]\nt_s = 1.0\nsignal = \"pedal_pct\"\nvalue = 40.0\n\
         [[fault]]\nt_s = 1.5\nduration_s = 0.1\nkind = \"sensor_stuck\"\nsignal = \"speed_rem_rad_s\"\n\
         [[fault]]\nt_s = 2.7\nduration_s = 0.1\nkind = \"sensor_bias\"\nsignal = \"speed_mps\"\nvalue = 1.0\n\
         [[fault]]\nt_s = 3.2\nduration_s = 0.2\nkind = \"torque_derate\"\nmachine = \"rem\"\npct = 30\n\
         [[fault]]\nt_s = 4.0\nduration_s = 0.1\nkind = \"sensor_bias\"\nsignal = \"speed_mps\"\nvalue = 0.3\n",
        None,
    )
    .unwrap();
    // The windows: stuck encoder, 1 m/s, derating, 0.3 m/s.
    let windows = [(2.5, 2.7), (3.1, 3.2), (3.7, 4.0), (5.0, 5.5)];
    let gaps = |cfg: controller::ControllerConfig, seed: u64| {
        let mut params = Params::default();
        params.sensors.seed = seed;
        let r = run(&RunSpec {
            params,
            mode: Mode::CsSeries,
            scenario: sc.clone(),
            drive: Drive::Scenario(controller::ControllerSpec::Paper(cfg)),
        })
        .unwrap();
        let t = r.trace.column("t_s").unwrap().to_vec();
        let a = r.trace.column("accel_mps2").unwrap();
        let m = r.trace.column("accel_model_mps2").unwrap();
        let gap = windows.map(|(lo, hi)| {
            t.iter()
                .zip(a.iter().zip(m))
                .filter(|(ti, _)| **ti >= lo && **ti < hi)
                .map(|(_, (x, y))| (x - y).abs())
                .fold(0.0f64, f64::max)
        });
        let state = r.trace.column("command_state").unwrap().to_vec();
        (gap, t, state)
    };
    let default = controller::ControllerConfig::default();
    assert_eq!(default.follow.q_cutoff_hz(Mode::CsSeries), 8.0);
    let mut trim = default.clone();
    trim.follow.q_cutoff_hz_by_mode.cs_series = Some(0.1);
    trim.follow.twist_forget_hz = 0.5;
    let (on, t, state) = gaps(trim.clone(), 0);
    for (i, g) in on.iter().enumerate() {
        assert!(*g < 0.1, "trim, window {i}: {g} m/s^2 off the copy {on:?}");
    }
    // On the defaults, over six noise seeds. The stuck encoder's surge, which lasts until the
    // fast observer's fade after the tip, depends on the count the encoder sticks at (1.5
    // rad/s a count): 1 s after it the vehicle is 0.09-0.11 or 0.19-0.24 m/s^2 off its copy
    // by seed, with the rise's last sample held as before 2026-12-25 (seeds 0-5: 0.097 0.188
    // 0.100 0.202 0.202 0.237) and with its trend (0.195 0.092 0.095 0.194 0.098 0.108); 0.1
    // held on seed 0 only by that draw. So its windows are bounded by what every seed
    // meets, the later faults' by 0.1.
    for seed in 0..6 {
        let (fast, ..) = gaps(default.clone(), seed);
        for (i, (g, limit)) in fast.iter().zip([0.25, 0.15, 0.1, 0.1]).enumerate() {
            assert!(
                *g < limit,
                "8 Hz, seed {seed}, window {i}: {g} m/s^2 off the copy {fast:?} (limit {limit})"
            );
        }
    }
    // The derating reported: on its steps only, and on most of them (where the request was cut).
    let derated: Vec<f64> = t
        .iter()
        .zip(&state)
        .filter(|(_, s)| **s == 4.0)
        .map(|(t, _)| *t)
        .collect();
    assert!(
        derated.len() > 100,
        "{} steps reported derated",
        derated.len()
    );
    assert!(
        derated.iter().all(|t| (3.2 - 1e-9..3.4 - 1e-9).contains(t)),
        "{derated:?}"
    );
    let mut no_gate = trim.clone();
    no_gate.follow.residual_speed_limit_rad_s = 0.0;
    let (g, ..) = gaps(no_gate, 0);
    assert!(g[1] > 0.3, "without the gate after 1 m/s: {g:?}");
    let mut no_forget = trim;
    no_forget.follow.twist_forget_hz = 0.0;
    let (g, ..) = gaps(no_forget, 0);
    assert!(g[0] > 0.2 && g[3] > 0.2, "without forgetting: {g:?}");
}
