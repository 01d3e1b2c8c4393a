//! The samples that cross process boundaries, as `#[repr(C)]` [`ZeroCopySend`] structs, and the
//! names of the services that carry them. Together with the services' QoS this is the ABI a
//! controller process of the user's speaks (`bench-server run --controller external`): the
//! layouts, type names, QoS and step handshake are documented in `docs/abi.md`, and the
//! layouts and names are fixed by this crate's tests.
//!
//! Every sample carries a sequence number (`seq`, +1 per sample from one publisher, so a gap is
//! seen) and the step index `k` it belongs to, plus the publisher's monotonic timestamp `t_ns`
//! (0 where a mode does not read clocks, e.g. lockstep). Services are scoped by a run id, so two
//! benches on one host never cross.
//!
//! ```
//! let name = hil_samples::service_name("run-42", hil_samples::TOPIC_PLANT_STATE);
//! assert_eq!(name, "hev-hil/run-42/plant-state");
//! ```
// The ZeroCopySend derive emits an `unsafe impl`: that is the whole point of the trait (the type
// is self-contained and has a uniform layout), checked by the derive.
#![allow(unsafe_code)]

use iceoryx2::prelude::ZeroCopySend;

/// Topic of [`PlantState`].
pub const TOPIC_PLANT_STATE: &str = "plant-state";
/// Topic of [`TorqueCommand`].
pub const TOPIC_TORQUE_COMMAND: &str = "torque-command";
/// Topic of [`TraceRow`] (plant to recorder).
pub const TOPIC_TRACE: &str = "trace";
/// Topic of [`DriverInput`] (a pedal or an external source to the plant).
pub const TOPIC_DRIVER_INPUT: &str = "driver-input";
/// Topic of [`Progress`] (the plant to whoever shows the run's progress).
pub const TOPIC_PROGRESS: &str = "progress";

/// Most columns a [`TraceRow`] carries: the plant's (21, the measured signals beside the true
/// ones with a sensor chain, the TCU's with transitions), up to 6 twists (cs-parallel) and up to
/// [`MAX_SIGNALS`] of the controller: a switchable run with sensors has 50; 512 bytes a step.
pub const TRACE_MAX_COLUMNS: usize = 64;

/// The service name of `topic` in run `run_id`.
pub fn service_name(run_id: &str, topic: &str) -> String {
    format!("hev-hil/{run_id}/{topic}")
}

/// Flag: the plant has finished the run; no command is expected for this sample.
pub const FLAG_END: u32 = 1;
/// Flag, with [`FLAG_END`]: the run ended on a failure (watchdog, overrun policy), not at its end.
pub const FLAG_ABORTED: u32 = 2;

/// Most controller-internal signals a [`TorqueCommand`] carries (see
/// [`TorqueCommand::signals`]); their names travel in the run plan. 14 keeps the command in the
/// three cache lines the fixed 8 took (184 of 192 bytes): one more line per step, crossing cores,
/// cost the lockstep loop about 4 % in `bench-server bench lockstep`.
pub const MAX_SIGNALS: usize = 14;

/// A sample with a sequence number (set by the publishing port) and a step index.
pub trait Sequenced {
    /// Sequence number.
    fn seq(&self) -> u64;
    /// Sets the sequence number.
    fn set_seq(&mut self, seq: u64);
}

impl Sequenced for PlantState {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
}

impl Sequenced for TraceRow {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
}

impl Sequenced for DriverInput {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
}

impl Sequenced for Progress {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
}

impl Sequenced for TorqueCommand {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
}

/// What the plant publishes at step `k`: the measurement (before the input of step `k`) and the
/// driver's input at `k`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil_samples::PlantState")]
pub struct PlantState {
    /// Sequence number of this publisher's samples.
    pub seq: u64,
    /// Step index.
    pub k: u64,
    /// Publisher's CLOCK_MONOTONIC at publish, ns (0 in lockstep).
    pub t_ns: u64,
    /// Accelerator pedal, %.
    pub pedal_pct: f64,
    /// Wheel-torque request of the scenario, Nm (NaN when the scenario uses the pedal).
    pub wheel_torque_req_nm: f64,
    /// Service brake torque at `k`, Nm.
    pub brake_torque_nm: f64,
    /// Measured acceleration, m/s^2.
    pub accel_mps2: f64,
    /// Measured speed, m/s.
    pub speed_mps: f64,
    /// ICE, FEM, REM speed, rad/s.
    pub machine_speed_rad_s: [f64; 3],
    /// Front and rear wheel speed, rad/s.
    pub wheel_speed_rad_s: [f64; 2],
    /// The torque requests the plant applied at `k - 1` (ICE, FEM, REM), Nm: meaningful when
    /// [`PlantState::command_state`] is not 0 (that step's command was not applied as sent), so
    /// that the controller can track it.
    pub applied_torque_nm: [f64; 3],
    /// What the plant did with the command of `k - 1`: 0 applied, 1 held, 2 safe state, 3
    /// ramping back, 4 derated (it came, but a machine's limit was cut below it: the torques
    /// applied are in [`PlantState::applied_torque_nm`]) (the trace's `command_state`).
    pub command_state: u32,
    /// Injected faults active at `k` (bits of the runtime's `FaultKind::bit`).
    pub faults: u32,
    /// [`FLAG_END`], [`FLAG_ABORTED`].
    pub flags: u32,
    /// The mode and gear of a switchable plant (`plant::Driveline::code`: 0 for a fixed-mode
    /// plant, else the mode's index + 1 in the low byte, the gear in the next). It also keeps
    /// the layout free of padding.
    pub driveline: u32,
}

/// What the controller answers for step `k`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil_samples::TorqueCommand")]
pub struct TorqueCommand {
    /// Sequence number of this publisher's samples.
    pub seq: u64,
    /// The step this command answers.
    pub k: u64,
    /// Publisher's CLOCK_MONOTONIC at publish, ns (0 in lockstep).
    pub t_ns: u64,
    /// ICE, FEM, REM torque request, Nm.
    pub torque_nm: [f64; 3],
    /// Wheel-torque request before the limits, Nm (the trace's `wheel_torque_req_nm`).
    pub wheel_torque_req_nm: f64,
    /// ICE, FEM, REM torque on top of the plain split of the wheel-torque request, Nm (inner
    /// loops, redistribution at the limits): what the vehicle's control unit adds to its own
    /// split on a switchable plant (0 for a controller without such parts).
    pub trim_nm: [f64; 3],
    /// The controller's internal signals, in the order the run plan names them (first
    /// `n_signals` used).
    pub signals: [f64; MAX_SIGNALS],
    /// Signals used.
    pub n_signals: u32,
    /// [`COMMAND_NONE`].
    pub flags: u32,
}

/// Flag of a [`TorqueCommand`]: no command for step `k`, and none will come (lockstep: the
/// io-bridge's CAN fault dropped the ECU's answer, or the state frame it answers). The plant
/// treats the step as unanswered at once instead of waiting for its watchdog.
pub const COMMAND_NONE: u32 = 1;

/// One row of the run's trace (the plant's [`TraceRow::values`] in the trace's column order),
/// published after each step for the recorder, which writes `trace.csv` off the real-time path.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("hil_samples::TraceRow")]
pub struct TraceRow {
    /// Sequence number of this publisher's samples.
    pub seq: u64,
    /// Step index.
    pub k: u64,
    /// Publisher's CLOCK_MONOTONIC at publish, ns (0 in lockstep).
    pub t_ns: u64,
    /// Values used in [`TraceRow::values`].
    pub n_values: u32,
    /// [`FLAG_END`]: the run is over (no values).
    pub flags: u32,
    /// The row, first `n_values` used.
    pub values: [f64; TRACE_MAX_COLUMNS],
}

impl Default for TraceRow {
    fn default() -> Self {
        TraceRow {
            seq: 0,
            k: 0,
            t_ns: 0,
            n_values: 0,
            flags: 0,
            values: [0.0; TRACE_MAX_COLUMNS],
        }
    }
}

/// The driver's input from a pedal (real over CAN, or virtual).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil_samples::DriverInput")]
pub struct DriverInput {
    /// Sequence number of this publisher's samples.
    pub seq: u64,
    /// Publisher's CLOCK_MONOTONIC at publish, ns.
    pub t_ns: u64,
    /// Accelerator pedal, %.
    pub pedal_pct: f64,
    /// Brake torque request, Nm.
    pub brake_torque_nm: f64,
    /// Flags (none defined yet).
    pub flags: u32,
    /// Explicit padding.
    pub reserved: u32,
}

/// How far a run is, published by the plant every [`PROGRESS_EVERY`] steps (never waited for:
/// a reader that misses some sees the next one).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil_samples::Progress")]
pub struct Progress {
    /// Sequence number of this publisher's samples.
    pub seq: u64,
    /// Steps executed.
    pub steps: u64,
    /// Periods gone by (realtime: executed + skipped).
    pub periods: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Late commands so far.
    pub late_commands: u64,
    /// Safe-state steps so far.
    pub safe_state_steps: u64,
}

/// Steps between two [`Progress`] samples (10 per second in realtime).
pub const PROGRESS_EVERY: u64 = 100;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_abi_of_docs_abi_md() {
        use std::mem::offset_of;
        // Type names: what iceoryx2 checks when a port opens a service (other languages
        // give the same string).
        // SAFETY: `type_name` is the derive's; it reads nothing.
        unsafe {
            assert_eq!(PlantState::type_name(), "hil_samples::PlantState");
            assert_eq!(TorqueCommand::type_name(), "hil_samples::TorqueCommand");
        }
        assert_eq!(offset_of!(PlantState, pedal_pct), 24);
        assert_eq!(offset_of!(PlantState, brake_torque_nm), 40);
        assert_eq!(offset_of!(PlantState, machine_speed_rad_s), 64);
        assert_eq!(offset_of!(PlantState, applied_torque_nm), 104);
        assert_eq!(offset_of!(PlantState, command_state), 128);
        assert_eq!(offset_of!(PlantState, flags), 136);
        assert_eq!(offset_of!(TorqueCommand, torque_nm), 24);
        assert_eq!(offset_of!(TorqueCommand, wheel_torque_req_nm), 48);
        assert_eq!(offset_of!(TorqueCommand, trim_nm), 56);
        assert_eq!(offset_of!(TorqueCommand, signals), 80);
        assert_eq!(offset_of!(TorqueCommand, n_signals), 192);
        assert_eq!(offset_of!(TorqueCommand, flags), 196);
        assert_eq!(offset_of!(PlantState, driveline), 140);
        assert_eq!(std::mem::size_of::<TorqueCommand>(), 200);
        assert_eq!(std::mem::size_of::<PlantState>(), 144);
        // The documented service names.
        assert_eq!(
            service_name("demo", TOPIC_PLANT_STATE),
            "hev-hil/demo/plant-state"
        );
        assert_eq!(
            service_name("demo", TOPIC_TORQUE_COMMAND),
            "hev-hil/demo/torque-command"
        );
    }

    #[test]
    fn layouts_are_fixed() {
        // 8-byte fields then four u32: no implicit padding anywhere.
        assert_eq!(std::mem::size_of::<PlantState>(), 8 * 16 + 16);
        assert_eq!(
            std::mem::size_of::<TorqueCommand>(),
            8 * (3 + 3 + 1 + 3 + MAX_SIGNALS) + 8
        );
        assert_eq!(std::mem::align_of::<PlantState>(), 8);
        assert_eq!(
            std::mem::size_of::<TraceRow>(),
            8 * 3 + 8 + 8 * TRACE_MAX_COLUMNS
        );
        assert_eq!(std::mem::size_of::<DriverInput>(), 8 * 4 + 8);
    }
}
