//! Drivability controller of Jauch et al. (2018), §6: pedal map, input-shaping feedforward
//! `Q / Gn`, disturbance observer and PD feedback.
//!
//! This crate is a pure library (no I/O, no clocks). It currently holds the public types the rest
//! of the bench programs against; the controller design arrives with issue 3 and uses
//! [`plant::LinearModel`] at design time.

/// What the controller reads at step `k`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControllerInput {
    /// Step index the measurement belongs to.
    pub k: u64,
    /// Accelerator pedal, 0-100 %.
    pub pedal_pct: f64,
    /// Measured vehicle acceleration, m/s^2.
    pub accel_mps2: f64,
    /// Measured vehicle speed, m/s.
    pub speed_mps: f64,
}

/// What the controller commands for step `k`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControllerOutput {
    /// Step index this command answers.
    pub k: u64,
    /// Torque request per machine, Nm.
    pub torque: plant::MachineTorques,
}
