//! What the plant applies at each step, whatever came back: the command of the step, the last one
//! held when it is missing, zero torque (the safe state, reached at the ramp's rate: a cut would
//! set the driveline ringing through its lash) after `safe_after` missing steps in a row, and,
//! leaving the safe state, the commands followed at no more than that rate per machine for
//! [`RECOVERY_STEPS`] (bumpless recovery: no torque step, however far the controller's answer is
//! from what is applied). Injected faults on the command path (dropped, delayed commands) act here too.
//! Pure and allocation-free per step, so `simulate`, lockstep and realtime runs share it.
//!
//! ```
//! use hil_runtime::faults::Faults;
//! use hil_runtime::gate::{CommandState, Gate, Reply};
//! use hil_runtime::stepper::Command;
//! use plant::MachineTorques;
//!
//! let mut g = Gate::new(2, 5.0, &Faults::none());
//! let faults = Faults::none();
//! let c = Command::wheel_only(100.0, MachineTorques { ice_nm: 0.0, fem_nm: 0.0, rem_nm: 100.0 });
//! assert_eq!(g.next(0, Reply::Fresh(c), &faults).1, CommandState::Fresh);
//! assert_eq!(g.next(1, Reply::Missing, &faults).1, CommandState::Held);
//! let (applied, state) = g.next(2, Reply::Missing, &faults);
//! assert_eq!((applied.torque.rem_nm, state), (95.0, CommandState::Safe));
//! let (applied, state) = g.next(3, Reply::Missing, &faults);
//! assert_eq!((applied.torque.rem_nm, state), (90.0, CommandState::Safe));
//! let c = Command::wheel_only(0.0, MachineTorques::default());
//! let (applied, state) = g.next(4, Reply::Fresh(c), &faults);
//! assert_eq!((applied.torque.rem_nm, state), (85.0, CommandState::Ramping));
//! ```

use crate::faults::Faults;
use crate::stepper::Command;

/// After the safe state, the applied torque follows the commands at no more than the ramp rate
/// for this many steps (250 ms), however soon it first catches up with them.
pub const RECOVERY_STEPS: u64 = 250;

/// What the plant did with the step's command (the trace's `command_state` column).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandState {
    /// The step's command, applied as it came.
    Fresh = 0,
    /// None came (late, dropped, stalled): the last one held.
    Held = 1,
    /// None came for `safe_after` steps: zero torque.
    Safe = 2,
    /// Back from the safe state: the torque ramps to the command.
    Ramping = 3,
    /// The command came, but a machine's limit was cut below it (an injected derating): the
    /// plant applied less. Set by the stepper after the gate (the gate itself never is in it).
    Derated = 4,
}

impl CommandState {
    /// The plant's fallback, for the controller (None: the command was applied).
    pub fn fallback(self) -> Option<controller::Fallback> {
        match self {
            CommandState::Fresh => None,
            CommandState::Held => Some(controller::Fallback::Held),
            CommandState::Safe => Some(controller::Fallback::Safe),
            CommandState::Ramping => Some(controller::Fallback::Ramping),
            CommandState::Derated => Some(controller::Fallback::Derated),
        }
    }

    /// The state a plant's fallback stands for.
    pub fn of(f: Option<controller::Fallback>) -> CommandState {
        match f {
            None => CommandState::Fresh,
            Some(controller::Fallback::Held) => CommandState::Held,
            Some(controller::Fallback::Safe) => CommandState::Safe,
            Some(controller::Fallback::Ramping) => CommandState::Ramping,
            Some(controller::Fallback::Derated) => CommandState::Derated,
        }
    }
}

/// The command a step got.
#[derive(Debug, Clone, Copy)]
pub enum Reply {
    /// The command of this step.
    Fresh(Command),
    /// None (late, or a controller stall the plant knows of).
    Missing,
}

/// Steps per [`CommandState`] over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GateCounts {
    /// Steps that held the last command.
    pub held: u64,
    /// Steps in the safe state.
    pub safe: u64,
    /// Of which outside an injected command-path fault (and its tail).
    pub safe_unexplained: u64,
    /// Steps ramping back.
    pub ramping: u64,
    /// Commands dropped by a fault.
    pub dropped: u64,
    /// Commands applied late by a delay fault.
    pub delayed: u64,
}

/// The plant's command gate.
pub struct Gate {
    safe_after: u64,
    ramp_nm_per_step: f64,
    missing_in_a_row: u64,
    ramping: bool,
    // Fresh steps left in the recovery window after the safe state.
    recovery_left: u64,
    applied: Command,
    state: CommandState,
    // Replies of the last steps (delay faults), by k modulo its length.
    history: Vec<Option<Command>>,
    /// Counters.
    pub counts: GateCounts,
}

impl Gate {
    /// A gate that enters the safe state after `safe_after` missing commands in a row and ramps
    /// back at `ramp_nm_per_step` per machine; its history holds the longest delay of `faults`.
    pub fn new(safe_after: u64, ramp_nm_per_step: f64, faults: &Faults) -> Gate {
        Gate {
            safe_after: safe_after.max(1),
            ramp_nm_per_step,
            missing_in_a_row: 0,
            ramping: false,
            recovery_left: 0,
            applied: Command::zero(),
            state: CommandState::Fresh,
            history: vec![None; faults.max_delay_steps() + 1],
            counts: GateCounts::default(),
        }
    }

    /// The command to apply at step `k` for `reply`.
    pub fn next(&mut self, k: u64, reply: Reply, faults: &Faults) -> (&Command, CommandState) {
        let mut reply = match reply {
            Reply::Fresh(_) if faults.drops_command(k) => {
                self.counts.dropped += 1;
                Reply::Missing
            }
            r => r,
        };
        let n = self.history.len();
        if n > 1 {
            self.history[(k % n as u64) as usize] = match reply {
                Reply::Fresh(c) => Some(c),
                Reply::Missing => None,
            };
            let d = faults.delay_steps(k);
            if d > 0 {
                self.counts.delayed += 1;
                reply = match k.checked_sub(d as u64) {
                    Some(j) => {
                        self.history[(j % n as u64) as usize].map_or(Reply::Missing, Reply::Fresh)
                    }
                    None => Reply::Missing,
                };
            }
        }
        self.state = match reply {
            Reply::Fresh(c) => {
                self.missing_in_a_row = 0;
                if self.ramping {
                    let r = self.ramp_nm_per_step;
                    let mut caught_up = true;
                    let mut t = c.torque.per_source();
                    let from = self.applied.torque.per_source();
                    for s in plant::Source::ALL {
                        let step = t[s] - from[s];
                        if step.abs() > r {
                            t[s] = from[s] + r.copysign(step);
                            caught_up = false;
                        }
                    }
                    self.applied = Command {
                        torque: plant::MachineTorques::from_per_source(t),
                        ..c
                    };
                    // Rate-limited for the whole recovery window, not only until it first
                    // catches up: the controller's own transient back to the demand (a lash
                    // closing again) is no torque step either.
                    self.ramping = !caught_up || self.recovery_left > 0;
                    self.recovery_left = self.recovery_left.saturating_sub(1);
                } else {
                    self.applied = c;
                }
                if self.ramping {
                    CommandState::Ramping
                } else {
                    CommandState::Fresh
                }
            }
            Reply::Missing => {
                self.missing_in_a_row += 1;
                if self.missing_in_a_row >= self.safe_after {
                    // Towards zero torque at the ramp's rate: a cut would set the driveline
                    // ringing through its lash (a tip-out nobody controls); the way back ramps.
                    let r = self.ramp_nm_per_step;
                    let mut t = self.applied.torque.per_source();
                    for s in plant::Source::ALL {
                        t[s] -= t[s].clamp(-r, r);
                    }
                    self.applied = Command {
                        torque: plant::MachineTorques::from_per_source(t),
                        wheel_torque_req_nm: 0.0,
                        ..self.applied
                    };
                    self.ramping = true;
                    self.recovery_left = RECOVERY_STEPS;
                    CommandState::Safe
                } else {
                    CommandState::Held
                }
            }
        };
        match self.state {
            CommandState::Held => self.counts.held += 1,
            CommandState::Safe => {
                self.counts.safe += 1;
                if !faults.explains_missing_commands(k) {
                    self.counts.safe_unexplained += 1;
                }
            }
            CommandState::Ramping => self.counts.ramping += 1,
            CommandState::Fresh | CommandState::Derated => {}
        }
        (&self.applied, self.state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faults::{Fault, FaultKind};
    use plant::MachineTorques;

    fn cmd(rem: f64) -> Command {
        Command::wheel_only(
            rem,
            MachineTorques {
                ice_nm: 0.0,
                fem_nm: -rem,
                rem_nm: rem,
            },
        )
    }

    #[test]
    fn holds_then_zero_then_ramps_back_without_a_step() {
        let f = Faults::none();
        let mut g = Gate::new(3, 5.0, &f);
        g.next(0, Reply::Fresh(cmd(100.0)), &f);
        for k in 1..3 {
            let (c, s) = g.next(k, Reply::Missing, &f);
            assert_eq!((c.torque.rem_nm, s), (100.0, CommandState::Held));
        }
        // Towards zero at the ramp's rate.
        let (c, s) = g.next(3, Reply::Missing, &f);
        assert_eq!((c.torque.rem_nm, s), (95.0, CommandState::Safe));
        // Back: 5 Nm per step per machine, both directions, for the whole recovery window.
        let mut prev = 95.0;
        let mut commanded = 100.0;
        for k in 4..4 + RECOVERY_STEPS + 1 {
            if k == 60 {
                commanded = -100.0; // a step of the controller's own: ramped too
            }
            let (c, s) = g.next(k, Reply::Fresh(cmd(commanded)), &f);
            assert!((c.torque.rem_nm - prev).abs() <= 5.0 + 1e-12, "k {k}");
            assert_eq!(c.torque.fem_nm, -c.torque.rem_nm);
            prev = c.torque.rem_nm;
            let want = if k < 4 + RECOVERY_STEPS {
                CommandState::Ramping
            } else {
                CommandState::Fresh
            };
            assert_eq!(s, want, "k {k}: {}", c.torque.rem_nm);
        }
        assert_eq!(prev, -100.0);
        assert_eq!(g.counts.held, 2);
        assert_eq!(g.counts.safe, 1);
        assert_eq!(g.counts.safe_unexplained, 1);
        assert_eq!(g.counts.ramping, RECOVERY_STEPS);
    }

    #[test]
    fn dropped_and_delayed_commands() {
        let faults = Faults::new(&[
            Fault {
                t_s: 0.010,
                duration_s: 0.002,
                kind: FaultKind::DropCommands,
            },
            Fault {
                t_s: 0.020,
                duration_s: 0.005,
                kind: FaultKind::DelayCommands { delay_ms: 3.0 },
            },
        ]);
        let mut g = Gate::new(20, 5.0, &faults);
        let mut applied = Vec::new();
        for k in 0..30u64 {
            let (c, _) = g.next(k, Reply::Fresh(cmd(k as f64)), &faults);
            applied.push(c.torque.rem_nm);
        }
        // Dropped at 10 and 11: the command of 9 held; then each step's own.
        assert_eq!(&applied[9..13], &[9.0, 9.0, 9.0, 12.0]);
        // Delayed by 3 steps over 20..25.
        assert_eq!(
            &applied[19..26],
            &[19.0, 17.0, 18.0, 19.0, 20.0, 21.0, 25.0]
        );
        assert_eq!(g.counts.dropped, 2);
        assert_eq!(g.counts.delayed, 5);
        assert_eq!(g.counts.safe, 0);
    }
}
