//! The extension point for controllers: [`DriveController`], implemented by the paper's
//! controller ([`Controller`]), the uncontrolled pass-through ([`Uncontrolled`]) and a plain PI
//! on acceleration ([`crate::pi::PiController`]), chosen by the `kind` of a controller file
//! ([`ControllerSpec`]).
//!
//! A new controller is one file with a type that implements [`DriveController`], plus one
//! variant in [`ControllerSpec`] and one arm in [`ControllerSpec::build`]: the bench's offline
//! runs, the controller process, the trace and shared memory take its internal signals by name.
//!
//! ```
//! use controller::{ControllerInput, ControllerSpec, DriveController};
//! use plant::{Mode, Params};
//!
//! let spec = ControllerSpec::from_toml_str("kind = \"uncontrolled\"").unwrap();
//! let mut c = spec.build(&Params::default(), Mode::CsSeries, 0.001).unwrap();
//! assert!(c.signal_names().is_empty());
//! let mut signals = [0.0; 0];
//! let cmd = c.step(&ControllerInput { pedal_pct: 50.0, ..Default::default() }, &mut signals);
//! assert!(cmd.wheel_torque_req_nm > 0.0);
//! ```

use plant::{MachineTorques, Mode, Params, Topology};

use crate::{Controller, ControllerConfig, ControllerInput, ControllerOutput, DesignError};

/// What a controller commands for one step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DriveCommand {
    /// Torque request per machine, Nm.
    pub torque: MachineTorques,
    /// The wheel-torque request the command stands for, before the limits, Nm (the trace's
    /// `wheel_torque_req_nm`).
    pub wheel_torque_req_nm: f64,
    /// What `torque` adds per machine to the plain split of `wheel_torque_req_nm` by the mode's
    /// shares (inner loops such as active damping, torque moved at a machine's limit). On a
    /// switchable plant the vehicle's control unit splits the wheel-torque request itself
    /// (blending the split between modes, filling during a shift) and adds this on top.
    pub trim: MachineTorques,
}

/// A controller the bench can put in the loop: offline, in the controller process, or (through
/// its signals) in the trace.
pub trait DriveController: Send {
    /// The names of the internal signals [`DriveController::step`] writes, in order: trace
    /// columns, with units in the names (`u_ff_nm`).
    fn signal_names(&self) -> &[String];

    /// One step at `input.k`: the command, and the internal signals into `signals` (exactly
    /// `signal_names().len()` long). Must not allocate, lock or block.
    fn step(&mut self, input: &ControllerInput, signals: &mut [f64]) -> DriveCommand;

    /// Back to the state before the first step (at rest).
    fn reset(&mut self);

    /// Why the controller can no longer answer (an FMU's call failed, or gave a NaN): from the
    /// step this became `Some` on, the bench treats its steps as unanswered (the command held,
    /// then the safe state) and the run fails with this message. Checked after every step.
    fn failure(&self) -> Option<&str> {
        None
    }
}

/// The signals of the paper's controller.
pub const PAPER_SIGNALS: [&str; 8] = [
    "accel_desired_mps2",
    "accel_ref_mps2",
    "u_ff_nm",
    "u_dob_nm",
    "u_pd_nm",
    "u_damp_nm",
    "u_total_nm",
    "u_applied_nm",
];

/// The values of [`PAPER_SIGNALS`] in a step's output, in order.
pub fn paper_signals(o: &ControllerOutput) -> [f64; PAPER_SIGNALS.len()] {
    [
        o.accel_desired_mps2,
        o.accel_ref_mps2,
        o.u_ff_nm,
        o.u_dob_nm,
        o.u_pd_nm,
        o.u_damp_nm,
        o.u_total_nm,
        o.u_applied_nm,
    ]
}

/// The paper's controller behind the trait: closing its loops on the measurement, or following
/// its copy of the vehicle ([`crate::follow`], `[follow] when`).
#[derive(Debug, Clone)]
pub struct PaperController {
    ctl: Paper,
    names: Vec<String>,
}

#[derive(Debug, Clone)]
// One per run, never per step: the size difference does not matter.
#[allow(clippy::large_enum_variant)]
enum Paper {
    Direct(Controller),
    Following(crate::follow::Follower),
}

impl PaperController {
    /// Designs it.
    pub fn new(
        params: &Params,
        mode: Mode,
        cfg: &ControllerConfig,
        dt_s: f64,
    ) -> Result<PaperController, DesignError> {
        let (ctl, extra) = if cfg.follow.active(params) {
            (
                Paper::Following(crate::follow::Follower::new(params, mode, cfg, dt_s)?),
                &crate::follow::FOLLOW_SIGNALS[..],
            )
        } else {
            (
                Paper::Direct(Controller::new(params, mode, cfg, dt_s)?),
                &[][..],
            )
        };
        Ok(PaperController {
            ctl,
            names: PAPER_SIGNALS
                .iter()
                .chain(extra)
                .map(|s| s.to_string())
                .collect(),
        })
    }
}

impl DriveController for PaperController {
    fn signal_names(&self) -> &[String] {
        &self.names
    }

    fn step(&mut self, input: &ControllerInput, signals: &mut [f64]) -> DriveCommand {
        let n = PAPER_SIGNALS.len();
        match &mut self.ctl {
            Paper::Direct(c) => {
                let o = c.step(input);
                signals.copy_from_slice(&paper_signals(&o));
                DriveCommand {
                    torque: o.torque,
                    wheel_torque_req_nm: o.u_total_nm,
                    ..Default::default()
                }
            }
            Paper::Following(f) => {
                let (torque, o, extra) = f.step(input);
                signals[..n].copy_from_slice(&paper_signals(&o));
                signals[n..].copy_from_slice(&extra);
                DriveCommand {
                    torque,
                    wheel_torque_req_nm: o.u_total_nm + extra[0],
                    ..Default::default()
                }
            }
        }
    }

    fn reset(&mut self) {
        match &mut self.ctl {
            Paper::Direct(c) => c.reset(),
            Paper::Following(f) => f.reset(),
        }
    }
}

/// The uncontrolled vehicle: the scenario's wheel torque, or pedal x the full-pedal wheel
/// torque, split by the mode's shares, straight to the machines. No internal signals.
#[derive(Debug, Clone)]
pub struct Uncontrolled {
    topology: Topology,
    full_pedal_wheel_torque_nm: f64,
}

impl Uncontrolled {
    /// For the vehicle `params` in `mode`.
    pub fn new(params: &Params, mode: Mode) -> Uncontrolled {
        Uncontrolled {
            topology: Topology::new(params, mode),
            full_pedal_wheel_torque_nm: params.full_pedal_wheel_torque_nm,
        }
    }
}

impl DriveController for Uncontrolled {
    fn signal_names(&self) -> &[String] {
        &[]
    }

    fn step(&mut self, input: &ControllerInput, _signals: &mut [f64]) -> DriveCommand {
        let w = input
            .wheel_torque_req_nm
            .unwrap_or(input.pedal_pct / 100.0 * self.full_pedal_wheel_torque_nm);
        DriveCommand {
            torque: self.topology.split_wheel_torque(w),
            wheel_torque_req_nm: w,
            ..Default::default()
        }
    }

    fn reset(&mut self) {}
}

/// A controller file: its `kind` and the kind's own keys (a file without `kind` is the paper's
/// controller, as before kinds existed).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
// The paper's configuration is large, but a spec is built once per run, never per step.
#[allow(clippy::large_enum_variant)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ControllerSpec {
    /// The paper's controller (§6).
    Paper(ControllerConfig),
    /// The uncontrolled pass-through (no keys).
    Uncontrolled {},
    /// A PI on acceleration ([`crate::pi`]).
    Pi(crate::pi::PiConfig),
}

impl Default for ControllerSpec {
    fn default() -> Self {
        ControllerSpec::Paper(ControllerConfig::default())
    }
}

impl ControllerSpec {
    /// Parses a controller file. Without `kind` the file is the paper controller's (errors keep
    /// their line and column); with it, the kind's keys are checked (unknown keys are errors).
    pub fn from_toml_str(text: &str) -> Result<ControllerSpec, DesignError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| DesignError::Config(e.to_string()))?;
        match table.get("kind") {
            None => Ok(ControllerSpec::Paper(ControllerConfig::from_toml_str(
                text,
            )?)),
            Some(toml::Value::String(_)) => toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| DesignError::Config(format!("{e}"))),
            Some(other) => Err(DesignError::Config(format!(
                "kind: expected a string (\"paper\", \"uncontrolled\", \"pi\"), got {other}"
            ))),
        }
    }

    /// The kind's name.
    pub fn kind(&self) -> &'static str {
        match self {
            ControllerSpec::Paper(_) => "paper",
            ControllerSpec::Uncontrolled {} => "uncontrolled",
            ControllerSpec::Pi(_) => "pi",
        }
    }

    /// Builds the controller for a switchable driveline (a run with mode, gear or engine
    /// requests): the paper's as [`crate::Scheduled`], one design per mode and gear; the
    /// uncontrolled pass-through as it is; a kind without designs per mode (the PI) is an error.
    pub fn build_switching(
        &self,
        params: &Params,
        mode: Mode,
        dt_s: f64,
    ) -> Result<Box<dyn DriveController>, DesignError> {
        Ok(match self {
            ControllerSpec::Paper(cfg) => Box::new(crate::Scheduled::new(params, mode, cfg, dt_s)?),
            ControllerSpec::Uncontrolled {} => Box::new(Uncontrolled::new(params, mode)),
            ControllerSpec::Pi(cfg) => {
                Box::new(crate::pi::PiController::switching(params, mode, cfg, dt_s)?)
            }
        })
    }

    /// Builds (designs) the controller for the vehicle `params` in `mode` at step `dt_s`.
    pub fn build(
        &self,
        params: &Params,
        mode: Mode,
        dt_s: f64,
    ) -> Result<Box<dyn DriveController>, DesignError> {
        Ok(match self {
            ControllerSpec::Paper(cfg) => Box::new(PaperController::new(params, mode, cfg, dt_s)?),
            ControllerSpec::Uncontrolled {} => Box::new(Uncontrolled::new(params, mode)),
            ControllerSpec::Pi(cfg) => {
                Box::new(crate::pi::PiController::new(params, mode, cfg, dt_s)?)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_without_kind_is_the_paper_controller_and_unknown_keys_fail() {
        let s = ControllerSpec::from_toml_str(crate::DEFAULT_CONTROLLER_TOML).unwrap();
        assert_eq!(s.kind(), "paper");
        let e = ControllerSpec::from_toml_str("kind = \"uncontrolled\"\ngain = 1").unwrap_err();
        assert!(e.to_string().contains("gain"), "{e}");
        let e = ControllerSpec::from_toml_str("kind = \"fuzzy\"").unwrap_err();
        assert!(e.to_string().contains("fuzzy"), "{e}");
        let e = ControllerSpec::from_toml_str("kind = \"pi\"\nkp_nm_per_mps2 = 1\nbogus = 2")
            .unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
    }

    #[test]
    fn paper_signals_come_out_in_order() {
        let p = Params::paper();
        let mut c = ControllerSpec::default()
            .build(&p, Mode::CsSeries, 0.001)
            .unwrap();
        assert_eq!(c.signal_names().len(), PAPER_SIGNALS.len());
        let mut s = [f64::NAN; 8];
        let cmd = c.step(
            &ControllerInput {
                pedal_pct: 40.0,
                ..Default::default()
            },
            &mut s,
        );
        assert!(s.iter().all(|v| v.is_finite()), "{s:?}");
        assert_eq!(cmd.wheel_torque_req_nm.to_bits(), s[6].to_bits());
    }
}
