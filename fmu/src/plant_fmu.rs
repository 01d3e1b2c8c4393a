//! A co-simulation FMU as the run's plant ([`plant::PlantModel`]).
//!
//! At step `k` the bench sets the torque requests, brake and grade of the step, calls
//! `doStep(k·dt, dt)` and reads the outputs, which are the measurement at `k + 1` (the next
//! state the controller sees). The bench's own structure of the vehicle (`--params`, `--mode`)
//! still gives the uncontrolled split and the torque limits an injected derating acts on; the FMU
//! applies its own limits, reported through `torque_*_nm` when it declares them.

use std::path::Path;

use plant::{MachineTorques, Mode, Params, PerSource, PlantInput, PlantModel, Sample, Topology};

use crate::model::{Causality, Fmu};
use crate::{FmuError, FmuMapping, bind, initialize};

/// The bench variables a plant FMU reads (at least one torque request).
pub const PLANT_INPUTS: [&str; 5] = [
    "torque_req_ice_nm",
    "torque_req_fem_nm",
    "torque_req_rem_nm",
    "brake_torque_nm",
    "grade_pct",
];

/// The bench variables a plant FMU writes: the first two required, the machine speeds and the
/// applied torques optional (0, and the requests, when not declared).
pub const PLANT_OUTPUTS: [&str; 8] = [
    "accel_mps2",
    "speed_mps",
    "speed_ice_rad_s",
    "speed_fem_rad_s",
    "speed_rem_rad_s",
    "torque_ice_nm",
    "torque_fem_nm",
    "torque_rem_nm",
];

/// A plant FMU behind [`PlantModel`].
pub struct FmuPlant {
    fmu: Fmu,
    topology: Topology,
    dt_s: f64,
    in_vr: Vec<u32>,
    in_which: Vec<usize>,
    in_val: Vec<f64>,
    out_vr: Vec<u32>,
    out_which: Vec<usize>,
    out_val: Vec<f64>,
    initial_speed_vr: Option<u32>,
    mapping: FmuMapping,
    stop_s: Option<f64>,
    initialized: bool,
    sample: Sample,
    k: u64,
    failure: Option<String>,
}

impl FmuPlant {
    /// Loads and instantiates the FMU at `path` as the plant (the bench's vehicle `params` in
    /// `mode` gives the split and limits); it is initialised by
    /// [`PlantModel::set_initial_speed`], which the engine calls before the first step.
    pub fn open(
        path: &Path,
        mapping: &FmuMapping,
        params: &Params,
        mode: Mode,
        dt_s: f64,
        stop_s: Option<f64>,
    ) -> Result<FmuPlant, FmuError> {
        let known: Vec<&str> = PLANT_INPUTS
            .iter()
            .chain(PLANT_OUTPUTS.iter())
            .chain(["initial_speed_mps"].iter())
            .copied()
            .collect();
        mapping.check_names(path, &known)?;
        let fmu = Fmu::open(path, "plant", &mapping.open_options())?;
        let (mut in_vr, mut in_which) = (Vec::new(), Vec::new());
        for (i, name) in PLANT_INPUTS.iter().enumerate() {
            if let Some(vr) = bind(&fmu, mapping, name, Causality::Input)? {
                in_vr.push(vr);
                in_which.push(i);
            }
        }
        let label = fmu.label().to_string();
        if !in_which.iter().any(|&i| i < 3) {
            return Err(FmuError::Variable {
                fmu: label,
                msg: format!(
                    "no torque input: a plant FMU declares torque_req_ice_nm, torque_req_fem_nm or torque_req_rem_nm as inputs (renamed in the mapping's [variables]); its inputs: {}",
                    fmu.info().names(Causality::Input).join(", ")
                ),
            });
        }
        let (mut out_vr, mut out_which) = (Vec::new(), Vec::new());
        for (i, name) in PLANT_OUTPUTS.iter().enumerate() {
            match bind(&fmu, mapping, name, Causality::Output)? {
                Some(vr) => {
                    out_vr.push(vr);
                    out_which.push(i);
                }
                None if i < 2 => {
                    return Err(FmuError::Variable {
                        fmu: label,
                        msg: format!(
                            "no output {:?} (the bench's {name}, required of a plant FMU); its outputs: {}",
                            mapping.fmu_name(name),
                            fmu.info().names(Causality::Output).join(", ")
                        ),
                    });
                }
                None => {}
            }
        }
        let initial_speed_vr = fmu
            .info()
            .variable(mapping.fmu_name("initial_speed_mps"))
            .filter(|v| v.real && v.causality == Causality::Parameter)
            .map(|v| v.vr);
        Ok(FmuPlant {
            in_val: vec![0.0; in_vr.len()],
            out_val: vec![0.0; out_vr.len()],
            fmu,
            topology: Topology::new(params, mode),
            dt_s,
            in_vr,
            in_which,
            out_vr,
            out_which,
            initial_speed_vr,
            mapping: mapping.clone(),
            stop_s,
            initialized: false,
            sample: Sample::default(),
            k: 0,
            failure: None,
        })
    }

    /// The FMU.
    pub fn fmu(&self) -> &Fmu {
        &self.fmu
    }

    /// Initialises the FMU (parameters of the mapping, then the initial speed) and reads its
    /// first outputs. Called by [`PlantModel::set_initial_speed`]; errors are kept as the
    /// plant's failure.
    fn init(&mut self, speed_mps: f64) -> Result<(), String> {
        let mut mapping = self.mapping.clone();
        if speed_mps != 0.0 {
            match self.initial_speed_vr {
                Some(_) => {
                    mapping.parameters.insert(
                        self.mapping.fmu_name("initial_speed_mps").to_string(),
                        speed_mps,
                    );
                }
                None => {
                    return Err(format!(
                        "plant FMU {}: the scenario starts at {speed_mps} m/s and the FMU has no parameter initial_speed_mps",
                        self.fmu.label()
                    ));
                }
            }
        }
        initialize(&mut self.fmu, &mapping, self.stop_s).map_err(|e| format!("plant {e}"))?;
        self.initialized = true;
        self.read_outputs()
    }

    fn read_outputs(&mut self) -> Result<(), String> {
        if let Err(f) = self.fmu.get_real(&self.out_vr, &mut self.out_val) {
            return Err(self.message(format_args!("{f}")));
        }
        let mut s = Sample {
            k: self.k,
            ..Default::default()
        };
        for (&i, &v) in self.out_which.iter().zip(&self.out_val) {
            if !v.is_finite() {
                let call = match self.fmu.info().version {
                    crate::FmiVersion::V2 => "fmi2GetReal",
                    crate::FmiVersion::V3 => "fmi3GetFloat64",
                };
                return Err(self.message(format_args!("{call} gave {} = {v}", PLANT_OUTPUTS[i])));
            }
            match i {
                0 => s.accel_mps2 = v,
                1 => s.speed_mps = v,
                2..=4 => s.machine_speed_rad_s[i - 2] = v,
                5 => s.applied.ice_nm = v,
                6 => s.applied.fem_nm = v,
                _ => s.applied.rem_nm = v,
            }
        }
        self.sample = s;
        Ok(())
    }

    fn message(&self, what: std::fmt::Arguments<'_>) -> String {
        format!(
            "plant FMU {}: {what} at step {} (t = {:.3} s)",
            self.fmu.label(),
            self.k,
            self.k as f64 * self.dt_s
        )
    }

    fn declares(&self, output: usize) -> bool {
        self.out_which.contains(&output)
    }
}

impl PlantModel for FmuPlant {
    fn topology(&self) -> &Topology {
        &self.topology
    }

    fn reports_twists(&self) -> bool {
        false
    }

    fn set_initial_speed(&mut self, speed_mps: f64) {
        if !self.initialized
            && let Err(e) = self.init(speed_mps)
        {
            self.failure = Some(e);
        }
    }

    fn measure(&self) -> Sample {
        self.sample
    }

    fn step(&mut self, input: &PlantInput, grade_pct: f64) -> MachineTorques {
        let req = input.torque_request;
        if self.failure.is_some() {
            return req;
        }
        let all = [
            req.ice_nm,
            req.fem_nm,
            req.rem_nm,
            input.brake_torque_nm,
            grade_pct,
        ];
        for (v, &i) in self.in_val.iter_mut().zip(&self.in_which) {
            *v = all[i];
        }
        let t = self.k as f64 * self.dt_s;
        let r = match self.fmu.set_real(&self.in_vr, &self.in_val) {
            Err(f) => Err(f),
            Ok(()) => self.fmu.do_step(t, self.dt_s),
        };
        if let Err(f) = r {
            self.failure = Some(self.message(format_args!("{f}")));
            return req;
        }
        self.k += 1;
        if let Err(e) = self.read_outputs() {
            self.failure = Some(e);
        }
        MachineTorques {
            ice_nm: if self.declares(5) {
                self.sample.applied.ice_nm
            } else {
                req.ice_nm
            },
            fem_nm: if self.declares(6) {
                self.sample.applied.fem_nm
            } else {
                req.fem_nm
            },
            rem_nm: if self.declares(7) {
                self.sample.applied.rem_nm
            } else {
                req.rem_nm
            },
        }
    }

    fn limited_torques(&self, input: &PlantInput) -> MachineTorques {
        input.torque_request
    }

    fn torque_bounds(&self) -> PerSource<(f64, f64)> {
        let limits = self.topology.limits();
        self.topology.source_nodes().map(|s, node| match node {
            Some(_) => limits[s].bounds(self.sample.machine_speed_rad_s[s as usize]),
            None => (0.0, 0.0),
        })
    }

    fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }
}

impl Drop for FmuPlant {
    fn drop(&mut self) {
        if self.initialized && self.failure.is_none() {
            let _ = self.fmu.terminate();
        }
    }
}
