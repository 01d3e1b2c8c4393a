//! The bench's plant as a co-simulation FMU binary, FMI 3.0 and FMI 2.0 in one shared library
//! (`libplant_fmu.so`): `bench-server export-fmu` packs it with a model description written from
//! the same tables ([`vars`]) and the mode and parameter file in the FMU's resources.
//!
//! `doStep` runs [`plant::Plant::step`] with the inputs held over each 1 ms step, exactly as the
//! bench's own fixed-step engine does, so an importer gets the trace of `bench-server simulate`
//! for the same torques bit for bit. Every number of the parameter file is a parameter
//! (`vehicle.mass_kg`, `ice.map_max_torque_nm[2]`), set before initialisation; the plant is
//! built when initialisation ends. Nothing is allocated in `doStep`.
//!
//! ```
//! use plant_fmu::Model;
//! let mut m = Model::new(plant::Mode::CsSeries, plant::params::DEFAULT_PARAMS_TOML)?;
//! m.exit_initialization()?;
//! m.set(plant_fmu::vars::INPUTS[2].1, 100.0)?; // REM, Nm
//! m.do_step(0.0, 0.05)?; // through the lash, past the rolling resistance's hold
//! assert!(m.get(plant_fmu::vars::OUTPUTS[0].1)? > 0.0); // accelerating
//! # Ok::<(), String>(())
//! ```
// The FMI C interface: functions called by an importer through raw pointers.
#![allow(unsafe_code)]

pub mod vars;

mod fmi2;
mod fmi3;

use plant::{MachineTorques, Mode, Params, Plant, PlantInput, Sample};

use vars::{DT_S, INITIAL_SPEED, VR_INITIAL_SPEED, VR_PARAMS0, VR_TIME};

/// The model behind either interface: parameters until initialisation ends, then the plant.
pub struct Model {
    mode: Mode,
    file: toml::Table,
    leaves: Vec<vars::Leaf>,
    values: Vec<f64>,
    initial_speed_mps: f64,
    plant: Option<Plant>,
    inputs: [f64; 5],
    sample: Sample,
    applied: MachineTorques,
    t_s: f64,
    k: u64,
}

impl Model {
    /// The model of `mode` with the parameter file `params_toml` (checked now).
    pub fn new(mode: Mode, params_toml: &str) -> Result<Model, String> {
        let file: toml::Table = params_toml
            .parse()
            .map_err(|e| format!("the parameter file: {e}"))?;
        Params::from_toml_str(params_toml).map_err(|e| format!("the parameter file: {e}"))?;
        let leaves = vars::parameter_leaves(&file);
        Ok(Model {
            mode,
            values: leaves.iter().map(|l| l.value).collect(),
            leaves,
            file,
            initial_speed_mps: 0.0,
            plant: None,
            inputs: [0.0; 5],
            sample: Sample::default(),
            applied: MachineTorques::default(),
            t_s: 0.0,
            k: 0,
        })
    }

    /// Reads the mode and parameter file from an FMU's resources directory.
    pub fn from_resources(dir: &std::path::Path) -> Result<Model, String> {
        let read = |name: &str| {
            std::fs::read_to_string(dir.join(name))
                .map_err(|e| format!("{}: {e}", dir.join(name).display()))
        };
        let mode: Mode = read(vars::MODE_RESOURCE)?
            .trim()
            .parse()
            .map_err(|e: plant::UnknownMode| e.to_string())?;
        Model::new(mode, &read(vars::PARAMS_RESOURCE)?)
    }

    /// Ends initialisation: the plant is built from the parameters as set.
    pub fn exit_initialization(&mut self) -> Result<(), String> {
        let mut file = self.file.clone();
        for (l, v) in self.leaves.iter().zip(&self.values) {
            if v.to_bits() != l.value.to_bits() {
                vars::set_leaf(&mut file, l, *v);
            }
        }
        let text = toml::to_string(&file).map_err(|e| e.to_string())?;
        let params = Params::from_toml_str(&text).map_err(|e| format!("the parameters: {e}"))?;
        let mut p = Plant::new(&params, self.mode, DT_S).map_err(|e| e.to_string())?;
        p.set_initial_speed(self.initial_speed_mps);
        self.sample = p.measure();
        self.plant = Some(p);
        Ok(())
    }

    /// Back to the state after instantiation (parameters as in the file).
    pub fn reset(&mut self) {
        self.values = self.leaves.iter().map(|l| l.value).collect();
        self.initial_speed_mps = 0.0;
        self.plant = None;
        self.inputs = [0.0; 5];
        self.sample = Sample::default();
        self.applied = MachineTorques::default();
        self.t_s = 0.0;
        self.k = 0;
    }

    /// Sets an input, or a parameter before initialisation ends.
    pub fn set(&mut self, vr: u32, v: f64) -> Result<(), String> {
        if let Some(i) = vars::INPUTS.iter().position(|x| x.1 == vr) {
            self.inputs[i] = v;
            return Ok(());
        }
        let param = vr == VR_INITIAL_SPEED
            || (vr >= VR_PARAMS0 && ((vr - VR_PARAMS0) as usize) < self.values.len());
        if !param {
            return Err(format!("value reference {vr} is not an input or parameter"));
        }
        if self.plant.is_some() {
            return Err(format!(
                "parameter {} is fixed once initialisation has ended",
                self.name(vr)
            ));
        }
        if vr == VR_INITIAL_SPEED {
            self.initial_speed_mps = v;
        } else {
            self.values[(vr - VR_PARAMS0) as usize] = v;
        }
        Ok(())
    }

    fn name(&self, vr: u32) -> String {
        match vr {
            VR_INITIAL_SPEED => INITIAL_SPEED.to_string(),
            _ => self
                .leaves
                .get(vr.wrapping_sub(VR_PARAMS0) as usize)
                .map_or(format!("vr {vr}"), |l| l.name.clone()),
        }
    }

    /// A variable's value at the current communication point.
    pub fn get(&self, vr: u32) -> Result<f64, String> {
        let s = &self.sample;
        Ok(match vr {
            VR_TIME => self.t_s,
            1..=5 => self.inputs[vr as usize - 1],
            10 => s.accel_mps2,
            11 => s.speed_mps,
            12..=14 => s.machine_speed_rad_s[vr as usize - 12],
            15 => self.applied.ice_nm,
            16 => self.applied.fem_nm,
            17 => self.applied.rem_nm,
            18 | 19 => s.wheel_speed_rad_s[vr as usize - 18],
            VR_INITIAL_SPEED => self.initial_speed_mps,
            _ => *self
                .values
                .get(vr.wrapping_sub(VR_PARAMS0) as usize)
                .ok_or_else(|| format!("no variable has value reference {vr}"))?,
        })
    }

    /// Integrates `[t_s, t_s + h_s)` in whole bench steps with the inputs held.
    pub fn do_step(&mut self, t_s: f64, h_s: f64) -> Result<(), String> {
        let Some(plant) = self.plant.as_mut() else {
            return Err("doStep before initialisation ended".into());
        };
        let n = (h_s / DT_S).round();
        if !(n >= 1.0 && (h_s - n * DT_S).abs() <= 1e-9 * h_s.max(DT_S)) {
            return Err(format!(
                "communication step {h_s} s: the plant steps whole multiples of {DT_S} s"
            ));
        }
        if (t_s - self.t_s).abs() > 1e-9 * t_s.abs().max(1.0) {
            return Err(format!(
                "doStep from {t_s} s, but the plant is at {} s",
                self.t_s
            ));
        }
        let input = PlantInput {
            torque_request: MachineTorques {
                ice_nm: self.inputs[0],
                fem_nm: self.inputs[1],
                rem_nm: self.inputs[2],
            },
            brake_torque_nm: self.inputs[3],
            // As the bench's engine: the grade in % as an angle.
            grade_rad: (self.inputs[4] / 100.0).atan(),
        };
        for _ in 0..n as u64 {
            self.applied = plant.step(&input);
            self.k += 1;
        }
        self.sample = plant.measure();
        // Time as the bench counts it (k · dt), not a running sum: no drift over a long run.
        self.t_s = self.k as f64 * DT_S;
        Ok(())
    }
}

/// The importer's `n` values of `vrs` read from the model into `values` (FMI 2.0 GetReal, FMI
/// 3.0 GetFloat64; scalars only, so as many values as references).
///
/// # Safety
/// `vrs` and `values` are null or point to `n` elements each, as the standard requires.
pub(crate) unsafe fn get_into(
    model: &Model,
    vrs: *const u32,
    values: *mut f64,
    n: usize,
) -> Result<(), String> {
    if n == 0 {
        return Ok(());
    }
    if vrs.is_null() || values.is_null() {
        return Err("null value references or values".into());
    }
    // SAFETY: per the function's contract.
    let (vrs, values) = unsafe {
        (
            std::slice::from_raw_parts(vrs, n),
            std::slice::from_raw_parts_mut(values, n),
        )
    };
    for (vr, v) in vrs.iter().zip(values.iter_mut()) {
        *v = model.get(*vr)?;
    }
    Ok(())
}

/// The importer's `n` values for `vrs` set into the model (FMI 2.0 SetReal, FMI 3.0 SetFloat64).
///
/// # Safety
/// As [`get_into`].
pub(crate) unsafe fn set_from(
    model: &mut Model,
    vrs: *const u32,
    values: *const f64,
    n: usize,
) -> Result<(), String> {
    if n == 0 {
        return Ok(());
    }
    if vrs.is_null() || values.is_null() {
        return Err("null value references or values".into());
    }
    // SAFETY: per the function's contract.
    let (vrs, values) = unsafe {
        (
            std::slice::from_raw_parts(vrs, n),
            std::slice::from_raw_parts(values, n),
        )
    };
    for (vr, v) in vrs.iter().zip(values) {
        model.set(*vr, *v)?;
    }
    Ok(())
}

/// Reads a `file:` URI (FMI 2.0's resource location) as a path, percent-decoded.
pub(crate) fn uri_to_path(uri: &str) -> std::path::PathBuf {
    let rest = uri
        .strip_prefix("file://localhost")
        .or_else(|| uri.strip_prefix("file://"))
        .or_else(|| uri.strip_prefix("file:"))
        .unwrap_or(uri);
    let b = rest.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = (b[i] == b'%' && i + 2 < b.len())
            .then(|| std::str::from_utf8(&b[i + 1..i + 3]).ok())
            .flatten()
            .and_then(|h| u8::from_str_radix(h, 16).ok());
        if let Some(v) = hex {
            out.push(v);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    std::path::PathBuf::from(String::from_utf8_lossy(&out).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uris_and_steps() {
        assert_eq!(
            uri_to_path("file:///tmp/a%20b/resources"),
            std::path::PathBuf::from("/tmp/a b/resources")
        );
        assert_eq!(
            uri_to_path("file:/tmp/r"),
            std::path::PathBuf::from("/tmp/r")
        );
        let mut m = Model::new(Mode::CsSeries, plant::params::DEFAULT_PARAMS_TOML).unwrap();
        assert!(m.do_step(0.0, 0.001).is_err(), "before initialisation");
        m.set(VR_PARAMS0, m.get(VR_PARAMS0).unwrap()).unwrap();
        m.exit_initialization().unwrap();
        assert!(m.set(VR_PARAMS0, 1.0).unwrap_err().contains("fixed"));
        assert!(m.do_step(0.0, 0.0015).unwrap_err().contains("multiples"));
        assert!(m.do_step(0.5, 0.001).unwrap_err().contains("at 0"));
        m.do_step(0.0, 0.003).unwrap();
        assert_eq!(m.get(VR_TIME).unwrap(), 0.003);
    }

    #[test]
    fn the_plant_inside_is_the_bench_plant_bit_for_bit() {
        let params = Params::default();
        let mut p = Plant::new(&params, Mode::CsSeries, DT_S).unwrap();
        let mut m = Model::new(Mode::CsSeries, plant::params::DEFAULT_PARAMS_TOML).unwrap();
        m.exit_initialization().unwrap();
        for k in 0..3000u64 {
            let rem = if k > 100 { 180.0 } else { 0.0 };
            m.set(3, rem).unwrap();
            let a = p.step(&PlantInput {
                torque_request: MachineTorques {
                    ice_nm: 0.0,
                    fem_nm: 0.0,
                    rem_nm: rem,
                },
                brake_torque_nm: 0.0,
                grade_rad: 0.0,
            });
            m.do_step(k as f64 * DT_S, DT_S).unwrap();
            let s = p.measure();
            assert_eq!(
                m.get(10).unwrap().to_bits(),
                s.accel_mps2.to_bits(),
                "k {k}"
            );
            assert_eq!(m.get(17).unwrap().to_bits(), a.rem_nm.to_bits());
        }
    }
}
