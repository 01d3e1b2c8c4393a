//! Helpers shared by the bench's cross-crate integration tests (`tests/tests/*.rs`).

use std::path::PathBuf;
use std::process::Command;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// A fresh, empty scratch directory under the target directory, unique per test name.
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = workspace_root()
        .join("target")
        .join("test-scratch")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// The Python interpreter with numpy and scipy for reference checks: `HIL_PYTHON`, else
/// `python3`. Returns `None` only when `HIL_SKIP_REFERENCE=1` says to skip; otherwise a missing
/// interpreter or scipy fails the calling test with instructions.
pub fn reference_python() -> Option<String> {
    reference_python_with(&["numpy", "scipy"])
}

/// The Python interpreter (as [`reference_python`]) that can import `modules` (e.g. `hdrh`, the
/// HdrHistogram project's Python implementation; `can`, python-can; `cantools`).
pub fn reference_python_with(modules: &[&str]) -> Option<String> {
    if std::env::var("HIL_SKIP_REFERENCE").as_deref() == Ok("1") {
        eprintln!("HIL_SKIP_REFERENCE=1: reference check skipped");
        return None;
    }
    let py = std::env::var("HIL_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let import = format!("import {}", modules.join(", "));
    let ok = Command::new(&py)
        .args(["-c", &import])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "{py} cannot `{import}`: run the tests with tests/run.sh (it installs tests/requirements.txt \
         in a virtualenv and sets HIL_PYTHON), or set HIL_SKIP_REFERENCE=1 to skip reference checks"
    );
    Some(py)
}

/// Scripted transitions of the switchable plant (`plant::Topology::switchable`), driven by the
/// library directly: what the clutch reference and the energy checks replay.
pub mod transitions {
    use plant::{Clutch, Mode, Params, Plant, PlantInput, Topology};

    /// One 1 ms step: what was held over it (from row `k` to `k + 1`) and what the plant
    /// measured at its start.
    #[derive(Debug, Clone, Default)]
    pub struct Row {
        /// s.
        pub t_s: f64,
        /// Applied torques over the step (ICE, FEM, REM), Nm.
        pub torque_nm: [f64; 3],
        /// Capacities over the step (Cl1, Cl2), Nm.
        pub cap_nm: [f64; 2],
        /// Gear over the step.
        pub gear: usize,
        /// Measured at the start of the step.
        pub accel_mps2: f64,
        /// m/s.
        pub speed_mps: f64,
        /// Slip speeds (Cl1, Cl2), rad/s at the clutch.
        pub slip_rad_s: [f64; 2],
        /// Lock states at the start of the step.
        pub locked: [bool; 2],
        /// The whole state at the start of the step (angles, speeds).
        pub x: Vec<f64>,
        /// Spring deflections at the start of the step (b side), rad.
        pub twist_rad: Vec<f64>,
    }

    /// A scripted run: the plant, its initial state and its rows.
    pub struct Run {
        /// The plant at the end.
        pub plant: Plant,
        /// State, lock states at step 0.
        pub x0: Vec<f64>,
        /// Lock states at step 0.
        pub locked0: [bool; 2],
        /// One row per step, plus the last sample.
        pub rows: Vec<Row>,
    }

    fn run(
        p: &Params,
        mode: Mode,
        dt_s: f64,
        speed_mps: f64,
        steps: usize,
        mut script: impl FnMut(usize, f64, &mut Plant) -> PlantInput,
    ) -> Run {
        let mut plant =
            Plant::from_topology(Topology::switchable(p, mode), dt_s).expect("switchable plant");
        plant.set_initial_speed(speed_mps);
        let x0 = plant.state().to_vec();
        let locked0 = Clutch::ALL.map(|c| plant.clutch_locked(c));
        let mut rows = Vec::with_capacity(steps + 1);
        for k in 0..=steps {
            let y = plant.measure();
            let mut row = Row {
                t_s: k as f64 * dt_s,
                accel_mps2: y.accel_mps2,
                speed_mps: y.speed_mps,
                slip_rad_s: Clutch::ALL.map(|c| plant.clutch_slip_rad_s(c)),
                locked: Clutch::ALL.map(|c| plant.clutch_locked(c)),
                x: plant.state().to_vec(),
                twist_rad: y.twist_rad[..plant.topology().springs().len()].to_vec(),
                ..Row::default()
            };
            if k < steps {
                let input = script(k, k as f64 * dt_s, &mut plant);
                row.torque_nm = plant.step(&input).to_array();
                row.cap_nm = Clutch::ALL.map(|c| plant.clutch_capacity_nm(c));
                row.gear = plant.gear();
            } else {
                row.gear = plant.gear();
            }
            rows.push(row);
        }
        Run {
            plant,
            x0,
            locked0,
            rows,
        }
    }

    /// Charge depleting at 10 m/s in 3rd with 600 Nm at the wheels; from 1.2 s the engine is
    /// enabled and Cl1 slips at 60 Nm, the FEM's drive cranking it; it fires at its firing
    /// speed and drives 30 Nm; Cl1 locks when the engine catches the AMT input, then clamps
    /// fully: charge-sustaining parallel. 2.5 s.
    pub fn engine_start(dt_s: f64) -> Run {
        let p = Params {
            gear: 3,
            ..Params::default()
        };
        let steps = (2.5 / dt_s).round() as usize;
        let mut drive = None;
        run(
            &p,
            Mode::ChargeDepleting,
            dt_s,
            10.0,
            steps,
            |_, t, plant| {
                let d = *drive.get_or_insert_with(|| plant.topology().split_wheel_torque(600.0));
                let mut input = PlantInput {
                    torque_request: d,
                    ..Default::default()
                };
                if t >= 1.2 - 1e-12 {
                    plant.set_engine_enabled(true);
                    let cap = if plant.clutch_locked(Clutch::Cl1) {
                        350.0
                    } else {
                        60.0
                    };
                    plant.set_clutch_capacity(Clutch::Cl1, cap);
                }
                if plant.ice_running() {
                    input.torque_request.ice_nm = 30.0;
                }
                input
            },
        )
    }

    /// An AMT up-shift 2 -> 3 in charge depleting at 8 m/s with 800 Nm at the wheels: the
    /// FEM's torque ramps out (0.5-0.6 s), Cl2 opens (0.6 s), 3rd is selected (0.62 s), Cl2
    /// closes at 100 Nm (0.65 s) and its friction synchronises the AMT input; once locked it
    /// clamps fully and the FEM's torque ramps back in over 0.1 s. 1.5 s.
    pub fn gear_shift(dt_s: f64) -> Run {
        let p = Params {
            gear: 2,
            ..Params::default()
        };
        let steps = (1.5 / dt_s).round() as usize;
        let mut drive = None;
        let mut locked_at: Option<f64> = None;
        run(
            &p,
            Mode::ChargeDepleting,
            dt_s,
            8.0,
            steps,
            |_, t, plant| {
                let d = *drive.get_or_insert_with(|| plant.topology().split_wheel_torque(800.0));
                let eps = 1e-12;
                let fem_scale = if t < 0.5 - eps {
                    1.0
                } else if locked_at.is_none() {
                    (1.0 - (t - 0.5) / 0.1).max(0.0)
                } else {
                    ((t - locked_at.unwrap()) / 0.1).min(1.0)
                };
                if t >= 0.6 - eps && locked_at.is_none() {
                    let cap = if t >= 0.65 - eps { 100.0 } else { 0.0 };
                    plant.set_clutch_capacity(Clutch::Cl2, cap);
                }
                if t >= 0.62 - eps && plant.gear() == 2 {
                    plant.select_gear(3).expect("Cl2 is open");
                }
                if t >= 0.65 - eps && locked_at.is_none() && plant.clutch_locked(Clutch::Cl2) {
                    locked_at = Some(t);
                    plant.set_clutch_capacity(Clutch::Cl2, 600.0);
                }
                let mut req = d;
                req.fem_nm *= fem_scale;
                PlantInput {
                    torque_request: req,
                    ..Default::default()
                }
            },
        )
    }
}
