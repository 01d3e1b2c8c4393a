//! The paper's controller across mode switches and gear shifts, with bumpless transfer.
//!
//! The paper designs its controller for one mode in one gear (§6): the design model `Gn`, the
//! feedforward `Q/Gn`, the observer's `Q/Gn` and the split all belong to that driveline. On a
//! switchable driveline ([`plant::Topology::switchable`]) [`Scheduled`] holds one design per
//! state the driveline can be in — cs-series once (the front is declutched, its gear does not
//! matter), charge depleting and cs-parallel per AMT gear — and commands with the one for the
//! state the plant reports ([`crate::ControllerInput::driveline`]).
//!
//! Bumpless transfer by tracking (Åström & Hägglund, *Advanced PID Control*, 2006, §3.5: every
//! controller that may take over is kept running on the signals the loop really has): every
//! design steps every step on the same pedal, measurement and machine speeds, and each design's
//! observer is fed the wheel torque the commanding design applied. So at a switch each filter
//! and the observer of the new design hold the states the loop's true history gives them, not
//! states of their own, and the two designs' requests differ by `(Q/Gn_new - Q/Gn_old)[a_ref - a]`,
//! the difference of the two models on the tracking error only (zero when the loop follows its
//! reference; not zero where a clutch opens and the acceleration steps), which the command
//! crosses over [`TRANSFER_S`]. All designs share the pedal map of the design the run starts in: the driver's
//! pedal means the same acceleration in every mode (a map derived per mode would step `a_d` at
//! each switch).
//!
//! The split is the vehicle's control unit's on a switchable plant ([`plant::Tcu`]): it blends
//! it between modes and fills during shifts; this controller sends its wheel-torque request and
//! in [`DriveCommand::trim`] its active damping per machine (what its machine torques add to
//! its own split at the limits; the limits are the unit's, which clamps each machine).
//!
//! ```
//! use controller::{ControllerConfig, ControllerInput, DriveController, Scheduled};
//! use plant::{Driveline, Mode, Params};
//!
//! let p = Params::default();
//! let mut c = Scheduled::new(&p, Mode::CsSeries, &ControllerConfig::default(), 0.001)?;
//! let mut s = vec![0.0; c.signal_names().len()];
//! let series = Driveline { mode: Mode::CsSeries, gear: 3 };
//! let cd = Driveline { mode: Mode::ChargeDepleting, gear: 3 };
//! let input = |k, d| ControllerInput { k, pedal_pct: 30.0, driveline: Some(d), ..Default::default() };
//! c.step(&input(0, series), &mut s);
//! c.step(&input(1, cd), &mut s);
//! assert_eq!(c.switches(), 1);
//! # Ok::<(), controller::DesignError>(())
//! ```

use plant::{Driveline, MachineTorques, Mode, Params};

use crate::drive::{DriveCommand, DriveController, PAPER_SIGNALS, paper_signals};
use crate::{Controller, ControllerConfig, ControllerInput, DesignError};

/// The signals of [`Scheduled`]: the paper controller's (the commanding design's parts; the
/// trace's `wheel_torque_req_nm` is the command, which differs from `u_total_nm` while a transfer
/// ramps), then the commanding design's mode (its index in [`Mode::ALL`]) and gear, and the step
/// of the command at a switch (the command minus what the old design asked for in the same step,
/// 0 between switches, Nm): the transfer's bump.
pub const SCHEDULED_EXTRA_SIGNALS: [&str; 3] = ["design_mode", "design_gear", "u_transfer_nm"];

/// Time over which the command goes from the old design's request to the new one's at a switch,
/// s: the two agree at a lock-up (every design tracks the loop), but at a clutch's opening the
/// acceleration steps and the two models read that step differently (parallel -> series:
/// 425 Nm apart in the step of the switch); over a few steps, not one, that difference reaches
/// the machines as a ramp. Short against the driveline's modes (4-11 Hz).
pub const TRANSFER_S: f64 = 0.02;

/// The paper's controller designed per mode and gear, switching with the driveline.
#[derive(Debug, Clone)]
pub struct Scheduled {
    designs: Vec<(Driveline, Controller)>,
    active: usize,
    start: usize,
    names: Vec<String>,
    switches: u64,
    started: bool,
    // A transfer under way: the design it comes from and the steps done.
    fade: Option<(usize, u32)>,
    transfer_steps: u32,
}

impl Scheduled {
    /// Designs the controller for every state of the switchable vehicle `params` (its AMT
    /// gears from `front.gear_ratios`), starting in `mode` in the file's gear.
    pub fn new(
        params: &Params,
        mode: Mode,
        cfg: &ControllerConfig,
        dt_s: f64,
    ) -> Result<Scheduled, DesignError> {
        let fc = cfg.follow.scheduled_q_cutoff_hz;
        if cfg.follow.active(params) && !(fc.is_finite() && fc > 0.0 && fc < 0.5 / dt_s) {
            return Err(DesignError::Config(format!(
                "follow.scheduled_q_cutoff_hz must be > 0 and below the Nyquist frequency (got {fc})"
            )));
        }
        let cfg = Scheduled::design_config(params, cfg);
        let designs = designs_per_driveline(params, mode, &cfg, dt_s)?;
        let mut s = Scheduled {
            designs,
            active: 0,
            start: 0,
            names: PAPER_SIGNALS
                .iter()
                .chain(SCHEDULED_EXTRA_SIGNALS.iter())
                .map(|s| s.to_string())
                .collect(),
            switches: 0,
            started: false,
            fade: None,
            transfer_steps: ((TRANSFER_S / dt_s).round() as u32).max(1),
        };
        s.active = s.index(Driveline {
            mode,
            gear: params.gear as usize,
        });
        s.start = s.active;
        Ok(s)
    }

    /// What each design is made with on the vehicle `params`: `cfg`, unless the fixed-mode
    /// controller would follow its copy of the vehicle there ([`crate::follow::FollowSpec::active`]:
    /// a noisy accelerometer). This one cannot follow (its copy would need the control unit, its
    /// clutches and its shifts), so it closes on the measurement only what the noise allows:
    /// each design's observer at `[follow] scheduled_q_cutoff_hz` (when below `[dob]
    /// q_cutoff_hz`), no PD, and the active damping's vehicle speed carried on between
    /// wheel-speed messages (`[damping] wheel_speed_dead_reckoning`; the follower's residual
    /// cancels the message hold against its copy's, this one has no copy). Feedforward and
    /// shaping are unchanged. (With the 150 Hz observer and the PD on the 0.03 m/s^2
    /// design-point noise a shift rang at 3.5 m/s^2 peak to peak, and the series -> parallel
    /// switch and the engine start never locked up; the README has the calibration.)
    pub fn design_config(params: &Params, cfg: &ControllerConfig) -> ControllerConfig {
        let mut c = cfg.clone();
        if cfg.follow.active(params) {
            c.dob.q_cutoff_hz = cfg.dob.q_cutoff_hz.min(cfg.follow.scheduled_q_cutoff_hz);
            c.pd.enabled = false;
            c.damping.wheel_speed_dead_reckoning = true;
        }
        c
    }

    /// The design for the driveline `d` (cs-series: the one; a gear without a design: the
    /// commanding one's, so an unknown state never switches).
    fn index(&self, d: Driveline) -> usize {
        driveline_index(&self.designs, d).unwrap_or(self.active)
    }

    /// The designs, in the order they are stepped.
    pub fn designs(&self) -> impl Iterator<Item = (Driveline, &Controller)> {
        self.designs.iter().map(|(d, c)| (*d, c))
    }

    /// The driveline state whose design commands now.
    pub fn commanding(&self) -> Driveline {
        self.designs[self.active].0
    }

    /// Design switches so far.
    pub fn switches(&self) -> u64 {
        self.switches
    }
}

/// One design of `cfg` per state of the switchable vehicle `params` (cs-series once, charge
/// depleting and cs-parallel per AMT gear of `front.gear_ratios`), all with the pedal map of the
/// design for `mode` in the file's gear (the pedal means the same acceleration in every state).
pub(crate) fn designs_per_driveline(
    params: &Params,
    mode: Mode,
    cfg: &ControllerConfig,
    dt_s: f64,
) -> Result<Vec<(Driveline, Controller)>, DesignError> {
    let gears = params.gear_ratios.len();
    let start = Controller::new(params, mode, cfg, dt_s)?;
    let mut shared = cfg.clone();
    shared.pedal_map = Some(start.pedal_map().spec.clone());
    let mut designs = Vec::new();
    for m in Mode::ALL {
        let gears_of_mode: Vec<usize> = match m {
            Mode::CsSeries => vec![params.gear as usize],
            _ => (1..=gears).collect(),
        };
        for g in gears_of_mode {
            let mut p = params.clone();
            p.gear = g as u32;
            let c = Controller::new(&p, m, &shared, dt_s)
                .map_err(|e| DesignError::Config(format!("the design for {m} in gear {g}: {e}")))?;
            designs.push((Driveline { mode: m, gear: g }, c));
        }
    }
    Ok(designs)
}

/// Where the design for `d` is in `designs` (cs-series: the one, whatever the gear).
pub(crate) fn driveline_index(designs: &[(Driveline, Controller)], d: Driveline) -> Option<usize> {
    designs
        .iter()
        .position(|(x, _)| x.mode == d.mode && (d.mode == Mode::CsSeries || x.gear == d.gear))
}

fn finite(w: [f64; 3]) -> [f64; 3] {
    w.map(|x| if x.is_finite() { x } else { 0.0 })
}

impl DriveController for Scheduled {
    fn signal_names(&self) -> &[String] {
        &self.names
    }

    fn step(&mut self, input: &ControllerInput, signals: &mut [f64]) -> DriveCommand {
        if !self.started {
            // A run may start rolling (a transition scenario at speed): every design starts
            // settled at the measured acceleration with nothing applied, not from rest, whose
            // first step would read the road load as a step of acceleration.
            self.started = true;
            if input.accel_mps2.is_finite() {
                for (_, c) in &mut self.designs {
                    c.settle(0.0, input.accel_mps2);
                }
            }
        }
        let was = self.active;
        if let Some(d) = input.driveline {
            let want = self.index(d);
            if want != self.active {
                self.active = want;
                self.switches += 1;
            }
        }
        if was != self.active {
            self.fade = Some((was, 0));
        }
        let speeds = finite(input.machine_speed_rad_s);
        let mut old_u = f64::NAN;
        let from = self.fade.map(|(i, _)| i);
        let mut from_u = f64::NAN;
        for (i, (_, c)) in self.designs.iter_mut().enumerate() {
            if i != self.active {
                let u = c.step(input).u_total_nm;
                if i == was {
                    old_u = u;
                }
                if Some(i) == from {
                    from_u = u;
                }
            }
        }
        let (d, c) = &mut self.designs[self.active];
        let d = *d;
        let o = c.step(input);
        // What the machines get beyond the split at the limits: the active damping.
        let plain = c.allocate(o.u_total_nm, &speeds).0;
        // The command: the new design's, reached from the old one's over `transfer_steps`.
        let u = match self.fade {
            Some((_, k)) if from_u.is_finite() => {
                let lam = f64::from(k + 1) / f64::from(self.transfer_steps);
                self.fade = (k + 1 < self.transfer_steps).then_some((from.unwrap_or(0), k + 1));
                from_u + lam.min(1.0) * (o.u_total_nm - from_u)
            }
            _ => {
                self.fade = None;
                o.u_total_nm
            }
        };
        let (torque, applied) = if u == o.u_total_nm {
            (o.torque, c.applied_wheel_nm())
        } else {
            let (t, applied) = c.allocate(u, &speeds);
            let t = MachineTorques {
                ice_nm: t.ice_nm + o.torque.ice_nm - plain.ice_nm,
                fem_nm: t.fem_nm + o.torque.fem_nm - plain.fem_nm,
                rem_nm: t.rem_nm + o.torque.rem_nm - plain.rem_nm,
            };
            (t, applied)
        };
        // Every observer sees the torque that acted, as the commanding one's does.
        for (_, c) in self.designs.iter_mut() {
            c.set_applied_wheel_nm(applied);
        }
        let mode = Mode::ALL.iter().position(|m| *m == d.mode).unwrap_or(0);
        let n = PAPER_SIGNALS.len();
        signals[..n].copy_from_slice(&paper_signals(&o));
        signals[n..].copy_from_slice(&[
            mode as f64,
            d.gear as f64,
            if was != self.active { u - old_u } else { 0.0 },
        ]);
        DriveCommand {
            torque,
            wheel_torque_req_nm: u,
            trim: MachineTorques {
                ice_nm: o.torque.ice_nm - plain.ice_nm,
                fem_nm: o.torque.fem_nm - plain.fem_nm,
                rem_nm: o.torque.rem_nm - plain.rem_nm,
            },
        }
    }

    fn reset(&mut self) {
        for (_, c) in &mut self.designs {
            c.reset();
        }
        self.active = self.start;
        self.started = false;
        self.fade = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_a_noisy_accelerometer_each_design_closes_only_a_slow_observer_on_it() {
        let cfg = ControllerConfig::default();
        // The paper's vehicle: no noise, the fixed-mode design as it is.
        let quiet = Params::paper();
        let c = Scheduled::design_config(&quiet, &cfg);
        assert_eq!(c.dob.q_cutoff_hz, cfg.dob.q_cutoff_hz);
        assert!(c.pd.enabled && !c.damping.wheel_speed_dead_reckoning);
        // The defaults' noisy accelerometer: the observer at the scheduled cutoff, no PD, the
        // wheel speed carried on between messages; everything else as configured.
        let noisy = Params::default();
        assert!(noisy.sensors.accel_noise_rms_mps2 > 0.0);
        let c = Scheduled::design_config(&noisy, &cfg);
        assert_eq!(c.dob.q_cutoff_hz, cfg.follow.scheduled_q_cutoff_hz);
        assert!(!c.pd.enabled && c.damping.wheel_speed_dead_reckoning);
        assert_eq!(c.feedforward.q_cutoff_hz, cfg.feedforward.q_cutoff_hz);
        assert_eq!(c.damping.front_nm_s_per_rad, cfg.damping.front_nm_s_per_rad);
        // ... and the designs are built with it.
        let s = Scheduled::new(&noisy, Mode::CsSeries, &cfg, 0.001).unwrap();
        for (_, d) in s.designs() {
            assert_eq!(d.cfg.dob.q_cutoff_hz, 12.0);
            assert!(!d.cfg.pd.enabled);
        }
        // A cutoff it cannot realise is refused by its key.
        let mut bad = cfg.clone();
        bad.follow.scheduled_q_cutoff_hz = 0.0;
        let e = Scheduled::new(&noisy, Mode::CsSeries, &bad, 0.001).unwrap_err();
        assert!(
            e.to_string().contains("follow.scheduled_q_cutoff_hz"),
            "{e}"
        );
    }
}
