//! One co-simulation FMU, FMI 2.0 or 3.0: unpacked, its model description read, its binary
//! loaded, instantiated and called through [`crate::ffi`]. Only `Real`/`Float64` scalars are
//! exchanged.

use std::path::{Path, PathBuf};

use std::ffi::CString;

use crate::ffi;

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
    /// The co-simulation `modelIdentifier` (the binary's name).
    pub model_identifier: String,
    /// FMI 2.0 `guid`, FMI 3.0 `instantiationToken`.
    pub token: String,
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
            model_identifier: child("CoSimulation")
                .and_then(|c| c.attribute("modelIdentifier"))
                .unwrap_or("")
                .to_string(),
            token: root
                .attribute(match version {
                    FmiVersion::V2 => "guid",
                    FmiVersion::V3 => "instantiationToken",
                })
                .unwrap_or("")
                .to_string(),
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

fn status(call: &'static str, raw: ffi::RawStatus) -> Result<(), CallFailure> {
    let status = match raw {
        0 | 1 => return Ok(()),
        2 => Status::Discard,
        4 => Status::Fatal,
        5 => Status::Pending,
        _ => Status::Error,
    };
    Err(CallFailure { call, status })
}

// The functions and the instance. Field order is drop order in `Fmu`: the instance is freed
// (by `Drop for Fmu`) before the library is unloaded and the unpacked archive deleted.
enum Api {
    V2(ffi::Fmi2),
    V3(ffi::Fmi3),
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

/// An instantiated co-simulation FMU.
pub struct Fmu {
    api: Api,
    // Null after a Fatal status: the standard then allows no call, not even a free.
    instance: *mut std::ffi::c_void,
    // FMI 2.0 keeps a pointer to its callbacks for the life of the instance.
    _callbacks: Box<ffi::Fmi2Callbacks>,
    _lib: libloading::os::unix::Library,
    _dir: tempfile::TempDir,
    info: ModelInfo,
    label: String,
    _preloaded: Vec<crate::python::Preloaded>,
}

fn platform_dir(v: FmiVersion) -> &'static str {
    match (v, std::env::consts::ARCH) {
        (FmiVersion::V2, _) => "linux64",
        (FmiVersion::V3, "aarch64") => "aarch64-linux",
        (FmiVersion::V3, _) => "x86_64-linux",
    }
}

/// `path` as a `file://` URI (FMI 2.0's resource location), percent-encoding what a URI path
/// cannot hold.
fn file_uri(path: &Path) -> String {
    let mut s = String::from("file://");
    for b in path.to_string_lossy().bytes() {
        match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'/' | b'-' | b'_' | b'.' | b'~' => {
                s.push(b as char)
            }
            _ => s.push_str(&format!("%{b:02X}")),
        }
    }
    s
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
        let open = |msg: String| FmuError::Open {
            path: path.to_path_buf(),
            msg,
        };
        let dir = tempfile::Builder::new()
            .prefix("hil-fmu-")
            .tempdir()
            .map_err(|e| open(format!("a directory to unpack it: {e}")))?;
        let f = std::fs::File::open(path).map_err(|e| open(e.to_string()))?;
        zip::ZipArchive::new(f)
            .and_then(|mut z| z.extract(dir.path()))
            .map_err(|e| open(format!("unpacking: {e}")))?;
        let bin = dir
            .path()
            .join("binaries")
            .join(platform_dir(info.version))
            .join(format!("{}.so", info.model_identifier));
        if !bin.is_file() {
            return Err(open(format!(
                "no binary for this platform: binaries/{}/{}.so",
                platform_dir(info.version),
                info.model_identifier
            )));
        }
        let lib = ffi::open(&bin).map_err(|e| open(format!("loading its binary: {e}")))?;
        let api = match info.version {
            FmiVersion::V2 => Api::V2(ffi::Fmi2::load(&lib).map_err(open)?),
            FmiVersion::V3 => Api::V3(ffi::Fmi3::load(&lib).map_err(open)?),
        };
        let resources = dir.path().join("resources");
        let name = CString::new(instance).map_err(|e| open(e.to_string()))?;
        let token = CString::new(info.token.as_str()).map_err(|e| open(e.to_string()))?;
        let callbacks = Box::new(ffi::Fmi2Callbacks::bench());
        // SAFETY: the standard's instantiation with valid strings; the callbacks outlive the
        // instance (kept in the Fmu).
        let inst = unsafe {
            match &api {
                Api::V2(f) => {
                    let uri =
                        CString::new(file_uri(&resources)).map_err(|e| open(e.to_string()))?;
                    (f.instantiate)(
                        name.as_ptr(),
                        1, // fmi2CoSimulation
                        token.as_ptr(),
                        uri.as_ptr(),
                        &*callbacks,
                        0,
                        0,
                    )
                }
                Api::V3(f) => {
                    let mut p = resources.to_string_lossy().into_owned();
                    p.push('/');
                    let p = CString::new(p).map_err(|e| open(e.to_string()))?;
                    (f.instantiate_co_simulation)(
                        name.as_ptr(),
                        token.as_ptr(),
                        p.as_ptr(),
                        false,
                        false,
                        false,
                        false,
                        std::ptr::null(),
                        0,
                        std::ptr::null_mut(),
                        Some(ffi::fmi3_logger),
                        std::ptr::null_mut(),
                    )
                }
            }
        };
        if inst.is_null() {
            return Err(open(format!(
                "{} returned no instance (its log, if any, is above)",
                match info.version {
                    FmiVersion::V2 => "fmi2Instantiate",
                    FmiVersion::V3 => "fmi3InstantiateCoSimulation",
                }
            )));
        }
        Ok(Fmu {
            api,
            instance: inst,
            _callbacks: callbacks,
            _lib: lib,
            _dir: dir,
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

    fn call(
        &mut self,
        call: &'static str,
        f: impl FnOnce(&Api, *mut std::ffi::c_void) -> ffi::RawStatus,
    ) -> Result<(), CallFailure> {
        if self.instance.is_null() {
            return Err(CallFailure {
                call,
                status: Status::Fatal,
            });
        }
        let r = status(call, f(&self.api, self.instance));
        if let Err(CallFailure {
            status: Status::Fatal,
            ..
        }) = r
        {
            self.instance = std::ptr::null_mut();
        }
        r
    }

    fn name(&self, v2: &'static str, v3: &'static str) -> &'static str {
        match self.info.version {
            FmiVersion::V2 => v2,
            FmiVersion::V3 => v3,
        }
    }

    /// Sets Real/Float64 values.
    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> Result<(), CallFailure> {
        assert_eq!(vrs.len(), values.len());
        let call = self.name("fmi2SetReal", "fmi3SetFloat64");
        // SAFETY: a live instance; arrays of the lengths passed.
        self.call(call, |api, i| unsafe {
            match api {
                Api::V2(f) => (f.set_real)(i, vrs.as_ptr(), vrs.len(), values.as_ptr()),
                Api::V3(f) => {
                    (f.set_float64)(i, vrs.as_ptr(), vrs.len(), values.as_ptr(), values.len())
                }
            }
        })
    }

    /// Gets Real/Float64 values.
    pub fn get_real(&mut self, vrs: &[u32], values: &mut [f64]) -> Result<(), CallFailure> {
        assert_eq!(vrs.len(), values.len());
        let call = self.name("fmi2GetReal", "fmi3GetFloat64");
        // SAFETY: a live instance; arrays of the lengths passed.
        self.call(call, |api, i| unsafe {
            match api {
                Api::V2(f) => (f.get_real)(i, vrs.as_ptr(), vrs.len(), values.as_mut_ptr()),
                Api::V3(f) => (f.get_float64)(
                    i,
                    vrs.as_ptr(),
                    vrs.len(),
                    values.as_mut_ptr(),
                    values.len(),
                ),
            }
        })
    }

    /// Enters initialisation mode (FMI 2.0: after `fmi2SetupExperiment`) at `start_s`.
    pub fn enter_initialization(
        &mut self,
        start_s: f64,
        stop_s: Option<f64>,
    ) -> Result<(), CallFailure> {
        let (defined, stop) = (stop_s.is_some(), stop_s.unwrap_or(0.0));
        if self.info.version == FmiVersion::V2 {
            // SAFETY: a live instance.
            self.call("fmi2SetupExperiment", |api, i| unsafe {
                match api {
                    Api::V2(f) => (f.setup_experiment)(i, 0, 0.0, start_s, defined as _, stop),
                    Api::V3(_) => 0,
                }
            })?;
        }
        let call = self.name("fmi2EnterInitializationMode", "fmi3EnterInitializationMode");
        // SAFETY: a live instance.
        self.call(call, |api, i| unsafe {
            match api {
                Api::V2(f) => (f.enter_initialization_mode)(i),
                Api::V3(f) => (f.enter_initialization_mode)(i, false, 0.0, start_s, defined, stop),
            }
        })
    }

    /// Leaves initialisation mode (FMI 3.0 co-simulation: into step mode).
    pub fn exit_initialization(&mut self) -> Result<(), CallFailure> {
        let call = self.name("fmi2ExitInitializationMode", "fmi3ExitInitializationMode");
        // SAFETY: a live instance.
        self.call(call, |api, i| unsafe {
            match api {
                Api::V2(f) => (f.exit_initialization_mode)(i),
                Api::V3(f) => (f.exit_initialization_mode)(i),
            }
        })
    }

    /// One communication step from `t_s` of `h_s`.
    pub fn do_step(&mut self, t_s: f64, h_s: f64) -> Result<(), CallFailure> {
        let call = self.name("fmi2DoStep", "fmi3DoStep");
        let mut terminate = false;
        // SAFETY: a live instance; the output arguments are locals.
        self.call(call, |api, i| unsafe {
            match api {
                Api::V2(f) => (f.do_step)(i, t_s, h_s, 1),
                Api::V3(f) => {
                    let (mut event, mut early, mut last) = (false, false, t_s);
                    (f.do_step)(
                        i,
                        t_s,
                        h_s,
                        true,
                        &mut event,
                        &mut terminate,
                        &mut early,
                        &mut last,
                    )
                }
            }
        })?;
        if terminate {
            // The FMU asks to stop: the bench treats it as an error of the step.
            return Err(CallFailure {
                call,
                status: Status::Error,
            });
        }
        Ok(())
    }

    /// Back to the instantiated state (before initialisation).
    pub fn reset(&mut self) -> Result<(), CallFailure> {
        let call = self.name("fmi2Reset", "fmi3Reset");
        // SAFETY: a live instance.
        self.call(call, |api, i| unsafe {
            match api {
                Api::V2(f) => (f.reset)(i),
                Api::V3(f) => (f.reset)(i),
            }
        })
    }

    /// Ends the simulation (the instance is freed on drop).
    pub fn terminate(&mut self) -> Result<(), CallFailure> {
        let call = self.name("fmi2Terminate", "fmi3Terminate");
        // SAFETY: a live instance.
        self.call(call, |api, i| unsafe {
            match api {
                Api::V2(f) => (f.terminate)(i),
                Api::V3(f) => (f.terminate)(i),
            }
        })
    }
}

impl Drop for Fmu {
    fn drop(&mut self) {
        if self.instance.is_null() {
            return;
        }
        // SAFETY: the live instance, freed once; the library is still loaded (fields drop
        // after this).
        unsafe {
            match &self.api {
                Api::V2(f) => (f.free_instance)(self.instance),
                Api::V3(f) => (f.free_instance)(self.instance),
            }
        }
        self.instance = std::ptr::null_mut();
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

// SAFETY: an FMU instance may be used from any thread as long as calls are not concurrent (FMI
// 2.0 §2.1.2, FMI 3.0 §2.2.1 "thread safety"): `Fmu` is only reachable through `&mut`.
unsafe impl Send for Fmu {}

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
        assert_eq!(m.model_identifier, "p");
        assert_eq!(m.token, "t");
        assert_eq!(file_uri(Path::new("/tmp/a b/r")), "file:///tmp/a%20b/r");
    }
}
