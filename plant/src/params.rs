//! Parameter files: the TOML schema, its validation, and the embedded default vehicle.
//!
//! A parameter file is parsed into the `*Spec` structs (serde, `deny_unknown_fields`, every key
//! carries its SI unit in its name) and then validated into [`Params`], the runtime struct the model
//! is built from. Validation names the offending key, e.g. `front.half_shaft.stiffness_nm_per_rad
//! must be > 0 (got -5)`. A partial file is merged over nothing: every key is required, so a file
//! says exactly which vehicle it describes. Start from [`DEFAULT_PARAMS_TOML`] (printed by
//! `bench-server defaults params`: issue 14's design point, real actuators and a noisy sensor
//! chain) or [`paper_toml`] (`bench-server defaults paper`: the paper's ideal vehicle) and edit.
//!
//! Two of the paper's identification formulas are available both as helpers and in the file
//! format: eq. (13) [`disc_inertia_kgm2`] (`{ mass_kg, radius_m }` wherever an inertia is expected)
//! and eq. (14) [`shaft_stiffness_nm_per_rad`] (`length_m`, `diameter_m`, `shear_modulus_pa` in a
//! shaft table instead of `stiffness_nm_per_rad`).

use serde::Deserialize;

use crate::error::ParamsError;
use crate::mode::Mode;

/// The embedded default: a Chevrolet Malibu-class parallel-series PHEV like the paper's OSU
/// EcoCAR 2 vehicle. Every value is commented with its source inside the file.
pub const DEFAULT_PARAMS_TOML: &str = include_str!("default_params.toml");

/// The embedded default file as the paper's vehicle: every actuator ideal (torque as asked within
/// the step) and no measurement chain (the controller sees the true signals). It parses to
/// [`Params::paper`] (`bench-server defaults paper`): the vehicle of the paper's figures and of
/// the tests that check the paper's model.
pub fn paper_toml() -> String {
    const IDEAL: [&str; 5] = [
        "torque_delay_s",
        "manifold_time_constant_s",
        "spark_reduction_limit_nm",
        "torque_time_constant_s",
        "torque_rate_limit_nm_per_s",
    ];
    let mut out = String::from(
        "# The embedded defaults as the paper's vehicle: ideal actuators, no measurement chain\n\
         # (bench-server defaults paper). Every actuator key is 0 here; their comments describe\n\
         # the defaults' real values (bench-server defaults params).\n",
    );
    let mut sensors = false;
    for line in DEFAULT_PARAMS_TOML.lines() {
        if line.starts_with('[') {
            sensors = line.starts_with("[sensors]");
        }
        if sensors {
            continue;
        }
        let set = IDEAL.iter().find_map(|key| {
            let rest = line.strip_prefix(key)?.strip_prefix(" = ")?;
            // Keep the comment's column where the spaces allow.
            let comment = rest.find('#').unwrap_or(rest.len());
            let width = comment.saturating_sub(4);
            Some(format!("{key} = 0.0 {:width$}{}", "", &rest[comment..]))
        });
        out.push_str(set.as_deref().unwrap_or(line));
        out.push('\n');
    }
    out
}

/// Standard gravity, m/s^2.
pub const GRAVITY_MPS2: f64 = 9.80665;

/// Paper eq. (13): inertia of a solid disc, J = m r^2 / 2, in kg m^2.
///
/// ```
/// assert_eq!(plant::params::disc_inertia_kgm2(2.0, 1.0), 1.0);
/// ```
pub fn disc_inertia_kgm2(mass_kg: f64, radius_m: f64) -> f64 {
    mass_kg * radius_m * radius_m / 2.0
}

/// Paper eq. (14): torsional stiffness of a solid round shaft, c = d^4 pi G / (32 l), in Nm/rad.
///
/// The paper's Table 1 values follow from it with steel, G = 80 GPa:
/// ```
/// let c = plant::params::shaft_stiffness_nm_per_rad(0.04, 0.105, 80e9);
/// assert!((c - 191_490.0).abs() < 10.0); // FEM shaft, Table 1
/// ```
pub fn shaft_stiffness_nm_per_rad(diameter_m: f64, length_m: f64, shear_modulus_pa: f64) -> f64 {
    diameter_m.powi(4) * std::f64::consts::PI * shear_modulus_pa / (32.0 * length_m)
}

// ---------------------------------------------------------------------------------------------
// File schema
// ---------------------------------------------------------------------------------------------

/// An inertia: a value in kg m^2, or a disc `{ mass_kg, radius_m }` (eq. 13).
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum InertiaSpec {
    /// kg m^2.
    Value(f64),
    /// A solid disc, J = m r^2 / 2.
    Disc(DiscSpec),
}

/// A solid disc for eq. (13).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscSpec {
    /// Disc mass, kg.
    pub mass_kg: f64,
    /// Disc radius, m.
    pub radius_m: f64,
}

/// A spring-damper shaft: stiffness given directly or from geometry (eq. 14).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShaftSpec {
    /// Torsional stiffness, Nm/rad (exclusive with the geometry keys).
    pub stiffness_nm_per_rad: Option<f64>,
    /// Shaft length for eq. (14), m.
    pub length_m: Option<f64>,
    /// Shaft diameter for eq. (14), m.
    pub diameter_m: Option<f64>,
    /// Shear modulus for eq. (14), Pa.
    pub shear_modulus_pa: Option<f64>,
    /// Torsional damping, Nm s/rad.
    pub damping_nm_s_per_rad: f64,
    /// Total free play of the lumped axle backlash, rad, at the wheel side (half-shafts only).
    pub backlash_rad: Option<f64>,
}

/// How a backlash flank in contact transmits torque (`backlash_contact` in the file).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BacklashContact {
    /// Beyond the gap the flanks push, never pull: when `c (x - a sign x) + d x'` would be of
    /// the other sign (the damper pulling while the flanks separate) the contact is open. The
    /// bench's rule since the start (and the default).
    #[default]
    NoTension,
    /// The textbook dead-zone spring-damper: beyond the gap `c (x - a sign x) + d x'`, whatever
    /// its sign (the damper may pull the flanks apart).
    DeadZone,
}

/// The whole parameter file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamsSpec {
    /// Default operating mode: `cs-series`, `cd` or `cs-parallel`.
    pub mode: String,
    /// The backlash contact rule of every lash (optional; default `no-tension`).
    #[serde(default)]
    pub backlash_contact: BacklashContact,
    /// Vehicle body and road loads.
    pub vehicle: VehicleSpec,
    /// Internal combustion engine.
    pub ice: IceSpec,
    /// Front electric machine (belt-coupled to the AMT input).
    pub fem: MachineSpec,
    /// Rear electric machine.
    pub rem: MachineSpec,
    /// Front powertrain: belt, clutch, AMT, final drive, half-shafts, tyres.
    pub front: FrontSpec,
    /// Rear powertrain: single-speed gear, half-shafts, tyres.
    pub rear: RearSpec,
    /// Torque split of the uncontrolled input path.
    pub split: SplitSpec,
    /// The clutches Cl1 (ICE to the AMT input) and Cl2 (in front of the AMT), used by a plant
    /// whose mode and gear change during a run (optional; the embedded values when absent).
    #[serde(default)]
    pub clutch: ClutchSpec,
    /// Calibration of the transmission and hybrid control unit (optional; [`crate::TcuConfig`]'s
    /// defaults when absent).
    #[serde(default)]
    pub tcu: crate::tcu::TcuConfig,
    /// The measurement chain ([`crate::sensor`]; optional, off when absent).
    #[serde(default)]
    pub sensors: crate::sensor::SensorSpec,
}

/// The friction clutches of the front powertrain (paper §3.2.2: Cl1 disconnects the ICE, Cl2
/// the whole front powertrain from the wheels).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutchSpec {
    /// Largest torque Cl1 transmits fully applied, Nm.
    pub cl1_max_capacity_nm: f64,
    /// Largest torque Cl2 transmits fully applied, Nm at the AMT input.
    pub cl2_max_capacity_nm: f64,
    /// Speed above which a cranked engine fires and runs, rpm.
    pub ice_firing_speed_rpm: f64,
}

impl Default for ClutchSpec {
    fn default() -> Self {
        // [A] a dry clutch is sized at about 1.5-2x its engine's peak torque (174 Nm); Cl2 carries
        // ICE + FEM at the AMT input (174 + 1.4 x 250 = 524 Nm); a spark-ignition engine fires
        // above its cranking speed of about 200-300 rpm (Eriksson & Nielsen 2014, ch. 7).
        ClutchSpec {
            cl1_max_capacity_nm: 350.0,
            cl2_max_capacity_nm: 600.0,
            ice_firing_speed_rpm: 400.0,
        }
    }
}

/// Vehicle body and road loads (paper eqs. 5-7).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Vehicle mass, kg.
    pub mass_kg: f64,
    /// Dynamic tyre radius r_dyn, m.
    pub tyre_radius_m: f64,
    /// Aerodynamic drag coefficient c_d, dimensionless.
    pub drag_coefficient: f64,
    /// Frontal area, m^2.
    pub frontal_area_m2: f64,
    /// Air density, kg/m^3.
    pub air_density_kg_per_m3: f64,
    /// Rolling resistance coefficient, dimensionless (force / normal force).
    pub rolling_resistance_coefficient: f64,
    /// Speed below which rolling resistance and brakes fade in linearly (regularised sign), m/s.
    pub standstill_speed_mps: f64,
    /// How the body is held at standstill (optional; default `stick`).
    #[serde(default)]
    pub standstill_model: Standstill,
    /// Both front wheels with hubs, discs and the differential output, kg m^2.
    pub front_wheels_inertia_kgm2: InertiaSpec,
    /// Both rear wheels with hubs, discs and the differential output, kg m^2.
    pub rear_wheels_inertia_kgm2: InertiaSpec,
}

/// Internal combustion engine: inertia, full-load map, friction.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IceSpec {
    /// Crank, flywheel and clutch housing, kg m^2.
    pub inertia_kgm2: InertiaSpec,
    /// Speeds of the full-load map, rpm, strictly increasing.
    pub map_speed_rpm: Vec<f64>,
    /// Full-load torque at `map_speed_rpm`, Nm.
    pub map_max_torque_nm: Vec<f64>,
    /// Largest negative (motoring) torque the engine can apply, Nm, as a positive number.
    pub max_drag_torque_nm: f64,
    /// Viscous friction, Nm s/rad.
    pub viscous_friction_nm_s_per_rad: f64,
    /// Induction-to-torque delay, s (0: none; [`crate::actuator`]).
    #[serde(default)]
    pub torque_delay_s: f64,
    /// Time constant of the air path's torque (intake manifold filling), s (0: none).
    #[serde(default)]
    pub manifold_time_constant_s: f64,
    /// Largest torque reduction below the air path's the spark path makes at once, Nm.
    #[serde(default)]
    pub spark_reduction_limit_nm: f64,
}

/// An electric machine: inertia, torque and power limits, friction.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MachineSpec {
    /// Rotor inertia, kg m^2.
    pub rotor_inertia_kgm2: InertiaSpec,
    /// Peak torque, Nm (motoring and generating).
    pub peak_torque_nm: f64,
    /// Peak power, W (motoring and generating).
    pub peak_power_w: f64,
    /// Speed above which the inverter delivers no torque, rpm.
    pub max_speed_rpm: f64,
    /// Viscous friction (bearings, windage), Nm s/rad.
    pub viscous_friction_nm_s_per_rad: f64,
    /// Coulomb friction, Nm.
    pub coulomb_friction_nm: f64,
    /// Time constant of the torque (current loop), s (0: none; [`crate::actuator`]).
    #[serde(default)]
    pub torque_time_constant_s: f64,
    /// Largest rate of the torque, Nm/s (0: none).
    #[serde(default)]
    pub torque_rate_limit_nm_per_s: f64,
}

/// Front powertrain.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontSpec {
    /// FEM rotor speed / AMT input speed.
    pub belt_ratio: f64,
    /// AMT input: clutch disc, belt pulley, input shaft, kg m^2.
    pub input_inertia_kgm2: InertiaSpec,
    /// Viscous losses at the AMT input node (input shaft bearings, belt), Nm s/rad (optional,
    /// 0 when absent: files written before the key existed keep their vehicle).
    #[serde(default)]
    pub input_viscous_friction_nm_s_per_rad: f64,
    /// Coulomb friction at the AMT input node, Nm (optional, 0 when absent).
    #[serde(default)]
    pub input_coulomb_friction_nm: f64,
    /// AMT gear ratios, 1st gear first.
    pub gear_ratios: Vec<f64>,
    /// Engaged gear, 1-based (the model does not shift, paper §3.2.1).
    pub gear: u32,
    /// Final drive ratio.
    pub final_drive_ratio: f64,
    /// Viscous losses of gears and bearings, referred to the wheels, Nm s/rad.
    pub viscous_friction_nm_s_per_rad: f64,
    /// Coulomb friction of the transmission, referred to the wheels, Nm.
    pub coulomb_friction_nm: f64,
    /// Clutch shaft between ICE and AMT input (Table 1).
    pub clutch_shaft: ShaftSpec,
    /// Shaft between FEM rotor and belt pulley (Table 1), physical (rotor-side) values.
    pub fem_shaft: ShaftSpec,
    /// Both front half-shafts with the lumped front backlash, wheel-side values.
    pub half_shaft: ShaftSpec,
    /// Torsional tyre model of both front tyres, wheel-side values.
    pub tyre: ShaftSpec,
}

/// Rear powertrain.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RearSpec {
    /// Single-speed gear ratio including the differential.
    pub gear_ratio: f64,
    /// Viscous losses of gear and bearings, referred to the wheels, Nm s/rad.
    pub viscous_friction_nm_s_per_rad: f64,
    /// Coulomb friction of the gear, referred to the wheels, Nm.
    pub coulomb_friction_nm: f64,
    /// Both rear half-shafts with the lumped rear backlash, wheel-side values.
    pub half_shaft: ShaftSpec,
    /// Torsional tyre model of both rear tyres, wheel-side values.
    pub tyre: ShaftSpec,
}

/// How the body is held at standstill (`vehicle.standstill_model` in the file).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Standstill {
    /// Rolling resistance and brakes act as `capacity · sat(v / standstill_speed_mps)`: smooth,
    /// but a braked car driven below its brake's capacity creeps (3000 Nm of brake against 500 Nm
    /// of drive: 0.016 m/s). The default before issue 13.
    Regularized,
    /// Coulomb friction with stick (Karnopp-type): moving, `capacity · sign(v)`; at rest, the
    /// body stays still while the torque driving it is within the capacity (brake + rolling
    /// resistance), and breaks away when it exceeds it; a body whose speed reaches zero within a
    /// step sticks there when the capacity holds it. Checked against the event-located scipy
    /// reference with either backlash contact. The default: a braked car stands still. (The
    /// launch from rest is sensitive to it: with the regularised rule's active-damping gains the
    /// paper controller's ±20 % grid missed its kick target in cd, 0.373 of the nominal
    /// uncontrolled kick against 0.25; the gains were calibrated again with this rule.)
    #[default]
    Stick,
}

/// What the split's shares divide (`split.basis` in the file).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SplitBasis {
    /// The shares divide the wheel torque: machine `n` gets `share_n · w / ratio_n` (the bench's
    /// rule since the start, and the default; k = 0.5 in cd gives REM 100 Nm, FEM 34 Nm at
    /// w = 1400 Nm).
    #[default]
    Wheel,
    /// The paper's eq. (10): the shares divide a machine-level request `T_req`, machine `n`
    /// gets `share_n · T_req`, with `T_req = w / Σ share_i ratio_i` so the wheels still get `w`
    /// (k = 0.5 gives REM = FEM = 50.7 Nm at w = 1400 Nm).
    Machine,
}

/// Torque split of a wheel-torque request (paper §3.2.5 and §6.3).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitSpec {
    /// What the shares divide (optional; default `wheel`).
    #[serde(default)]
    pub basis: SplitBasis,
    /// Wheel torque the uncontrolled input path requests at 100 % pedal, Nm (a linear pedal map).
    pub full_pedal_wheel_torque_nm: f64,
    /// Charge depleting: share k of the wheel torque from the REM (the rest from the FEM).
    pub cd_rear_share: f64,
    /// Charge-sustaining parallel b(t), held constant: ICE share.
    pub parallel_ice_share: f64,
    /// Charge-sustaining parallel: FEM share.
    pub parallel_fem_share: f64,
    /// Charge-sustaining parallel: REM share.
    pub parallel_rem_share: f64,
}

// ---------------------------------------------------------------------------------------------
// Runtime structs
// ---------------------------------------------------------------------------------------------

/// A validated spring-damper.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Shaft {
    /// Nm/rad.
    pub stiffness_nm_per_rad: f64,
    /// Nm s/rad.
    pub damping_nm_s_per_rad: f64,
    /// Total free play, rad (0 for shafts without backlash).
    pub backlash_rad: f64,
}

/// A validated electric machine.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Machine {
    /// kg m^2.
    pub rotor_inertia_kgm2: f64,
    /// Nm.
    pub peak_torque_nm: f64,
    /// W.
    pub peak_power_w: f64,
    /// rad/s.
    pub max_speed_rad_s: f64,
    /// Nm s/rad.
    pub viscous_friction_nm_s_per_rad: f64,
    /// Nm.
    pub coulomb_friction_nm: f64,
    /// s (0: none).
    pub torque_time_constant_s: f64,
    /// Nm/s (0: none).
    pub torque_rate_limit_nm_per_s: f64,
}

impl Machine {
    /// Its torque actuator.
    pub fn actuator(&self) -> crate::actuator::ActuatorSpec {
        crate::actuator::ActuatorSpec::Machine {
            time_constant_s: self.torque_time_constant_s,
            rate_limit_nm_per_s: self.torque_rate_limit_nm_per_s,
        }
    }
}

/// A validated engine.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Ice {
    /// kg m^2.
    pub inertia_kgm2: f64,
    /// Full-load map speeds, rad/s.
    pub map_speed_rad_s: Vec<f64>,
    /// Full-load map torques, Nm.
    pub map_max_torque_nm: Vec<f64>,
    /// Nm (positive number).
    pub max_drag_torque_nm: f64,
    /// Nm s/rad.
    pub viscous_friction_nm_s_per_rad: f64,
    /// s (0: none).
    pub torque_delay_s: f64,
    /// s (0: none).
    pub manifold_time_constant_s: f64,
    /// Nm.
    pub spark_reduction_limit_nm: f64,
}

impl Ice {
    /// Its torque actuator.
    pub fn actuator(&self) -> crate::actuator::ActuatorSpec {
        crate::actuator::ActuatorSpec::Engine {
            delay_s: self.torque_delay_s,
            manifold_time_constant_s: self.manifold_time_constant_s,
            spark_reduction_limit_nm: self.spark_reduction_limit_nm,
        }
    }
}

/// Validated parameters of the whole vehicle; build a model from it with [`crate::Plant::new`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[allow(missing_docs)] // fields mirror the documented `*Spec` keys one to one
pub struct Params {
    pub mode: Mode,
    pub backlash_contact: BacklashContact,
    pub mass_kg: f64,
    pub tyre_radius_m: f64,
    pub drag_coefficient: f64,
    pub frontal_area_m2: f64,
    pub air_density_kg_per_m3: f64,
    pub rolling_resistance_coefficient: f64,
    pub standstill_speed_mps: f64,
    pub standstill_model: Standstill,
    pub front_wheels_inertia_kgm2: f64,
    pub rear_wheels_inertia_kgm2: f64,
    pub ice: Ice,
    pub fem: Machine,
    pub rem: Machine,
    pub belt_ratio: f64,
    pub input_inertia_kgm2: f64,
    pub input_viscous_nm_s_per_rad: f64,
    pub input_coulomb_nm: f64,
    pub gear: u32,
    pub final_drive_ratio: f64,
    pub front_viscous_nm_s_per_rad: f64,
    pub front_coulomb_nm: f64,
    pub clutch_shaft: Shaft,
    pub fem_shaft: Shaft,
    pub front_half_shaft: Shaft,
    pub front_tyre: Shaft,
    pub rear_gear_ratio: f64,
    pub rear_viscous_nm_s_per_rad: f64,
    pub rear_coulomb_nm: f64,
    pub rear_half_shaft: Shaft,
    pub rear_tyre: Shaft,
    pub cd_rear_share: f64,
    pub parallel_shares: [f64; 3],
    pub split_basis: SplitBasis,
    pub full_pedal_wheel_torque_nm: f64,
    pub gear_ratios: Vec<f64>,
    pub cl1_max_capacity_nm: f64,
    pub cl2_max_capacity_nm: f64,
    pub ice_firing_speed_rad_s: f64,
    pub tcu: crate::tcu::TcuConfig,
    pub sensors: crate::sensor::SensorSpec,
}

impl Default for Params {
    fn default() -> Self {
        Params::from_toml_str(DEFAULT_PARAMS_TOML).expect("embedded default parameters are valid")
    }
}

struct Checker {
    errors: Vec<String>,
}

impl Checker {
    fn positive(&mut self, key: &str, v: f64) -> f64 {
        if !(v.is_finite() && v > 0.0) {
            self.errors.push(format!("{key} must be > 0 (got {v})"));
        }
        v
    }
    fn non_negative(&mut self, key: &str, v: f64) -> f64 {
        if !(v.is_finite() && v >= 0.0) {
            self.errors.push(format!("{key} must be >= 0 (got {v})"));
        }
        v
    }
    fn fraction(&mut self, key: &str, v: f64) -> f64 {
        if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
            self.errors
                .push(format!("{key} must be within [0, 1] (got {v})"));
        }
        v
    }
    fn inertia(&mut self, key: &str, spec: &InertiaSpec) -> f64 {
        match spec {
            InertiaSpec::Value(v) => self.positive(key, *v),
            InertiaSpec::Disc(d) => {
                let m = self.positive(&format!("{key}.mass_kg"), d.mass_kg);
                let r = self.positive(&format!("{key}.radius_m"), d.radius_m);
                disc_inertia_kgm2(m, r)
            }
        }
    }
    fn shaft(&mut self, key: &str, s: &ShaftSpec, backlash_allowed: bool) -> Shaft {
        let geometry = [s.length_m, s.diameter_m, s.shear_modulus_pa];
        let stiffness = match (s.stiffness_nm_per_rad, geometry) {
            (Some(c), [None, None, None]) => {
                self.positive(&format!("{key}.stiffness_nm_per_rad"), c)
            }
            (None, [Some(l), Some(d), Some(g)]) => {
                let l = self.positive(&format!("{key}.length_m"), l);
                let d = self.positive(&format!("{key}.diameter_m"), d);
                let g = self.positive(&format!("{key}.shear_modulus_pa"), g);
                shaft_stiffness_nm_per_rad(d, l, g)
            }
            _ => {
                self.errors.push(format!(
                    "{key}: give either stiffness_nm_per_rad or all of length_m, diameter_m, shear_modulus_pa"
                ));
                f64::NAN
            }
        };
        let damping = self.non_negative(
            &format!("{key}.damping_nm_s_per_rad"),
            s.damping_nm_s_per_rad,
        );
        let backlash = match s.backlash_rad {
            None => 0.0,
            Some(b) if backlash_allowed => self.non_negative(&format!("{key}.backlash_rad"), b),
            Some(_) => {
                self.errors.push(format!(
                    "{key}.backlash_rad: backlash is modelled on the half-shafts only (lumped per axle)"
                ));
                0.0
            }
        };
        Shaft {
            stiffness_nm_per_rad: stiffness,
            damping_nm_s_per_rad: damping,
            backlash_rad: backlash,
        }
    }
    fn machine(&mut self, key: &str, m: &MachineSpec) -> Machine {
        Machine {
            rotor_inertia_kgm2: self
                .inertia(&format!("{key}.rotor_inertia_kgm2"), &m.rotor_inertia_kgm2),
            peak_torque_nm: self.positive(&format!("{key}.peak_torque_nm"), m.peak_torque_nm),
            peak_power_w: self.positive(&format!("{key}.peak_power_w"), m.peak_power_w),
            max_speed_rad_s: self.positive(&format!("{key}.max_speed_rpm"), m.max_speed_rpm)
                * RPM_TO_RAD_S,
            viscous_friction_nm_s_per_rad: self.non_negative(
                &format!("{key}.viscous_friction_nm_s_per_rad"),
                m.viscous_friction_nm_s_per_rad,
            ),
            coulomb_friction_nm: self
                .non_negative(&format!("{key}.coulomb_friction_nm"), m.coulomb_friction_nm),
            torque_time_constant_s: self.non_negative(
                &format!("{key}.torque_time_constant_s"),
                m.torque_time_constant_s,
            ),
            torque_rate_limit_nm_per_s: self.non_negative(
                &format!("{key}.torque_rate_limit_nm_per_s"),
                m.torque_rate_limit_nm_per_s,
            ),
        }
    }
}

/// rpm to rad/s.
pub const RPM_TO_RAD_S: f64 = std::f64::consts::PI / 30.0;

impl Params {
    /// Parses and validates a parameter file's text. Errors carry the line (parse errors) or the
    /// key (validation errors) that is wrong.
    pub fn from_toml_str(text: &str) -> Result<Params, ParamsError> {
        let spec: ParamsSpec =
            toml::from_str(text).map_err(|e| ParamsError::Parse(e.to_string()))?;
        Params::from_spec(&spec)
    }

    /// Validates a parsed file into runtime parameters.
    pub fn from_spec(s: &ParamsSpec) -> Result<Params, ParamsError> {
        let mut ck = Checker { errors: Vec::new() };
        let mode = match s.mode.parse::<Mode>() {
            Ok(m) => m,
            Err(e) => {
                ck.errors.push(format!("mode: {e}"));
                Mode::CsSeries
            }
        };
        let v = &s.vehicle;
        let mass_kg = ck.positive("vehicle.mass_kg", v.mass_kg);
        let tyre_radius_m = ck.positive("vehicle.tyre_radius_m", v.tyre_radius_m);
        let drag_coefficient = ck.non_negative("vehicle.drag_coefficient", v.drag_coefficient);
        let frontal_area_m2 = ck.non_negative("vehicle.frontal_area_m2", v.frontal_area_m2);
        let air_density = ck.non_negative("vehicle.air_density_kg_per_m3", v.air_density_kg_per_m3);
        let rolling = ck.non_negative(
            "vehicle.rolling_resistance_coefficient",
            v.rolling_resistance_coefficient,
        );
        let standstill = ck.positive("vehicle.standstill_speed_mps", v.standstill_speed_mps);
        let jwf = ck.inertia(
            "vehicle.front_wheels_inertia_kgm2",
            &v.front_wheels_inertia_kgm2,
        );
        let jwr = ck.inertia(
            "vehicle.rear_wheels_inertia_kgm2",
            &v.rear_wheels_inertia_kgm2,
        );

        let i = &s.ice;
        let ice_j = ck.inertia("ice.inertia_kgm2", &i.inertia_kgm2);
        if i.map_speed_rpm.len() < 2 || i.map_speed_rpm.len() != i.map_max_torque_nm.len() {
            ck.errors.push(format!(
                "ice.map_speed_rpm and ice.map_max_torque_nm must have the same length >= 2 (got {} and {})",
                i.map_speed_rpm.len(),
                i.map_max_torque_nm.len()
            ));
        }
        for (n, w) in i.map_speed_rpm.windows(2).enumerate() {
            if w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater)
                || !w[0].is_finite()
                || !w[1].is_finite()
            {
                ck.errors.push(format!(
                    "ice.map_speed_rpm must be strictly increasing (entries {n} and {})",
                    n + 1
                ));
            }
        }
        for (n, t) in i.map_max_torque_nm.iter().enumerate() {
            ck.non_negative(&format!("ice.map_max_torque_nm[{n}]"), *t);
        }
        let ice = Ice {
            inertia_kgm2: ice_j,
            map_speed_rad_s: i.map_speed_rpm.iter().map(|r| r * RPM_TO_RAD_S).collect(),
            map_max_torque_nm: i.map_max_torque_nm.clone(),
            max_drag_torque_nm: ck.non_negative("ice.max_drag_torque_nm", i.max_drag_torque_nm),
            viscous_friction_nm_s_per_rad: ck.non_negative(
                "ice.viscous_friction_nm_s_per_rad",
                i.viscous_friction_nm_s_per_rad,
            ),
            torque_delay_s: ck.non_negative("ice.torque_delay_s", i.torque_delay_s),
            manifold_time_constant_s: ck
                .non_negative("ice.manifold_time_constant_s", i.manifold_time_constant_s),
            spark_reduction_limit_nm: ck
                .non_negative("ice.spark_reduction_limit_nm", i.spark_reduction_limit_nm),
        };
        if i.torque_delay_s > 0.25 {
            ck.errors.push(format!(
                "ice.torque_delay_s = {} s: at most 0.25 s (an engine's is one firing interval, \
                 5-30 ms)",
                i.torque_delay_s
            ));
        }
        let fem = ck.machine("fem", &s.fem);
        let rem = ck.machine("rem", &s.rem);

        let f = &s.front;
        let belt_ratio = ck.positive("front.belt_ratio", f.belt_ratio);
        let input_j = ck.inertia("front.input_inertia_kgm2", &f.input_inertia_kgm2);
        let input_visc = ck.non_negative(
            "front.input_viscous_friction_nm_s_per_rad",
            f.input_viscous_friction_nm_s_per_rad,
        );
        let input_coulomb = ck.non_negative(
            "front.input_coulomb_friction_nm",
            f.input_coulomb_friction_nm,
        );
        for (n, g) in f.gear_ratios.iter().enumerate() {
            ck.positive(&format!("front.gear_ratios[{n}]"), *g);
        }
        let _gear_ratio = if f.gear >= 1 && (f.gear as usize) <= f.gear_ratios.len() {
            f.gear_ratios[f.gear as usize - 1]
        } else {
            ck.errors.push(format!(
                "front.gear must be within 1..={} (got {})",
                f.gear_ratios.len(),
                f.gear
            ));
            f64::NAN
        };
        let final_drive_ratio = ck.positive("front.final_drive_ratio", f.final_drive_ratio);
        let front_viscous = ck.non_negative(
            "front.viscous_friction_nm_s_per_rad",
            f.viscous_friction_nm_s_per_rad,
        );
        let front_coulomb = ck.non_negative("front.coulomb_friction_nm", f.coulomb_friction_nm);
        let clutch_shaft = ck.shaft("front.clutch_shaft", &f.clutch_shaft, false);
        let fem_shaft = ck.shaft("front.fem_shaft", &f.fem_shaft, false);
        let front_half_shaft = ck.shaft("front.half_shaft", &f.half_shaft, true);
        let front_tyre = ck.shaft("front.tyre", &f.tyre, false);

        let r = &s.rear;
        let rear_gear_ratio = ck.positive("rear.gear_ratio", r.gear_ratio);
        let rear_viscous = ck.non_negative(
            "rear.viscous_friction_nm_s_per_rad",
            r.viscous_friction_nm_s_per_rad,
        );
        let rear_coulomb = ck.non_negative("rear.coulomb_friction_nm", r.coulomb_friction_nm);
        let rear_half_shaft = ck.shaft("rear.half_shaft", &r.half_shaft, true);
        let rear_tyre = ck.shaft("rear.tyre", &r.tyre, false);

        let sp = &s.split;
        let full_pedal = ck.positive(
            "split.full_pedal_wheel_torque_nm",
            sp.full_pedal_wheel_torque_nm,
        );
        let cd_rear_share = ck.fraction("split.cd_rear_share", sp.cd_rear_share);
        let shares = [
            ck.fraction("split.parallel_ice_share", sp.parallel_ice_share),
            ck.fraction("split.parallel_fem_share", sp.parallel_fem_share),
            ck.fraction("split.parallel_rem_share", sp.parallel_rem_share),
        ];
        let sum: f64 = shares.iter().sum();
        if (sum - 1.0).abs() > 1e-9 {
            ck.errors.push(format!(
                "split.parallel_ice_share + parallel_fem_share + parallel_rem_share must be 1 (got {sum})"
            ));
        }

        let cl = &s.clutch;
        let cl1_cap = ck.positive("clutch.cl1_max_capacity_nm", cl.cl1_max_capacity_nm);
        let cl2_cap = ck.positive("clutch.cl2_max_capacity_nm", cl.cl2_max_capacity_nm);
        let firing = ck.positive("clutch.ice_firing_speed_rpm", cl.ice_firing_speed_rpm);
        let t = &s.tcu;
        ck.positive("tcu.torque_ramp_s", t.torque_ramp_s);
        ck.non_negative("tcu.sync_gain_nm_s_per_rad", t.sync_gain_nm_s_per_rad);
        ck.positive("tcu.sync_tolerance_rad_s", t.sync_tolerance_rad_s);
        ck.positive("tcu.close_rate_nm_per_s", t.close_rate_nm_per_s);
        ck.positive("tcu.lockup_rate_nm_per_s", t.lockup_rate_nm_per_s);
        ck.positive("tcu.coordinated_blend_s", t.coordinated_blend_s);
        ck.non_negative("tcu.crank_capacity_nm", t.crank_capacity_nm);
        ck.positive("tcu.idle_speed_rpm", t.idle_speed_rpm);
        ck.non_negative("tcu.engine_gain_nm_s_per_rad", t.engine_gain_nm_s_per_rad);
        ck.non_negative("tcu.engine_sync_lead_rad_s", t.engine_sync_lead_rad_s);
        ck.non_negative("tcu.amt_sync_lead_rad_s", t.amt_sync_lead_rad_s);
        ck.non_negative("tcu.sync_integral_nm_per_rad", t.sync_integral_nm_per_rad);
        if t.sync_tolerance_rad_s > t.amt_sync_lead_rad_s.min(t.engine_sync_lead_rad_s) {
            // A clutch must close with the slip of its lead's sign (its lash on the drive flank).
            ck.errors.push(format!(
                "tcu.sync_tolerance_rad_s ({}) must not exceed tcu.amt_sync_lead_rad_s ({}) or tcu.engine_sync_lead_rad_s ({})",
                t.sync_tolerance_rad_s, t.amt_sync_lead_rad_s, t.engine_sync_lead_rad_s
            ));
        }
        if f.gear_ratios.len() > crate::sim::MAX_GEARS {
            ck.errors.push(format!(
                "front.gear_ratios: at most {} gears (got {})",
                crate::sim::MAX_GEARS,
                f.gear_ratios.len()
            ));
        }
        ck.errors.extend(s.sensors.problems());
        if !ck.errors.is_empty() {
            return Err(ParamsError::Invalid(ck.errors));
        }
        Ok(Params {
            mode,
            backlash_contact: s.backlash_contact,
            mass_kg,
            tyre_radius_m,
            drag_coefficient,
            frontal_area_m2,
            air_density_kg_per_m3: air_density,
            rolling_resistance_coefficient: rolling,
            standstill_speed_mps: standstill,
            standstill_model: v.standstill_model,
            front_wheels_inertia_kgm2: jwf,
            rear_wheels_inertia_kgm2: jwr,
            ice,
            fem,
            rem,
            belt_ratio,
            input_inertia_kgm2: input_j,
            input_viscous_nm_s_per_rad: input_visc,
            input_coulomb_nm: input_coulomb,
            gear: f.gear,
            final_drive_ratio,
            front_viscous_nm_s_per_rad: front_viscous,
            front_coulomb_nm: front_coulomb,
            clutch_shaft,
            fem_shaft,
            front_half_shaft,
            front_tyre,
            rear_gear_ratio,
            rear_viscous_nm_s_per_rad: rear_viscous,
            rear_coulomb_nm: rear_coulomb,
            rear_half_shaft,
            rear_tyre,
            cd_rear_share,
            parallel_shares: shares,
            split_basis: sp.basis,
            full_pedal_wheel_torque_nm: full_pedal,
            gear_ratios: f.gear_ratios.clone(),
            cl1_max_capacity_nm: cl1_cap,
            cl2_max_capacity_nm: cl2_cap,
            ice_firing_speed_rad_s: firing * RPM_TO_RAD_S,
            tcu: s.tcu,
            sensors: s.sensors,
        })
    }

    /// Overall ratio from the AMT input to the front wheels in the engaged gear (`gear`).
    pub fn front_overall_ratio(&self) -> f64 {
        self.gear_ratio(self.gear as usize) * self.final_drive_ratio
    }

    /// Ratio of AMT gear `gear` (1-based; NaN for a gear that does not exist).
    pub fn gear_ratio(&self, gear: usize) -> f64 {
        match gear.checked_sub(1).and_then(|g| self.gear_ratios.get(g)) {
            Some(r) => *r,
            None => f64::NAN,
        }
    }

    /// These parameters with every actuator ideal (the paper's machines: torque as asked).
    pub fn with_ideal_actuators(&self) -> Params {
        let mut p = self.clone();
        for m in [&mut p.fem, &mut p.rem] {
            m.torque_time_constant_s = 0.0;
            m.torque_rate_limit_nm_per_s = 0.0;
        }
        p.ice.torque_delay_s = 0.0;
        p.ice.manifold_time_constant_s = 0.0;
        p.ice.spark_reduction_limit_nm = 0.0;
        p
    }

    /// The paper's vehicle: the embedded default with every actuator ideal and no measurement
    /// chain ([`paper_toml`]).
    pub fn paper() -> Params {
        let mut p = Params::default().with_ideal_actuators();
        p.sensors = crate::sensor::SensorSpec::default();
        p
    }

    /// These parameters at issue 14's design point: the typical actuators and the sensor chain
    /// [`crate::sensor::SensorSpec::DESIGN_POINT`].
    pub fn at_design_point(&self) -> Params {
        let mut p = self.with_typical_actuators();
        p.sensors = crate::sensor::SensorSpec::DESIGN_POINT;
        p
    }

    /// These parameters with the typical actuators of [`crate::actuator`] (its `TYPICAL_*`).
    pub fn with_typical_actuators(&self) -> Params {
        use crate::actuator::*;
        let mut p = self.clone();
        for m in [&mut p.fem, &mut p.rem] {
            m.torque_time_constant_s = TYPICAL_MACHINE_TIME_CONSTANT_S;
            m.torque_rate_limit_nm_per_s = TYPICAL_MACHINE_RATE_LIMIT_NM_PER_S;
        }
        p.ice.torque_delay_s = TYPICAL_ENGINE_DELAY_S;
        p.ice.manifold_time_constant_s = TYPICAL_MANIFOLD_TIME_CONSTANT_S;
        p.ice.spark_reduction_limit_nm = TYPICAL_SPARK_REDUCTION_LIMIT_NM;
        p
    }

    /// Whether every actuator is ideal.
    pub fn ideal_actuators(&self) -> bool {
        [
            self.fem.actuator(),
            self.rem.actuator(),
            self.ice.actuator(),
        ]
        .iter()
        .all(|a| a.is_ideal())
    }

    /// A copy with backlash, Coulomb friction and all road loads removed: the nonlinear model of
    /// this copy is linear and equals [`crate::LinearModel`] (paper §3.2.5, eq. 11).
    pub fn linearised(&self) -> Params {
        let mut p = self.clone();
        p.front_half_shaft.backlash_rad = 0.0;
        p.rear_half_shaft.backlash_rad = 0.0;
        p.fem.coulomb_friction_nm = 0.0;
        p.rem.coulomb_friction_nm = 0.0;
        p.front_coulomb_nm = 0.0;
        p.rear_coulomb_nm = 0.0;
        p.drag_coefficient = 0.0;
        p.rolling_resistance_coefficient = 0.0;
        p
    }
}
