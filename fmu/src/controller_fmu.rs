//! A co-simulation FMU as the run's controller.
//!
//! At step `k` the bench sets the inputs the FMU declares (the measurement at `k`), calls
//! `doStep(k·dt, dt)` and reads the torque requests it commands over `[k, k+1)`: the outputs
//! at the end of the communication step, as an FMI master records them (fmpy included), so a
//! controller FMU computes its command from the inputs of the same step, like a native one.
//! Every other Real output it declares is an internal signal, written to the trace under its
//! own name.

use std::path::Path;

use controller::{ControllerInput, DriveCommand, DriveController};
use plant::{MachineTorques, Mode, Params, Topology};

use crate::model::{Causality, Fmu};
use crate::{FmuError, FmuMapping, bind, initialize};

/// The bench variables a controller FMU may read, in this order. `driveline_mode` is the
/// driveline's state as the trace's `mode` column (0 cs-series, 1 charge depleting, 2
/// cs-parallel) and `driveline_gear` the AMT's engaged gear, both as the plant reports them each
/// step on a run with mode, gear or engine requests; on a fixed-mode run, the run's mode and the
/// parameter file's gear.
pub const CONTROLLER_INPUTS: [&str; 9] = [
    "accel_mps2",
    "speed_mps",
    "pedal_pct",
    "brake_torque_nm",
    "speed_ice_rad_s",
    "speed_fem_rad_s",
    "speed_rem_rad_s",
    "driveline_mode",
    "driveline_gear",
];

/// A mode as the FMU's `driveline_mode` input and the trace's `mode` column.
fn mode_number(m: Mode) -> f64 {
    Mode::ALL.iter().position(|x| *x == m).unwrap_or(0) as f64
}

/// What a controller FMU writes: the machine torque requests (those it declares; the others are
/// 0) or, instead, a wheel-torque request that the bench splits as for the uncontrolled vehicle.
pub const CONTROLLER_OUTPUTS: [&str; 4] = [
    "torque_req_ice_nm",
    "torque_req_fem_nm",
    "torque_req_rem_nm",
    "wheel_torque_req_nm",
];

/// The most internal signals a controller's trace carries.
pub const MAX_SIGNALS: usize = 14;

/// Trace columns the bench writes itself: an FMU's internal output of one of these names would
/// be ambiguous.
const RESERVED: [&str; 8] = [
    "t_s",
    "pedal_pct",
    "wheel_torque_req_nm",
    "brake_torque_nm",
    "grade_pct",
    "command_state",
    "faults",
    "accel_mps2",
];

enum Drive {
    // Output slots of the ICE, FEM, REM requests (None: 0 Nm).
    Machines([Option<usize>; 3]),
    // Output slot of the wheel-torque request.
    Wheel(usize),
}

/// A controller FMU behind [`DriveController`].
pub struct FmuController {
    fmu: Fmu,
    mapping: FmuMapping,
    stop_s: Option<f64>,
    dt_s: f64,
    in_vr: Vec<u32>,
    in_which: Vec<usize>,
    in_val: Vec<f64>,
    out_vr: Vec<u32>,
    out_val: Vec<f64>,
    drive: Drive,
    n_torque_outputs: usize,
    signal_names: Vec<String>,
    topology: Topology,
    // `driveline_mode`, `driveline_gear` of a fixed-mode run.
    fixed_driveline: [f64; 2],
    last: DriveCommand,
    failure: Option<String>,
}

impl FmuController {
    /// Loads, instantiates and initialises the FMU at `path` as the controller of the vehicle
    /// `params` in `mode` at step `dt_s` (`stop_s`: the run's end, told to the FMU).
    pub fn open(
        path: &Path,
        mapping: &FmuMapping,
        params: &Params,
        mode: Mode,
        dt_s: f64,
        stop_s: Option<f64>,
    ) -> Result<FmuController, FmuError> {
        let known: Vec<&str> = CONTROLLER_INPUTS
            .iter()
            .chain(CONTROLLER_OUTPUTS.iter())
            .copied()
            .collect();
        mapping.check_names(path, &known)?;
        let mut fmu = Fmu::open(path, "controller", &mapping.open_options())?;
        let (mut in_vr, mut in_which) = (Vec::new(), Vec::new());
        for (i, name) in CONTROLLER_INPUTS.iter().enumerate() {
            if let Some(vr) = bind(&fmu, mapping, name, Causality::Input)? {
                in_vr.push(vr);
                in_which.push(i);
            }
        }
        let mut out_vr = Vec::new();
        let mut machine = [None; 3];
        for (i, name) in CONTROLLER_OUTPUTS[..3].iter().enumerate() {
            if let Some(vr) = bind(&fmu, mapping, name, Causality::Output)? {
                machine[i] = Some(out_vr.len());
                out_vr.push(vr);
            }
        }
        let drive = if machine.iter().any(Option::is_some) {
            Drive::Machines(machine)
        } else if let Some(vr) = bind(&fmu, mapping, "wheel_torque_req_nm", Causality::Output)? {
            out_vr.push(vr);
            Drive::Wheel(0)
        } else {
            return Err(FmuError::Variable {
                fmu: fmu.label().to_string(),
                msg: format!(
                    "no torque output: a controller FMU declares torque_req_ice_nm, torque_req_fem_nm, torque_req_rem_nm or wheel_torque_req_nm (renamed in the mapping's [variables]); its outputs: {}",
                    fmu.info().names(Causality::Output).join(", ")
                ),
            });
        };
        let n_torque_outputs = out_vr.len();
        let used: Vec<u32> = out_vr.clone();
        let mut signal_names = Vec::new();
        for v in &fmu.info().variables {
            if v.causality == Causality::Output && v.real && !used.contains(&v.vr) {
                if RESERVED.contains(&v.name.as_str())
                    || CONTROLLER_OUTPUTS.contains(&v.name.as_str())
                    || v.name.starts_with("torque_")
                    || v.name.starts_with("speed_")
                    || v.name.starts_with("twist_")
                {
                    return Err(FmuError::Variable {
                        fmu: fmu.label().to_string(),
                        msg: format!(
                            "output {:?} has the name of a trace column the bench writes itself: rename it in the FMU",
                            v.name
                        ),
                    });
                }
                signal_names.push(v.name.clone());
                out_vr.push(v.vr);
            }
        }
        if signal_names.len() > MAX_SIGNALS {
            return Err(FmuError::Variable {
                fmu: fmu.label().to_string(),
                msg: format!(
                    "{} internal outputs ({}): the trace carries at most {MAX_SIGNALS}",
                    signal_names.len(),
                    signal_names.join(", ")
                ),
            });
        }
        initialize(&mut fmu, mapping, stop_s)?;
        Ok(FmuController {
            in_val: vec![0.0; in_vr.len()],
            out_val: vec![0.0; out_vr.len()],
            fmu,
            mapping: mapping.clone(),
            stop_s,
            dt_s,
            in_vr,
            in_which,
            out_vr,
            drive,
            n_torque_outputs,
            signal_names,
            topology: Topology::new(params, mode),
            fixed_driveline: [mode_number(mode), f64::from(params.gear)],
            last: DriveCommand {
                torque: MachineTorques::default(),
                wheel_torque_req_nm: f64::NAN,
                ..Default::default()
            },
            failure: None,
        })
    }

    /// The FMU.
    pub fn fmu(&self) -> &Fmu {
        &self.fmu
    }

    /// Whether it commands a wheel-torque request (`wheel_torque_req_nm`), which the bench
    /// splits, rather than the machines' torques: only such a controller can drive a run with
    /// mode, gear or engine requests, where the vehicle's control unit does the split.
    pub fn commands_wheel_torque(&self) -> bool {
        matches!(self.drive, Drive::Wheel(_))
    }

    fn fail(&mut self, k: u64, what: std::fmt::Arguments<'_>) -> DriveCommand {
        // Allocates, once: the run is over for this controller.
        self.failure = Some(format!(
            "controller FMU {}: {what} at step {k} (t = {:.3} s)",
            self.fmu.label(),
            k as f64 * self.dt_s
        ));
        self.last
    }
}

impl DriveController for FmuController {
    fn signal_names(&self) -> &[String] {
        &self.signal_names
    }

    fn step(&mut self, input: &ControllerInput, signals: &mut [f64]) -> DriveCommand {
        if self.failure.is_some() {
            return self.last;
        }
        let [mode, gear] = input.driveline.map_or(self.fixed_driveline, |d| {
            [mode_number(d.mode), d.gear as f64]
        });
        let all = [
            input.accel_mps2,
            input.speed_mps,
            input.pedal_pct,
            input.brake_torque_nm,
            input.machine_speed_rad_s[0],
            input.machine_speed_rad_s[1],
            input.machine_speed_rad_s[2],
            mode,
            gear,
        ];
        for (v, &i) in self.in_val.iter_mut().zip(&self.in_which) {
            *v = all[i];
        }
        let k = input.k;
        if let Err(f) = self.fmu.set_real(&self.in_vr, &self.in_val) {
            return self.fail(k, format_args!("{f}"));
        }
        if let Err(f) = self.fmu.do_step(k as f64 * self.dt_s, self.dt_s) {
            return self.fail(k, format_args!("{f}"));
        }
        if let Err(f) = self.fmu.get_real(&self.out_vr, &mut self.out_val) {
            return self.fail(k, format_args!("{f}"));
        }
        if let Some(i) = self.out_val.iter().position(|v| !v.is_finite()) {
            let name = if i < self.n_torque_outputs {
                let names: Vec<&str> = match self.drive {
                    Drive::Machines(m) => (0..3)
                        .filter(|&j| m[j].is_some())
                        .map(|j| CONTROLLER_OUTPUTS[j])
                        .collect(),
                    Drive::Wheel(_) => vec!["wheel_torque_req_nm"],
                };
                names[i].to_string()
            } else {
                self.signal_names[i - self.n_torque_outputs].clone()
            };
            let call = match self.fmu.info().version {
                crate::FmiVersion::V2 => "fmi2GetReal",
                crate::FmiVersion::V3 => "fmi3GetFloat64",
            };
            let v = self.out_val[i];
            return self.fail(k, format_args!("{call} gave {name} = {v}"));
        }
        let cmd = match self.drive {
            Drive::Machines(m) => {
                let t = |j: usize| m[j].map_or(0.0, |s| self.out_val[s]);
                DriveCommand {
                    torque: MachineTorques {
                        ice_nm: t(0),
                        fem_nm: t(1),
                        rem_nm: t(2),
                    },
                    wheel_torque_req_nm: f64::NAN,
                    ..Default::default()
                }
            }
            Drive::Wheel(s) => {
                let w = self.out_val[s];
                DriveCommand {
                    torque: self.topology.split_wheel_torque(w),
                    wheel_torque_req_nm: w,
                    ..Default::default()
                }
            }
        };
        signals.copy_from_slice(&self.out_val[self.n_torque_outputs..]);
        self.last = cmd;
        cmd
    }

    fn reset(&mut self) {
        let r = self
            .fmu
            .reset()
            .map_err(|failure| FmuError::Call {
                fmu: self.fmu.label().to_string(),
                failure,
                during: "resetting",
            })
            .and_then(|()| initialize(&mut self.fmu, &self.mapping, self.stop_s));
        if let Err(e) = r {
            self.failure = Some(format!("controller {e}"));
        }
        self.last = DriveCommand {
            torque: MachineTorques::default(),
            wheel_torque_req_nm: f64::NAN,
            ..Default::default()
        };
    }

    fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }
}

impl Drop for FmuController {
    fn drop(&mut self) {
        if self.failure.is_none() {
            let _ = self.fmu.terminate();
        }
    }
}
