//! A plain PI controller on acceleration: the pedal map gives the desired acceleration, a PI on
//! its error adds to the static feedforward `m r a_d`, and the mode's torque split sends the sum
//! to the machines within their limits (the integrator stops while a limit holds it: clamping
//! anti-windup). No shaping, no observer, no damping: the baseline a drivability controller must
//! beat, and the bench's proof that a controller is one file.
//!
//! ```toml
//! kind = "pi"
//! kp_nm_per_mps2 = 300.0
//! ki_nm_per_mps2_s = 3000.0
//! ```
//!
//! On a switchable driveline ([`PiController::switching`]: mode, gear or engine requests) its law
//! is the same in every state (a wheel torque from the acceleration error); the vehicle's control
//! unit splits it, and the integrator stops at the limits of the state the plant reports.

use plant::{Driveline, Mode, Params};

use crate::drive::{DriveCommand, DriveController};
use crate::{Controller, ControllerConfig, ControllerInput, DesignError};

/// The `pi` controller file.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiConfig {
    /// Proportional gain, Nm at the wheels per m/s^2 of error.
    pub kp_nm_per_mps2: f64,
    /// Integral gain, Nm at the wheels per m/s^2 per s.
    #[serde(default)]
    pub ki_nm_per_mps2_s: f64,
}

/// The PI controller.
#[derive(Debug, Clone)]
pub struct PiController {
    cfg: PiConfig,
    dt_s: f64,
    // The paper controller's pedal map and its torque split within the limits.
    alloc: Controller,
    // On a switchable driveline: the split within the limits of each state (empty: one mode),
    // and the one the plant is in.
    per_driveline: Vec<(Driveline, Controller)>,
    active: usize,
    start: usize,
    mass_radius_kgm: f64,
    integral_nm: f64,
    names: Vec<String>,
}

impl PiController {
    /// Builds it for the vehicle `params` in `mode`.
    pub fn new(
        params: &Params,
        mode: Mode,
        cfg: &PiConfig,
        dt_s: f64,
    ) -> Result<PiController, DesignError> {
        for (key, v) in [
            ("kp_nm_per_mps2", cfg.kp_nm_per_mps2),
            ("ki_nm_per_mps2_s", cfg.ki_nm_per_mps2_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DesignError::Config(format!("{key} must be >= 0 (got {v})")));
            }
        }
        let alloc = Controller::new(params, mode, &ControllerConfig::default(), dt_s)?;
        Ok(PiController {
            cfg: cfg.clone(),
            dt_s,
            alloc,
            per_driveline: Vec::new(),
            active: 0,
            start: 0,
            mass_radius_kgm: params.mass_kg * params.tyre_radius_m,
            integral_nm: 0.0,
            names: ["accel_desired_mps2", "u_p_nm", "u_i_nm", "u_total_nm"]
                .iter()
                .map(|s| s.to_string())
                .collect(),
        })
    }
}

impl PiController {
    /// The PI for a run with mode, gear or engine requests on the switchable vehicle `params`
    /// starting in `mode`: the limits it integrates within follow the state the plant reports
    /// ([`ControllerInput::driveline`]); the pedal map is the starting state's.
    pub fn switching(
        params: &Params,
        mode: Mode,
        cfg: &PiConfig,
        dt_s: f64,
    ) -> Result<PiController, DesignError> {
        let mut pi = PiController::new(params, mode, cfg, dt_s)?;
        pi.per_driveline = crate::scheduled::designs_per_driveline(
            params,
            mode,
            &ControllerConfig::default(),
            dt_s,
        )?;
        pi.active = crate::scheduled::driveline_index(
            &pi.per_driveline,
            Driveline {
                mode,
                gear: params.gear as usize,
            },
        )
        .unwrap_or(0);
        pi.start = pi.active;
        Ok(pi)
    }

    // The split within the limits of the state the plant is in.
    fn allocator(&mut self, driveline: Option<Driveline>) -> &Controller {
        if self.per_driveline.is_empty() {
            return &self.alloc;
        }
        if let Some(i) =
            driveline.and_then(|d| crate::scheduled::driveline_index(&self.per_driveline, d))
        {
            self.active = i;
        }
        &self.per_driveline[self.active].1
    }
}

impl DriveController for PiController {
    fn signal_names(&self) -> &[String] {
        &self.names
    }

    fn step(&mut self, input: &ControllerInput, signals: &mut [f64]) -> DriveCommand {
        let a_d = self
            .alloc
            .pedal_map()
            .accel(input.pedal_pct, input.speed_mps.max(0.0));
        let e = if input.accel_mps2.is_finite() {
            a_d - input.accel_mps2
        } else {
            0.0
        };
        let u_p = self.cfg.kp_nm_per_mps2 * e;
        let candidate = self.integral_nm + self.cfg.ki_nm_per_mps2_s * e * self.dt_s;
        let u_ff = self.mass_radius_kgm * a_d;
        let total = u_ff + u_p + candidate;
        let alloc = self.allocator(input.driveline);
        let (torque, applied) = alloc.allocate(total, &input.machine_speed_rad_s);
        let applied_wheel = input
            .applied
            .map(|a| (a.by, alloc.wheel_torque(&a.torque_nm)));
        // Clamping anti-windup: integrate only while the limits deliver what was asked and the
        // plant applies the commands; in its safe state or ramping back, track what it applied
        // (the output then equals it: a bumpless take-over).
        match applied_wheel {
            None if (applied - total).abs() < 1e-9 => self.integral_nm = candidate,
            Some((by, wheel)) if by != crate::Fallback::Held && wheel.is_finite() => {
                self.integral_nm = wheel - u_ff - u_p;
            }
            _ => {}
        }
        signals.copy_from_slice(&[a_d, u_p, self.integral_nm, total]);
        DriveCommand {
            torque,
            wheel_torque_req_nm: total,
            ..Default::default()
        }
    }

    fn reset(&mut self) {
        self.integral_nm = 0.0;
        self.active = self.start;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a switchable driveline the integrator stops at the limits of the state the plant
    /// reports: held at the REM's in cs-series, integrating again once the plant reports
    /// cs-parallel (three machines), as a PI with the starting state's limits would not.
    #[test]
    fn the_integrator_stops_at_the_limits_of_the_state_the_plant_is_in() {
        let p = Params::default();
        let cfg = PiConfig {
            kp_nm_per_mps2: 0.0,
            ki_nm_per_mps2_s: 1000.0,
        };
        let mut pi = PiController::switching(&p, Mode::CsSeries, &cfg, 0.001).unwrap();
        let mut s = vec![0.0; pi.signal_names().len()];
        let input = |k, mode| ControllerInput {
            k,
            pedal_pct: 100.0,
            driveline: Some(Driveline {
                mode,
                gear: p.gear as usize,
            }),
            ..Default::default()
        };
        let mut k = 0;
        let mut integral = |pi: &mut PiController, mode, steps| {
            for _ in 0..steps {
                pi.step(&input(k, mode), &mut s);
                k += 1;
            }
            (s[0], s[2])
        };
        let (a_d, held) = integral(&mut pi, Mode::CsSeries, 200);
        assert_eq!(
            integral(&mut pi, Mode::CsSeries, 100).1,
            held,
            "held at the REM's limit"
        );
        let rem_limit = p.rem.peak_torque_nm * p.rear_gear_ratio;
        let u_ff = p.mass_kg * p.tyre_radius_m * a_d;
        assert!(
            (u_ff + held - rem_limit).abs() < 5.0,
            "{u_ff} + {held} vs {rem_limit}"
        );
        let (_, parallel) = integral(&mut pi, Mode::CsParallel, 100);
        assert!(
            parallel > held + 50.0,
            "integrates within cs-parallel's limits: {held} -> {parallel}"
        );
        // The PI of one mode keeps the REM's limit whatever the plant reports.
        let mut one = PiController::new(&p, Mode::CsSeries, &cfg, 0.001).unwrap();
        let (_, held_one) = integral(&mut one, Mode::CsSeries, 200);
        assert_eq!(integral(&mut one, Mode::CsParallel, 100).1, held_one);
    }
}
