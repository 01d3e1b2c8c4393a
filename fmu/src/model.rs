//! One co-simulation FMU, FMI 2.0 or 3.0: unpacked, its model description read, instantiated,
//! and called through the `fmi` crate's bindings. Only `Real`/`Float64` variables are exchanged.

use std::path::{Path, PathBuf};

use fmi::fmi2::instance::{CoSimulation as _, Common as _};
use fmi::fmi3::{CoSimulation as _, Fmi3Model as _, GetSet as _};

use crate::FmuError;

/// The FMI version of an FMU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FmiVersion {
    /// FMI 2.0.
    #[serde(rename = "2.0")]
    V2,
    /// FMI 3.0.
    #[serde(rename = "3.0")]
    V3,
}

impl std::fmt::Display for FmiVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FmiVersion::V2 => "FMI 2.0",
            FmiVersion::V3 => "FMI 3.0",
        })
    }
}

/// A variable's causality (the ones the bench tells apart).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    /// Set by the importer each step.
    Input,
    /// Read by the importer each step.
    Output,
    /// Set before initialisation (`parameter`, `structuralParameter`).
    Parameter,
    /// Anything else (`local`, `independent`, `calculatedParameter`).
    Other,
}

/// A variable of the model description.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    /// Name.
    pub name: String,
    /// Value reference.
    pub vr: u32,
    /// Causality.
    pub causality: Causality,
    /// Unit (its own or its declared type's), when given.
    pub unit: Option<String>,
    /// Start value, when given (Real/Float64 only).
    pub start: Option<f64>,
    /// `Real` (FMI 2.0) or `Float64` (FMI 3.0): the only type the bench exchanges.
    pub real: bool,
    /// The element name in the model description (`Real`, `Float64`, `Integer`, ...).
    pub type_name: String,
}

/// What the bench reads of a model description.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// Version.
    pub version: FmiVersion,
    /// `modelName`.
    pub model_name: String,
    /// `generationTool`, when given.
    pub generation_tool: Option<String>,
    /// Whether it has a `CoSimulation` element.
    pub co_simulation: bool,
    /// Its variables in document order.
    pub variables: Vec<Variable>,
}

impl ModelInfo {
    /// The variable called `name`.
    pub fn variable(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }

    /// Names of the variables of one causality, for messages.
    pub fn names(&self, c: Causality) -> Vec<&str> {
        self.variables
            .iter()
            .filter(|v| v.causality == c)
            .map(|v| v.name.as_str())
            .collect()
    }

    /// Parses a `modelDescription.xml`.
    pub fn parse(xml: &str) -> Result<ModelInfo, String> {
        let doc = roxmltree::Document::parse(xml).map_err(|e| e.to_string())?;
        let root = doc.root_element();
        if root.tag_name().name() != "fmiModelDescription" {
            return Err(format!(
                "the root element is <{}>, not <fmiModelDescription>",
                root.tag_name().name()
            ));
        }
        let version = match root.attribute("fmiVersion") {
            Some(v) if v.starts_with("2.") => FmiVersion::V2,
            Some(v) if v.starts_with("3.") => FmiVersion::V3,
            Some(v) => return Err(format!("fmiVersion {v:?}: the bench reads 2.0 and 3.0")),
            None => return Err("no fmiVersion attribute".into()),
        };
        let child = |name: &str| root.children().find(|n| n.has_tag_name(name));
        // Units of declared types.
        let mut type_units = Vec::new();
        if let Some(td) = child("TypeDefinitions") {
            for t in td.children().filter(|n| n.is_element()) {
                let unit = match version {
                    FmiVersion::V2 => t
                        .children()
                        .find(|n| n.has_tag_name("Real"))
                        .and_then(|r| r.attribute("unit")),
                    FmiVersion::V3 => t.attribute("unit"),
                };
                if let (Some(name), Some(unit)) = (t.attribute("name"), unit) {
                    type_units.push((name.to_string(), unit.to_string()));
                }
            }
        }
        let type_unit = |declared: Option<&str>| {
            declared.and_then(|d| {
                type_units
                    .iter()
                    .find(|(n, _)| n == d)
                    .map(|(_, u)| u.clone())
            })
        };
        let causality = |c: Option<&str>| match c {
            Some("input") => Causality::Input,
            Some("output") => Causality::Output,
            Some("parameter") | Some("structuralParameter") => Causality::Parameter,
            _ => Causality::Other,
        };
        let mut variables = Vec::new();
        let mv = child("ModelVariables").ok_or("no <ModelVariables>")?;
        for v in mv.children().filter(|n| n.is_element()) {
            // FMI 2.0: <ScalarVariable name causality><Real start unit/></ScalarVariable>;
            // FMI 3.0: <Float64 name causality start unit/>.
            let (typed, type_name) = match version {
                FmiVersion::V2 => {
                    let Some(t) = v.children().find(|n| n.is_element()) else {
                        continue;
                    };
                    (t, t.tag_name().name().to_string())
                }
                FmiVersion::V3 => (v, v.tag_name().name().to_string()),
            };
            let name = v.attribute("name").ok_or("a variable without a name")?;
            let vr = v
                .attribute("valueReference")
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| format!("variable {name:?}: no valid valueReference"))?;
            let real = matches!(type_name.as_str(), "Real" | "Float64");
            let is_array =
                version == FmiVersion::V3 && v.children().any(|n| n.has_tag_name("Dimension"));
            variables.push(Variable {
                name: name.to_string(),
                vr,
                causality: causality(v.attribute("causality")),
                unit: typed
                    .attribute("unit")
                    .map(str::to_string)
                    .or_else(|| type_unit(typed.attribute("declaredType"))),
                start: if real && !is_array {
                    typed.attribute("start").and_then(|s| s.trim().parse().ok())
                } else {
                    None
                },
                real: real && !is_array,
                type_name,
            });
        }
        Ok(ModelInfo {
            version,
            model_name: root.attribute("modelName").unwrap_or("").to_string(),
            generation_tool: root.attribute("generationTool").map(str::to_string),
            co_simulation: child("CoSimulation").is_some(),
            variables,
        })
    }
}

/// How a call to the FMU ended when it did not end well.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Status {
    /// `Discard`: the step was not done.
    Discard,
    /// `Error`: the instance is unusable.
    Error,
    /// `Fatal`: no FMU in the process is usable.
    Fatal,
    /// `Pending` (FMI 2.0 asynchronous `doStep`): not supported in a fixed-step loop.
    Pending,
}

/// A call that failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CallFailure {
    /// The FMI function (`fmi2DoStep`, `fmi3GetFloat64`, ...).
    pub call: &'static str,
    /// Its status.
    pub status: Status,
}

impl std::fmt::Display for CallFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} returned {:?}", self.call, self.status)
    }
}

fn v2(
    call: &'static str,
    r: Result<fmi::fmi2::Fmi2Res, fmi::fmi2::Fmi2Error>,
) -> Result<(), CallFailure> {
    use fmi::fmi2::{Fmi2Error as E, Fmi2Res as R};
    let status = match r {
        Ok(R::OK) | Ok(R::Warning) => return Ok(()),
        Ok(R::Pending) => Status::Pending,
        Err(E::Discard) => Status::Discard,
        Err(E::Fatal) => Status::Fatal,
        Err(_) => Status::Error,
    };
    Err(CallFailure { call, status })
}

fn v3(
    call: &'static str,
    r: Result<fmi::fmi3::Fmi3Res, fmi::fmi3::Fmi3Error>,
) -> Result<(), CallFailure> {
    use fmi::fmi3::Fmi3Error as E;
    let status = match r {
        Ok(_) => return Ok(()),
        Err(E::Discard) => Status::Discard,
        Err(E::Fatal) => Status::Fatal,
        Err(_) => Status::Error,
    };
    Err(CallFailure { call, status })
}

// Field order is drop order: the instance is freed before its library's archive goes. The
// import is never read: it owns the unpacked archive (binary, resources) the instance uses.
#[allow(dead_code)]
enum Instance {
    V2(
        fmi::fmi2::instance::InstanceCS,
        fmi::fmi2::import::Fmi2Import,
    ),
    V3(
        fmi::fmi3::instance::InstanceCS,
        fmi::fmi3::import::Fmi3Import,
    ),
}

/// Libraries an FMU needs in the global namespace before its own binary loads (a PythonFMU's
/// binary calls libpython without linking it: the host must provide it).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenOptions {
    /// Shared libraries to load first, RTLD_GLOBAL (default: libpython for a PythonFMU, found by
    /// asking `python`).
    #[serde(default)]
    pub preload: Vec<PathBuf>,
    /// The Python interpreter whose libpython and `sys.path` a PythonFMU gets (default:
    /// `$HIL_FMU_PYTHON`, else `python3` on the PATH).
    #[serde(default)]
    pub python: Option<PathBuf>,
}

/// Attributes of FMI 3.0 float variables that `fmi-schema` 0.8 rejects (its `Float64` lacks
/// them, strictly): the bench reads them itself ([`ModelInfo::parse`]) and hands the `fmi` crate
/// a description without them.
const FMI3_FLOAT_ATTRIBUTES_UNREAD: [&str; 6] = [
    "unit",
    "displayUnit",
    "quantity",
    "relativeQuantity",
    "nominal",
    "unbounded",
];

/// `xml` without the attributes of [`FMI3_FLOAT_ATTRIBUTES_UNREAD`] on `<Float32>`/`<Float64>`.
pub fn fmi3_description_for_fmi_crate(xml: &str) -> Result<String, String> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| e.to_string())?;
    let mut cut: Vec<std::ops::Range<usize>> = Vec::new();
    for n in doc.descendants().filter(|n| {
        n.is_element() && matches!(n.tag_name().name(), "Float32" | "Float64")
    }) {
        for a in n.attributes() {
            if FMI3_FLOAT_ATTRIBUTES_UNREAD.contains(&a.name()) {
                // The attribute and the whitespace before it.
                let r = a.range();
                let start = xml[..r.start].trim_end().len();
                cut.push(start..r.end);
            }
        }
    }
    cut.sort_by_key(|r| r.start);
    let mut out = String::with_capacity(xml.len());
    let mut at = 0;
    for r in cut {
        out.push_str(&xml[at..r.start]);
        at = r.end;
    }
    out.push_str(&xml[at..]);
    Ok(out)
}

fn import_fmi3(path: &Path, xml: &str) -> Result<fmi::fmi3::import::Fmi3Import, fmi::Error> {
    use fmi::traits::FmiImport;
    let f = std::fs::File::open(path)?;
    let mut archive = zip::ZipArchive::new(f)?;
    let dir = tempfile::Builder::new().prefix("hil-fmu").tempdir()?;
    archive.extract(&dir)?;
    let clean = fmi3_description_for_fmi_crate(xml).map_err(fmi::Error::ArchiveStructure)?;
    fmi::fmi3::import::Fmi3Import::new(dir, &clean)
}

/// An instantiated co-simulation FMU.
pub struct Fmu {
    // Some until a Fatal status: after one, the standard allows no call, not even a free.
    instance: Option<Instance>,
    info: ModelInfo,
    label: String,
    _preloaded: Vec<crate::python::Preloaded>,
}

impl Fmu {
    /// Unpacks `path`, reads its model description, loads its binary and instantiates it for
    /// co-simulation (instance name `instance`).
    pub fn open(path: &Path, instance: &str, opts: &OpenOptions) -> Result<Fmu, FmuError> {
        let label = path
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        let xml = crate::read_model_description(path)?;
        let info = ModelInfo::parse(&xml).map_err(|msg| FmuError::Description {
            path: path.to_path_buf(),
            msg,
        })?;
        if !info.co_simulation {
            return Err(FmuError::NotCoSimulation {
                path: path.to_path_buf(),
            });
        }
        let preloaded = crate::python::preload_for(&info, opts, path)?;
        let open = |e: fmi::Error| FmuError::Open {
            path: path.to_path_buf(),
            msg: e.to_string(),
        };
        let inst = match info.version {
            FmiVersion::V2 => {
                let import: fmi::fmi2::import::Fmi2Import =
                    fmi::import::from_path(path).map_err(open)?;
                let i = import
                    .instantiate_cs(instance, false, false)
                    .map_err(open)?;
                Instance::V2(i, import)
            }
            FmiVersion::V3 => {
                let import = import_fmi3(path, &xml).map_err(open)?;
                let i = import
                    .instantiate_cs(instance, false, false, false, false, &[])
                    .map_err(open)?;
                Instance::V3(i, import)
            }
        };
        Ok(Fmu {
            instance: Some(inst),
            info,
            label,
            _preloaded: preloaded,
        })
    }

    /// The model description.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The file's name, for messages.
    pub fn label(&self) -> &str {
        &self.label
    }

    fn failed(&mut self, f: CallFailure) -> CallFailure {
        if f.status == Status::Fatal
            && let Some(i) = self.instance.take()
        {
            std::mem::forget(i);
        }
        f
    }

    fn name(&self, v2: &'static str, v3: &'static str) -> &'static str {
        match self.info.version {
            FmiVersion::V2 => v2,
            FmiVersion::V3 => v3,
        }
    }

    fn dead(&self, call: &'static str) -> CallFailure {
        CallFailure {
            call,
            status: Status::Fatal,
        }
    }

    /// Sets Real/Float64 values.
    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> Result<(), CallFailure> {
        let call = self.name("fmi2SetReal", "fmi3SetFloat64");
        let r = match self.instance.as_mut() {
            None => Err(self.dead(call)),
            Some(Instance::V2(i, _)) => v2(call, i.set_real(vrs, values)),
            Some(Instance::V3(i, _)) => v3(call, i.set_float64(vrs, values)),
        };
        r.map_err(|f| self.failed(f))
    }

    /// Gets Real/Float64 values.
    pub fn get_real(&mut self, vrs: &[u32], values: &mut [f64]) -> Result<(), CallFailure> {
        let call = self.name("fmi2GetReal", "fmi3GetFloat64");
        let r = match self.instance.as_mut() {
            None => Err(self.dead(call)),
            Some(Instance::V2(i, _)) => v2(call, i.get_real(vrs, values)),
            Some(Instance::V3(i, _)) => v3(call, i.get_float64(vrs, values)),
        };
        r.map_err(|f| self.failed(f))
    }

    /// Enters initialisation mode (FMI 2.0: after `fmi2SetupExperiment`) at `start_s`.
    pub fn enter_initialization(
        &mut self,
        start_s: f64,
        stop_s: Option<f64>,
    ) -> Result<(), CallFailure> {
        let call = self.name("fmi2EnterInitializationMode", "fmi3EnterInitializationMode");
        let r = match self.instance.as_mut() {
            None => Err(self.dead(call)),
            Some(Instance::V2(i, _)) => v2(
                call,
                fmi::traits::FmiInstance::enter_initialization_mode(i, None, start_s, stop_s),
            ),
            Some(Instance::V3(i, _)) => v3(
                call,
                fmi::fmi3::Common::enter_initialization_mode(i, None, start_s, stop_s),
            ),
        };
        r.map_err(|f| self.failed(f))
    }

    /// Leaves initialisation mode (FMI 3.0 co-simulation: into step mode).
    pub fn exit_initialization(&mut self) -> Result<(), CallFailure> {
        let call = self.name("fmi2ExitInitializationMode", "fmi3ExitInitializationMode");
        let r = match self.instance.as_mut() {
            None => Err(self.dead(call)),
            Some(Instance::V2(i, _)) => {
                v2(call, fmi::traits::FmiInstance::exit_initialization_mode(i))
            }
            Some(Instance::V3(i, _)) => v3(call, fmi::fmi3::Common::exit_initialization_mode(i)),
        };
        r.map_err(|f| self.failed(f))
    }

    /// One communication step from `t_s` of `h_s`.
    pub fn do_step(&mut self, t_s: f64, h_s: f64) -> Result<(), CallFailure> {
        let call = self.name("fmi2DoStep", "fmi3DoStep");
        let r = match self.instance.as_mut() {
            None => Err(self.dead(call)),
            Some(Instance::V2(i, _)) => v2(call, i.do_step(t_s, h_s, true)),
            Some(Instance::V3(i, _)) => {
                let (mut event, mut terminate, mut early) = (false, false, false);
                let mut last = t_s;
                let r = v3(
                    call,
                    i.do_step(
                        t_s,
                        h_s,
                        true,
                        &mut event,
                        &mut terminate,
                        &mut early,
                        &mut last,
                    ),
                );
                match r {
                    // The FMU asks to stop: the bench treats it as an error of the step.
                    Ok(()) if terminate => Err(CallFailure {
                        call,
                        status: Status::Error,
                    }),
                    r => r,
                }
            }
        };
        r.map_err(|f| self.failed(f))
    }

    /// Back to the instantiated state (before initialisation).
    pub fn reset(&mut self) -> Result<(), CallFailure> {
        let call = self.name("fmi2Reset", "fmi3Reset");
        let r = match self.instance.as_mut() {
            None => Err(self.dead(call)),
            Some(Instance::V2(i, _)) => v2(call, fmi::traits::FmiInstance::reset(i)),
            Some(Instance::V3(i, _)) => v3(call, fmi::fmi3::Common::reset(i)),
        };
        r.map_err(|f| self.failed(f))
    }

    /// Ends the simulation (the instance is freed on drop).
    pub fn terminate(&mut self) -> Result<(), CallFailure> {
        let call = self.name("fmi2Terminate", "fmi3Terminate");
        let r = match self.instance.as_mut() {
            None => Err(self.dead(call)),
            Some(Instance::V2(i, _)) => v2(call, fmi::traits::FmiInstance::terminate(i)),
            Some(Instance::V3(i, _)) => v3(call, fmi::fmi3::Common::terminate(i)),
        };
        r.map_err(|f| self.failed(f))
    }
}

impl std::fmt::Debug for Fmu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fmu")
            .field("label", &self.label)
            .field("version", &self.info.version)
            .field("model_name", &self.info.model_name)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_versions_are_read_with_units_from_declared_types() {
        let v2 = r#"<?xml version="1.0"?>
<fmiModelDescription fmiVersion="2.0" modelName="pi" guid="{x}" generationTool="PythonFMU 0.7.0">
  <CoSimulation modelIdentifier="pi"/>
  <TypeDefinitions><SimpleType name="Torque"><Real unit="N.m"/></SimpleType></TypeDefinitions>
  <ModelVariables>
    <ScalarVariable name="accel_mps2" valueReference="0" causality="input"><Real start="0" unit="m/s2"/></ScalarVariable>
    <ScalarVariable name="torque_req_rem_nm" valueReference="1" causality="output"><Real declaredType="Torque"/></ScalarVariable>
    <ScalarVariable name="kp" valueReference="2" causality="parameter" variability="tunable"><Real start="800"/></ScalarVariable>
    <ScalarVariable name="n" valueReference="3" causality="parameter"><Integer start="2"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>"#;
        let m = ModelInfo::parse(v2).unwrap();
        assert_eq!(m.version, FmiVersion::V2);
        assert!(m.co_simulation);
        assert_eq!(
            m.variable("accel_mps2").unwrap().unit.as_deref(),
            Some("m/s2")
        );
        assert_eq!(
            m.variable("torque_req_rem_nm").unwrap().unit.as_deref(),
            Some("N.m")
        );
        assert_eq!(m.variable("kp").unwrap().start, Some(800.0));
        assert_eq!(m.variable("kp").unwrap().causality, Causality::Parameter);
        assert!(!m.variable("n").unwrap().real);
        let v3 = r#"<fmiModelDescription fmiVersion="3.0" modelName="p" instantiationToken="t">
  <CoSimulation modelIdentifier="p"/>
  <TypeDefinitions><Float64Type name="Speed" unit="m/s"/></TypeDefinitions>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent"/>
    <Float64 name="speed_mps" valueReference="7" causality="output" declaredType="Speed"/>
    <Float64 name="grade_pct" valueReference="8" causality="input" start="1.5" unit="%"/>
  </ModelVariables>
</fmiModelDescription>"#;
        let m = ModelInfo::parse(v3).unwrap();
        assert_eq!(m.version, FmiVersion::V3);
        assert_eq!(
            m.variable("speed_mps").unwrap().unit.as_deref(),
            Some("m/s")
        );
        assert_eq!(m.variable("grade_pct").unwrap().start, Some(1.5));
        assert_eq!(m.variable("time").unwrap().causality, Causality::Other);
        assert!(
            ModelInfo::parse("<fmiModelDescription fmiVersion=\"1.0\"/>")
                .unwrap_err()
                .contains("1.0")
        );
        assert!(ModelInfo::parse("<x/>").unwrap_err().contains("<x>"));
        // What the fmi crate gets: the same variables without the unit attributes it rejects.
        let clean = fmi3_description_for_fmi_crate(v3).unwrap();
        assert!(!clean.contains("unit=") && clean.contains("declaredType=\"Speed\""), "{clean}");
        let m2 = ModelInfo::parse(&clean).unwrap();
        assert_eq!(m2.variable("grade_pct").unwrap().start, Some(1.5));
        assert_eq!(m2.variable("grade_pct").unwrap().unit, None);
    }
}

// SAFETY: an FMU instance may be used from any thread as long as calls are not concurrent (FMI
// 2.0 §2.1.2, FMI 3.0 §2.2.1 "thread safety"): `Fmu` is only reachable through `&mut`.
unsafe impl Send for Fmu {}
