//! The mapping file of an FMU: bench variables renamed to the FMU's, parameter start values,
//! and how to load it. Every key is optional; an FMU written with the bench's names needs none.
//!
//! ```
//! let m = hil_fmu::FmuMapping::from_toml_str(r#"
//! check_units = true
//! [variables]            # bench name = the FMU's name
//! accel_mps2 = "a_meas"
//! [parameters]           # the FMU's parameter = start value
//! kp = 800.0
//! "#, "pi.toml").unwrap();
//! assert_eq!(m.fmu_name("accel_mps2"), "a_meas");
//! assert_eq!(m.fmu_name("speed_mps"), "speed_mps");
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::FmuError;
use crate::model::OpenOptions;

/// A mapping file (`--fmu-mapping`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FmuMapping {
    /// Bench variable name = the FMU's variable name.
    #[serde(default)]
    pub variables: BTreeMap<String, String>,
    /// The FMU's parameter (or input) name = start value, set before initialisation.
    #[serde(default)]
    pub parameters: BTreeMap<String, f64>,
    /// Check the model description's units against the bench's where both are given.
    #[serde(default = "yes")]
    pub check_units: bool,
    /// Shared libraries to load RTLD_GLOBAL before the FMU's binary.
    #[serde(default)]
    pub preload: Vec<PathBuf>,
    /// The Python interpreter of a PythonFMU.
    #[serde(default)]
    pub python: Option<PathBuf>,
}

fn yes() -> bool {
    true
}

impl FmuMapping {
    /// The identity mapping with unit checks on.
    pub fn identity() -> FmuMapping {
        FmuMapping {
            check_units: true,
            ..Default::default()
        }
    }

    /// Parses a mapping; `origin` names the file in errors (which carry line and column).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<FmuMapping, FmuError> {
        toml::from_str(text).map_err(|e: toml::de::Error| FmuError::Mapping {
            path: PathBuf::from(origin),
            msg: e.to_string(),
        })
    }

    /// Reads a mapping file (None: the identity mapping).
    pub fn read(path: Option<&Path>) -> Result<FmuMapping, FmuError> {
        let Some(path) = path else {
            return Ok(FmuMapping::identity());
        };
        let text = std::fs::read_to_string(path).map_err(|e| FmuError::Mapping {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The FMU's name of the bench variable `bench`.
    pub fn fmu_name<'a>(&'a self, bench: &'a str) -> &'a str {
        self.variables
            .get(bench)
            .map(String::as_str)
            .unwrap_or(bench)
    }

    /// How to load the FMU.
    pub fn open_options(&self) -> OpenOptions {
        OpenOptions {
            preload: self.preload.clone(),
            python: self.python.clone(),
        }
    }

    /// Every renamed bench variable must be one of `known` (the role's variables).
    pub fn check_names(&self, origin: &Path, known: &[&str]) -> Result<(), FmuError> {
        for k in self.variables.keys() {
            if !known.contains(&k.as_str()) {
                return Err(FmuError::Mapping {
                    path: origin.to_path_buf(),
                    msg: format!(
                        "[variables] {k:?} is not a bench variable of this role (known: {})",
                        known.join(", ")
                    ),
                });
            }
        }
        Ok(())
    }
}

/// The bench's unit of one of its variables, from the name's suffix.
pub fn bench_unit(name: &str) -> Option<&'static str> {
    Some(if name.ends_with("_mps2") {
        "m/s2"
    } else if name.ends_with("_mps") {
        "m/s"
    } else if name.ends_with("_pct") {
        "%"
    } else if name.ends_with("_nm") {
        "N.m"
    } else if name.ends_with("_rad_s") {
        "rad/s"
    } else {
        return None;
    })
}

/// A unit string in one spelling: spaces and `^` dropped, the usual ways of writing N.m, m/s2
/// and rad/s folded together.
pub fn normalize_unit(u: &str) -> String {
    let s: String = u
        .chars()
        .filter(|c| !c.is_whitespace() && *c != '^')
        .collect::<String>()
        .replace(['*', '·'], ".");
    match s.as_str() {
        "Nm" | "N.m" | "m.N" => "N.m".into(),
        "m/s2" | "m.s-2" | "m/(s.s)" | "m/s/s" => "m/s2".into(),
        "m/s" | "m.s-1" => "m/s".into(),
        "rad/s" | "rad.s-1" => "rad/s".into(),
        "%" | "percent" => "%".into(),
        _ => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_fold_and_unknown_keys_name_their_line() {
        assert_eq!(normalize_unit("N*m"), "N.m");
        assert_eq!(normalize_unit("m/s^2"), "m/s2");
        assert_eq!(normalize_unit("rad.s-1"), "rad/s");
        assert_ne!(normalize_unit("km/h"), "m/s");
        assert_eq!(bench_unit("torque_req_rem_nm"), Some("N.m"));
        assert_eq!(bench_unit("accel_mps2"), Some("m/s2"));
        let e = FmuMapping::from_toml_str("check_units = true\nbogus = 1\n", "m.toml").unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("m.toml") && s.contains("bogus") && s.contains("line 2"),
            "{s}"
        );
        let m = FmuMapping::from_toml_str("[variables]\nspeed = \"v\"\n", "m.toml").unwrap();
        let e = m
            .check_names(Path::new("m.toml"), &["speed_mps"])
            .unwrap_err();
        assert!(e.to_string().contains("speed"), "{e}");
    }
}
