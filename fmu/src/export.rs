//! The bench's plant written out as a co-simulation FMU: the `plant-fmu` binary (built with the
//! workspace, found next to the running executable), a model description generated from the
//! binary's own variable table ([`plant_fmu::vars`]), and the mode and parameter file as
//! resources. FMI 3.0 by default; FMI 2.0 from the same binary.

use std::io::Write;
use std::path::{Path, PathBuf};

use plant::Mode;
use plant_fmu::vars::{self, INPUTS, OUTPUTS};
use sha2::{Digest, Sha256};

use crate::{FmiVersion, FmuError};

/// What to export.
#[derive(Debug, Clone)]
pub struct Export {
    /// The plant's mode.
    pub mode: Mode,
    /// The parameter file's text (its numbers become the FMU's parameters).
    pub params_toml: String,
    /// FMI 3.0 or 2.0.
    pub version: FmiVersion,
    /// The default experiment's stop time, s.
    pub stop_time_s: f64,
    /// The `plant-fmu` shared library to pack.
    pub binary: PathBuf,
}

/// The name of the `plant-fmu` shared library.
pub const BINARY_NAME: &str = "libplant_fmu.so";

/// Where the `plant-fmu` library is: `$HIL_PLANT_FMU_LIB`, else next to the running executable
/// (or one directory up, for test binaries in `target/*/deps`).
pub fn find_binary() -> Result<PathBuf, FmuError> {
    if let Some(p) = std::env::var_os("HIL_PLANT_FMU_LIB") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().map_err(|e| FmuError::Export {
        path: PathBuf::from(BINARY_NAME),
        msg: e.to_string(),
    })?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    for d in [dir, dir.parent().unwrap_or(dir)] {
        let p = d.join(BINARY_NAME);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(FmuError::Export {
        path: dir.join(BINARY_NAME),
        msg: "the plant's FMU binary is not built: run `cargo build --release` (the workspace builds it with bench-server), or set HIL_PLANT_FMU_LIB".into(),
    })
}

fn unit_definitions() -> &'static str {
    r#"  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>
    <Unit name="%"><BaseUnit factor="0.01"/></Unit>
  </UnitDefinitions>
"#
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The instantiation token (GUID) of an export: a hash of everything that defines it.
pub fn token(e: &Export) -> String {
    let mut h = Sha256::new();
    h.update(e.mode.as_str());
    h.update([0]);
    h.update(&e.params_toml);
    h.update([0]);
    h.update(format!("{:?}", e.version));
    h.update(env!("CARGO_PKG_VERSION"));
    let x = h.finalize();
    let hex: String = x.iter().take(16).map(|b| format!("{b:02x}")).collect();
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
}

/// The model description of an export.
pub fn model_description(e: &Export) -> Result<String, FmuError> {
    let table: toml::Table = e.params_toml.parse().map_err(|err| FmuError::Export {
        path: PathBuf::from("params"),
        msg: format!("{err}"),
    })?;
    let leaves = vars::parameter_leaves(&table);
    let token = token(e);
    let name = format!("hev_plant_{}", e.mode.as_str().replace('-', "_"));
    let desc = format!(
        "HEV driveline plant of Jauch et al. (2018), mode {}: the hev-hil-bench plant stepped at 1 ms (inputs held over each step)",
        e.mode
    );
    let tool = format!(
        "hev-hil-bench {} (bench-server export-fmu)",
        env!("CARGO_PKG_VERSION")
    );
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let stop = e.stop_time_s;
    match e.version {
        FmiVersion::V3 => {
            x += &format!(
                "<fmiModelDescription fmiVersion=\"3.0\" modelName=\"{name}\" description=\"{}\" generationTool=\"{}\" instantiationToken=\"{token}\" variableNamingConvention=\"structured\">\n",
                esc(&desc),
                esc(&tool)
            );
            x += &format!(
                "  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" fixedInternalStepSize=\"{}\" hasEventMode=\"false\" canGetAndSetFMUState=\"false\" canSerializeFMUState=\"false\" providesIntermediateUpdate=\"false\" canReturnEarlyAfterIntermediateUpdate=\"false\"/>\n",
                vars::MODEL_IDENTIFIER,
                vars::DT_S
            );
            x += unit_definitions();
            x += &format!(
                "  <DefaultExperiment startTime=\"0\" stopTime=\"{stop}\" stepSize=\"{}\"/>\n  <ModelVariables>\n",
                vars::DT_S
            );
            x += &format!(
                "    <Float64 name=\"time\" valueReference=\"{}\" causality=\"independent\" variability=\"continuous\" unit=\"s\" description=\"Simulation time\"/>\n",
                vars::VR_TIME
            );
            for (n, vr, u, d) in INPUTS {
                x += &format!(
                    "    <Float64 name=\"{n}\" valueReference=\"{vr}\" causality=\"input\" variability=\"continuous\" start=\"0\" unit=\"{}\" description=\"{}\"/>\n",
                    esc(u),
                    esc(d)
                );
            }
            for (n, vr, u, d) in OUTPUTS {
                x += &format!(
                    "    <Float64 name=\"{n}\" valueReference=\"{vr}\" causality=\"output\" variability=\"continuous\" initial=\"calculated\" unit=\"{}\" description=\"{}\"/>\n",
                    esc(u),
                    esc(d)
                );
            }
            x += &format!(
                "    <Float64 name=\"{}\" valueReference=\"{}\" causality=\"parameter\" variability=\"fixed\" start=\"0\" unit=\"m/s\" description=\"Vehicle speed at t = 0\"/>\n",
                vars::INITIAL_SPEED,
                vars::VR_INITIAL_SPEED
            );
            for (i, l) in leaves.iter().enumerate() {
                x += &format!(
                    "    <Float64 name=\"{}\" valueReference=\"{}\" causality=\"parameter\" variability=\"fixed\" start=\"{:?}\"/>\n",
                    esc(&l.name),
                    vars::VR_PARAMS0 + i as u32,
                    l.value
                );
            }
            x += "  </ModelVariables>\n  <ModelStructure>\n";
            for (_, vr, _, _) in OUTPUTS {
                // No direct feedthrough: an output at a communication point depends on the state
                // and on the inputs held over the step before it, not on the inputs set at it.
                x += &format!("    <Output valueReference=\"{vr}\" dependencies=\"\"/>\n");
            }
            for (_, vr, _, _) in OUTPUTS {
                x += &format!("    <InitialUnknown valueReference=\"{vr}\"/>\n");
            }
            x += "  </ModelStructure>\n</fmiModelDescription>\n";
        }
        FmiVersion::V2 => {
            x += &format!(
                "<fmiModelDescription fmiVersion=\"2.0\" modelName=\"{name}\" description=\"{}\" generationTool=\"{}\" guid=\"{token}\" variableNamingConvention=\"structured\" numberOfEventIndicators=\"0\">\n",
                esc(&desc),
                esc(&tool)
            );
            x += &format!(
                "  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" canGetAndSetFMUstate=\"false\" canSerializeFMUstate=\"false\" providesDirectionalDerivative=\"false\"/>\n",
                vars::MODEL_IDENTIFIER
            );
            x += unit_definitions();
            x += &format!(
                "  <DefaultExperiment startTime=\"0\" stopTime=\"{stop}\" stepSize=\"{}\"/>\n  <ModelVariables>\n",
                vars::DT_S
            );
            let mut index = 0;
            let mut output_index = Vec::new();
            for (n, vr, u, d) in INPUTS {
                index += 1;
                x += &format!(
                    "    <ScalarVariable name=\"{n}\" valueReference=\"{vr}\" causality=\"input\" variability=\"continuous\" description=\"{}\"><Real start=\"0\" unit=\"{}\"/></ScalarVariable>\n",
                    esc(d),
                    esc(u)
                );
            }
            for (n, vr, u, d) in OUTPUTS {
                index += 1;
                output_index.push(index);
                x += &format!(
                    "    <ScalarVariable name=\"{n}\" valueReference=\"{vr}\" causality=\"output\" variability=\"continuous\" initial=\"calculated\" description=\"{}\"><Real unit=\"{}\"/></ScalarVariable>\n",
                    esc(d),
                    esc(u)
                );
            }
            x += &format!(
                "    <ScalarVariable name=\"{}\" valueReference=\"{}\" causality=\"parameter\" variability=\"fixed\" description=\"Vehicle speed at t = 0\"><Real start=\"0\" unit=\"m/s\"/></ScalarVariable>\n",
                vars::INITIAL_SPEED,
                vars::VR_INITIAL_SPEED
            );
            for (i, l) in leaves.iter().enumerate() {
                x += &format!(
                    "    <ScalarVariable name=\"{}\" valueReference=\"{}\" causality=\"parameter\" variability=\"fixed\"><Real start=\"{:?}\"/></ScalarVariable>\n",
                    esc(&l.name),
                    vars::VR_PARAMS0 + i as u32,
                    l.value
                );
            }
            x += "  </ModelVariables>\n  <ModelStructure>\n    <Outputs>\n";
            for i in &output_index {
                x += &format!("      <Unknown index=\"{i}\" dependencies=\"\"/>\n");
            }
            x += "    </Outputs>\n    <InitialUnknowns>\n";
            for i in &output_index {
                x += &format!("      <Unknown index=\"{i}\"/>\n");
            }
            x += "    </InitialUnknowns>\n  </ModelStructure>\n</fmiModelDescription>\n";
        }
    }
    Ok(x)
}

/// Writes the FMU to `out` (through a temporary file, renamed when complete).
pub fn write(e: &Export, out: &Path) -> Result<(), FmuError> {
    let err = |msg: String| FmuError::Export {
        path: out.to_path_buf(),
        msg,
    };
    // The file must describe a valid plant: check it as the binary will.
    plant_fmu::Model::new(e.mode, &e.params_toml).map_err(err)?;
    let xml = model_description(e)?;
    let lib = std::fs::read(&e.binary).map_err(|x| FmuError::Export {
        path: e.binary.clone(),
        msg: x.to_string(),
    })?;
    let platform = match e.version {
        FmiVersion::V3 => "x86_64-linux",
        FmiVersion::V2 => "linux64",
    };
    let tmp = out.with_extension("fmu.part");
    let f = std::fs::File::create(&tmp).map_err(|x| err(x.to_string()))?;
    let mut z = zip::ZipWriter::new(f);
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    let tok = token(e);
    let entries: [(String, &[u8]); 5] = [
        ("modelDescription.xml".into(), xml.as_bytes()),
        (
            format!("binaries/{platform}/{}.so", vars::MODEL_IDENTIFIER),
            &lib,
        ),
        (
            format!("resources/{}", vars::PARAMS_RESOURCE),
            e.params_toml.as_bytes(),
        ),
        (
            format!("resources/{}", vars::MODE_RESOURCE),
            e.mode.as_str().as_bytes(),
        ),
        (
            format!("resources/{}", vars::TOKEN_RESOURCE),
            tok.as_bytes(),
        ),
    ];
    for (name, bytes) in entries {
        z.start_file(name.as_str(), opts)
            .and_then(|()| z.write_all(bytes).map_err(Into::into))
            .map_err(|x| err(format!("{name}: {x}")))?;
    }
    let f = z.finish().map_err(|x| err(x.to_string()))?;
    f.sync_all().map_err(|x| err(x.to_string()))?;
    std::fs::rename(&tmp, out).map_err(|x| err(x.to_string()))
}
