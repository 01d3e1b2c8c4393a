//! The machines' torque actuators (issue 14): what a torque request becomes at the shaft.
//!
//! The paper's model applies a request in full within the step. Real machines do not:
//!
//! - an **electric machine**'s torque follows its current loop, a first-order lag of about a
//!   millisecond, and its inverter bounds how fast it may change (a rate limit);
//! - an **engine**'s torque comes after an induction-to-power-stroke delay (about one firing
//!   interval) and follows the intake manifold's filling (tens of ms), while spark retard takes
//!   torque away fast but only so far (Guzzella & Onder, *Introduction to Modeling and Control of
//!   Internal Combustion Engine Systems*, 2nd ed., Springer 2010, §2.3 and §3.2: the mean-value
//!   model's manifold time constant and the induction-to-torque delay; Hrovat et al. 1996 use the
//!   same structure for driveline control).
//!
//! The plant advances its exact driveline transitions with each torque held over the step; an
//! actuator here is the continuous model sampled at that step: its state (the lag's output, the
//! manifold's torque) is exact at the step boundaries for a request held over the step, and the
//! torque applied over the step is the continuous response's mean (so the impulse the driveline
//! receives is the continuous model's). The delay is a whole number of steps.
//!
//! Time constants and limits of 0 are ideal: the request passes unchanged, bit for bit.
//!
//! ```
//! use plant::actuator::{Actuator, ActuatorSpec};
//!
//! // A 2 ms current loop: after 2 ms of a 100 Nm request, 63 % of it (1 - 1/e).
//! let spec = ActuatorSpec::Machine { time_constant_s: 0.002, rate_limit_nm_per_s: 0.0 };
//! let mut a = Actuator::new(spec, 0.001).unwrap();
//! a.step(100.0);
//! a.step(100.0);
//! assert!((a.torque_nm() - 100.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-9);
//! ```

/// A typical electric drive's torque time constant, s ((assumption) a field-oriented current
/// loop of about 100 Hz bandwidth; the issue's 1-2 ms).
pub const TYPICAL_MACHINE_TIME_CONSTANT_S: f64 = 0.0015;
/// A typical electric drive's torque rate limit, Nm/s ((assumption) the 250 Nm peak in 5 ms).
pub const TYPICAL_MACHINE_RATE_LIMIT_NM_PER_S: f64 = 50_000.0;
/// A typical engine's induction-to-torque delay, s ((assumption) one firing interval of a
/// four-cylinder at 2000 rpm: 180 degrees of crank; Guzzella & Onder 2010, §2.3).
pub const TYPICAL_ENGINE_DELAY_S: f64 = 0.015;
/// A typical intake manifold's time constant, s ((assumption) part load; Guzzella & Onder
/// 2010, §3.2, tens of ms).
pub const TYPICAL_MANIFOLD_TIME_CONSTANT_S: f64 = 0.05;
/// A typical spark path's reach below the air path's torque, Nm ((assumption) about 30 % of
/// the engine's 174 Nm).
pub const TYPICAL_SPARK_REDUCTION_LIMIT_NM: f64 = 50.0;

/// Longest engine delay, steps (a 256 ms delay at 1 kHz: far beyond any engine's).
pub const MAX_DELAY_STEPS: usize = 256;

/// The model of one source's actuator, from the parameter file's keys.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum ActuatorSpec {
    /// The request as the torque, within the step (the paper's).
    Ideal,
    /// An electric machine: first-order lag, then a rate limit.
    Machine {
        /// Time constant of the torque (current loop), s; 0: none.
        time_constant_s: f64,
        /// Largest rate of the torque, Nm/s; 0: none.
        rate_limit_nm_per_s: f64,
    },
    /// An engine: delay, manifold lag on the air path, spark retard for reductions.
    Engine {
        /// Induction-to-torque delay, s (rounded to whole steps).
        delay_s: f64,
        /// Time constant of the air path (manifold filling), s; 0: none.
        manifold_time_constant_s: f64,
        /// Largest reduction the spark path makes below the air path's torque at once, Nm.
        spark_reduction_limit_nm: f64,
    },
}

impl ActuatorSpec {
    /// Whether the request passes unchanged.
    pub fn is_ideal(&self) -> bool {
        match *self {
            ActuatorSpec::Ideal => true,
            ActuatorSpec::Machine {
                time_constant_s,
                rate_limit_nm_per_s,
            } => time_constant_s == 0.0 && rate_limit_nm_per_s == 0.0,
            ActuatorSpec::Engine {
                delay_s,
                manifold_time_constant_s,
                ..
            } => delay_s == 0.0 && manifold_time_constant_s == 0.0,
        }
    }
}

/// Why an actuator cannot be sampled at a step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActuatorError {
    /// A value is negative or not finite.
    #[error("actuator: {key} = {value} must be finite and >= 0")]
    Negative {
        /// The parameter's key.
        key: &'static str,
        /// Its value.
        value: f64,
    },
    /// The delay needs more steps than [`MAX_DELAY_STEPS`].
    #[error("actuator: torque delay {delay_s} s is {steps} steps of {dt_s} s, at most {max}")]
    TooLong {
        /// s.
        delay_s: f64,
        /// s.
        dt_s: f64,
        /// Steps it would take.
        steps: f64,
        /// [`MAX_DELAY_STEPS`].
        max: usize,
    },
}

/// One source's actuator in a run: its state, advanced one plant step at a time. No allocation.
#[derive(Debug, Clone, PartialEq)]
pub struct Actuator {
    spec: ActuatorSpec,
    // exp(-h / tau) of the lag (0 without one), and the mean's factor tau/h (1 - exp(-h/tau)).
    decay: f64,
    mean_factor: f64,
    // Largest change per step, Nm (infinite without a limit).
    max_step_nm: f64,
    // The lag's (machine) or the air path's (engine) torque at the step's start, Nm.
    y: f64,
    // `y` before the last step (so that step can be redone with another request).
    y_before: f64,
    // The torque applied over the last step, Nm.
    applied: f64,
    delay: [f64; MAX_DELAY_STEPS],
    n_delay: usize,
    head: usize,
}

impl Actuator {
    /// The actuator `spec` sampled at steps of `dt_s`, at rest (zero torque).
    pub fn new(spec: ActuatorSpec, dt_s: f64) -> Result<Actuator, ActuatorError> {
        let check = |key: &'static str, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(value)
            } else {
                Err(ActuatorError::Negative { key, value })
            }
        };
        let (tau, rate, delay) = match spec {
            ActuatorSpec::Ideal => (0.0, 0.0, 0.0),
            ActuatorSpec::Machine {
                time_constant_s,
                rate_limit_nm_per_s,
            } => (
                check("torque_time_constant_s", time_constant_s)?,
                check("torque_rate_limit_nm_per_s", rate_limit_nm_per_s)?,
                0.0,
            ),
            ActuatorSpec::Engine {
                delay_s,
                manifold_time_constant_s,
                spark_reduction_limit_nm,
            } => {
                check("spark_reduction_limit_nm", spark_reduction_limit_nm)?;
                (
                    check("manifold_time_constant_s", manifold_time_constant_s)?,
                    0.0,
                    check("torque_delay_s", delay_s)?,
                )
            }
        };
        let steps = (delay / dt_s).round();
        if steps > MAX_DELAY_STEPS as f64 {
            return Err(ActuatorError::TooLong {
                delay_s: delay,
                dt_s,
                steps,
                max: MAX_DELAY_STEPS,
            });
        }
        let (decay, mean_factor) = if tau > 0.0 {
            let e = (-dt_s / tau).exp();
            (e, tau / dt_s * (1.0 - e))
        } else {
            (0.0, 0.0)
        };
        Ok(Actuator {
            spec,
            decay,
            mean_factor,
            max_step_nm: if rate > 0.0 {
                rate * dt_s
            } else {
                f64::INFINITY
            },
            y: 0.0,
            y_before: 0.0,
            applied: 0.0,
            delay: [0.0; MAX_DELAY_STEPS],
            n_delay: steps as usize,
            head: 0,
        })
    }

    /// The model.
    pub fn spec(&self) -> ActuatorSpec {
        self.spec
    }

    /// Whether the request passes unchanged.
    pub fn is_ideal(&self) -> bool {
        self.spec.is_ideal()
    }

    /// The lag's torque at the end of the last step (an engine's: its air path's, before the
    /// spark path), Nm.
    pub fn torque_nm(&self) -> f64 {
        self.y
    }

    /// The torque applied over the last step (its mean), Nm.
    pub fn applied_nm(&self) -> f64 {
        self.applied
    }

    /// Back to rest: zero torque, an empty delay (an engine that stopped).
    pub fn reset(&mut self) {
        self.y = 0.0;
        self.y_before = 0.0;
        self.applied = 0.0;
        self.delay = [0.0; MAX_DELAY_STEPS];
        self.head = 0;
    }

    /// Settled at `torque_nm`: the lag there, the delay full of it (as after a long time at it).
    pub fn settle(&mut self, torque_nm: f64) {
        self.y = torque_nm;
        self.y_before = torque_nm;
        self.applied = torque_nm;
        self.delay = [torque_nm; MAX_DELAY_STEPS];
        self.head = 0;
    }

    /// One step with `request_nm` held over it: returns the torque applied over the step (the
    /// continuous response's mean) and advances the state to the step's end.
    pub fn step(&mut self, request_nm: f64) -> f64 {
        self.y_before = self.y;
        if self.is_ideal() {
            return self.pass_through(request_nm);
        }
        match self.spec {
            ActuatorSpec::Ideal => unreachable!("handled above"),
            ActuatorSpec::Machine { .. } => self.lag(request_nm),
            ActuatorSpec::Engine { .. } => {
                // What was asked `n_delay` steps ago acts now.
                let asked = if self.n_delay == 0 {
                    request_nm
                } else {
                    let out = self.delay[self.head];
                    self.delay[self.head] = request_nm;
                    self.head = (self.head + 1) % self.n_delay;
                    out
                };
                self.engine_torque(asked)
            }
        }
    }

    /// Redoes the last step as if `request_nm` had been held over it instead (the request that
    /// acted was not the one stepped: a held command, a fallback): returns the torque applied
    /// over it and leaves the state where that request would have. Exact: the lag restarts
    /// from where the step started; an engine's request only waits in its delay line.
    pub fn amend_last_request(&mut self, request_nm: f64) -> f64 {
        if self.is_ideal() {
            return self.pass_through(request_nm);
        }
        match self.spec {
            ActuatorSpec::Ideal => unreachable!("handled above"),
            ActuatorSpec::Machine { .. } => {
                self.y = self.y_before;
                self.lag(request_nm)
            }
            ActuatorSpec::Engine { .. } if self.n_delay == 0 => {
                self.y = self.y_before;
                self.engine_torque(request_nm)
            }
            ActuatorSpec::Engine { .. } => {
                let last = (self.head + self.n_delay - 1) % self.n_delay;
                self.delay[last] = request_nm;
                self.applied
            }
        }
    }

    // An ideal actuator: the request is the torque.
    fn pass_through(&mut self, request_nm: f64) -> f64 {
        self.applied = request_nm;
        self.y = request_nm;
        request_nm
    }

    // The engine's torque over a step whose air path is asked `asked`.
    fn engine_torque(&mut self, asked: f64) -> f64 {
        let ActuatorSpec::Engine {
            spark_reduction_limit_nm,
            ..
        } = self.spec
        else {
            unreachable!("engines only")
        };
        // The air path follows what was asked (it cannot be emptied faster than the
        // manifold); the spark path takes off at once what the air gives too much, up
        // to its limit.
        let air = self.lag(asked);
        if asked < air {
            self.applied = asked.max(air - spark_reduction_limit_nm);
        }
        self.applied
    }

    // The lag (and rate limit) towards `u` over one step; sets `applied` to its mean.
    fn lag(&mut self, u: f64) -> f64 {
        let y0 = self.y;
        let free = if self.mean_factor > 0.0 {
            u + (y0 - u) * self.decay
        } else {
            u
        };
        let dy = free - y0;
        if dy.abs() <= self.max_step_nm {
            self.y = free;
            self.applied = if self.mean_factor > 0.0 {
                u + (y0 - u) * self.mean_factor
            } else {
                u
            };
        } else {
            // On the limit the torque ramps at it (over the whole step: a lag that would
            // change faster than the limit at the step's end did so throughout it).
            self.y = y0 + self.max_step_nm.copysign(dy);
            self.applied = 0.5 * (y0 + self.y);
        }
        self.applied
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: f64 = 0.001;

    fn machine(tau: f64, rate: f64) -> Actuator {
        Actuator::new(
            ActuatorSpec::Machine {
                time_constant_s: tau,
                rate_limit_nm_per_s: rate,
            },
            H,
        )
        .unwrap()
    }

    /// A step redone with another request (`amend_last_request`) leaves the actuator exactly as
    /// if it had been stepped with that request: free lag, lag on its rate limit, engine with
    /// and without a delay; the runs go on identically after it.
    #[test]
    fn a_step_amended_is_the_step_with_the_other_request() {
        for make in [
            || machine(0.0015, 0.0),
            || machine(0.0015, 50_000.0),
            || machine(0.0, 50_000.0),
            || engine(0.015, 0.05, 50.0),
            || engine(0.0, 0.05, 50.0),
        ] {
            let (mut a, mut b) = (make(), make());
            for k in 0..200 {
                let r = 100.0 * ((k as f64) * 0.13).sin() + if k > 50 { 150.0 } else { 0.0 };
                if k % 7 == 3 {
                    // `a` is stepped with the wrong request first, then amended.
                    let amended = {
                        a.step(r + 80.0);
                        a.amend_last_request(r)
                    };
                    assert_eq!(amended.to_bits(), b.step(r).to_bits(), "k {k}");
                } else {
                    assert_eq!(a.step(r).to_bits(), b.step(r).to_bits(), "k {k}");
                }
                assert_eq!(a, b, "k {k}");
            }
        }
    }

    fn engine(delay: f64, tau: f64, spark: f64) -> Actuator {
        Actuator::new(
            ActuatorSpec::Engine {
                delay_s: delay,
                manifold_time_constant_s: tau,
                spark_reduction_limit_nm: spark,
            },
            H,
        )
        .unwrap()
    }

    #[test]
    fn ideal_passes_the_request_bit_for_bit() {
        for mut a in [
            Actuator::new(ActuatorSpec::Ideal, H).unwrap(),
            machine(0.0, 0.0),
            engine(0.0, 0.0, 50.0),
        ] {
            for u in [0.1f64, -0.0, 123.456, -250.0, f64::MIN_POSITIVE] {
                assert_eq!(a.step(u).to_bits(), u.to_bits());
            }
        }
    }

    /// A first-order lag's step response, `1 - exp(-t / tau)` at the step boundaries, and its
    /// mean over each step the integral of it over the step divided by the step.
    #[test]
    fn a_machine_lag_follows_the_analytic_step_response() {
        let tau = 0.0015;
        let mut a = machine(tau, 0.0);
        let resp = |t: f64| 100.0 * (1.0 - (-t / tau).exp());
        // Integral of resp from 0 to t.
        let int = |t: f64| 100.0 * (t - tau * (1.0 - (-t / tau).exp()));
        for k in 1..=20 {
            let mean = a.step(100.0);
            let t = k as f64 * H;
            assert!((a.torque_nm() - resp(t)).abs() < 1e-9, "{k}");
            let want = (int(t) - int(t - H)) / H;
            assert!((mean - want).abs() < 1e-9, "{k}: {mean} vs {want}");
        }
    }

    /// A rate limit alone ramps at the limit, and arrives.
    #[test]
    fn a_rate_limit_ramps_at_its_limit() {
        let mut a = machine(0.0, 20_000.0);
        for k in 1..=10 {
            let mean = a.step(250.0);
            let want = (20.0 * k as f64).min(250.0);
            assert!((a.torque_nm() - want).abs() < 1e-9, "{k}");
            assert!((mean - (want - 10.0)).abs() < 1e-9, "{k}: {mean}");
        }
        for _ in 0..10 {
            a.step(250.0);
        }
        assert_eq!(a.torque_nm(), 250.0);
        // Down as fast, no faster.
        a.step(-250.0);
        assert!((a.torque_nm() - 230.0).abs() < 1e-9);
    }

    /// A lag behind a rate limit: limited while the lag would be faster than the limit, the
    /// lag's exponential after (from where the ramp left it).
    #[test]
    fn a_lag_under_a_rate_limit_ramps_then_follows_the_lag() {
        let (tau, rate) = (0.002, 50_000.0);
        let mut a = machine(tau, rate);
        let mut y = Vec::new();
        for _ in 0..30 {
            a.step(400.0);
            y.push(a.torque_nm());
        }
        // The lag's first step would be 400 (1 - e^-0.5) = 157 Nm: more than 50 Nm.
        assert!((y[0] - 50.0).abs() < 1e-9 && (y[1] - 100.0).abs() < 1e-9);
        // Once the lag's step falls under 50 Nm, each step is the lag's from the last.
        let e = (-H / tau).exp();
        for k in 1..30 {
            let free = 400.0 + (y[k - 1] - 400.0) * e;
            let want = if free - y[k - 1] > 50.0 {
                y[k - 1] + 50.0
            } else {
                free
            };
            assert!((y[k] - want).abs() < 1e-9, "{k}");
        }
        assert!(y[29] > 399.0 && y[29] <= 400.0);
        assert!(y.windows(2).all(|w| w[1] - w[0] <= 50.0 + 1e-9));
    }

    /// An engine: nothing for the delay, then the manifold's lag; a reduction goes at once as
    /// far as the spark path allows, the rest at the manifold's pace.
    #[test]
    fn an_engine_delays_then_lags_and_the_spark_path_cuts_fast_but_limited() {
        let (delay, tau, spark) = (0.015, 0.05, 40.0);
        let mut a = engine(delay, tau, spark);
        let mut out = Vec::new();
        for _ in 0..400 {
            out.push(a.step(150.0));
        }
        // Exactly zero for 15 steps, then the lag from 0 (its mean over each step).
        assert!(out[..15].iter().all(|t| *t == 0.0), "{:?}", &out[..16]);
        let int = |t: f64| 150.0 * (t - tau * (1.0 - (-t / tau).exp()));
        for (k, t) in out.iter().enumerate().skip(15) {
            let t_end = (k + 1 - 15) as f64 * H;
            let want = (int(t_end) - int(t_end - H)) / H;
            assert!((t - want).abs() < 1e-9, "{k}: {t} vs {want}");
        }
        let air = a.torque_nm();
        assert!((air - 150.0 * (1.0 - (-0.385f64 / tau).exp())).abs() < 1e-9);
        // Cut to 50 Nm: unchanged for the delay, then 40 Nm off at once (the spark path), and
        // the air path's lag down to 50 Nm.
        let mut cut = Vec::new();
        for _ in 0..300 {
            cut.push(a.step(50.0));
        }
        assert!(
            cut[..15].iter().all(|t| (t - 150.0).abs() < 0.1),
            "{:?}",
            &cut[..15]
        );
        assert!(
            (cut[15] - (cut[14] - spark)).abs() < 1.0,
            "{} {}",
            cut[14],
            cut[15]
        );
        assert!(cut[15] > 50.0 + 50.0);
        assert!((cut[299] - 50.0).abs() < 0.01, "{}", cut[299]);
        // A small cut is all spark: at once.
        let mut b = engine(0.0, tau, spark);
        for _ in 0..1000 {
            b.step(100.0);
        }
        assert!((b.step(80.0) - 80.0).abs() < 1e-9);
    }

    #[test]
    fn bad_values_are_refused_by_key() {
        let e = Actuator::new(
            ActuatorSpec::Machine {
                time_constant_s: -0.001,
                rate_limit_nm_per_s: 0.0,
            },
            H,
        )
        .unwrap_err();
        assert!(e.to_string().contains("torque_time_constant_s"), "{e}");
        let e = Actuator::new(
            ActuatorSpec::Engine {
                delay_s: 1.0,
                manifold_time_constant_s: 0.05,
                spark_reduction_limit_nm: 40.0,
            },
            H,
        )
        .unwrap_err();
        assert!(e.to_string().contains("at most 256"), "{e}");
        let e = Actuator::new(
            ActuatorSpec::Engine {
                delay_s: 0.01,
                manifold_time_constant_s: f64::NAN,
                spark_reduction_limit_nm: 40.0,
            },
            H,
        )
        .unwrap_err();
        assert!(e.to_string().contains("manifold_time_constant_s"), "{e}");
    }
}
