//! The three operating modes of the paper (§3.2.3, Figs. 4-6).

use std::fmt;
use std::str::FromStr;

/// Operating mode; fixed for a whole run (paper §3.2.1: the car stays in one mode).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub enum Mode {
    /// Charge-sustaining series: REM only, front powertrain declutched (3 DOF).
    #[serde(rename = "cs-series")]
    CsSeries,
    /// Charge depleting: FEM and REM, ICE declutched, torque split k (6 DOF).
    #[serde(rename = "cd")]
    ChargeDepleting,
    /// Charge-sustaining parallel: ICE, FEM and REM, torque split b (7 DOF).
    #[serde(rename = "cs-parallel")]
    CsParallel,
}

impl Mode {
    /// All modes, in the paper's order.
    pub const ALL: [Mode; 3] = [Mode::CsSeries, Mode::ChargeDepleting, Mode::CsParallel];

    /// The name used in files and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::CsSeries => "cs-series",
            Mode::ChargeDepleting => "cd",
            Mode::CsParallel => "cs-parallel",
        }
    }

    /// Degrees of freedom of the reduced model.
    pub fn dof(self) -> usize {
        match self {
            Mode::CsSeries => 3,
            Mode::ChargeDepleting => 6,
            Mode::CsParallel => 7,
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Error of [`Mode::from_str`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown mode {0:?}: expected cs-series, cd or cs-parallel")]
pub struct UnknownMode(pub String);

impl FromStr for Mode {
    type Err = UnknownMode;
    fn from_str(s: &str) -> Result<Mode, UnknownMode> {
        match s {
            "cs-series" => Ok(Mode::CsSeries),
            "cd" => Ok(Mode::ChargeDepleting),
            "cs-parallel" => Ok(Mode::CsParallel),
            other => Err(UnknownMode(other.to_string())),
        }
    }
}
