//! Functional Mock-up Units in the bench: a co-simulation FMU (FMI 2.0 or 3.0) as the run's
//! controller ([`FmuController`], a [`controller::DriveController`]) or plant ([`FmuPlant`]),
//! stepped with `doStep` of one bench period at each step `k`; and the bench's own plant written
//! out as an FMU ([`export`]).
//!
//! Why not the `fmi` crates (rust-fmi): `fmi-sys` generates its bindings with bindgen, so the
//! bench would need libclang to build (the README's first command on a fresh machine would
//! fail); `fmi-schema` 0.8 rejects FMI 3.0 `Float64` variables that carry a `unit` (its strict
//! parser lacks the attribute: most real FMI 3.0 FMUs); `fmi-export` writes FMI 3.0 only, with
//! variables and start values fixed at compile time, where the bench's plant FMU takes its
//! parameter file at export. So the ~20 co-simulation functions the bench calls are declared in
//! [`ffi`] (checked against fmpy and PythonFMU's binaries in the tests), the model description is
//! read with `roxmltree`, archives with `zip`, libraries with `libloading`.
//! Everything is loaded, instantiated and initialised before the loop; a step sets the inputs,
//! calls `doStep` and gets the outputs into buffers allocated at construction.
//!
//! Variables are matched by name: an FMU written for the bench needs no mapping file (the names
//! are [`CONTROLLER_INPUTS`], [`CONTROLLER_OUTPUTS`], [`PLANT_INPUTS`], [`PLANT_OUTPUTS`]); a
//! [`FmuMapping`] renames them and sets parameters.
//!
//! ```no_run
//! use controller::{ControllerInput, DriveController};
//! use hil_fmu::{FmuController, FmuMapping};
//! use plant::{Mode, Params};
//!
//! let mut c = FmuController::open("pi.fmu".as_ref(), &FmuMapping::identity(),
//!                                 &Params::default(), Mode::CsSeries, 0.001, Some(9.0))?;
//! let mut signals = vec![0.0; c.signal_names().len()];
//! let cmd = c.step(&ControllerInput { pedal_pct: 40.0, ..Default::default() }, &mut signals);
//! assert!(c.failure().is_none(), "{cmd:?}");
//! # Ok::<(), hil_fmu::FmuError>(())
//! ```
// FFI: loading libraries and setting the environment for an embedded interpreter (python.rs);
// every unsafe block says why it holds.
#![allow(unsafe_code)]

use std::io::Read;
use std::path::{Path, PathBuf};

pub mod controller_fmu;
pub mod export;
pub mod ffi;
pub mod mapping;
pub mod model;
pub mod plant_fmu;
pub mod python;

pub use controller_fmu::{CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, FmuController};
pub use mapping::FmuMapping;
pub use model::{
    CallFailure, Causality, FmiVersion, Fmu, ModelInfo, OpenOptions, Status, Variable,
};
pub use plant_fmu::{FmuPlant, PLANT_INPUTS, PLANT_OUTPUTS};

/// An FMU and its mapping file, as a run plan carries them.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FmuSpec {
    /// The `.fmu` file.
    pub path: PathBuf,
    /// Its mapping TOML (None: the bench's names, units checked).
    pub mapping: Option<PathBuf>,
}

impl FmuSpec {
    /// `fmu:PATH` (the CLI's form); None when `s` is not one.
    pub fn parse_cli(s: &str, mapping: Option<PathBuf>) -> Option<FmuSpec> {
        s.strip_prefix("fmu:").map(|p| FmuSpec {
            path: PathBuf::from(p),
            mapping,
        })
    }
}

/// Why an FMU cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FmuError {
    /// The archive could not be read, its binary loaded or instantiated.
    #[error("{}: {msg}", path.display())]
    Open {
        /// The FMU.
        path: PathBuf,
        /// What failed.
        msg: String,
    },
    /// The model description is malformed or of an unsupported version.
    #[error("{}: modelDescription.xml: {msg}", path.display())]
    Description {
        /// The FMU.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// Only co-simulation FMUs can be stepped by the bench.
    #[error("{}: not a co-simulation FMU (no <CoSimulation> element): the bench steps FMUs with doStep", path.display())]
    NotCoSimulation {
        /// The FMU.
        path: PathBuf,
    },
    /// A variable the role needs is not declared (or has the wrong causality or type).
    #[error("{fmu}: {msg}")]
    Variable {
        /// The FMU's file name.
        fmu: String,
        /// Which variable and what is wrong.
        msg: String,
    },
    /// A unit of the model description differs from the bench's.
    #[error(
        "{fmu}: variable {name:?} has unit {fmu_unit:?}, the bench's {bench_name} is in {bench_unit:?} (rename it in the mapping, or check_units = false)"
    )]
    Unit {
        /// The FMU's file name.
        fmu: String,
        /// The FMU's variable.
        name: String,
        /// The bench's variable.
        bench_name: String,
        /// Its unit in the FMU.
        fmu_unit: String,
        /// The bench's unit.
        bench_unit: String,
    },
    /// A call before the loop (instantiation, parameters, initialisation) failed.
    #[error("{fmu}: {failure} ({during})")]
    Call {
        /// The FMU's file name.
        fmu: String,
        /// The call.
        failure: CallFailure,
        /// What the bench was doing.
        during: &'static str,
    },
    /// The mapping file.
    #[error("{}: {msg}", path.display())]
    Mapping {
        /// The mapping file.
        path: PathBuf,
        /// What is wrong (TOML errors carry the line).
        msg: String,
    },
    /// What a PythonFMU needs from its host could not be set up.
    #[error("{}: {msg}", path.display())]
    Python {
        /// The FMU.
        path: PathBuf,
        /// What failed.
        msg: String,
    },
    /// Writing an FMU.
    #[error("{}: {msg}", path.display())]
    Export {
        /// The file being written.
        path: PathBuf,
        /// What failed.
        msg: String,
    },
}

/// The `modelDescription.xml` of the FMU at `path`.
pub fn read_model_description(path: &Path) -> Result<String, FmuError> {
    let open = |msg: String| FmuError::Open {
        path: path.to_path_buf(),
        msg,
    };
    let f = std::fs::File::open(path).map_err(|e| open(e.to_string()))?;
    let mut zip = zip::ZipArchive::new(f).map_err(|e| open(format!("not an FMU archive: {e}")))?;
    let mut entry = zip
        .by_name("modelDescription.xml")
        .map_err(|_| open("the archive has no modelDescription.xml".into()))?;
    let mut xml = String::new();
    entry
        .read_to_string(&mut xml)
        .map_err(|e| open(format!("modelDescription.xml: {e}")))?;
    Ok(xml)
}

/// One bench variable bound to an FMU variable: checks causality, type and unit.
pub(crate) fn bind(
    fmu: &Fmu,
    mapping: &FmuMapping,
    bench: &str,
    want: Causality,
) -> Result<Option<u32>, FmuError> {
    let name = mapping.fmu_name(bench);
    let Some(v) = fmu.info().variable(name) else {
        return Ok(None);
    };
    let err = |msg: String| FmuError::Variable {
        fmu: fmu.label().to_string(),
        msg,
    };
    if v.causality != want {
        return Err(err(format!(
            "variable {name:?} (the bench's {bench}) has causality {:?}, the bench needs {want:?}",
            v.causality
        )));
    }
    if !v.real {
        return Err(err(format!(
            "variable {name:?} (the bench's {bench}) is {}, the bench exchanges Real/Float64 scalars",
            v.type_name
        )));
    }
    if mapping.check_units
        && let (Some(u), Some(b)) = (v.unit.as_deref(), mapping::bench_unit(bench))
        && mapping::normalize_unit(u) != mapping::normalize_unit(b)
    {
        return Err(FmuError::Unit {
            fmu: fmu.label().to_string(),
            name: name.to_string(),
            bench_name: bench.to_string(),
            fmu_unit: u.to_string(),
            bench_unit: b.to_string(),
        });
    }
    Ok(Some(v.vr))
}

/// Sets the mapping's parameters, initialises the FMU at t = 0 (stop time `stop_s`).
pub(crate) fn initialize(
    fmu: &mut Fmu,
    mapping: &FmuMapping,
    stop_s: Option<f64>,
) -> Result<(), FmuError> {
    let label = fmu.label().to_string();
    for (name, value) in &mapping.parameters {
        let v = fmu
            .info()
            .variable(name)
            .ok_or_else(|| FmuError::Variable {
                fmu: label.clone(),
                msg: format!(
                    "[parameters] {name:?} is not a variable of the FMU (its parameters: {})",
                    fmu.info().names(Causality::Parameter).join(", ")
                ),
            })?;
        if !v.real || !matches!(v.causality, Causality::Parameter | Causality::Input) {
            return Err(FmuError::Variable {
                fmu: label.clone(),
                msg: format!(
                    "[parameters] {name:?} is a {:?} {}: only Real/Float64 parameters and inputs get start values",
                    v.causality, v.type_name
                ),
            });
        }
        let vr = v.vr;
        fmu.set_real(&[vr], &[*value])
            .map_err(|failure| FmuError::Call {
                fmu: label.clone(),
                failure,
                during: "setting the mapping's parameters",
            })?;
    }
    let call = |failure| FmuError::Call {
        fmu: label.clone(),
        failure,
        during: "initialising",
    };
    fmu.enter_initialization(0.0, stop_s).map_err(call)?;
    fmu.exit_initialization().map_err(call)
}
