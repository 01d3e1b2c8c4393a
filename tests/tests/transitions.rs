//! Transitions of the switchable plant (clutch lock-up with an engine start, an AMT shift)
//! against an independent event-located scipy solution (`tests/reference/clutch.py`), and
//! their physical invariants.

use std::fmt::Write as _;
use std::process::Command;

use hil_tests::transitions::{self, Run};
use hil_tests::{reference_python, scratch_dir, workspace_root};

/// Writes the case and inputs of `run`, runs the reference, returns its rows
/// (t, accel, speed, slip1, slip2, locked1, locked2).
fn reference(name: &str, run: &Run) -> Option<Vec<[f64; 7]>> {
    let py = reference_python()?;
    let dir = scratch_dir(name);
    let case = serde_json::json!({
        "topology": run.plant.topology(),
        "x0": run.x0,
        "locked": run.locked0,
        "dir": [0.0, 0.0],
    });
    std::fs::write(dir.join("case.json"), case.to_string()).unwrap();
    let mut csv = String::from(
        "t_s,torque_ice_nm,torque_fem_nm,torque_rem_nm,brake_torque_nm,grade_pct,cap_cl1_nm,cap_cl2_nm,gear\n",
    );
    for r in &run.rows {
        writeln!(
            csv,
            "{:?},{:?},{:?},{:?},0,0,{:?},{:?},{}",
            r.t_s, r.torque_nm[0], r.torque_nm[1], r.torque_nm[2], r.cap_nm[0], r.cap_nm[1], r.gear
        )
        .unwrap();
    }
    std::fs::write(dir.join("inputs.csv"), csv).unwrap();
    // The plant's side, for a look when the comparison fails.
    let mut plant_csv = String::from(
        "t_s,accel_mps2,speed_mps,slip_cl1_rad_s,slip_cl2_rad_s,locked_cl1,locked_cl2\n",
    );
    for r in &run.rows {
        writeln!(
            plant_csv,
            "{:?},{:?},{:?},{:?},{:?},{},{}",
            r.t_s,
            r.accel_mps2,
            r.speed_mps,
            r.slip_rad_s[0],
            r.slip_rad_s[1],
            u8::from(r.locked[0]),
            u8::from(r.locked[1])
        )
        .unwrap();
    }
    std::fs::write(dir.join("plant.csv"), plant_csv).unwrap();
    let out = Command::new(py)
        .arg(workspace_root().join("tests/reference/clutch.py"))
        .arg(dir.join("case.json"))
        .arg(dir.join("inputs.csv"))
        .arg(dir.join("ref.csv"))
        .output()
        .expect("run clutch.py");
    assert!(
        out.status.success(),
        "clutch.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{}", String::from_utf8_lossy(&out.stderr).trim());
    let text = std::fs::read_to_string(dir.join("ref.csv")).unwrap();
    Some(
        text.lines()
            .skip(1)
            .map(|l| {
                let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                std::array::from_fn(|i| v[i])
            })
            .collect(),
    )
}

struct Agreement {
    accel_max_err: f64,
    accel_rms_err: f64,
    accel_scale: f64,
    slip_scale: f64,
    speed_max_err: f64,
    slip_max_err: f64,
    lock_steps: Vec<(usize, usize, usize)>,
}

fn agreement(run: &Run, r: &[[f64; 7]]) -> Agreement {
    assert_eq!(run.rows.len(), r.len());
    let mut a = Agreement {
        accel_max_err: 0.0,
        accel_rms_err: 0.0,
        accel_scale: 0.0,
        slip_scale: 0.0,
        speed_max_err: 0.0,
        slip_max_err: 0.0,
        lock_steps: Vec::new(),
    };
    for (k, (row, rr)) in run.rows.iter().zip(r).enumerate() {
        a.accel_max_err = a.accel_max_err.max((row.accel_mps2 - rr[1]).abs());
        a.accel_scale = a.accel_scale.max(rr[1].abs());
        a.accel_rms_err += (row.accel_mps2 - rr[1]).powi(2);
        a.slip_scale = a.slip_scale.max(rr[3].abs()).max(rr[4].abs());
        a.speed_max_err = a.speed_max_err.max((row.speed_mps - rr[2]).abs());
        a.slip_max_err = a
            .slip_max_err
            .max((row.slip_rad_s[0] - rr[3]).abs())
            .max((row.slip_rad_s[1] - rr[4]).abs());
        for j in 0..2 {
            let prev = k.checked_sub(1);
            let plant_locks = prev.is_some_and(|p| !run.rows[p].locked[j]) && row.locked[j];
            let ref_locks = prev.is_some_and(|p| r[p][5 + j] == 0.0) && rr[5 + j] == 1.0;
            if plant_locks || ref_locks {
                a.lock_steps
                    .push((j, k, usize::from(plant_locks) * 2 + usize::from(ref_locks)));
            }
        }
    }
    a.accel_rms_err = (a.accel_rms_err / r.len() as f64).sqrt();
    a
}

fn check(name: &str, run: &Run) {
    let Some(r) = reference(name, run) else {
        return;
    };
    let a = agreement(run, &r);
    eprintln!(
        "{name}: accel max error {:.3e} m/s2 ({:.4} % of max |a| {:.3}), RMS {:.2e} ({:.4} %), speed {:.2e} m/s, slip {:.2e} rad/s (of {:.1}), lock-ups {:?}",
        a.accel_max_err,
        100.0 * a.accel_max_err / a.accel_scale,
        a.accel_scale,
        a.accel_rms_err,
        100.0 * a.accel_rms_err / a.accel_scale,
        a.speed_max_err,
        a.slip_max_err,
        a.slip_scale,
        a.lock_steps
    );
    // Each lock-up in the same step in both (3 = both; a lone 2 or 1 is a miss).
    assert!(!a.lock_steps.is_empty(), "{name}: no lock-up");
    assert!(
        a.lock_steps.iter().all(|l| l.2 == 3),
        "{name}: lock-ups differ (clutch, step, 2 plant / 1 reference): {:?}",
        a.lock_steps
    );
    // The tolerances of the tip-in checks (tests/reference.rs): the largest error within 1 % of
    // the acceleration's scale (there: the steady tip-in acceleration; here the largest, as a
    // transition has no steady state), the RMS within 0.1 %, speeds within 1 mm/s; slip speeds
    // within 0.1 % of the largest slip.
    assert!(
        a.accel_max_err <= 1e-2 * a.accel_scale,
        "{name}: acceleration"
    );
    assert!(
        a.accel_rms_err <= 1e-3 * a.accel_scale,
        "{name}: acceleration RMS"
    );
    assert!(a.speed_max_err <= 1e-3, "{name}: speed");
    assert!(a.slip_max_err <= 1e-3 * a.slip_scale, "{name}: slip");
}

#[test]
fn an_engine_start_and_cl1_lock_up_match_the_event_located_reference() {
    check("clutch-engine-start", &transitions::engine_start(0.001));
}

#[test]
fn an_amt_shift_with_cl2_synchronisation_matches_the_event_located_reference() {
    check("clutch-gear-shift", &transitions::gear_shift(0.001));
}

/// Energy accounts of a run, J, from its states alone (the plant's own slip counter is
/// compared, not used): kinetic and spring energy at the ends, the machines' work, the losses
/// (viscous, Coulomb, road, dampers) and the clutches' heat (capacity x slip) integrated by the
/// trapezoidal rule between samples.
#[derive(Debug)]
struct Energy {
    stored_change_j: f64,
    machine_work_j: f64,
    losses_j: f64,
    slip_heat_j: f64,
}

impl Energy {
    fn residual_j(&self) -> f64 {
        self.machine_work_j - self.losses_j - self.slip_heat_j - self.stored_change_j
    }
}

fn energy(run: &Run, from_s: f64, to_s: f64) -> Energy {
    let topo = run.plant.topology();
    let n = topo.n();
    let sw = topo.switching().expect("switchable");
    let road = topo.road();
    let r = topo.tyre_radius_m();
    let ratio = |row: &transitions::Row, i: usize| {
        if i == sw.clutch_spring[1] {
            sw.gear_ratios[row.gear - 1]
        } else {
            topo.springs()[i].ratio
        }
    };
    let slipping = |row: &transitions::Row, i: usize| {
        sw.clutch_spring
            .iter()
            .position(|&s| s == i)
            .is_some_and(|j| !row.locked[j])
    };
    let stored = |row: &transitions::Row| {
        let kinetic: f64 = (0..n)
            .map(|i| 0.5 * topo.nodes()[i].inertia_kgm2 * row.x[n + i].powi(2))
            .sum();
        let springs: f64 = topo
            .springs()
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let e = (row.twist_rad[i].abs() - s.backlash_half_rad).max(0.0);
                0.5 * s.stiffness_nm_per_rad * e * e
            })
            .sum();
        kinetic + springs
    };
    let loss_power = |row: &transitions::Row| {
        let mut p = 0.0;
        for (i, nd) in topo.nodes().iter().enumerate() {
            let w = row.x[n + i];
            p += nd.viscous_nm_s_per_rad * w * w
                + nd.coulomb_nm * (w / nd.coulomb_speed_rad_s).clamp(-1.0, 1.0) * w;
        }
        let v = row.x[n + topo.body()] * r;
        let roll = road.rolling_coefficient * road.mass_kg * plant::params::GRAVITY_MPS2;
        p += (road.drag_n_s2_per_m2 * v * v.abs()
            + roll * (v / road.standstill_speed_mps).clamp(-1.0, 1.0))
            * v;
        for (i, s) in topo.springs().iter().enumerate() {
            if slipping(row, i) {
                continue;
            }
            let rate = row.x[n + s.a] / ratio(row, i) - row.x[n + s.b];
            let tw = row.twist_rad[i];
            let al = s.backlash_half_rad;
            let acting = if al == 0.0 {
                true
            } else if tw.abs() < al {
                false
            } else {
                // The no-tension rule: open while spring and damper would pull.
                let t = s.stiffness_nm_per_rad * (tw - al * tw.signum())
                    + s.damping_nm_s_per_rad * rate;
                t * tw > 0.0
            };
            if acting {
                p += s.damping_nm_s_per_rad * rate * rate;
            }
        }
        p
    };
    let heat_power = |row: &transitions::Row| -> f64 {
        (0..2)
            .map(|j| row.cap_nm[j] * row.slip_rad_s[j].abs())
            .sum()
    };
    let src = topo.source_nodes();
    let rows: Vec<_> = run
        .rows
        .iter()
        .filter(|row| row.t_s >= from_s - 1e-12 && row.t_s <= to_s + 1e-12)
        .collect();
    let mut e = Energy {
        stored_change_j: stored(rows[rows.len() - 1]) - stored(rows[0]),
        machine_work_j: 0.0,
        losses_j: 0.0,
        slip_heat_j: 0.0,
    };
    for w in rows.windows(2) {
        let (a, b) = (w[0], w[1]);
        let h = b.t_s - a.t_s;
        for (s, node) in plant::Source::ALL.iter().zip([src.ice, src.fem, src.rem]) {
            if let Some(i) = node {
                e.machine_work_j += a.torque_nm[*s as usize] * 0.5 * (a.x[n + i] + b.x[n + i]) * h;
            }
        }
        e.losses_j += 0.5 * (loss_power(a) + loss_power(b)) * h;
        // Slip over the step with the step's capacity (held from a to b).
        let heat_a: f64 = heat_power(&transitions::Row {
            cap_nm: a.cap_nm,
            ..a.clone()
        });
        let heat_b: f64 = heat_power(&transitions::Row {
            cap_nm: a.cap_nm,
            ..b.clone()
        });
        e.slip_heat_j += 0.5 * (heat_a + heat_b) * h;
    }
    e
}

/// Over the shift and over the engine start, the energy balances: what the machines put in is
/// what is stored, lost and turned into clutch heat, within 1 % of the machines' work; the
/// clutch heat so computed is the plant's own count within 2 %; and the vehicle's speed is
/// continuous (no step changes it by more than its acceleration allows).
#[test]
fn energy_balances_over_a_shift_and_an_engine_start_and_speed_is_continuous() {
    for (name, run, window) in [
        ("gear shift", transitions::gear_shift(1e-4), (0.5, 1.0)),
        ("engine start", transitions::engine_start(1e-4), (1.2, 2.0)),
    ] {
        let e = energy(&run, window.0, window.1);
        let plant_heat: f64 = plant::Clutch::ALL
            .iter()
            .map(|c| run.plant.clutch_slip_energy_j(*c))
            .sum();
        eprintln!(
            "{name}: {e:?}, residual {:.2} J ({:.3} % of the machines' work, {:.2} % of the heat), plant's heat count {plant_heat:.2} J",
            e.residual_j(),
            100.0 * e.residual_j() / e.machine_work_j.abs(),
            100.0 * e.residual_j() / e.slip_heat_j,
        );
        assert!(
            e.slip_heat_j > 100.0,
            "{name}: a transition with clutch slip"
        );
        assert!(
            e.residual_j().abs() <= 0.01 * e.machine_work_j.abs(),
            "{name}: energy does not balance"
        );
        assert!(
            (plant_heat - e.slip_heat_j).abs() <= 0.02 * e.slip_heat_j,
            "{name}: the plant's slip energy"
        );
        for w in run.rows.windows(2) {
            let dt = w[1].t_s - w[0].t_s;
            let dv = (w[1].speed_mps - w[0].speed_mps).abs();
            let a = w[0].accel_mps2.abs().max(w[1].accel_mps2.abs());
            assert!(
                dv <= 2.0 * a * dt + 1e-9,
                "{name}: speed jumps at {} s",
                w[0].t_s
            );
        }
    }
}
