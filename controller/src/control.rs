//! The discrete-time drivability controller (paper §6, Fig. 16) and its configuration.
//!
//! Per step `k` (1 kHz), with `a` the measured acceleration and `u` wheel torques (Nm at the
//! wheels, positive forward):
//!
//! ```text
//! a_d    = pedal_map(pedal, v)                          desired acceleration (2-D table)
//! a_ref  = S[a_d]                                       shaping: critically damped 2nd order, f_s
//! u_ff   = (Q/Gn)[a_ref]                                input-shaping feedforward, eq. (17)
//! u_dob  = Q[u_applied(k-1)] - (Q/Gn)[a]                disturbance observer, eq. (22)
//! u_pd   = kp e + kd D[e],  e = Q[a_ref] - a            PD on the model-following error
//! u      = u_ff + u_dob + u_pd  -> split by mode, clamped to each machine's limit -> u_applied
//! ```
//!
//! - `Gn` is the plant's linear model reduced for inversion ([`crate::design`]); `Q` a Bessel
//!   low-pass (default 2nd order, 69 Hz as in the paper). All filters are realised by Tustin with
//!   prewarping at the dominant driveline mode ([`crate::filter`]).
//! - The DOB is fed the torque actually applied (after the limits) of the previous step, the one
//!   the measured acceleration responds to: it is its own anti-windup, and no state of the
//!   controller integrates (the PD has no integral), so saturation cannot wind anything up.
//!   With real actuators in the plant's parameters it is fed what the controller's copies of
//!   them apply (`dob.actuator_model`); with a filtered or late accelerometer, that torque and
//!   the PD's model response pass through the same filter and delay as the measurement
//!   (`dob.sensor_model`), so both sides belong to the same instant.
//! - The PD acts on `Q[a_ref] - a`, the error to the response the regulated plant `Gn` should
//!   give, not on `a_ref - a`, which would fight the lag of `Q` that the feedforward already accounts for.
//! - Shaping cost: a critically damped reference at `f_s` reaches 25 % of a step after
//!   `0.96 / (2 pi f_s)` s (19 ms at 8 Hz).
//! - Split: series all to the REM; charge depleting `k` to the REM, `1 - k` to the FEM;
//!   charge-sustaining parallel `b = (b_ice, b_fem, b_rem)` from the parameter file, held
//!   constant while no machine saturates; torque a saturated machine cannot deliver is moved to
//!   the others in proportion to their remaining headroom (so `b(t)` varies only at the limits).
//!   The torque sent never exceeds any machine's limit at its current speed.

use serde::Deserialize;

use plant::actuator::Actuator;
use plant::model::{Limit, interp_clamped};
use plant::sensor::MAX_DELAY_SAMPLES;
use plant::{LinearModel, MachineTorques, Mode, Params, PerSource, Source, Topology};

use crate::Fallback;

use crate::design::{DesignError, GnDesign, gn_design};
use crate::filter::{Cascade, Zpk, bessel_lowpass};
use crate::{ControllerInput, ControllerOutput};

/// The embedded default configuration.
pub const DEFAULT_CONTROLLER_TOML: &str = r#"# Drivability controller (Jauch et al. 2018, §6). Every part can be switched off for ablation.
[feedforward]
enabled = true
q_order = 2            # Bessel low-pass Q: order >= relative degree of Gn
q_cutoff_hz = 69.0     # the paper's choice

[shaping]
enabled = true
freq_hz = 8.0          # critically damped reference model: `order` poles at freq_hz
order = 2

[dob]
enabled = true
desired_damping = 0.0  # Gn_des: Gn with its oscillating poles damped to at least this ratio (0: Gn, damped by the inner loop)
q_cutoff_hz = 150.0    # the DOB's own Bessel Q (same order as the feedforward's)
actuator_model = true  # with real actuators: the DOB takes as applied what their models make of the requests
sensor_model = true    # with a filtered or late accelerometer: the DOB and the PD see torque and model through it

[pd]
enabled = true
kp_nm_per_mps2 = 150.0
kd_nm_s_per_mps2 = 2.0
derivative_filter_hz = 40.0

[damping]
enabled = true
front_nm_s_per_rad = 1500.0  # wheel torque per rad/s of front machine-to-wheel speed difference (1200 until the rise's correction was held: cd's extended grid 72 -> 34 of 729 over the kick limit, README)
rear_nm_s_per_rad = 250.0    # same, rear axle (both calibrated with the cascade design on the grid extended by the actuators: README)
filter_hz = 450.0            # low-pass on the speed difference (speed sensor noise; its lag is the inner loop's)
wheel_speed_dead_reckoning = false  # between wheel-speed messages, the vehicle speed of the speed difference carried on by the accelerometer (the scheduled controller turns it on with a noisy one)

[design]
prewarp_hz = 0.0       # 0: the dominant driveline mode of Gn
fast_limit_hz = 500.0  # poles and zeros of Gn above this are removed before inversion
actuators = false      # true: Gn includes the machines' torque lag (feedforward.q_order >= 3 then)
damping_in_gn = true   # Gn is the driveline with the active-damping loop closed (a cascade); false: the paper's bare driveline

[follow]
when = "auto"          # model following: "auto" (with a noisy accelerometer), "on", "off" (crate::follow)
q_cutoff_hz = 8.0      # the residual observer's Bessel Q: what of the accelerometer's noise reaches the vehicle (0.1: a slow trim, README)
damping = true         # the active damping also acts on the residual speed differences
scheduled_q_cutoff_hz = 12.0  # a run with transitions does not follow: its observer's cutoff with a noisy accelerometer (no PD then)
twist_corner_hz = 3.0  # the damping on the residual also on the residual machine-to-wheel angle: its gain x 2 pi x this (0: off)
front_damping_factor = 1.5  # the residual loop's front gain over [damping]'s (the copy keeps [damping]'s; at front 1200, cd's design-point grid: 20 -> 9 of 81 over the kick limit)
rear_damping_factor = 1.0   # the same, rear, in the modes [follow.rear_damping_factor_by_mode] does not name
residual_speed_limit_rad_s = 2.0  # a larger residual machine-to-wheel speed difference is a speed sensor's fault, not the lashes: not taken (0: all taken)
twist_forget_hz = 0.0  # the residual angle forgets with this corner (what a sensor's fault put in it; 0: never; 0.5 with a slow trim)
tip_trim_hz = 0.1      # through a tip the residual observer is a slow trim of this cutoff (a fast one takes a lighter vehicle's lead out after its first peak: a kick; 0: none)
tip_release_s = 1.5    # after the tip the fast observer fades in over this
tip_release_lead_s = 3.0  # the same while it would take torque away (the vehicle leads its copy: its decline is a kick; 1.5 until 2026-12-25, cd's extended grid 24 -> 17 of 729 over)
tip_rise_fraction = 0.7  # with a trim: through a tip-in the fast observer still acts until the shaped reference has covered this much of the step, its correction then held (0.6 until 2026-12-24; cd's extended grid 34 -> 24 of 729 over the kick limit, its design point 3 -> 0 of 81; 0: the trim from the start, as at a tip-out)
tip_hold_trend_hz = 20.0  # what the rise holds is the fast observer's trend at this corner (Brown's smoothing, no lag on a ramp), not its last noisy sample (0: the sample; cd's design point 125 -> 128 of 128 noise seeds, README "The held correction's trend")

[follow.q_cutoff_hz_by_mode]  # a mode's own residual observer cutoff (this table replaces the default one; modes not named: q_cutoff_hz)
cd = 10.0                     # faster than 8 for cd's design point on every noise seed (with the rear factor 1.15; 8 until 2026-12-25)
cs-parallel = 10.0            # faster than 8 for cs-parallel's grid (0.22 -> 0.19 of its kick); 15 Hz leaves plants unsettled

[follow.rear_damping_factor_by_mode]  # a mode's own rear factor (this table replaces the default one; modes not named: rear_damping_factor)
cd = 1.15                     # 1.0 until 2026-12-25: with cd's observer at 10 Hz its design-point 81 meet the kick limit on 63 of 64 noise seeds, 10 of 16 before (README); cs-series keeps 1.0 (a stuck encoder's surge)

[follow.tip_trim_hz_by_mode]  # a mode's own tip trim (this table replaces the default one; modes not named: tip_trim_hz)
cs-parallel = 0.0             # none: its engine's lag needs the fast observer through the tip (6 grid plants over the limit with the trim)
"#;

/// Feedforward section.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct FeedforwardSpec {
    /// Q/Gn on (off: the static inverse 1/Gn(0)).
    pub enabled: bool,
    /// Order of the Bessel Q.
    pub q_order: usize,
    /// Cutoff of Q, Hz.
    pub q_cutoff_hz: f64,
}

/// Shaping section.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ShapingSpec {
    /// Shape the reference (off: a_ref = a_d).
    pub enabled: bool,
    /// Reference model frequency, Hz.
    pub freq_hz: f64,
    /// Number of coincident real poles (1-4).
    pub order: usize,
}

/// Disturbance observer section.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DobSpec {
    /// DOB on.
    pub enabled: bool,
    /// Damping ratio of the desired dynamics `Gn_des` (0 keeps Gn as it is).
    pub desired_damping: f64,
    /// Cutoff of the DOB's Q, Hz: below the feedforward's, so that the unmodelled lash impacts
    /// (in the gap the torque reaches nothing) do not make the observer chatter.
    pub q_cutoff_hz: f64,
    /// With real actuators in the parameters, the DOB takes as applied what the actuators'
    /// models make of the outer loop's requests rather than the requests (issue 14); absent:
    /// true. No effect with ideal actuators or when `design.actuators` puts the lag in `Gn`.
    #[serde(default = "yes")]
    pub actuator_model: bool,
    /// With an accelerometer filter or delay in the parameters (`[sensors]`), the DOB's torque
    /// path and the PD's model response pass through the same filter and delay, so that they
    /// line up with the measurement; absent: true. No effect with an ideal sensor.
    #[serde(default = "yes")]
    pub sensor_model: bool,
}

fn yes() -> bool {
    true
}

/// PD section.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PdSpec {
    /// PD on.
    pub enabled: bool,
    /// Proportional gain, Nm per m/s^2.
    pub kp_nm_per_mps2: f64,
    /// Derivative gain, Nm per m/s^3.
    pub kd_nm_s_per_mps2: f64,
    /// Derivative filter cutoff, Hz.
    pub derivative_filter_hz: f64,
}

/// Active damping section: an inner loop on each axle's speed difference between the machine
/// (through its gear) and the vehicle (through the tyre radius), zero in steady driving.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DampingSpec {
    /// Active damping on.
    pub enabled: bool,
    /// Front axle gain, Nm at the wheels per rad/s.
    pub front_nm_s_per_rad: f64,
    /// Rear axle gain, Nm at the wheels per rad/s.
    pub rear_nm_s_per_rad: f64,
    /// First-order low-pass on the speed differences, Hz.
    pub filter_hz: f64,
    /// With a wheel-speed message cycle (`sensors.wheel_speed_cycle_s`), the vehicle speed of
    /// the speed differences is carried on between two messages by the measured acceleration
    /// ([`HeldSpeed`]) rather than held; absent: false. The follower needs none (its copy's
    /// wheel speeds are held alike, the holds cancel in the residual); the scheduled controller,
    /// which does not follow, turns it on with a noisy accelerometer
    /// ([`crate::Scheduled::design_config`]).
    #[serde(default)]
    pub wheel_speed_dead_reckoning: bool,
}

/// The vehicle speed between two wheel-speed messages: the message's value carried on by the
/// measured acceleration, `v + a dt` a step, for at most one message cycle.
///
/// A held wheel speed lags the vehicle by up to a cycle (10 ms at 2 m/s^2: 0.02 m/s, 0.06 rad/s
/// at the wheel, 90 Nm through the front's 1500 Nm s/rad), a sawtooth at the message rate in
/// the active damping's speed difference. A new value starts again from it; the same value
/// after a whole cycle (a message that did not change) too, so the accelerometer's noise and
/// offset are integrated over one cycle at most (0.03 m/s^2 RMS over 10 ms: 1e-4 m/s).
///
/// ```
/// use controller::control::HeldSpeed;
///
/// let mut v = HeldSpeed::new(10);
/// assert_eq!(v.update(5.0, 2.0, 0.001), 5.0); // a message
/// assert!((v.update(5.0, 2.0, 0.001) - 5.002).abs() < 1e-12); // carried on
/// assert_eq!(v.update(5.03, 2.0, 0.001), 5.03); // the next message
/// ```
#[derive(Debug, Clone)]
pub struct HeldSpeed {
    cycle_steps: u32,
    last: f64,
    est: f64,
    since: u32,
}

impl HeldSpeed {
    /// A message every `cycle_steps` steps (0: every step, the measured speed passes).
    pub fn new(cycle_steps: u32) -> HeldSpeed {
        HeldSpeed {
            cycle_steps,
            last: f64::NAN,
            est: 0.0,
            since: 0,
        }
    }

    /// The speed now from the measured (held) speed `speed_mps` and acceleration `accel_mps2`.
    pub fn update(&mut self, speed_mps: f64, accel_mps2: f64, dt_s: f64) -> f64 {
        if self.cycle_steps == 0 {
            return speed_mps;
        }
        if speed_mps != self.last || self.since >= self.cycle_steps {
            self.last = speed_mps;
            self.est = speed_mps;
            self.since = 0;
        } else if accel_mps2.is_finite() {
            self.est += accel_mps2 * dt_s;
        }
        self.since += 1;
        self.est
    }

    /// Forgets the last message.
    pub fn reset(&mut self) {
        self.last = f64::NAN;
        self.est = 0.0;
        self.since = 0;
    }
}

/// Design section.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DesignSpec {
    /// Tustin prewarp frequency, Hz (0: dominant mode).
    pub prewarp_hz: f64,
    /// Roots of Gn above this are removed before inversion, Hz.
    pub fast_limit_hz: f64,
    /// Design on the driveline in series with the machines' torque lag (issue 14) rather than
    /// on ideal machines; absent: false (the paper's design). Needs one lag shared by every
    /// machine the mode drives and no engine delay (a delay cannot be inverted).
    #[serde(default)]
    pub actuators: bool,
    /// Design on the driveline with the active-damping loop closed (a cascade: the inner loop
    /// first, the feedforward and the DOB on what it makes of the driveline) rather than on
    /// the bare driveline; absent: false (the paper's design).
    #[serde(default)]
    pub damping_in_gn: bool,
}

/// An explicit pedal map: `accel_mps2[i][j]` at `pedal_pct[i]`, `speed_mps[j]`.
#[derive(Debug, Clone, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PedalMapSpec {
    /// Breakpoints, %, increasing.
    pub pedal_pct: Vec<f64>,
    /// Breakpoints, m/s, increasing.
    pub speed_mps: Vec<f64>,
    /// Desired acceleration, m/s^2, one row per pedal breakpoint.
    pub accel_mps2: Vec<Vec<f64>>,
}

/// The controller file.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Feedforward.
    pub feedforward: FeedforwardSpec,
    /// Shaping.
    pub shaping: ShapingSpec,
    /// DOB.
    pub dob: DobSpec,
    /// PD.
    pub pd: PdSpec,
    /// Active damping.
    pub damping: DampingSpec,
    /// Design.
    pub design: DesignSpec,
    /// Model following ([`crate::follow`]); absent: its defaults.
    #[serde(default)]
    pub follow: crate::follow::FollowSpec,
    /// Pedal map (default: derived from the vehicle, see [`PedalMap::derived`]).
    pub pedal_map: Option<PedalMapSpec>,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig::from_toml_str(DEFAULT_CONTROLLER_TOML).expect("embedded default is valid")
    }
}

impl ControllerConfig {
    /// Parses a controller file (values are checked by [`Controller::new`]).
    pub fn from_toml_str(text: &str) -> Result<ControllerConfig, DesignError> {
        toml::from_str(text).map_err(|e| DesignError::Config(e.to_string()))
    }
}

/// Pedal position and speed to desired acceleration: bilinear interpolation in a 2-D table,
/// clamped at its edges.
#[derive(Debug, Clone, PartialEq)]
pub struct PedalMap {
    /// The table.
    pub spec: PedalMapSpec,
}

fn check_axis(name: &str, v: &[f64]) -> Result<(), DesignError> {
    if v.len() < 2
        || v.windows(2)
            .any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
    {
        return Err(DesignError::Config(format!(
            "pedal_map.{name} must have >= 2 strictly increasing values"
        )));
    }
    Ok(())
}

impl PedalMap {
    /// Validates an explicit table.
    pub fn new(spec: PedalMapSpec) -> Result<PedalMap, DesignError> {
        check_axis("pedal_pct", &spec.pedal_pct)?;
        check_axis("speed_mps", &spec.speed_mps)?;
        if spec.accel_mps2.len() != spec.pedal_pct.len()
            || spec
                .accel_mps2
                .iter()
                .any(|r| r.len() != spec.speed_mps.len())
        {
            return Err(DesignError::Config(format!(
                "pedal_map.accel_mps2 must be {} rows of {} values",
                spec.pedal_pct.len(),
                spec.speed_mps.len()
            )));
        }
        if spec.accel_mps2.iter().flatten().any(|v| !v.is_finite()) {
            return Err(DesignError::Config(
                "pedal_map.accel_mps2 must be finite".into(),
            ));
        }
        Ok(PedalMap { spec })
    }

    /// The default map: the steady acceleration the *uncontrolled* vehicle settles to with the
    /// same pedal and speed (pedal x `full_pedal_wheel_torque_nm`, limited by the machines,
    /// minus drag and rolling resistance, times `Gn(0)`), so that controlled and uncontrolled runs
    /// of one pedal step aim at the same acceleration and differ only in how they get there.
    pub fn derived(params: &Params, topo: &Topology, gn_dc: f64) -> PedalMap {
        let pedal: Vec<f64> = (0..=10).map(|i| 10.0 * i as f64).collect();
        let speed: Vec<f64> = vec![0.0, 2.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0];
        let r = topo.tyre_radius_m();
        let accel = pedal
            .iter()
            .map(|p| {
                speed
                    .iter()
                    .map(|&v| {
                        let ratio = topo.wheel_ratios();
                        let avail: f64 = Source::ALL
                            .into_iter()
                            .filter(|&s| topo.connected(s))
                            .map(|s| {
                                let w = v / r * ratio[s];
                                topo.limits()[s].bounds(w).1 * ratio[s]
                            })
                            .sum();
                        let t = (p / 100.0 * params.full_pedal_wheel_torque_nm).min(avail);
                        let load = topo.road().body_torque_nm(v, r, 0.0, 0.0);
                        gn_dc * (t + load)
                    })
                    .collect()
            })
            .collect();
        PedalMap {
            spec: PedalMapSpec {
                pedal_pct: pedal,
                speed_mps: speed,
                accel_mps2: accel,
            },
        }
    }

    /// Desired acceleration, m/s^2.
    pub fn accel(&self, pedal_pct: f64, speed_mps: f64) -> f64 {
        let s = &self.spec;
        let p = pedal_pct.clamp(s.pedal_pct[0], s.pedal_pct[s.pedal_pct.len() - 1]);
        let mut i = 0;
        while i + 2 < s.pedal_pct.len() && s.pedal_pct[i + 1] < p {
            i += 1;
        }
        let f = ((p - s.pedal_pct[i]) / (s.pedal_pct[i + 1] - s.pedal_pct[i])).clamp(0.0, 1.0);
        let lo = interp_clamped(&s.speed_mps, &s.accel_mps2[i], speed_mps);
        let hi = interp_clamped(&s.speed_mps, &s.accel_mps2[i + 1], speed_mps);
        lo + f * (hi - lo)
    }
}

/// The desired dynamics `Gn_des`: `Gn` with every oscillating pole pair damped to at least
/// `zeta` at the same natural frequency (so the DC gain and the zeros stay). The DOB regulates the
/// plant to it and the feedforward inverts it; a disturbance the feedforward cannot know about
/// (a lash impact, a grade step) then excites well-damped dynamics instead of the driveline's
/// lightly damped shuffle.
pub fn desired_dynamics(gn: &Zpk, zeta: f64) -> Zpk {
    let mut d = gn.clone();
    for p in &mut d.poles {
        let wn = p.norm();
        if p.im != 0.0 && -p.re / wn < zeta {
            let wd = wn * (1.0 - zeta * zeta).sqrt();
            *p = plant::nalgebra::Complex::new(-zeta * wn, wd * p.im.signum());
        }
    }
    d
}

/// The designed controller of one mode. [`Controller::step`] neither allocates nor locks.
#[derive(Debug, Clone)]
pub struct Controller {
    mode: Mode,
    pub(crate) dt: f64,
    pub(crate) cfg: ControllerConfig,
    gn: GnDesign,
    gn_dc: f64,
    pedal: PedalMap,
    shaper: Cascade,
    ff: Cascade,
    ref_q: Cascade,
    dob_q: Cascade,
    dob_f: Cascade,
    deriv: Cascade,
    pub(crate) damp_front: Cascade,
    pub(crate) damp_rear: Cascade,
    pub(crate) radius: f64,
    pub(crate) prewarp_hz: f64,
    pub(crate) split: PerSource<f64>,
    pub(crate) connected: PerSource<bool>,
    pub(crate) wheel_ratio: PerSource<f64>,
    pub(crate) limits: PerSource<Limit>,
    // The machine on each axle (the front one only where the front axle is connected).
    pub(crate) front_machine: Option<Source>,
    pub(crate) rear_machine: Source,
    u_applied_prev: f64,
    // The machines' torque rate limits as a step (Nm at the machine; infinite: none) and the
    // torques last sent.
    pub(crate) max_step_nm: PerSource<f64>,
    last_sent: PerSource<f64>,
    // The actuators and the measurement chain as the design knows them (issue 14), so that the
    // DOB and the PD compare the measured acceleration with what the torque that acted, seen
    // through the same sensor, should give. `None`/off for ideal ones (the paper's design).
    outer_act: Option<PerSource<Actuator>>,
    meas: MeasModel,
    // Gn_des, for observers built on the same design (crate::follow).
    pub(crate) desired: Zpk,
    // The DOB's output at the last step whose command the plant applied as sent, Nm at the
    // wheels (held through the ramp back from the safe state).
    u_dob_applied: f64,
    // The active damping's vehicle speed between wheel-speed messages.
    held_speed: HeldSpeed,
}

/// The measurement chain's filter and delay (`[sensors]` in the plant's parameters) applied to
/// the DOB's torque path and the PD's model response: what the accelerometer would report of
/// them. Off (identity) for an ideal sensor.
#[derive(Debug, Clone)]
pub(crate) struct MeasModel {
    on: bool,
    decay: f64,
    delay: usize,
    // [torque path, model response]: filter state, delay line.
    filtered: [f64; 2],
    line: [[f64; MAX_DELAY_SAMPLES]; 2],
    head: usize,
}

impl MeasModel {
    pub(crate) fn new(spec: &plant::sensor::SensorSpec, dt_s: f64) -> MeasModel {
        let tau = spec.accel_filter_time_constant_s;
        let delay = (spec.accel_delay_samples as usize).min(MAX_DELAY_SAMPLES);
        MeasModel {
            on: tau > 0.0 || delay > 0,
            decay: if tau > 0.0 { (-dt_s / tau).exp() } else { 0.0 },
            delay,
            filtered: [0.0; 2],
            line: [[0.0; MAX_DELAY_SAMPLES]; 2],
            head: 0,
        }
    }

    pub(crate) fn settle(&mut self, torque: f64, model: f64) {
        self.filtered = [torque, model];
        self.line = [[torque; MAX_DELAY_SAMPLES], [model; MAX_DELAY_SAMPLES]];
        self.head = 0;
    }

    /// The torque path's and the model's values as the sensor reports them this step (the
    /// same filter, `x + (y - x) decay`, then the delay in samples).
    pub(crate) fn process(&mut self, torque: f64, model: f64) -> (f64, f64) {
        if !self.on {
            return (torque, model);
        }
        let mut out = [0.0; 2];
        for (i, x) in [torque, model].into_iter().enumerate() {
            let f = x + (self.filtered[i] - x) * self.decay;
            self.filtered[i] = f;
            out[i] = if self.delay == 0 {
                f
            } else {
                let o = self.line[i][self.head];
                self.line[i][self.head] = f;
                o
            };
        }
        if self.delay > 0 {
            self.head = (self.head + 1) % self.delay;
        }
        (out[0], out[1])
    }
}

/// Closes the active-damping loop in the linear model: each damped axle's machine gets
/// `-(gain / ratio) (w_machine / ratio - w_body)` Nm at its shaft, as [`Controller::step`] adds
/// it (the speed filter left out: it is fast beside the modes).
fn close_damping_loop(lin: &mut LinearModel, topo: &Topology, spec: &DampingSpec) {
    let index = |name: &str| lin.states.iter().position(|s| s == name);
    let Some(body) = index("w_body_rad_s") else {
        return;
    };
    let axles = topo.axles();
    for (machine, gain) in [
        (axles.front.map(|a| a.machine), spec.front_nm_s_per_rad),
        (Some(axles.rear.machine), spec.rear_nm_s_per_rad),
    ] {
        let Some(src) = machine else { continue };
        let (Some(col), Some(w)) = (
            lin.inputs.iter().position(|&s| s == src),
            index(&format!("w_{}_rad_s", src.as_str())),
        ) else {
            continue;
        };
        if !topo.connected(src) || gain == 0.0 {
            continue;
        }
        let ratio = topo.wheel_ratios()[src];
        let mut k = plant::nalgebra::DVector::zeros(lin.a.ncols());
        k[w] = -gain / (ratio * ratio);
        k[body] = gain / ratio;
        let b = lin.b.column(col).into_owned();
        lin.a += &b * k.transpose();
    }
}

/// The torque lag shared by every machine `mode` drives (`None`: ideal machines), or why the
/// design cannot carry the actuators.
fn shared_lag(params: &Params, mode: Mode) -> Result<Option<f64>, DesignError> {
    let topo = Topology::new(params, mode);
    let mut lag: Option<f64> = None;
    for s in Source::ALL {
        if !topo.connected(s) || topo.split()[s] == 0.0 {
            continue;
        }
        let spec = topo.actuators()[s];
        let tau = match spec {
            _ if spec.is_ideal() => 0.0,
            plant::actuator::ActuatorSpec::Ideal => 0.0,
            plant::actuator::ActuatorSpec::Machine {
                time_constant_s, ..
            } => time_constant_s,
            plant::actuator::ActuatorSpec::Engine { .. } => {
                return Err(DesignError::Config(format!(
                    "design.actuators: the {} has an engine's delay, which cannot be inverted",
                    s.as_str()
                )));
            }
        };
        match lag {
            Some(t) if t != tau => {
                return Err(DesignError::Config(format!(
                    "design.actuators: the machines' torque lags differ ({t} s, {tau} s): one shared lag is designed for"
                )));
            }
            _ => lag = Some(tau),
        }
    }
    Ok(lag.filter(|t| *t > 0.0))
}

fn positive(key: &str, v: f64) -> Result<f64, DesignError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(DesignError::Config(format!("{key} must be > 0 (got {v})")))
    }
}

impl Controller {
    /// Designs the controller for `mode` of the vehicle `params` at step `dt_s`.
    pub fn new(
        params: &Params,
        mode: Mode,
        cfg: &ControllerConfig,
        dt_s: f64,
    ) -> Result<Controller, DesignError> {
        positive("feedforward.q_cutoff_hz", cfg.feedforward.q_cutoff_hz)?;
        positive("shaping.freq_hz", cfg.shaping.freq_hz)?;
        positive("pd.derivative_filter_hz", cfg.pd.derivative_filter_hz)?;
        positive("design.fast_limit_hz", cfg.design.fast_limit_hz)?;
        if !(cfg.design.prewarp_hz.is_finite() && cfg.design.prewarp_hz >= 0.0) {
            return Err(DesignError::Config(format!(
                "design.prewarp_hz must be >= 0 (got {})",
                cfg.design.prewarp_hz
            )));
        }
        for (k, v) in [
            ("pd.kp_nm_per_mps2", cfg.pd.kp_nm_per_mps2),
            ("pd.kd_nm_s_per_mps2", cfg.pd.kd_nm_s_per_mps2),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DesignError::Config(format!("{k} must be >= 0 (got {v})")));
            }
        }
        if !(1..=10).contains(&cfg.feedforward.q_order) {
            return Err(DesignError::Config(format!(
                "feedforward.q_order must be within 1..=10 (got {})",
                cfg.feedforward.q_order
            )));
        }
        let nyquist = 0.5 / dt_s;
        if cfg.feedforward.q_cutoff_hz >= nyquist || cfg.design.prewarp_hz >= nyquist {
            return Err(DesignError::Config(format!(
                "filter frequencies must be below the Nyquist frequency {nyquist} Hz"
            )));
        }
        let design_params = params.linearised();
        // The driveline alone: the paper's design, for machines whose torque is as asked
        // (the actuators' lags are not in it yet: issue 14).
        let mut lin = LinearModel::new_ideal(&design_params, mode);
        if cfg.design.damping_in_gn && cfg.damping.enabled {
            close_damping_loop(&mut lin, &Topology::new(&design_params, mode), &cfg.damping);
        }
        let mut gn = gn_design(&lin, 2.0 * std::f64::consts::PI * cfg.design.fast_limit_hz)?;
        let mut lag_in_gn = false;
        if cfg.design.actuators
            && let Some(tau) = shared_lag(params, mode)?
        {
            lag_in_gn = true;
            // Gn of the driveline behind the machines' common lag: one more pole, DC kept.
            gn.reduced
                .poles
                .push(plant::nalgebra::Complex::new(-1.0 / tau, 0.0));
            gn.reduced.gain /= tau;
        }
        let rel = gn.reduced.relative_degree().max(0) as usize;
        if cfg.feedforward.q_order < rel {
            return Err(DesignError::QOrderTooLow {
                order: cfg.feedforward.q_order,
                relative_degree: rel,
            });
        }
        let gn_dc = gn.reduced.eval(plant::nalgebra::Complex::new(0.0, 0.0)).re;
        let prewarp_hz = if cfg.design.prewarp_hz > 0.0 {
            cfg.design.prewarp_hz
        } else {
            gn.dominant_hz
        };
        let zeta = cfg.dob.desired_damping;
        if !(zeta.is_finite() && (0.0..=1.0).contains(&zeta)) {
            return Err(DesignError::Config(format!(
                "dob.desired_damping must be within [0, 1] (got {zeta})"
            )));
        }
        let desired = desired_dynamics(&gn.reduced, zeta);
        let q = bessel_lowpass(cfg.feedforward.q_order, cfg.feedforward.q_cutoff_hz);
        let inv = q.mul(&desired.inv());
        positive("dob.q_cutoff_hz", cfg.dob.q_cutoff_hz)?;
        let q_dob = bessel_lowpass(cfg.feedforward.q_order, cfg.dob.q_cutoff_hz);
        let inv_dob = q_dob.mul(&desired.inv());
        let realise = |z: &Zpk| {
            Cascade::tustin(z, dt_s, prewarp_hz).map_err(|e| DesignError::Config(e.to_string()))
        };
        let ws = 2.0 * std::f64::consts::PI * cfg.shaping.freq_hz;
        if !(1..=4).contains(&cfg.shaping.order) {
            return Err(DesignError::Config(format!(
                "shaping.order must be within 1..=4 (got {})",
                cfg.shaping.order
            )));
        }
        let shaper = realise(&Zpk {
            zeros: vec![],
            poles: vec![plant::nalgebra::Complex::new(-ws, 0.0); cfg.shaping.order],
            gain: ws.powi(cfg.shaping.order as i32),
        })?;
        let wd = 2.0 * std::f64::consts::PI * cfg.pd.derivative_filter_hz;
        let deriv = realise(&Zpk {
            zeros: vec![plant::nalgebra::Complex::new(0.0, 0.0)],
            poles: vec![plant::nalgebra::Complex::new(-wd, 0.0)],
            gain: wd,
        })?;
        positive("damping.filter_hz", cfg.damping.filter_hz)?;
        for (k, v) in [
            ("damping.front_nm_s_per_rad", cfg.damping.front_nm_s_per_rad),
            ("damping.rear_nm_s_per_rad", cfg.damping.rear_nm_s_per_rad),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DesignError::Config(format!("{k} must be >= 0 (got {v})")));
            }
        }
        let wf = 2.0 * std::f64::consts::PI * cfg.damping.filter_hz;
        let lowpass = Zpk {
            zeros: vec![],
            poles: vec![plant::nalgebra::Complex::new(-wf, 0.0)],
            gain: wf,
        };
        let damp_front = realise(&lowpass)?;
        let damp_rear = realise(&lowpass)?;
        let topo = Topology::new(params, mode);
        let pedal = match &cfg.pedal_map {
            Some(spec) => PedalMap::new(spec.clone())?,
            None => PedalMap::derived(params, &topo, gn_dc),
        };
        let connected = PerSource::from_fn(|s| topo.connected(s));
        // The actuators' own models, fed the outer loop's share of each request: what the DOB
        // takes as applied. Only where one is real (ideal ones: the request is the torque), and
        // not when `Gn` carries the lag already (the DOB would count it twice).
        let outer_act = if cfg.dob.actuator_model
            && !lag_in_gn
            && Source::ALL
                .into_iter()
                .any(|s| connected[s] && !topo.actuators()[s].is_ideal())
        {
            let mut m = PerSource::from_fn(|_| {
                Actuator::new(plant::actuator::ActuatorSpec::Ideal, dt_s).expect("ideal")
            });
            for s in Source::ALL {
                m[s] = Actuator::new(topo.actuators()[s], dt_s)
                    .map_err(|e| DesignError::Config(e.to_string()))?;
            }
            Some(m)
        } else {
            None
        };
        Ok(Controller {
            mode,
            dt: dt_s,
            cfg: cfg.clone(),
            gn_dc,
            pedal,
            ff: realise(&inv)?,
            dob_f: realise(&inv_dob)?,
            ref_q: realise(&q)?,
            dob_q: realise(&q_dob)?,
            shaper,
            deriv,
            damp_front,
            damp_rear,
            radius: topo.tyre_radius_m(),
            prewarp_hz,
            split: *topo.split(),
            connected,
            wheel_ratio: *topo.wheel_ratios(),
            limits: topo.limits().clone(),
            front_machine: topo.axles().front.map(|a| a.machine),
            rear_machine: topo.axles().rear.machine,
            u_applied_prev: 0.0,
            max_step_nm: PerSource::from_fn(|s| {
                let r = match s {
                    Source::Fem => params.fem.torque_rate_limit_nm_per_s,
                    Source::Rem => params.rem.torque_rate_limit_nm_per_s,
                    Source::Ice => 0.0,
                };
                if r > 0.0 { r * dt_s } else { f64::INFINITY }
            }),
            last_sent: PerSource::default(),
            outer_act,
            meas: if cfg.dob.sensor_model {
                MeasModel::new(&params.sensors, dt_s)
            } else {
                MeasModel::new(&plant::sensor::SensorSpec::default(), dt_s)
            },
            gn,
            desired,
            u_dob_applied: 0.0,
            held_speed: HeldSpeed::new(if cfg.damping.wheel_speed_dead_reckoning {
                (params.sensors.wheel_speed_cycle_s / dt_s).round().max(0.0) as u32
            } else {
                0
            }),
        })
    }

    /// The design model.
    pub fn gn(&self) -> &GnDesign {
        &self.gn
    }

    /// Tustin prewarp frequency used, Hz.
    pub fn prewarp_hz(&self) -> f64 {
        self.prewarp_hz
    }

    /// Operating mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt
    }

    /// The pedal map in use.
    pub fn pedal_map(&self) -> &PedalMap {
        &self.pedal
    }

    /// `Gn(0)`: steady acceleration per Nm at the wheels, (m/s^2)/Nm.
    pub fn gn_dc(&self) -> f64 {
        self.gn_dc
    }

    /// The feedforward filter `Q/Gn` as realised (for analysis).
    pub fn feedforward_filter(&self) -> &Cascade {
        &self.ff
    }

    /// The `Q` filter as realised (for analysis).
    pub fn q_filter(&self) -> &Cascade {
        &self.ref_q
    }

    /// All internal states (every filter's, then the DOB's last applied torque), for closed-loop
    /// analysis: with the limits out of reach and a zero pedal map, `step` is linear in this
    /// state and its inputs, so probing it with unit vectors gives the controller's exact
    /// discrete state-space matrices.
    pub fn state_vector(&self) -> Vec<f64> {
        let mut v = Vec::new();
        for c in self.cascades() {
            c.state(&mut v);
        }
        v.push(self.u_applied_prev);
        v
    }

    /// Sets the states from [`Controller::state_vector`]'s layout. Panics on a wrong length.
    pub fn set_state_vector(&mut self, v: &[f64]) {
        assert_eq!(v.len(), self.state_vector().len(), "state vector length");
        let mut i = 0;
        for c in self.cascades_mut() {
            i += c.set_state(&v[i..]);
        }
        self.u_applied_prev = v[i];
    }

    fn cascades(&self) -> [&Cascade; 8] {
        [
            &self.shaper,
            &self.ff,
            &self.ref_q,
            &self.dob_q,
            &self.dob_f,
            &self.deriv,
            &self.damp_front,
            &self.damp_rear,
        ]
    }

    fn cascades_mut(&mut self) -> [&mut Cascade; 8] {
        [
            &mut self.shaper,
            &mut self.ff,
            &mut self.ref_q,
            &mut self.dob_q,
            &mut self.dob_f,
            &mut self.deriv,
            &mut self.damp_front,
            &mut self.damp_rear,
        ]
    }

    /// The wheel torque the observer takes as applied at the last step (the outer loop's,
    /// after the limits), Nm.
    pub fn applied_wheel_nm(&self) -> f64 {
        self.u_applied_prev
    }

    /// Sets what the observer takes as applied at the last step: a controller that did not
    /// command tracks the one that did ([`crate::Scheduled`]).
    pub fn set_applied_wheel_nm(&mut self, u_wheel_nm: f64) {
        self.u_applied_prev = u_wheel_nm;
    }

    /// A wheel-torque request split by the mode's shares alone (no limits), Nm per machine.
    pub fn plain_split(&self, u_wheel_nm: f64) -> MachineTorques {
        let m = PerSource::from_fn(|s| {
            if self.connected[s] {
                self.split[s] * u_wheel_nm / self.wheel_ratio[s]
            } else {
                0.0
            }
        });
        MachineTorques::from_per_source(m)
    }

    /// The wheel torque that machine torques add up to in this mode, Nm.
    pub fn wheel_torque(&self, t: &MachineTorques) -> f64 {
        let t = t.per_source();
        Source::ALL
            .into_iter()
            .filter(|&s| self.connected[s])
            .map(|s| t[s] * self.wheel_ratio[s])
            .sum()
    }

    /// Settles every state at acceleration `a_mps2` with `u_wheel_nm` applied: the reference,
    /// model and feedforward at `a_mps2`, the DOB at `u_wheel_nm`, the PD's derivative at zero
    /// error (active damping keeps its states: it acts on the driveline's own motion).
    fn track(&mut self, u_wheel_nm: f64, a_mps2: f64) {
        self.shaper.settle(a_mps2);
        self.ref_q.settle(a_mps2);
        self.ff.settle(a_mps2);
        self.dob_q.settle(u_wheel_nm);
        self.dob_f.settle(a_mps2);
        self.deriv.settle(0.0);
        self.u_applied_prev = u_wheel_nm;
        if let Some(m) = &mut self.outer_act {
            for s in Source::ALL {
                let share = if self.connected[s] {
                    self.split[s] * u_wheel_nm / self.wheel_ratio[s]
                } else {
                    0.0
                };
                m[s].settle(share);
            }
        }
        self.meas.settle(u_wheel_nm, a_mps2);
    }

    /// Settles every state at the operating point: acceleration `a_mps2` with `u_wheel_nm`
    /// applied (as when taking over from the safe state).
    pub fn settle(&mut self, u_wheel_nm: f64, a_mps2: f64) {
        self.track(u_wheel_nm, a_mps2);
    }

    /// Clears all filter states (at rest).
    pub fn reset(&mut self) {
        for c in self.cascades_mut() {
            c.reset();
        }
        self.u_applied_prev = 0.0;
        self.u_dob_applied = 0.0;
        self.held_speed.reset();
        self.last_sent = PerSource::default();
        if let Some(m) = &mut self.outer_act {
            for src in Source::ALL {
                m[src].reset();
            }
        }
        self.meas.settle(0.0, 0.0);
    }

    /// Splits a wheel-torque request by the mode's shares and clamps each machine to its limit at
    /// its speed, moving what a saturated machine cannot deliver to the others with headroom.
    /// Returns machine torques (Nm at the machines) and the wheel torque they add up to.
    pub fn allocate(
        &self,
        u_wheel_nm: f64,
        machine_speed_rad_s: &[f64; 3],
    ) -> (MachineTorques, f64) {
        let speed = PerSource::from_fn(|s| machine_speed_rad_s[s as usize]);
        let mut lo = PerSource::<f64>::default();
        let mut hi = PerSource::<f64>::default();
        let mut t = PerSource::<f64>::default();
        for s in Source::ALL {
            if self.connected[s] {
                let (l, h) = self.limits[s].bounds(speed[s]);
                lo[s] = l * self.wheel_ratio[s];
                hi[s] = h * self.wheel_ratio[s];
                t[s] = (self.split[s] * u_wheel_nm).clamp(lo[s], hi[s]);
            }
        }
        let sum = |v: &PerSource<f64>| v.ice + v.fem + v.rem;
        let residual = u_wheel_nm - sum(&t);
        if residual != 0.0 {
            let mut head = PerSource::<f64>::default();
            for s in Source::ALL {
                if self.connected[s] {
                    head[s] = if residual > 0.0 {
                        hi[s] - t[s]
                    } else {
                        lo[s] - t[s]
                    };
                }
            }
            let total = sum(&head);
            if total != 0.0 {
                let f = (residual / total).clamp(0.0, 1.0);
                for s in Source::ALL {
                    t[s] = (t[s] + f * head[s]).clamp(lo[s], hi[s]);
                }
            }
        }
        let m = PerSource::from_fn(|s| {
            if self.connected[s] {
                t[s] / self.wheel_ratio[s]
            } else {
                0.0
            }
        });
        (MachineTorques::from_per_source(m), sum(&t))
    }

    /// One control step. Non-finite measurements are treated as the last good value would be:
    /// the feedback parts are skipped for that step (the command stays finite).
    pub fn step(&mut self, inp: &ControllerInput) -> ControllerOutput {
        // The plant did not apply the last command: track what it applied.
        if let Some(applied) = inp.applied {
            self.last_sent = applied.torque_nm.per_source();
            let wheel = self.wheel_torque(&applied.torque_nm);
            if wheel.is_finite() {
                match applied.by {
                    // In the safe state: take over without a bump, as from a manual mode: every
                    // state settled at the operating point (the reference at the measured
                    // acceleration, the output at the applied torque), so the way back to the
                    // driver's demand is the designed tip-in response.
                    Fallback::Safe if inp.accel_mps2.is_finite() => {
                        self.track(wheel, inp.accel_mps2)
                    }
                    // A held command, the ramp back: the DOB must see the torque that acted, or
                    // it reads the missing response as a disturbance and winds up. With real
                    // actuators, what their copies make of it: the last step redone with the
                    // request the plant applied (the whole of it is the outer loop's then).
                    _ => {
                        self.u_applied_prev = match &mut self.outer_act {
                            None => wheel,
                            Some(m) => {
                                let t = applied.torque_nm.per_source();
                                Source::ALL
                                    .into_iter()
                                    .filter(|&s| self.connected[s])
                                    .map(|s| m[s].amend_last_request(t[s]) * self.wheel_ratio[s])
                                    .sum()
                            }
                        }
                    }
                }
            }
        }
        let pedal = if inp.pedal_pct.is_finite() {
            inp.pedal_pct
        } else {
            0.0
        };
        let speed = if inp.speed_mps.is_finite() {
            inp.speed_mps.max(0.0)
        } else {
            0.0
        };
        let meas_ok = inp.accel_mps2.is_finite();
        let a = if meas_ok { inp.accel_mps2 } else { 0.0 };
        let a_d = self.pedal.accel(pedal, speed);
        let a_ref = if self.cfg.shaping.enabled {
            self.shaper.process(a_d)
        } else {
            a_d
        };
        let u_ff = if self.cfg.feedforward.enabled {
            self.ff.process(a_ref)
        } else {
            a_ref / self.gn_dc
        };
        let a_model = self.ref_q.process(a_ref);
        // The torque that acted and the model's response as the sensor reports them (its
        // filter and delay): the measurement `a` belongs to those, not to this step's.
        let (u_seen, a_model_seen) = self.meas.process(self.u_applied_prev, a_model);
        let u_dob = if self.cfg.dob.enabled && meas_ok {
            self.dob_q.process(u_seen) - self.dob_f.process(a)
        } else {
            0.0
        };
        let u_pd = if self.cfg.pd.enabled && meas_ok {
            let e = a_model_seen - a;
            self.cfg.pd.kp_nm_per_mps2 * e + self.cfg.pd.kd_nm_s_per_mps2 * self.deriv.process(e)
        } else {
            0.0
        };
        // The ramp back from the safe state limits every machine to the gate's rate (5 Nm/ms)
        // for its whole window: a 150 Hz observer and the PD closed through that slew limit
        // swing against it (a ~15 Hz limit cycle of ±1.4 kNm at the wheels for the 250 ms).
        // Through the ramp the feedforward, the disturbance as last estimated on applied
        // commands, and the active damping (the driveline's own motion) act; the observer's
        // filters keep running on the torque that acted and take over when the plant applies
        // the commands as sent again.
        let (u_dob, u_pd) = match inp.applied.map(|a| a.by) {
            Some(Fallback::Ramping) => (self.u_dob_applied, 0.0),
            None => {
                self.u_dob_applied = u_dob;
                (u_dob, u_pd)
            }
            Some(_) => (u_dob, u_pd),
        };
        let u = u_ff + u_dob + u_pd;
        let u = if u.is_finite() { u } else { 0.0 };
        let mut speeds = inp.machine_speed_rad_s;
        for w in &mut speeds {
            if !w.is_finite() {
                *w = 0.0;
            }
        }
        let (mut torque, mut outer_applied) = self.allocate(u, &speeds);
        // Inner active damping per axle, added after the split and clamped again: the front acts
        // through the FEM, the rear through the REM.
        let mut u_damp = 0.0;
        let mut damp_of = PerSource::<f64>::default();
        if self.cfg.damping.enabled {
            let w_wheel = self.held_speed.update(speed, a, self.dt).max(0.0) / self.radius;
            let mut t = torque.per_source();
            let speed = PerSource::from_fn(|s| speeds[s as usize]);
            for (machine, gain, filt) in [
                (
                    self.front_machine,
                    self.cfg.damping.front_nm_s_per_rad,
                    &mut self.damp_front,
                ),
                (
                    Some(self.rear_machine),
                    self.cfg.damping.rear_nm_s_per_rad,
                    &mut self.damp_rear,
                ),
            ] {
                let Some(src) = machine.filter(|m| self.connected[*m]) else {
                    continue;
                };
                if gain == 0.0 {
                    continue;
                }
                let dw = filt.process(speed[src] / self.wheel_ratio[src] - w_wheel);
                let want = -gain * dw; // Nm at the wheels
                let (lo, hi) = self.limits[src].bounds(speed[src]);
                let before = t[src];
                t[src] = (t[src] + want / self.wheel_ratio[src]).clamp(lo, hi);
                u_damp += (t[src] - before) * self.wheel_ratio[src];
                damp_of[src] = t[src] - before;
            }
            torque = MachineTorques::from_per_source(t);
        }
        // The machines' torque rate limits (issue 14): what an actuator cannot follow is not asked
        // of it; the cut counts against the outer loop, so that the DOB sees what went out.
        let mut t = torque.per_source();
        for s in Source::ALL {
            let r = self.max_step_nm[s];
            if r.is_finite() && self.connected[s] {
                let before = t[s];
                t[s] = t[s].clamp(self.last_sent[s] - r, self.last_sent[s] + r);
                outer_applied += (t[s] - before) * self.wheel_ratio[s];
            }
        }
        torque = MachineTorques::from_per_source(t);
        self.last_sent = t;
        let applied = outer_applied + u_damp;
        // The DOB sees the outer loop's applied torque: the damped axles are part of the plant
        // it regulates to Gn_des. With real actuators, what their models make of the outer
        // loop's share of each request over the coming step (the damping's share is the
        // plant's, as above).
        self.u_applied_prev = match &mut self.outer_act {
            None => outer_applied,
            Some(m) => Source::ALL
                .into_iter()
                .filter(|&s| self.connected[s])
                .map(|s| m[s].step(t[s] - damp_of[s]) * self.wheel_ratio[s])
                .sum(),
        };
        ControllerOutput {
            k: inp.k,
            torque,
            accel_desired_mps2: a_d,
            accel_ref_mps2: a_ref,
            u_ff_nm: u_ff,
            u_dob_nm: u_dob,
            u_pd_nm: u_pd,
            u_damp_nm: u_damp,
            u_total_nm: u,
            u_applied_nm: applied,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant::sensor::{SensorSpec, Sensors};

    #[test]
    fn the_held_wheel_speed_is_carried_on_for_one_message_cycle_at_most() {
        let dt = 0.001;
        // Off: the measurement passes.
        let mut off = HeldSpeed::new(0);
        assert_eq!(off.update(3.0, 2.0, dt), 3.0);
        // A message every 10 steps of a vehicle at 2 m/s^2: between messages the estimate is
        // the last message plus 2 m/s^2 x the time since: the true speed (to rounding).
        let mut h = HeldSpeed::new(10);
        let truth = |k: u32| 1.0 + 2.0 * f64::from(k) * dt;
        for k in 0..40u32 {
            let held = truth(k - k % 10);
            let v = h.update(held, 2.0, dt);
            assert!((v - truth(k)).abs() < 1e-12, "k {k}: {v} vs {}", truth(k));
        }
        // At standstill the message never changes: the noise is integrated over one cycle
        // and then dropped (a new message of the same value).
        let mut s = HeldSpeed::new(10);
        let mut worst = 0.0f64;
        for k in 0..1000 {
            let v = s.update(0.0, 0.05, dt);
            worst = worst.max(v.abs());
            if k % 10 == 0 {
                assert_eq!(v, 0.0, "k {k}");
            }
        }
        assert!(worst <= 9.0 * 0.05 * dt + 1e-15, "{worst}");
        // After a reset the first value is taken as a message.
        s.reset();
        assert_eq!(s.update(4.0, 1.0, dt), 4.0);
    }
    /// The controller's copy of the measurement chain (filter, delay) reports a signal exactly
    /// as the plant's sensor reports the acceleration: so the DOB's torque path and the PD's
    /// model response line up with the measurement sample for sample.
    #[test]
    fn the_measurement_model_reports_a_signal_as_the_sensor_does() {
        for (tau, delay) in [(0.001, 1), (0.0005, 0), (0.0, 2), (0.002, 3)] {
            let spec = SensorSpec {
                accel_filter_time_constant_s: tau,
                accel_delay_samples: delay,
                ..SensorSpec::default()
            };
            let mut sensor = Sensors::new(spec, 0.001).unwrap();
            let mut model = MeasModel::new(&spec, 0.001);
            assert!(model.on);
            let plant = plant::Plant::new(&Params::default(), Mode::CsSeries, 0.001).unwrap();
            let mut truth = plant.measure();
            for k in 0..200 {
                // Starts at rest (both settled at 0), then a step and a sine.
                let x = if k < 5 {
                    0.0
                } else {
                    1.0 + (k as f64 * 0.21).sin()
                };
                truth.accel_mps2 = x;
                let reported = sensor.measure(&truth).accel_mps2;
                let (torque_path, model_path) = model.process(x, -x);
                assert_eq!(
                    torque_path.to_bits(),
                    reported.to_bits(),
                    "tau {tau} d {delay} k {k}"
                );
                assert_eq!(model_path, -reported, "tau {tau} d {delay} k {k}");
            }
        }
        assert!(!MeasModel::new(&SensorSpec::default(), 0.001).on);
    }

    /// Through the ramp back from the safe state the observer's output is the one of the last
    /// step the plant applied as sent and the PD adds nothing (closed through the gate's slew
    /// limit they swing against it); the observer's filters keep running on what acted, so the
    /// first command applied as sent again has both live.
    #[test]
    fn through_the_ramp_the_observer_is_held_and_the_pd_is_off() {
        use crate::{Applied, ControllerInput, Fallback};
        let mut c = Controller::new(
            &Params::paper(),
            Mode::CsSeries,
            &ControllerConfig::default(),
            0.001,
        )
        .unwrap();
        let inp = |k: u64| ControllerInput {
            k,
            pedal_pct: 40.0,
            accel_mps2: 1.0 + 0.3 * (k as f64 * 0.07).sin(),
            speed_mps: 5.0,
            machine_speed_rad_s: [0.0, 50.0, 50.0],
            ..Default::default()
        };
        let mut last = c.step(&inp(0));
        for k in 1..300 {
            last = c.step(&inp(k));
        }
        let held = last.u_dob_nm;
        assert!(held.abs() > 1.0, "a live observer: {held}");
        let mut ramp = last.torque;
        for k in 300..360 {
            ramp.rem_nm -= 2.0;
            let o = c.step(&ControllerInput {
                applied: Some(Applied {
                    torque_nm: ramp,
                    by: Fallback::Ramping,
                }),
                ..inp(k)
            });
            assert_eq!(o.u_dob_nm.to_bits(), held.to_bits(), "k {k}");
            assert_eq!(o.u_pd_nm, 0.0, "k {k}");
            assert_eq!(o.u_total_nm, o.u_ff_nm + held, "k {k}");
        }
        let o = c.step(&inp(360));
        assert_ne!(o.u_dob_nm, held);
        assert_ne!(o.u_pd_nm, 0.0);
    }
}
