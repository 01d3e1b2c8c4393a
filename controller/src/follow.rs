//! Model following: the designed controller drives the controller's own copy of the nominal
//! vehicle, and the vehicle is made to follow that copy (issue 14, a noisy accelerometer).
//!
//! A noisy accelerometer caps the bandwidth of any loop closed on it: a loop of bandwidth `B`
//! passes about `sigma sqrt(B / 500 Hz)` of the sensor's white noise into the true acceleration
//! (README "Sensors"), while the observer that takes the lashes' impacts out of a tip-in needs
//! 150 Hz. Here the fast loop is closed on a model instead: per step
//!
//! ```text
//! copy:     the nominal plant (lashes, friction, actuators) measured through the noise-free
//!           sensor chain, driven by the designed controller (Controller::step) -> u_model
//! residual: r = a_measured - a_model,  dw = (machine - wheel speed)_measured - (..)_model
//! follow:   u_follow = Qs[u_follow seen] - (Qs/Gn_des)[r]      slow observer on the residual
//!                      (through a tip a 0.1 Hz trim's, the 8 Hz one fading in after it)
//!           + k_axle damping gains x (dw + 2 pi f_twist sum(dw) dt)    inner loop on the
//!                                            residual speed and angle (the lashes; k_axle
//!                                            1.5 front, 1 rear)
//! vehicle:  u_model + u_follow, within each machine's limits and rate
//! ```
//!
//! On the nominal vehicle without noise the residual is zero and the vehicle is driven exactly
//! as by the designed controller; with noise only the slow observer (`Qs`, 8 Hz or slower) sees
//! the accelerometer. What the copy does not know (a heavier vehicle, a stiffer shaft, a grade, late
//! actuators) the residual loops correct, at their bandwidth; a residual speed difference
//! beyond what the lashes make is a speed sensor's fault and not taken. When the plant did not
//! apply the command (a late one held, the safe state, the ramp back, a derated machine) the
//! copy gets what the vehicle got, one step later. After a gap in the steps (the
//! controller stalled) the copy is put where the vehicle is as far as the measurement tells
//! (rolling at its speed, each shaft carrying the torque applied now: `Plant::set_loaded`) and
//! the designed controller settles there ([`Follower::resyncs`] counts it). Only the fixed-mode paper
//! controller follows ([`crate::PaperController`]); the scheduled one of a switchable run does
//! not (its copy would need the control unit's clutches and shifts).
//!
//! ```
//! use controller::{ControllerConfig, ControllerInput, DriveController, PaperController};
//! use controller::follow::FollowWhen;
//! use plant::{Mode, Params};
//!
//! let mut cfg = ControllerConfig::default();
//! cfg.follow.when = FollowWhen::On;
//! let mut c = PaperController::new(&Params::default(), Mode::CsSeries, &cfg, 0.001)?;
//! assert!(c.signal_names().iter().any(|n| n == "u_follow_nm"));
//! let mut signals = vec![0.0; c.signal_names().len()];
//! let cmd = c.step(&ControllerInput { pedal_pct: 40.0, ..Default::default() }, &mut signals);
//! assert!(cmd.torque.rem_nm > 0.0);
//! # Ok::<(), controller::DesignError>(())
//! ```

use plant::sensor::{SensorSpec, Sensors};
use plant::{MachineTorques, Mode, Params, PerSource, Plant, PlantInput, Source};

use crate::control::MeasModel;
use crate::filter::{Cascade, bessel_lowpass};
use crate::{Applied, Controller, ControllerInput, ControllerOutput, DesignError, Fallback};

/// When the controller follows its copy of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FollowWhen {
    /// When the parameters' accelerometer is noisy (`sensors.accel_noise_rms_mps2 > 0`).
    Auto,
    /// Always.
    On,
    /// Never (the designed controller closes its loops on the measurement).
    Off,
}

/// The `[follow]` section.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FollowSpec {
    /// When.
    pub when: FollowWhen,
    /// Cutoff of the residual observer's Bessel Q (order `feedforward.q_order`), Hz, in every
    /// mode not named in `q_cutoff_hz_by_mode`.
    pub q_cutoff_hz: f64,
    /// The active damping (its gains and filter) also acts on the residual speed differences.
    pub damping: bool,
    /// Where this controller would follow but cannot (the scheduled controller of a run with
    /// transitions, [`crate::Scheduled::design_config`]): the cutoff of each design's observer,
    /// Hz, the most it closes on the noisy measurement; absent: 12.
    #[serde(default = "scheduled_q_cutoff_default")]
    pub scheduled_q_cutoff_hz: f64,
    /// A mode's own cutoff of the residual observer, Hz (`[follow.q_cutoff_hz_by_mode]`, keys
    /// the mode names). A file that has the table replaces the whole default one (an empty
    /// table: every mode at `q_cutoff_hz`); absent: the default, cs-parallel at 10 Hz.
    #[serde(default)]
    pub q_cutoff_hz_by_mode: ModeCutoffsHz,
    /// The damping on the residual also acts on the residual machine-to-wheel angle (the
    /// integral of the residual speed difference: the vehicle's lashes and shafts kept in step
    /// with the copy's), with the damping's gain times `2 pi twist_corner_hz` (the corner of
    /// that PD), Hz; 0: on the speed difference only. Absent: 3.
    #[serde(default = "twist_corner_default")]
    pub twist_corner_hz: f64,
    /// The damping on the residual of the front axle: its gain over `[damping]
    /// front_nm_s_per_rad` (the copy's own inner loop keeps that gain; this one acts only on
    /// what the vehicle does apart from its copy), on the speed difference and the angle
    /// alike; > 0. Absent: 1.5 (README, "The residual loop's own front gain").
    #[serde(default = "front_damping_factor_default")]
    pub front_damping_factor: f64,
    /// The same for the rear axle, over `[damping] rear_nm_s_per_rad`, in every mode not named
    /// in `rear_damping_factor_by_mode`; > 0. Absent: 1.
    #[serde(default = "rear_damping_factor_default")]
    pub rear_damping_factor: f64,
    /// A mode's own rear factor (`[follow.rear_damping_factor_by_mode]`, keys the mode names; a
    /// file's table replaces the whole default one). Absent: the default, cd at 1.15 (with its
    /// observer at 10 Hz, README "The design point on every seed"); cs-series keeps 1: a
    /// stronger rear loop there leaves twice the surge after a stuck encoder
    /// (`bench-server/tests/faults.rs`).
    #[serde(default = "rear_damping_factor_by_mode_default")]
    pub rear_damping_factor_by_mode: ModeCutoffsHz,
    /// The largest residual machine-to-wheel speed difference taken as true, rad/s at the
    /// wheels: a larger one is a speed sensor's fault (a wheel-speed message off), not the
    /// lashes (on the extended grid they make at most 1.3), and is neither integrated into the
    /// residual angle nor damped; 0: every one taken. Absent: 2.
    #[serde(default = "residual_speed_limit_default")]
    pub residual_speed_limit_rad_s: f64,
    /// The residual angle forgets with this corner, Hz (a leaky integral): what a speed
    /// sensor's fault below `residual_speed_limit_rad_s` put into it (an encoder stuck for 0.1
    /// s) is gone within a second. The 8 Hz residual observer takes its torque out faster;
    /// with a slow trim (`q_cutoff_hz` = 0.1) 0.5 Hz does it (README, "Model following");
    /// 0: it never forgets. Absent: 0.
    #[serde(default = "twist_forget_default")]
    pub twist_forget_hz: f64,
    /// Through a tip (while the copy's shaped reference moves faster than
    /// [`TIP_REFERENCE_RATE_MPS3`]) the residual observer is a slow trim of this cutoff, Hz,
    /// in every mode not named in `tip_trim_hz_by_mode`; after the tip the fast one
    /// (`q_cutoff_hz`) fades in over `tip_release_s`. A fast observer takes a lighter
    /// vehicle's lead over its copy out right after the first peak, a drop the kick counts;
    /// the trim leaves it, and the fade takes it out slowly. 0: no trim. Absent: 0.1.
    #[serde(default = "tip_trim_default")]
    pub tip_trim_hz: f64,
    /// A mode's own `tip_trim_hz` (keys the mode names, 0: none); a file's table replaces the
    /// default one. Absent: cs-parallel 0 (its engine's lag needs the fast observer through
    /// the tip too).
    #[serde(default = "tip_trim_by_mode_default")]
    pub tip_trim_hz_by_mode: ModeCutoffsHz,
    /// How long the fast observer takes to fade in after a tip, s (> 0). Absent: 1.5.
    #[serde(default = "tip_release_default")]
    pub tip_release_s: f64,
    /// The same while the fast observer asks for less torque than the trim (the vehicle leads
    /// its copy: a lighter one), s (> 0). Taking a lead out lowers the acceleration after its
    /// first peak, a decline the kick counts; making up a shortfall (a heavier vehicle, a
    /// grade) raises it, no kick, and stays at `tip_release_s`. Absent: 3 (README, "The
    /// lead's slower fade").
    #[serde(default = "tip_release_lead_default")]
    pub tip_release_lead_s: f64,
    /// With a trim through the tip: through a tip-in (a step up) the fast observer still acts
    /// while the copy's shaped reference has covered less than this fraction of the step (from
    /// where it was at the tip's start to the pedal map's demand), and what it asks for then is
    /// held through the rest of the tip, the trim acting on top (0: the trim from the tip's
    /// start, as at a tip-out; within 0..=1). A lighter vehicle's lead over its copy grows during the rise: taken out while
    /// the acceleration still rises it only slows the rise, taken out after the first peak it
    /// is a kick (README, "The rise's correction held"). Absent: 0.7 (the 8 Hz shaping's first
    /// 49 ms, just before the front lash's contact at about 53 ms; 0.6, its first 40 ms, until
    /// 2026-12-24: README "The rise's share").
    #[serde(default = "tip_rise_fraction_default")]
    pub tip_rise_fraction: f64,
    /// What is held at `tip_rise_fraction` is the fast observer's trend with this corner, Hz
    /// (Brown's double exponential smoothing, `2 s1 - s2`: no lag on a ramp), not its last
    /// sample. `Q/Gn` is biproper (the driveline's relative degree cancels `Q`'s roll-off), so
    /// the fast observer passes the accelerometer's white noise to the torque at up to 1580
    /// Nm per m/s^2 at the wheels (cd, 720 at DC); held, one sample's noise is a constant
    /// torque for the seconds of the trim. On its own vehicle over eight seeds the held
    /// correction spreads 17.5 Nm with the sample, 2.9 with the trend (cd; the vehicle 0.025
    /// and 0.004 m/s^2: `controller/tests/follow.rs`); on cd's design point one vehicle's kick
    /// over the nominal uncontrolled one moved with the seed from 0.144 to 0.256 (64 seeds,
    /// the limit 0.25; README, "The held correction's trend"). 0: the last sample; below the
    /// Nyquist frequency. Absent: 20.
    #[serde(default = "tip_hold_trend_default")]
    pub tip_hold_trend_hz: f64,
}

fn tip_rise_fraction_default() -> f64 {
    0.7
}

fn tip_hold_trend_default() -> f64 {
    20.0
}

/// The shaped reference's rate above which the follower takes it for a tip, m/s^3 (a tip-in
/// of 2 m/s^2 through the 8 Hz shaping peaks at about 37; the pedal map's drift with the speed
/// is below 0.1).
pub const TIP_REFERENCE_RATE_MPS3: f64 = 1.0;

fn tip_trim_default() -> f64 {
    0.1
}

fn tip_trim_by_mode_default() -> ModeCutoffsHz {
    ModeCutoffsHz {
        cs_series: None,
        cd: None,
        cs_parallel: Some(0.0),
    }
}

fn tip_release_default() -> f64 {
    1.5
}

fn tip_release_lead_default() -> f64 {
    3.0
}

fn residual_speed_limit_default() -> f64 {
    2.0
}

fn twist_forget_default() -> f64 {
    0.0
}

fn scheduled_q_cutoff_default() -> f64 {
    12.0
}

fn twist_corner_default() -> f64 {
    3.0
}

fn front_damping_factor_default() -> f64 {
    1.5
}

fn rear_damping_factor_default() -> f64 {
    1.0
}

fn rear_damping_factor_by_mode_default() -> ModeCutoffsHz {
    ModeCutoffsHz {
        cs_series: None,
        cd: Some(1.15),
        cs_parallel: None,
    }
}

/// Per-mode values (cutoffs, Hz, or the rear factor); a mode without one takes the `[follow]`
/// key's (`q_cutoff_hz`, `tip_trim_hz`, `rear_damping_factor`).
///
/// cs-parallel's default is faster than `q_cutoff_hz`'s 8 Hz: on the extended grid of the design
/// point (`compare --robustness`, with the residual angle loop at 3 Hz) its worst kick over
/// the nominal uncontrolled one is 0.220 at 8 Hz, 0.191 at 10, 0.221 at 12, and at 15 Hz 73 of
/// its 729 plants do not settle; the nominal vehicle meets its targets on every noise seed tried
/// at 8, 10 and 12 Hz (README, "Model following"). cd's is 10 Hz as well (since 2026-12-25,
/// with its rear factor 1.15, `rear_damping_factor_by_mode`): its design-point 81 then meet the
/// kick limit on 63 of 64 noise seeds (at 8 Hz 10 of 16), and its nominal vehicle its targets
/// on 64 of 64 (it failed seeds above 8 Hz before the trim through the tip; README, "The design
/// point on every seed"). cs-series keeps 8 Hz. With a slow trim elsewhere (`q_cutoff_hz` =
/// 0.1) cs-parallel keeps 10 Hz: its engine's lag needs a fast observer (0.271 with 6 plants
/// over the limit at 0.1 Hz).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeCutoffsHz {
    /// Charge-sustaining series.
    #[serde(rename = "cs-series", default, skip_serializing_if = "Option::is_none")]
    pub cs_series: Option<f64>,
    /// Charge depleting.
    #[serde(rename = "cd", default, skip_serializing_if = "Option::is_none")]
    pub cd: Option<f64>,
    /// Charge-sustaining parallel.
    #[serde(
        rename = "cs-parallel",
        default,
        skip_serializing_if = "Option::is_none"
    )]
    pub cs_parallel: Option<f64>,
}

impl Default for ModeCutoffsHz {
    fn default() -> Self {
        ModeCutoffsHz {
            cs_series: None,
            cd: Some(10.0),
            cs_parallel: Some(10.0),
        }
    }
}

impl ModeCutoffsHz {
    /// The config key `mode`'s value comes from: `follow.{base}_by_mode.MODE` where the table
    /// names the mode, else `follow.{base}`.
    pub fn key(&self, mode: Mode, base: &str) -> String {
        match self.get(mode) {
            Some(_) => format!("follow.{base}_by_mode.{mode}"),
            None => format!("follow.{base}"),
        }
    }

    /// The cutoff given for `mode`, if any.
    pub fn get(&self, mode: Mode) -> Option<f64> {
        match mode {
            Mode::CsSeries => self.cs_series,
            Mode::ChargeDepleting => self.cd,
            Mode::CsParallel => self.cs_parallel,
        }
    }
}

impl Default for FollowSpec {
    fn default() -> Self {
        FollowSpec {
            when: FollowWhen::Auto,
            q_cutoff_hz: 8.0,
            damping: true,
            scheduled_q_cutoff_hz: scheduled_q_cutoff_default(),
            q_cutoff_hz_by_mode: ModeCutoffsHz::default(),
            twist_corner_hz: twist_corner_default(),
            front_damping_factor: front_damping_factor_default(),
            rear_damping_factor: rear_damping_factor_default(),
            rear_damping_factor_by_mode: rear_damping_factor_by_mode_default(),
            residual_speed_limit_rad_s: residual_speed_limit_default(),
            twist_forget_hz: twist_forget_default(),
            tip_trim_hz: tip_trim_default(),
            tip_trim_hz_by_mode: tip_trim_by_mode_default(),
            tip_release_s: tip_release_default(),
            tip_release_lead_s: tip_release_lead_default(),
            tip_rise_fraction: tip_rise_fraction_default(),
            tip_hold_trend_hz: tip_hold_trend_default(),
        }
    }
}

impl FollowSpec {
    /// The residual observer's cutoff in `mode`, Hz.
    pub fn q_cutoff_hz(&self, mode: Mode) -> f64 {
        self.q_cutoff_hz_by_mode
            .get(mode)
            .unwrap_or(self.q_cutoff_hz)
    }

    /// The residual loop's rear gain over `[damping]`'s in `mode`.
    pub fn rear_damping_factor(&self, mode: Mode) -> f64 {
        self.rear_damping_factor_by_mode
            .get(mode)
            .unwrap_or(self.rear_damping_factor)
    }

    /// The trim's cutoff through a tip in `mode`, Hz (0: none).
    pub fn tip_trim_hz(&self, mode: Mode) -> f64 {
        self.tip_trim_hz_by_mode
            .get(mode)
            .unwrap_or(self.tip_trim_hz)
    }

    /// Whether a controller for the vehicle `params` follows.
    pub fn active(&self, params: &Params) -> bool {
        match self.when {
            FollowWhen::Auto => params.sensors.accel_noise_rms_mps2 > 0.0,
            FollowWhen::On => true,
            FollowWhen::Off => false,
        }
    }
}

/// The names of the follower's own signals, after [`crate::PAPER_SIGNALS`].
pub const FOLLOW_SIGNALS: [&str; 3] = ["u_follow_nm", "accel_model_mps2", "accel_residual_mps2"];

/// The designed controller on its copy of the vehicle, and the loops on the residual.
#[derive(Clone)]
pub struct Follower {
    inner: Controller,
    model: Plant,
    // The sensor chain without its noise (`None`: ideal), and as it starts.
    sensors: Option<Sensors>,
    sensors_new: Option<Sensors>,
    started: bool,
    q: Cascade,
    qf: Cascade,
    meas: MeasModel,
    // The trim through a tip (`tip_trim_hz`): its Q and Q/Gn_des; the fast observer's weight
    // (1: steady), its rise per step (`tip_release_s`, and `tip_release_lead_s` while the
    // vehicle leads: `leads`, the fast observer asking for less than the trim last step), the
    // copy's last shaped reference.
    trim: Option<(Cascade, Cascade)>,
    fast_weight: f64,
    release_per_step: f64,
    release_lead_per_step: f64,
    leads: bool,
    last_ref: f64,
    // `tip_rise_fraction`; where the copy's shaped reference stood when the tip began, the
    // fraction of the tip's step it has covered, and the fast observer's output held when it
    // reached `rise_fraction` (0 before and outside a tip).
    rise_fraction: f64,
    tip_start_ref: f64,
    tip_covered: f64,
    held: f64,
    // `tip_hold_trend_hz`: the fast observer's two exponential smoothings (Brown's s1, s2) and
    // what each keeps per step (0: none, the last sample held).
    trend: [f64; 2],
    trend_keep: f64,
    damping: bool,
    damp_front: Cascade,
    damp_rear: Cascade,
    // What the correction added to the copy's command last step, without the damping's share
    // (the observer's torque path), Nm at the wheels.
    follow_prev: f64,
    // The residual observer's last output, Nm at the wheels.
    u_obs_prev: f64,
    // The copy's command of the last step and its brake: the copy steps with it at the next
    // step, once it is known what the vehicle had instead (a held command, the ramp).
    pending: Option<(MachineTorques, f64)>,
    // The step index last answered (a gap: the controller missed steps, a stall).
    last_k: Option<u64>,
    // Times the copy was put back where the vehicle is (after a gap).
    resyncs: u64,
    last_sent: PerSource<f64>,
    // The correction's shares: the electric machines only (the engine's air path is too slow
    // for a correction loop), in the mode's proportions.
    share: PerSource<f64>,
    // The residual machine-to-wheel angle of each axle (front, rear), rad at the wheels: the
    // integral of the residual speed difference the damping acts on.
    twist_rad: [f64; 2],
    // Its gain over the damping's, 1/s (2 pi `twist_corner_hz`).
    twist_per_s: f64,
    // `residual_speed_limit_rad_s`, infinite for none.
    speed_limit_rad_s: f64,
    // What of the residual angle is kept each step (`twist_forget_hz`).
    twist_keep: f64,
    dt_s: f64,
}

impl std::fmt::Debug for Follower {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Follower")
            .field("mode", &self.inner.mode())
            .field(
                "q_cutoff_hz",
                &self.inner.cfg.follow.q_cutoff_hz(self.inner.mode()),
            )
            .finish_non_exhaustive()
    }
}

impl Follower {
    /// The controller `cfg` designed for `mode` of `params`, on a copy of `params`.
    pub fn new(
        params: &Params,
        mode: Mode,
        cfg: &crate::ControllerConfig,
        dt_s: f64,
    ) -> Result<Follower, DesignError> {
        let inner = Controller::new(params, mode, cfg, dt_s)?;
        let fc = cfg.follow.q_cutoff_hz(mode);
        if !(fc.is_finite() && fc > 0.0 && fc < 0.5 / dt_s) {
            let key = cfg.follow.q_cutoff_hz_by_mode.key(mode, "q_cutoff_hz");
            return Err(DesignError::Config(format!(
                "{key} must be > 0 and below the Nyquist frequency (got {fc})"
            )));
        }
        let tc = cfg.follow.twist_corner_hz;
        if !(tc.is_finite() && tc >= 0.0 && tc < 0.5 / dt_s) {
            return Err(DesignError::Config(format!(
                "follow.twist_corner_hz must be >= 0 and below the Nyquist frequency (got {tc})"
            )));
        }
        for (key, v) in [
            (
                "follow.front_damping_factor",
                cfg.follow.front_damping_factor,
            ),
            (
                &cfg.follow
                    .rear_damping_factor_by_mode
                    .key(mode, "rear_damping_factor"),
                cfg.follow.rear_damping_factor(mode),
            ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(DesignError::Config(format!("{key} must be > 0 (got {v})")));
            }
        }
        let sl = cfg.follow.residual_speed_limit_rad_s;
        if !(sl.is_finite() && sl >= 0.0) {
            return Err(DesignError::Config(format!(
                "follow.residual_speed_limit_rad_s must be >= 0 (got {sl})"
            )));
        }
        let tf = cfg.follow.twist_forget_hz;
        if !(tf.is_finite() && tf >= 0.0 && tf < 0.5 / dt_s) {
            return Err(DesignError::Config(format!(
                "follow.twist_forget_hz must be >= 0 and below the Nyquist frequency (got {tf})"
            )));
        }
        let realise = |z: &crate::filter::Zpk| {
            Cascade::tustin(z, dt_s, inner.prewarp_hz)
                .map_err(|e| DesignError::Config(e.to_string()))
        };
        let q = bessel_lowpass(cfg.feedforward.q_order, fc);
        let qf = q.mul(&inner.desired.inv());
        let model =
            Plant::new(params, mode, dt_s).map_err(|e| DesignError::Config(e.to_string()))?;
        let chain = SensorSpec {
            accel_noise_rms_mps2: 0.0,
            ..params.sensors
        };
        let sensors = match chain.is_off() {
            true => None,
            false => {
                Some(Sensors::new(chain, dt_s).map_err(|e| DesignError::Config(e.to_string()))?)
            }
        };
        let electric = |s: Source| s != Source::Ice && inner.connected[s];
        let total: f64 = Source::ALL
            .into_iter()
            .filter(|&s| electric(s))
            .map(|s| inner.split[s])
            .sum();
        let share = PerSource::from_fn(|s| {
            if !electric(s) {
                0.0
            } else if total > 0.0 {
                inner.split[s] / total
            } else {
                // A mode whose split gives the machines nothing: the rear machine corrects.
                if s == inner.rear_machine { 1.0 } else { 0.0 }
            }
        });
        let tt = cfg.follow.tip_trim_hz(mode);
        if !(tt.is_finite() && tt >= 0.0 && tt < 0.5 / dt_s) {
            let key = cfg.follow.tip_trim_hz_by_mode.key(mode, "tip_trim_hz");
            return Err(DesignError::Config(format!(
                "{key} must be >= 0 and below the Nyquist frequency (got {tt})"
            )));
        }
        let rf = cfg.follow.tip_rise_fraction;
        if !(0.0..=1.0).contains(&rf) {
            return Err(DesignError::Config(format!(
                "follow.tip_rise_fraction must be within 0..=1 (got {rf})"
            )));
        }
        let th = cfg.follow.tip_hold_trend_hz;
        if !(th.is_finite() && th >= 0.0 && th < 0.5 / dt_s) {
            return Err(DesignError::Config(format!(
                "follow.tip_hold_trend_hz must be >= 0 and below the Nyquist frequency (got {th})"
            )));
        }
        let rel = cfg.follow.tip_release_s;
        let rel_lead = cfg.follow.tip_release_lead_s;
        for (key, v) in [
            ("follow.tip_release_s", rel),
            ("follow.tip_release_lead_s", rel_lead),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(DesignError::Config(format!("{key} must be > 0 (got {v})")));
            }
        }
        let trim = match tt {
            f if f > 0.0 => {
                let qs = bessel_lowpass(cfg.feedforward.q_order, f);
                let qfs = qs.mul(&inner.desired.inv());
                Some((realise(&qs)?, realise(&qfs)?))
            }
            _ => None,
        };
        Ok(Follower {
            trim,
            fast_weight: 1.0,
            release_per_step: (dt_s / rel).min(1.0),
            release_lead_per_step: (dt_s / rel_lead).min(1.0),
            leads: false,
            last_ref: 0.0,
            rise_fraction: rf,
            tip_start_ref: 0.0,
            tip_covered: 0.0,
            held: 0.0,
            trend: [0.0; 2],
            trend_keep: if th > 0.0 {
                (-std::f64::consts::TAU * th * dt_s).exp()
            } else {
                0.0
            },
            q: realise(&q)?,
            qf: realise(&qf)?,
            meas: MeasModel::new(&params.sensors, dt_s),
            damping: cfg.follow.damping && cfg.damping.enabled,
            damp_front: inner.damp_front.clone(),
            damp_rear: inner.damp_rear.clone(),
            sensors_new: sensors.clone(),
            sensors,
            model,
            started: false,
            follow_prev: 0.0,
            u_obs_prev: 0.0,
            pending: None,
            last_k: None,
            resyncs: 0,
            last_sent: PerSource::default(),
            share,
            inner,
            twist_rad: [0.0; 2],
            twist_per_s: std::f64::consts::TAU * tc,
            speed_limit_rad_s: if sl > 0.0 { sl } else { f64::INFINITY },
            twist_keep: (-std::f64::consts::TAU * tf * dt_s).exp(),
            dt_s,
        })
    }

    /// The designed controller.
    pub fn inner(&self) -> &Controller {
        &self.inner
    }

    /// How often the copy was put back where the vehicle is (after gaps in the steps).
    pub fn resyncs(&self) -> u64 {
        self.resyncs
    }

    /// Back to rest: the copy is set rolling with the vehicle at the next step.
    pub fn reset(&mut self) {
        self.inner.reset();
        self.started = false;
        self.last_k = None;
        self.resyncs = 0;
        self.clear_residual();
        self.last_sent = PerSource::default();
        self.fast_weight = 1.0;
        self.leads = false;
        self.last_ref = 0.0;
    }

    // The residual observer's filters (and the tip trim's) from nothing.
    fn reset_observers(&mut self) {
        for c in [&mut self.q, &mut self.qf] {
            c.reset();
        }
        if let Some((q, qf)) = &mut self.trim {
            q.reset();
            qf.reset();
        }
        self.held = 0.0;
        self.trend = [0.0; 2];
    }

    fn clear_residual(&mut self) {
        self.damp_front.reset();
        self.damp_rear.reset();
        self.reset_observers();
        self.meas.settle(0.0, 0.0);
        self.follow_prev = 0.0;
        self.u_obs_prev = 0.0;
        self.twist_rad = [0.0; 2];
    }

    // The copy set rolling at the vehicle's measured speed, shafts untwisted (as a run starts
    // and as the vehicle is after the safe state's zero torque).
    fn start_copy(&mut self, speed_mps: f64) {
        self.model.reset();
        self.model.set_initial_speed(speed_mps);
        self.sensors.clone_from(&self.sensors_new);
        self.started = true;
        self.pending = None;
    }

    /// One step: the command for the vehicle, the designed controller's output on the copy,
    /// and [`FOLLOW_SIGNALS`].
    pub fn step(
        &mut self,
        inp: &ControllerInput,
    ) -> (
        MachineTorques,
        ControllerOutput,
        [f64; FOLLOW_SIGNALS.len()],
    ) {
        let speed = if inp.speed_mps.is_finite() {
            inp.speed_mps.max(0.0)
        } else {
            0.0
        };
        // A gap: the controller was stalled while the plant held its last command, went safe
        // and ramped without it, so the copy missed what the vehicle did. It is put where the
        // vehicle is, as far as the measurement tells: rolling at its speed, each shaft
        // carrying the torque the vehicle has now (quasi-static, lashes closed), and the
        // designed controller settles at that operating point (as it takes over from the safe
        // state when it does not follow).
        let gap = self.last_k.is_some_and(|l| inp.k != l.wrapping_add(1));
        self.last_k = Some(inp.k);
        if gap {
            let applied = inp
                .applied
                .map_or(MachineTorques::from_per_source(self.last_sent), |a| {
                    a.torque_nm
                });
            self.model.reset();
            self.model.set_loaded(speed, &applied);
            self.sensors.clone_from(&self.sensors_new);
            self.pending = None;
            self.clear_residual();
            self.resyncs += 1;
            self.started = true;
            let a = self.model.measure().accel_mps2;
            let wheel = self.inner.wheel_torque(&applied);
            if wheel.is_finite() && a.is_finite() {
                self.inner.settle(wheel, a);
            }
        }
        let mut inner_applied = None;
        if !self.started {
            self.start_copy(speed);
        }
        let mut copy_gets = self.pending.take();
        if let Some(Applied { torque_nm, by }) = inp.applied {
            self.last_sent = torque_nm.per_source();
            // (After a resync the copy is where the vehicle is now: nothing to catch up.)
            match by {
                _ if gap => {}
                // The safe state: the vehicle had zero torque (or what the ramp down left),
                // so has the copy; the designed controller settles at the copy's operating
                // point (it hears of it as from the plant) and the residual loops start again.
                Fallback::Safe => {
                    let brake = copy_gets.map_or(0.0, |(_, b)| b);
                    copy_gets = Some((torque_nm, brake));
                    inner_applied = Some(Applied { torque_nm, by });
                }
                // A held command, the ramp back, a derated machine: the vehicle had this
                // instead of the command, so the copy has it too (and the designed controller
                // hears of it as from the plant); the correction did not act (or not all of
                // it: the residual the vehicle's limit makes is not the copy's to correct).
                Fallback::Held | Fallback::Ramping | Fallback::Derated => {
                    let brake = copy_gets.map_or(0.0, |(_, b)| b);
                    copy_gets = Some((torque_nm, brake));
                    inner_applied = Some(Applied { torque_nm, by });
                    self.follow_prev = 0.0;
                }
            }
        }
        if let Some((torque_request, brake_torque_nm)) = copy_gets {
            self.model.step(&PlantInput {
                torque_request,
                brake_torque_nm,
                grade_rad: 0.0,
            });
        }
        let truth = self.model.measure();
        let m = match self.sensors.as_mut() {
            Some(s) => s.measure(&truth),
            None => truth,
        };
        let o = self.inner.step(&ControllerInput {
            accel_mps2: m.accel_mps2,
            speed_mps: m.speed_mps,
            machine_speed_rad_s: m.machine_speed_rad_s,
            applied: inner_applied,
            ..*inp
        });
        let brake = if inp.brake_torque_nm.is_finite() {
            inp.brake_torque_nm.max(0.0)
        } else {
            0.0
        };
        self.pending = Some((o.torque, brake));
        if self.trim.is_some() {
            let before = self.last_ref;
            let rate = (o.accel_ref_mps2 - before) / self.dt_s;
            self.last_ref = o.accel_ref_mps2;
            self.fast_weight = if rate.abs() > TIP_REFERENCE_RATE_MPS3 || !rate.is_finite() {
                if self.fast_weight > 0.0 {
                    // A tip begins: its step runs from where the reference stood a step ago.
                    self.tip_start_ref = before;
                    self.held = 0.0;
                }
                // Only a tip-in's rise (a step up): at a tip-out the correction a lighter
                // vehicle needed while it accelerated is stale by the end of the step, and
                // held it would brake the vehicle (README, "The rise's correction held").
                let step = o.accel_desired_mps2 - self.tip_start_ref;
                self.tip_covered = if step > 1e-9 {
                    (o.accel_ref_mps2 - self.tip_start_ref) / step
                } else {
                    1.0
                };
                0.0
            } else {
                let rise = match self.leads {
                    true => self.release_lead_per_step,
                    false => self.release_per_step,
                };
                (self.fast_weight + rise).min(1.0)
            };
        }

        // The residual loops.
        let r = inp.accel_mps2 - m.accel_mps2;
        // While the copy is held at rest by static friction and the vehicle stands too, no
        // torque within the friction moves either: the loop is open and the observer would
        // integrate the accelerometer's noise into a torque (and into the next tip-in). It
        // starts from nothing when the copy moves.
        // Likewise while the plant applies something else than the command (held, safe, the
        // ramp back): the correction does not act, so the observer is held at its last output
        // for a held command and starts again from nothing after the safe state and the ramp.
        let held = truth.speed_mps == 0.0 && speed == 0.0;
        let u_obs = if let Some(Applied { by, .. }) = inp.applied {
            match by {
                Fallback::Held | Fallback::Derated => self.u_obs_prev,
                Fallback::Safe | Fallback::Ramping => {
                    self.clear_residual();
                    0.0
                }
            }
        } else if held {
            self.reset_observers();
            self.meas.settle(0.0, 0.0);
            0.0
        } else if r.is_finite() {
            let (seen, _) = self.meas.process(self.follow_prev, 0.0);
            let fast = self.q.process(seen) - self.qf.process(r);
            if fast.is_finite() {
                let k = self.trend_keep;
                let [s1, s2] = self.trend;
                let s1 = k * s1 + (1.0 - k) * fast;
                self.trend = [s1, k * s2 + (1.0 - k) * s1];
            }
            match &mut self.trim {
                Some((qs, qfs)) => {
                    let slow = qs.process(seen) - qfs.process(r);
                    let w = self.fast_weight;
                    if w == 0.0 && self.tip_covered < self.rise_fraction {
                        // The rise: the fast observer acts, and what it asks for (its
                        // trend, not one noisy sample: `tip_hold_trend_hz`) is held once the
                        // reference has covered `tip_rise_fraction`.
                        self.held = 2.0 * self.trend[0] - self.trend[1];
                        fast
                    } else {
                        // The vehicle leads its copy when the fast observer would take
                        // torque away from what the trim (and the rise's hold) gives.
                        self.leads = fast < slow + self.held;
                        w * fast + (1.0 - w) * (slow + self.held)
                    }
                }
                None => fast,
            }
        } else {
            0.0
        };
        self.u_obs_prev = u_obs;
        let c = &self.inner;
        let mut speeds = inp.machine_speed_rad_s;
        for w in &mut speeds {
            if !w.is_finite() {
                *w = 0.0;
            }
        }
        let mut t = o.torque.per_source();
        let mut damp_wheel = 0.0;
        if self.damping {
            let [mut tw_front, mut tw_rear] = self.twist_rad;
            let (dt_s, twist_per_s, limit, keep) = (
                self.dt_s,
                self.twist_per_s,
                self.speed_limit_rad_s,
                self.twist_keep,
            );
            for (machine, gain, filt, tw) in [
                (
                    c.front_machine,
                    c.cfg.damping.front_nm_s_per_rad * c.cfg.follow.front_damping_factor,
                    &mut self.damp_front,
                    &mut tw_front,
                ),
                (
                    Some(c.rear_machine),
                    c.cfg.damping.rear_nm_s_per_rad * c.cfg.follow.rear_damping_factor(c.mode()),
                    &mut self.damp_rear,
                    &mut tw_rear,
                ),
            ] {
                let Some(src) = machine.filter(|m| c.connected[*m]) else {
                    continue;
                };
                if gain == 0.0 {
                    continue;
                }
                let ratio = c.wheel_ratio[src];
                let dw_vehicle = speeds[src as usize] / ratio - speed / c.radius;
                let dw_model = m.machine_speed_rad_s[src as usize] / ratio - m.speed_mps / c.radius;
                let raw = dw_vehicle - dw_model;
                // Beyond what the lashes make: a speed sensor's fault, taken as no difference.
                let raw = if raw.abs() > limit { 0.0 } else { raw };
                // The residual angle: exact from the encoders' counts and the wheel-speed
                // messages (no noise to integrate); not while both stand held by friction.
                if raw.is_finite() && !held {
                    *tw = *tw * keep + raw * dt_s;
                }
                let dw = filt.process(raw);
                if dw.is_finite() {
                    let want = -gain * (dw + twist_per_s * *tw);
                    t[src] += want / ratio;
                    damp_wheel += want;
                }
            }
            self.twist_rad = [tw_front, tw_rear];
        }
        for s in Source::ALL {
            if c.connected[s] && self.share[s] != 0.0 {
                t[s] += self.share[s] * u_obs / c.wheel_ratio[s];
            }
        }
        // Within each machine's limit at the vehicle's speeds and its rate limit.
        for s in Source::ALL {
            if !c.connected[s] {
                t[s] = 0.0;
                continue;
            }
            let (lo, hi) = c.limits[s].bounds(speeds[s as usize]);
            t[s] = t[s].clamp(lo, hi);
            let step = c.max_step_nm[s];
            if step.is_finite() {
                t[s] = t[s].clamp(self.last_sent[s] - step, self.last_sent[s] + step);
            }
            if !t[s].is_finite() {
                t[s] = o.torque.per_source()[s];
            }
        }
        self.last_sent = t;
        let torque = MachineTorques::from_per_source(t);
        let follow = c.wheel_torque(&torque) - c.wheel_torque(&o.torque);
        // What the limits cut counts against the observer (its own anti-windup), the damping
        // is the vehicle's, as in the designed controller.
        self.follow_prev = follow - damp_wheel;
        (torque, o, [follow, truth.accel_mps2, r])
    }
}
