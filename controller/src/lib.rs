//! Drivability controller of Jauch et al. (2018), §6: pedal map, reference shaping,
//! input-shaping feedforward `Q / Gn` (eq. 17), disturbance observer (eqs. 19-22) and PD feedback,
//! as a deterministic discrete-time controller at the bench's 1 kHz step.
//!
//! A pure library: no I/O, no clocks. The design ([`Controller::new`]) uses the plant's linear
//! model ([`plant::LinearModel`]); [`Controller::step`] is allocation-free.
//!
//! ```
//! use controller::{Controller, ControllerConfig, ControllerInput};
//! use plant::{Mode, Params};
//!
//! let params = Params::default();
//! let mut ctl = Controller::new(&params, Mode::CsSeries, &ControllerConfig::default(), 0.001)?;
//! let out = ctl.step(&ControllerInput { k: 0, pedal_pct: 40.0, ..Default::default() });
//! assert!(out.torque.rem_nm > 0.0 && out.torque.rem_nm <= params.rem.peak_torque_nm);
//! # Ok::<(), controller::DesignError>(())
//! ```

pub mod control;
pub mod design;
pub mod drive;
pub mod filter;
pub mod follow;
pub mod pi;
pub mod scheduled;

pub use control::{Controller, ControllerConfig, DEFAULT_CONTROLLER_TOML, PedalMap};
pub use design::{DesignError, GnDesign};
pub use drive::{
    ControllerSpec, DriveCommand, DriveController, PAPER_SIGNALS, PaperController, Uncontrolled,
};
pub use scheduled::{SCHEDULED_EXTRA_SIGNALS, Scheduled};

/// What the controller reads at step `k`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControllerInput {
    /// Step index the measurement belongs to.
    pub k: u64,
    /// Accelerator pedal, 0-100 %.
    pub pedal_pct: f64,
    /// Service brake torque at the wheels, Nm.
    pub brake_torque_nm: f64,
    /// Measured vehicle acceleration, m/s^2.
    pub accel_mps2: f64,
    /// Measured vehicle speed, m/s.
    pub speed_mps: f64,
    /// Machine speeds (ICE, FEM, REM), rad/s, for the torque limits.
    pub machine_speed_rad_s: [f64; 3],
    /// The scenario's wheel-torque request, Nm, where it bypasses the pedal map (the uncontrolled
    /// pass-through applies it; the paper's controller ignores it).
    pub wheel_torque_req_nm: Option<f64>,
    /// What the plant applied at the previous step when it was not this controller's command of
    /// that step (it came late, or the plant was in its safe state or ramping back from it);
    /// None when the plant applied the command. A controller tracks it, as anti-windup tracks
    /// saturation, so that its states stay true to the plant and it takes over without a bump.
    pub applied: Option<Applied>,
    /// The mode and gear of a switchable driveline (`None`: a fixed-mode plant): a controller
    /// designed per mode and gear ([`crate::Scheduled`]) follows it.
    pub driveline: Option<plant::Driveline>,
}

/// The torque the plant applied instead of the controller's command, and why.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// Torque requests applied, Nm per machine.
    pub torque_nm: plant::MachineTorques,
    /// Why.
    pub by: Fallback,
}

/// Why the plant applied something else than the command of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fallback {
    /// The last command held.
    Held,
    /// Zero torque (safe state).
    Safe,
    /// Ramping from the safe state back to the controller's command.
    Ramping,
    /// The command came, but a machine could not apply all of it (its limit derated, as an
    /// inverter reports when it is hot): the torques applied instead.
    Derated,
}

/// What the controller commands for step `k`, with its parts (Fig. 17-18 of the paper).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControllerOutput {
    /// Step index this command answers.
    pub k: u64,
    /// Torque request per machine, Nm, within each machine's limit.
    pub torque: plant::MachineTorques,
    /// Desired acceleration from the pedal map, m/s^2.
    pub accel_desired_mps2: f64,
    /// Shaped reference, m/s^2.
    pub accel_ref_mps2: f64,
    /// Feedforward `u_d`, Nm at the wheels.
    pub u_ff_nm: f64,
    /// Disturbance observer `u_comp`, Nm at the wheels.
    pub u_dob_nm: f64,
    /// PD `u_pd`, Nm at the wheels.
    pub u_pd_nm: f64,
    /// Active damping, Nm at the wheels (as applied, after the limits).
    pub u_damp_nm: f64,
    /// Sum before the limits, Nm at the wheels.
    pub u_total_nm: f64,
    /// Sum after the limits, Nm at the wheels.
    pub u_applied_nm: f64,
}
