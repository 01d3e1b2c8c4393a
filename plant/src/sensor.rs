//! The measurement chain (issue 14): what the controller gets of the plant's true signals.
//!
//! The paper's controller reads the acceleration and the speeds exactly. A vehicle's do not:
//!
//! - **acceleration**: a MEMS sensor's offset, its first-order anti-alias filter, white noise
//!   after it (the RMS given is what the controller sees: the filter's output sampled, the
//!   converter's and the bus's noise on it), and a delay of whole samples (sent over CAN);
//! - **machine speeds**: from encoder counts, `counts_per_rev` a revolution: the speed is the
//!   counts gone by over the sample times `2 pi / (counts_per_rev dt)` (its resolution); the
//!   angle is the sensor's own integral of the true speed;
//! - **wheel speeds** and the vehicle speed from them: sent at the wheel-speed message's cycle
//!   and held in between.
//!
//! Noise comes from a ChaCha8 stream seeded by `seed` alone, one draw a sample, so the same seed
//! gives the same measurement bit for bit in every process and run. A chain whose keys are all
//! 0 is off: the true signals pass unchanged.
//!
//! ```
//! use plant::sensor::{SensorSpec, Sensors};
//! use plant::{Mode, Params, Plant};
//!
//! let spec = SensorSpec { accel_offset_mps2: 0.05, ..SensorSpec::default() };
//! let mut s = Sensors::new(spec, 0.001).unwrap();
//! let plant = Plant::new(&Params::default(), Mode::CsSeries, 0.001).unwrap();
//! let truth = plant.measure();
//! assert_eq!(s.measure(&truth).accel_mps2, truth.accel_mps2 + 0.05);
//! ```

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use crate::sim::Sample;

/// Longest acceleration delay, samples.
pub const MAX_DELAY_SAMPLES: usize = 64;

/// The measurement chain's keys (`[sensors]` in the parameter file); every 0 is off.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSpec {
    /// RMS of the white noise on the measured acceleration, m/s^2.
    pub accel_noise_rms_mps2: f64,
    /// Offset of the acceleration sensor, m/s^2.
    pub accel_offset_mps2: f64,
    /// Time constant of the anti-alias filter, s (0: none).
    pub accel_filter_time_constant_s: f64,
    /// Delay of the measured acceleration, samples.
    pub accel_delay_samples: u32,
    /// Counts a revolution of each machine's encoder (0: exact speeds).
    pub encoder_counts_per_rev: u32,
    /// Cycle of the wheel-speed message, s: wheel and vehicle speeds held in between (0: every
    /// sample).
    pub wheel_speed_cycle_s: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for SensorSpec {
    fn default() -> Self {
        SensorSpec {
            accel_noise_rms_mps2: 0.0,
            accel_offset_mps2: 0.0,
            accel_filter_time_constant_s: 0.0,
            accel_delay_samples: 0,
            encoder_counts_per_rev: 0,
            wheel_speed_cycle_s: 0.0,
            seed: 0,
        }
    }
}

impl SensorSpec {
    /// Issue 14's design point: accelerometer noise 0.03 m/s^2 RMS behind a 1 ms anti-alias
    /// filter and one sample of delay, 4096-count machine encoders, wheel speeds every 10 ms
    /// (the embedded defaults, with the typical actuators).
    pub const DESIGN_POINT: SensorSpec = SensorSpec {
        accel_noise_rms_mps2: 0.03,
        accel_offset_mps2: 0.0,
        accel_filter_time_constant_s: 0.001,
        accel_delay_samples: 1,
        encoder_counts_per_rev: 4096,
        wheel_speed_cycle_s: 0.01,
        seed: 0,
    };

    /// Whether the true signals pass unchanged.
    pub fn is_off(&self) -> bool {
        SensorSpec { seed: 0, ..*self } == SensorSpec::default()
    }

    /// What is wrong with the keys, each named (`sensors.KEY`).
    pub fn problems(&self) -> Vec<String> {
        let mut e = Vec::new();
        for (key, v) in [
            ("accel_noise_rms_mps2", self.accel_noise_rms_mps2),
            (
                "accel_filter_time_constant_s",
                self.accel_filter_time_constant_s,
            ),
            ("wheel_speed_cycle_s", self.wheel_speed_cycle_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                e.push(format!("sensors.{key} = {v} must be finite and >= 0"));
            }
        }
        if !self.accel_offset_mps2.is_finite() {
            e.push(format!(
                "sensors.accel_offset_mps2 = {} must be finite",
                self.accel_offset_mps2
            ));
        }
        if self.accel_delay_samples as usize > MAX_DELAY_SAMPLES {
            e.push(format!(
                "sensors.accel_delay_samples = {} is more than {MAX_DELAY_SAMPLES}",
                self.accel_delay_samples
            ));
        }
        e
    }
}

/// Why a chain cannot be sampled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("sensors: {}", .0.join("; "))]
pub struct SensorError(pub Vec<String>);

/// The measurement chain of one run, one sample a step. No allocation after [`Sensors::new`].
#[derive(Debug, Clone)]
pub struct Sensors {
    spec: SensorSpec,
    dt: f64,
    rng: ChaCha8Rng,
    // exp(-dt / tau) of the filter; its state (None before the first sample).
    decay: f64,
    filtered: Option<f64>,
    delay: [f64; MAX_DELAY_SAMPLES],
    head: usize,
    filled: usize,
    // Encoder: the sensor's angle of each machine, rad, the counts at the last sample, and the
    // speed of the last sample (for the trapezoidal angle).
    angle: [f64; 3],
    counts: [f64; 3],
    last_w: Option<[f64; 3]>,
    // Wheel-speed message: samples a cycle, samples since the last, what it last said.
    cycle: u64,
    since: u64,
    held: Option<([f64; 2], f64)>,
}

impl Sensors {
    /// The chain `spec` sampled every `dt_s`.
    pub fn new(spec: SensorSpec, dt_s: f64) -> Result<Sensors, SensorError> {
        let e = spec.problems();
        if !e.is_empty() {
            return Err(SensorError(e));
        }
        let tau = spec.accel_filter_time_constant_s;
        Ok(Sensors {
            spec,
            dt: dt_s,
            rng: ChaCha8Rng::seed_from_u64(spec.seed),
            decay: if tau > 0.0 { (-dt_s / tau).exp() } else { 0.0 },
            filtered: None,
            delay: [0.0; MAX_DELAY_SAMPLES],
            head: 0,
            filled: 0,
            angle: [0.0; 3],
            counts: [0.0; 3],
            last_w: None,
            cycle: ((spec.wheel_speed_cycle_s / dt_s).round() as u64).max(1),
            since: 0,
            held: None,
        })
    }

    /// The keys.
    pub fn spec(&self) -> SensorSpec {
        self.spec
    }

    /// Whether the true signals pass unchanged.
    pub fn is_off(&self) -> bool {
        self.spec.is_off()
    }

    /// The measurement of the true sample `truth` (the next sample of the run): acceleration,
    /// vehicle, machine and wheel speeds measured; everything else as it is.
    pub fn measure(&mut self, truth: &Sample) -> Sample {
        let mut m = *truth;
        if self.is_off() {
            return m;
        }
        let s = self.spec;
        // Acceleration: offset, filter, noise, delay.
        let x = truth.accel_mps2 + s.accel_offset_mps2;
        let f = match (self.filtered, s.accel_filter_time_constant_s > 0.0) {
            (Some(y), true) => x + (y - x) * self.decay,
            // The filter starts settled at the first sample (the sensor was on before the run).
            _ => x,
        };
        self.filtered = Some(f);
        let noisy = if s.accel_noise_rms_mps2 > 0.0 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            f + s.accel_noise_rms_mps2 * n
        } else {
            f
        };
        let d = s.accel_delay_samples as usize;
        m.accel_mps2 = if d == 0 {
            noisy
        } else {
            // Before `d` samples have gone by, the first one (the message the bus had).
            if self.filled == 0 {
                self.delay[..d].fill(noisy);
            }
            let out = self.delay[self.head];
            self.delay[self.head] = noisy;
            self.head = (self.head + 1) % d;
            self.filled = (self.filled + 1).min(d);
            out
        };
        // Machine speeds from encoder counts.
        if s.encoder_counts_per_rev > 0 {
            let n = s.encoder_counts_per_rev as f64;
            let per_count = 2.0 * std::f64::consts::PI / n;
            let w = truth.machine_speed_rad_s;
            match self.last_w {
                None => {
                    // The first sample: the true speed to the resolution (no count yet).
                    for i in 0..3 {
                        m.machine_speed_rad_s[i] =
                            (w[i] * self.dt / per_count).round() * per_count / self.dt;
                    }
                }
                Some(w0) => {
                    for i in 0..3 {
                        self.angle[i] += 0.5 * (w0[i] + w[i]) * self.dt;
                        let c = (self.angle[i] / per_count).floor();
                        m.machine_speed_rad_s[i] = (c - self.counts[i]) * per_count / self.dt;
                        self.counts[i] = c;
                    }
                }
            }
            self.last_w = Some(w);
        }
        // Wheel and vehicle speeds: a new message every `cycle` samples, held between.
        if s.wheel_speed_cycle_s > 0.0 {
            if self.held.is_none() || self.since >= self.cycle {
                self.held = Some((truth.wheel_speed_rad_s, truth.speed_mps));
                self.since = 0;
            }
            self.since += 1;
            let (w, v) = self.held.expect("set above");
            m.wheel_speed_rad_s = w;
            m.speed_mps = v;
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: f64 = 0.001;

    fn sample(accel: f64, speed: f64, w: [f64; 3]) -> Sample {
        Sample {
            k: 0,
            accel_mps2: accel,
            speed_mps: speed,
            applied: Default::default(),
            machine_speed_rad_s: w,
            wheel_speed_rad_s: [speed / 0.32; 2],
            twist_rad: [0.0; crate::model::MAX_SPRINGS],
        }
    }

    fn chain(spec: SensorSpec) -> Sensors {
        Sensors::new(spec, H).unwrap()
    }

    #[test]
    fn off_passes_every_bit() {
        let mut s = chain(SensorSpec {
            seed: 7,
            ..SensorSpec::default()
        });
        for a in [0.1f64, -0.0, 3.3, -1e-300] {
            let t = sample(a, 12.0, [100.0, 200.0, 300.0]);
            let m = s.measure(&t);
            assert_eq!(m.accel_mps2.to_bits(), a.to_bits());
            assert_eq!(m.machine_speed_rad_s, t.machine_speed_rad_s);
            assert_eq!(m.speed_mps, 12.0);
        }
    }

    /// The noise: zero mean, the RMS asked (over 200 000 samples within 1 %), white (lag-1
    /// correlation under 0.01), the same stream for the same seed, another for another.
    #[test]
    fn noise_has_its_rms_is_white_and_repeats_with_its_seed() {
        let spec = SensorSpec {
            accel_noise_rms_mps2: 0.03,
            seed: 42,
            ..SensorSpec::default()
        };
        let draw = |seed: u64| {
            let mut s = chain(SensorSpec { seed, ..spec });
            (0..200_000)
                .map(|_| s.measure(&sample(1.0, 10.0, [0.0; 3])).accel_mps2 - 1.0)
                .collect::<Vec<f64>>()
        };
        let n = draw(42);
        let len = n.len() as f64;
        let mean = n.iter().sum::<f64>() / len;
        let rms = (n.iter().map(|x| x * x).sum::<f64>() / len).sqrt();
        let lag1 = n.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / len / (rms * rms);
        assert!(mean.abs() < 4.0 * 0.03 / len.sqrt(), "{mean}");
        assert!((rms / 0.03 - 1.0).abs() < 0.01, "{rms}");
        assert!(lag1.abs() < 0.01, "{lag1}");
        let again = draw(42);
        assert!(
            n.iter()
                .zip(&again)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        assert_ne!(n[..10], draw(43)[..10]);
    }

    /// Offset, then the filter's step response `1 - exp(-t/tau)` sampled, then the delay.
    #[test]
    fn offset_filter_and_delay_give_the_analytic_step_response() {
        let tau = 0.004;
        let mut s = chain(SensorSpec {
            accel_offset_mps2: 0.1,
            accel_filter_time_constant_s: tau,
            accel_delay_samples: 2,
            ..SensorSpec::default()
        });
        // Settled at 0 (+ offset), then a step to 1 at sample 1.
        let mut out = vec![s.measure(&sample(0.0, 10.0, [0.0; 3])).accel_mps2];
        for _ in 0..30 {
            out.push(s.measure(&sample(1.0, 10.0, [0.0; 3])).accel_mps2);
        }
        assert_eq!(out[0], 0.1);
        // The filter's output at sample j >= 1 is 1.1 - exp(-j h / tau); delayed by two.
        assert_eq!(out[1], 0.1);
        assert_eq!(out[2], 0.1);
        for (k, y) in out.iter().enumerate().skip(3) {
            let j = (k - 2) as f64;
            let want = 1.1 - (-j * H / tau).exp();
            assert!((y - want).abs() < 1e-12, "{k}: {y} vs {want}");
        }
    }

    /// Encoder speeds: a multiple of the resolution `2 pi / (N dt)`, averaging to the true speed
    /// (the counts lost to the floor are found the next sample).
    #[test]
    fn encoder_speeds_are_counts_over_the_sample_and_average_to_the_truth() {
        let n = 4096u32;
        let res = 2.0 * std::f64::consts::PI / (n as f64 * H);
        let mut s = chain(SensorSpec {
            encoder_counts_per_rev: n,
            ..SensorSpec::default()
        });
        let w = [0.0, 123.4, -345.6];
        let mut sum = [0.0; 3];
        let steps = 5000;
        for _ in 0..steps {
            let m = s.measure(&sample(0.0, 10.0, w)).machine_speed_rad_s;
            for i in 0..3 {
                let q = m[i] / res;
                assert!((q - q.round()).abs() < 1e-6, "{i}: {}", m[i]);
                assert!(
                    (m[i] - w[i]).abs() <= res + 1e-9,
                    "{i}: {} vs {}",
                    m[i],
                    w[i]
                );
                sum[i] += m[i];
            }
        }
        for i in 0..3 {
            let mean = sum[i] / steps as f64;
            assert!(
                (mean - w[i]).abs() < 2.0 * res / steps as f64,
                "{i}: {mean}"
            );
        }
        assert!(res > 1.5 && res < 1.6, "{res}");
    }

    /// Wheel speeds and the vehicle speed: what the last message said, a new one each cycle.
    #[test]
    fn wheel_speeds_hold_for_their_message_cycle() {
        let mut s = chain(SensorSpec {
            wheel_speed_cycle_s: 0.01,
            ..SensorSpec::default()
        });
        let v: Vec<f64> = (0..35)
            .map(|k| s.measure(&sample(0.0, 10.0 + k as f64, [0.0; 3])).speed_mps)
            .collect();
        for (k, x) in v.iter().enumerate() {
            assert_eq!(*x, 10.0 + (k / 10 * 10) as f64, "{k}");
        }
    }

    #[test]
    fn bad_keys_are_refused_by_name() {
        let e = Sensors::new(
            SensorSpec {
                accel_noise_rms_mps2: -1.0,
                accel_delay_samples: 100,
                ..SensorSpec::default()
            },
            H,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("sensors.accel_noise_rms_mps2"), "{e}");
        assert!(e.contains("sensors.accel_delay_samples"), "{e}");
    }
}
