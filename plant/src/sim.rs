//! The fixed-step nonlinear plant.
//!
//! # Integration scheme
//!
//! The driveline is stiff: the FEM shaft of Table 1 (191 490 Nm/rad on a 0.037 kg m^2 rotor, with
//! 6684 Nm s/rad of damping) gives a real eigenvalue near -4e5 1/s, so explicit RK4 at the bench's
//! 1 ms step would need sub-steps below 7 us. Between backlash events, however, the model is
//! *linear* in the state except for slow terms (aerodynamic drag, rolling resistance, regularised
//! Coulomb friction, all varying on the time scale of the vehicle speed). The plant therefore uses
//! an exponential (ZOH-exact) integrator on the piecewise-linear part:
//!
//! ```text
//! x[k+1] = Phi_c x[k] + Gamma_c f(x[k], u[k]),   Phi_c = e^(A_c h),  Gamma_c = int_0^h e^(A_c s) ds E
//! ```
//!
//! where `c` is the backlash contact configuration (each lumped axle lash in contact or open),
//! `A_c` the spring-damper dynamics of that configuration and `f` the generalised torques held over
//! the step: machine torques (ZOH, exactly as a 1 kHz controller applies them), the backlash offsets
//! `-c alpha sign(x)` of the shafts in contact, Coulomb friction and road loads. The scheme is exact
//! for the linear part (any stiffness, L-stable), so the only errors are the holding of the slow
//! terms over 1 ms and the timing of contact changes. For the latter, a step whose configuration
//! changes (or whose linear twist predictor crosses a lash boundary) is redone with `SUBSTEPS`
//! sub-steps of `h / SUBSTEPS`, each with its own precomputed transition. All transitions are
//! computed once, in [`Plant::new`], by the matrix exponential of the augmented matrix
//! `[[A_c h, E h], [0, 0]]`; `step` only does fixed-size matrix-vector products.
//!
//! The accuracy is verified against a tight-tolerance reference (scipy `solve_ivp`, Radau with
//! event location at rtol 1e-10) in `tests/`.
//!
//! # Example
//!
//! ```
//! use plant::{Mode, Params, Plant, PlantInput, MachineTorques};
//!
//! let params = Params::default();
//! let mut plant = Plant::new(&params, Mode::CsSeries, 0.001).unwrap();
//! let input = PlantInput { torque_request: MachineTorques { rem_nm: 150.0, ..Default::default() },
//!                          ..Default::default() };
//! for _ in 0..1000 {
//!     plant.step(&input);
//! }
//! let y = plant.measure();
//! assert!(y.speed_mps > 0.5 && y.accel_mps2 > 0.5);
//! ```

use crate::error::ModelError;
use crate::mode::Mode;
use crate::model::{
    Clutch, Limit, MAX_BACKLASH, MAX_NODES, MAX_SPRINGS, MAX_STATES, MachineTorques, RoadLoad,
    Topology, sat_sign,
};
use crate::model::{PerSource, Source};
use crate::params::Params;

/// Sub-steps of a step in which a backlash contact or a clutch changes.
pub const SUBSTEPS: usize = 50;

/// Most AMT gears of a plant whose gear changes.
pub const MAX_GEARS: usize = 8;

/// No clutch on this spring.
const NO_CLUTCH: u8 = u8::MAX;

/// A friction clutch in series with a spring (massless disc): slipping, it passes
/// `capacity · sign(slip)`; locked, its spring's torque, with the twist counted from where it
/// locked.
#[derive(Clone, Copy, Debug)]
struct ClutchK {
    spring: usize,
    locked: bool,
    // Direction of the slip (+1: input side faster), held while slipping (0: none yet).
    dir: f64,
    // Capacity over the current step, and as commanded for the next, Nm at the input shaft.
    cap_nm: f64,
    cap_cmd: f64,
    max_nm: f64,
    // Friction work turned into heat, J.
    slip_energy_j: f64,
    locks: u64,
}

/// What the plant is asked to do over one step (held constant over it: zero-order hold).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PlantInput {
    /// Requested torque per machine, Nm at the machine shaft; the plant clamps it to the machine's
    /// limits at its current speed (sources not connected in the mode are ignored).
    pub torque_request: MachineTorques,
    /// Total service brake torque at the wheels, Nm (>= 0; acts against the motion, eq. 6).
    pub brake_torque_nm: f64,
    /// Road grade, rad (positive uphill, eq. 7).
    pub grade_rad: f64,
}

/// A measurement of the plant at step `k` (time `k * dt`), taken before the input of step `k` is
/// applied: it depends on the state and on the input held over the previous step.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Sample {
    /// Step index.
    pub k: u64,
    /// Longitudinal vehicle acceleration, m/s^2.
    pub accel_mps2: f64,
    /// Vehicle speed, m/s.
    pub speed_mps: f64,
    /// Torque each machine applied over the previous step, Nm (after limits).
    pub applied: MachineTorques,
    /// Speed of each machine (ICE, FEM, REM), rad/s; 0 when not connected.
    pub machine_speed_rad_s: [f64; 3],
    /// Front and rear wheel speeds, rad/s (series mode: the free-rolling front wheels turn with
    /// the body).
    pub wheel_speed_rad_s: [f64; 2],
    /// Twist of each spring in [`Topology::springs`] order, rad (b side); unused slots are 0.
    pub twist_rad: [f64; MAX_SPRINGS],
}

#[derive(Clone, Copy)]
struct SpringK {
    a: usize,
    b: usize,
    inv_ratio: f64,
    c: f64,
    d: f64,
    alpha: f64,
    // The dead-zone rule: the contact may pull (crate::params::BacklashContact::DeadZone).
    pulls: bool,
}

#[derive(Clone)]
struct Transition {
    phi: [[f64; MAX_STATES]; MAX_STATES],
    gamma: [[f64; MAX_NODES]; MAX_STATES],
}

/// The nonlinear driveline model of one operating mode, advanced by fixed steps.
///
/// Construction allocates and precomputes everything; [`Plant::step`] and [`Plant::measure`]
/// never allocate, lock or read a clock, and the same inputs give bit-identical states.
#[derive(Clone)]
pub struct Plant {
    topo: Topology,
    n: usize,
    dt: f64,
    inertia: [f64; MAX_NODES],
    viscous: [f64; MAX_NODES],
    coulomb: [f64; MAX_NODES],
    coulomb_eps: [f64; MAX_NODES],
    springs: [SpringK; MAX_SPRINGS],
    n_springs: usize,
    backlash: [usize; MAX_BACKLASH],
    n_backlash: usize,
    source_node: [Option<usize>; 3],
    limits: [Limit; 3],
    // Each source's torque actuator; `ideal_actuators`: all pass their requests unchanged.
    actuators: [crate::actuator::Actuator; 3],
    ideal_actuators: bool,
    body: usize,
    // Front and rear wheel nodes (the body where a wheel is lumped into it).
    wheel_node: [usize; 2],
    radius: f64,
    road: RoadLoad,
    full: Box<[Transition]>,
    sub: Box<[Transition]>,
    x: [f64; MAX_STATES],
    applied: [f64; 3],
    brake_nm: f64,
    grade_rad: f64,
    k: u64,
    substepped: u64,
    rejected_inputs: u64,
    // Twist origin of each spring (rad, b side): nonzero only for a locked clutch's spring.
    offset: [f64; MAX_SPRINGS],
    // Index into `clutches` of each spring's clutch, or NO_CLUTCH.
    clutch_of: [u8; MAX_SPRINGS],
    clutches: [ClutchK; 2],
    n_clutches: usize,
    // 1 / overall ratio of each gear, for Cl2's spring; the engaged gear (0-based).
    gear_inv: [f64; MAX_GEARS],
    n_gears: usize,
    gear: usize,
    gear_cmd: usize,
    // The ICE fires when enabled and turning above the firing speed; not running, it drags.
    ice_enabled: bool,
    ice_running: bool,
    ice_firing_rad_s: f64,
    ice_drag_nm: f64,
    refused_shifts: u64,
}

/// A gear request the plant cannot follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ShiftError {
    /// The plant has no AMT that shifts (a fixed-mode plant).
    #[error("this plant does not shift (a fixed-mode plant)")]
    NotSwitchable,
    /// No such gear.
    #[error("gear {0} does not exist (1..={1})")]
    NoSuchGear(usize, usize),
    /// The AMT cannot change gear under torque: Cl2 must be open or slipping.
    #[error("gear {0} requested while Cl2 is locked")]
    Cl2Locked(usize),
}

impl Plant {
    /// Builds the plant of `mode` with step `dt_s`, at rest.
    pub fn new(params: &Params, mode: Mode, dt_s: f64) -> Result<Plant, ModelError> {
        Plant::from_topology(Topology::new(params, mode), dt_s)
    }

    /// Builds the plant from an explicit topology (for studies that edit the structure).
    pub fn from_topology(topo: Topology, dt_s: f64) -> Result<Plant, ModelError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ModelError::BadStep(dt_s));
        }
        let n = topo.n();
        assert!(n <= MAX_NODES && topo.springs.len() <= MAX_SPRINGS);
        let mut actuators = Vec::with_capacity(3);
        for s in Source::ALL {
            actuators.push(
                crate::actuator::Actuator::new(topo.actuators[s], dt_s).map_err(|error| {
                    ModelError::Actuator {
                        source_name: s.as_str(),
                        error,
                    }
                })?,
            );
        }
        let actuators: [crate::actuator::Actuator; 3] =
            actuators.try_into().expect("three sources");
        let mut inertia = [1.0; MAX_NODES];
        let mut viscous = [0.0; MAX_NODES];
        let mut coulomb = [0.0; MAX_NODES];
        let mut coulomb_eps = [1.0; MAX_NODES];
        for (i, nd) in topo.nodes.iter().enumerate() {
            inertia[i] = nd.inertia_kgm2;
            viscous[i] = nd.viscous_nm_s_per_rad;
            coulomb[i] = nd.coulomb_nm;
            coulomb_eps[i] = nd.coulomb_speed_rad_s;
        }
        let zero = SpringK {
            a: 0,
            b: 0,
            inv_ratio: 0.0,
            c: 0.0,
            d: 0.0,
            alpha: 0.0,
            pulls: false,
        };
        let mut springs = [zero; MAX_SPRINGS];
        let mut backlash = [0; MAX_BACKLASH];
        let mut n_backlash = 0;
        let mut always_on = 0u32;
        for (s, sp) in topo.springs.iter().enumerate() {
            springs[s] = SpringK {
                a: sp.a,
                b: sp.b,
                inv_ratio: 1.0 / sp.ratio,
                c: sp.stiffness_nm_per_rad,
                d: sp.damping_nm_s_per_rad,
                alpha: sp.backlash_half_rad,
                pulls: sp.contact == crate::params::BacklashContact::DeadZone,
            };
            if sp.backlash_half_rad > 0.0 {
                assert!(n_backlash < MAX_BACKLASH, "at most one lash per axle");
                backlash[n_backlash] = s;
                n_backlash += 1;
            } else {
                always_on |= 1 << s;
            }
        }
        let mut clutch_of = [NO_CLUTCH; MAX_SPRINGS];
        let idle = ClutchK {
            spring: 0,
            locked: true,
            dir: 0.0,
            cap_nm: 0.0,
            cap_cmd: 0.0,
            max_nm: 0.0,
            slip_energy_j: 0.0,
            locks: 0,
        };
        let mut clutches = [idle; 2];
        let mut n_clutches = 0;
        let mut gear_inv = [0.0; MAX_GEARS];
        let (mut n_gears, mut gear) = (1, 0);
        let (mut ice_firing_rad_s, mut ice_drag_nm, mut ice_running) = (0.0, 0.0, true);
        if let Some(sw) = &topo.switching {
            if sw.gear_ratios.is_empty() || sw.gear_ratios.len() > MAX_GEARS {
                return Err(ModelError::Topology(format!(
                    "{} gears (1..={MAX_GEARS})",
                    sw.gear_ratios.len()
                )));
            }
            for c in Clutch::ALL {
                let spring = sw.clutch_spring[c as usize];
                // Locked where the start mode has them locked; open ones start at rest.
                let locked = match c {
                    Clutch::Cl1 => topo.mode != Mode::ChargeDepleting,
                    Clutch::Cl2 => topo.mode != Mode::CsSeries,
                };
                clutches[c as usize] = ClutchK {
                    spring,
                    locked,
                    dir: 0.0,
                    cap_nm: if locked {
                        sw.max_capacity_nm[c as usize]
                    } else {
                        0.0
                    },
                    cap_cmd: if locked {
                        sw.max_capacity_nm[c as usize]
                    } else {
                        0.0
                    },
                    max_nm: sw.max_capacity_nm[c as usize],
                    ..idle
                };
                clutch_of[spring] = c as u8;
                always_on &= !(1 << spring);
            }
            n_clutches = 2;
            n_gears = sw.gear_ratios.len();
            gear = sw.initial_gear.clamp(1, n_gears) - 1;
            for (g, r) in sw.gear_ratios.iter().enumerate() {
                gear_inv[g] = 1.0 / r;
            }
            springs[clutches[1].spring].inv_ratio = gear_inv[gear];
            ice_firing_rad_s = sw.ice_firing_speed_rad_s;
            ice_drag_nm = sw.ice_drag_nm;
            ice_running = topo.mode != Mode::ChargeDepleting;
        }
        // One transition per gear, clutch and lash configuration: index
        // lash bits | clutch bits << n_backlash | gear << (n_backlash + n_clutches).
        let mut full = Vec::new();
        let mut sub = Vec::new();
        let per_gear = 1usize << (n_backlash + n_clutches);
        for g in 0..n_gears {
            let mut tg = topo.clone();
            if let Some(sw) = &topo.switching {
                tg.springs[sw.clutch_spring[1]].ratio = sw.gear_ratios[g];
            }
            for cfg in 0..per_gear {
                let mut mask = always_on;
                for (j, &s) in backlash[..n_backlash].iter().enumerate() {
                    let connected = clutch_of[s] == NO_CLUTCH
                        || cfg & (1 << (n_backlash + clutch_of[s] as usize)) != 0;
                    if cfg & (1 << j) != 0 && connected {
                        mask |= 1 << s;
                    }
                }
                for (j, c) in clutches[..n_clutches].iter().enumerate() {
                    let lash = backlash[..n_backlash].contains(&c.spring);
                    if cfg & (1 << (n_backlash + j)) != 0 && !lash {
                        mask |= 1 << c.spring;
                    }
                }
                full.push(transition(&tg, mask, dt_s)?);
                sub.push(transition(&tg, mask, dt_s / SUBSTEPS as f64)?);
            }
        }
        Ok(Plant {
            n,
            dt: dt_s,
            inertia,
            viscous,
            coulomb,
            coulomb_eps,
            springs,
            n_springs: topo.springs.len(),
            backlash,
            n_backlash,
            // The hot loop keeps plain arrays in Source::ALL order.
            source_node: Source::ALL.map(|s| topo.source_node[s]),
            // The body where a wheel set is lumped into it (series: the front).
            wheel_node: [
                topo.axles.front.map_or(topo.body, |a| a.wheels),
                topo.axles.rear.wheels,
            ],
            limits: Source::ALL.map(|s| topo.limits[s].clone()),
            actuators,
            ideal_actuators: topo.ideal_actuators(),
            body: topo.body,
            radius: topo.tyre_radius_m,
            road: topo.road,
            full: full.into_boxed_slice(),
            sub: sub.into_boxed_slice(),
            x: [0.0; MAX_STATES],
            applied: [0.0; 3],
            brake_nm: 0.0,
            grade_rad: 0.0,
            k: 0,
            substepped: 0,
            rejected_inputs: 0,
            offset: [0.0; MAX_SPRINGS],
            clutch_of,
            clutches,
            n_clutches,
            gear_inv,
            n_gears,
            gear,
            gear_cmd: gear,
            ice_enabled: ice_running,
            ice_running,
            ice_firing_rad_s,
            ice_drag_nm,
            refused_shifts: 0,
            topo,
        })
    }

    /// The structure and parameters this plant integrates.
    pub fn topology(&self) -> &Topology {
        &self.topo
    }

    /// Operating mode.
    pub fn mode(&self) -> Mode {
        self.topo.mode
    }

    /// Step size, s.
    pub fn dt_s(&self) -> f64 {
        self.dt
    }

    /// Current step index.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// Current state: angles `x[..n]` (rad) then speeds `x[n..2n]` (rad/s).
    pub fn state(&self) -> &[f64] {
        &self.x[..2 * self.n]
    }

    /// Steps that needed sub-stepping because a backlash contact changed.
    pub fn substepped_steps(&self) -> u64 {
        self.substepped
    }

    /// Inputs that were not finite and were replaced by zero.
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected_inputs
    }

    /// Resets to rest at step 0, keeping the precomputed transitions (and the clutches, gear
    /// and engine of the mode it was built in).
    pub fn reset(&mut self) {
        self.x = [0.0; MAX_STATES];
        self.applied = [0.0; 3];
        for a in &mut self.actuators {
            a.reset();
        }
        self.brake_nm = 0.0;
        self.grade_rad = 0.0;
        self.k = 0;
        self.substepped = 0;
        self.rejected_inputs = 0;
        self.offset = [0.0; MAX_SPRINGS];
        self.refused_shifts = 0;
        if let Some(sw) = self.topo.switching.clone() {
            let mode = self.topo.mode;
            for c in Clutch::ALL {
                let cl = &mut self.clutches[c as usize];
                cl.locked = match c {
                    Clutch::Cl1 => mode != Mode::ChargeDepleting,
                    Clutch::Cl2 => mode != Mode::CsSeries,
                };
                cl.dir = 0.0;
                cl.cap_nm = if cl.locked { cl.max_nm } else { 0.0 };
                cl.cap_cmd = cl.cap_nm;
                cl.slip_energy_j = 0.0;
                cl.locks = 0;
            }
            self.set_gear_now(sw.initial_gear.clamp(1, self.n_gears) - 1);
            self.gear_cmd = self.gear;
            self.ice_running = mode != Mode::ChargeDepleting;
            self.ice_enabled = self.ice_running;
        }
    }

    /// Sets every node rolling with the vehicle at `speed_mps` with untwisted shafts (lashes
    /// centred), through the springs whose clutches are locked (an open clutch's far side stays
    /// at rest).
    pub fn set_initial_speed(&mut self, speed_mps: f64) {
        let n = self.n;
        let mut w = [f64::NAN; MAX_NODES];
        w[self.body] = speed_mps / self.radius;
        // Propagate through the springs: w_a = i w_b at zero twist rate.
        for _ in 0..n {
            for (i, s) in self.springs[..self.n_springs].iter().enumerate() {
                if self.slipping_torque(i).is_some() {
                    continue;
                }
                if w[s.b].is_finite() && !w[s.a].is_finite() {
                    w[s.a] = w[s.b] / s.inv_ratio;
                } else if w[s.a].is_finite() && !w[s.b].is_finite() {
                    w[s.b] = w[s.a] * s.inv_ratio;
                }
            }
        }
        for i in 0..n {
            self.x[n + i] = if w[i].is_finite() { w[i] } else { 0.0 };
        }
    }

    /// Sets every node rolling with the vehicle at `speed_mps` (as [`Plant::set_initial_speed`])
    /// with each shaft twisted to carry what the machine torques `torques` put through it while
    /// the driveline accelerates as one body, each lash closed on the side its torque pushes,
    /// and the actuators settled at `torques`: the quasi-static state of a loaded driveline, for
    /// a copy of the plant to take up where a vehicle is (`controller::follow` after a gap).
    /// Each node's share of the common acceleration (its inertia) is taken out of the torque it
    /// passes on (friction, the road loads and the brake included).
    pub fn set_loaded(&mut self, speed_mps: f64, torques: &MachineTorques) {
        self.set_initial_speed(speed_mps);
        let n = self.n;
        let req = torques.to_array();
        let mut source = [0.0; MAX_NODES];
        for (s, node) in self.source_node.iter().enumerate() {
            if let Some(node) = node {
                let t = if req[s].is_finite() { req[s] } else { 0.0 };
                source[*node] += t;
                self.actuators[s].settle(t);
                self.applied[s] = t;
            }
        }
        // The body's angular acceleration when everything turns as one: each node at rho times
        // the body's speed (through the locked springs' ratios).
        let ns = self.n_springs;
        let mut rho = [f64::NAN; MAX_NODES];
        rho[self.body] = 1.0;
        for _ in 0..n {
            for sp in &self.springs[..ns] {
                if rho[sp.b].is_finite() && !rho[sp.a].is_finite() {
                    rho[sp.a] = rho[sp.b] / sp.inv_ratio;
                }
            }
        }
        // Each node's friction at its speed, with the sources.
        for i in 0..n {
            let w = self.x[n + i];
            source[i] -= self.viscous[i] * w + self.coulomb[i] * sat_sign(w, self.coulomb_eps[i]);
        }
        let (mut inertia, mut drive) = (0.0, 0.0);
        for i in 0..n {
            if rho[i].is_finite() {
                inertia += self.inertia[i] * rho[i] * rho[i];
                drive += source[i] * rho[i];
            }
        }
        // (Drag, rolling resistance and grade, as a torque on the body: negative going forward.)
        drive += self.road.body_torque_nm(
            speed_mps.max(0.0),
            self.radius,
            self.brake_nm,
            self.grade_rad,
        );
        let alpha = if inertia > 0.0 { drive / inertia } else { 0.0 };
        for i in 0..n {
            if rho[i].is_finite() {
                source[i] -= self.inertia[i] * rho[i] * alpha;
            }
        }
        // Torque each spring carries (b side): what its a node's sources and upstream springs
        // bring, less what accelerating the node takes, through its ratio; a tree, so
        // depth-many sweeps settle it.
        let mut torque = [0.0; MAX_SPRINGS];
        for _ in 0..ns {
            for i in 0..ns {
                let a = self.springs[i].a;
                let upstream: f64 = (0..ns)
                    .filter(|&j| self.springs[j].b == a)
                    .map(|j| torque[j])
                    .sum();
                torque[i] = (source[a] + upstream) / self.springs[i].inv_ratio;
            }
        }
        // Angles from the body out: x_a = (x_b + twist + offset) / inv_ratio.
        let mut known = [false; MAX_NODES];
        known[self.body] = true;
        for _ in 0..n {
            for (i, sp) in self.springs[..ns].iter().enumerate() {
                if known[sp.b] && !known[sp.a] {
                    let t = torque[i];
                    let twist = if sp.c > 0.0 { t / sp.c } else { 0.0 }
                        + if t != 0.0 { sp.alpha * t.signum() } else { 0.0 };
                    self.x[sp.a] = (self.x[sp.b] + twist + self.offset[i]) / sp.inv_ratio;
                    known[sp.a] = true;
                }
            }
        }
    }

    /// Replaces the state (angles then speeds). Panics if `x.len() != 2 n`.
    pub fn set_state(&mut self, x: &[f64]) {
        self.x[..2 * self.n].copy_from_slice(x);
    }

    fn clean(&mut self, v: f64) -> f64 {
        if v.is_finite() {
            v
        } else {
            self.rejected_inputs += 1;
            0.0
        }
    }

    // --- clutches, gears and the engine (a plant built from Topology::switchable) -----------

    /// Whether this plant's mode and gear can change (built from [`Topology::switchable`]).
    pub fn is_switchable(&self) -> bool {
        self.n_clutches > 0
    }

    /// The mode its clutches make now: both locked cs-parallel, Cl1 open charge depleting, Cl2
    /// open cs-series (a fixed-mode plant: its mode).
    pub fn current_mode(&self) -> Mode {
        if self.n_clutches == 0 {
            return self.topo.mode;
        }
        match (self.clutches[0].locked, self.clutches[1].locked) {
            (_, false) => Mode::CsSeries,
            (false, true) => Mode::ChargeDepleting,
            (true, true) => Mode::CsParallel,
        }
    }

    /// Capacity of `clutch` from the next step on, Nm at its input shaft, clamped to
    /// `[0, max]`; 0 opens it. No effect on a fixed-mode plant. A non-finite value counts as a
    /// rejected input and opens it.
    pub fn set_clutch_capacity(&mut self, clutch: Clutch, capacity_nm: f64) {
        if self.n_clutches == 0 {
            return;
        }
        let v = self.clean(capacity_nm);
        let cl = &mut self.clutches[clutch as usize];
        cl.cap_cmd = v.clamp(0.0, cl.max_nm);
    }

    /// Engages `gear` (1-based) from the next step on: only while Cl2 is not locked (an AMT
    /// does not shift under load); a refused request is counted and says why.
    pub fn select_gear(&mut self, gear: usize) -> Result<(), ShiftError> {
        if self.n_clutches == 0 {
            return Err(ShiftError::NotSwitchable);
        }
        if gear == 0 || gear > self.n_gears {
            self.refused_shifts += 1;
            return Err(ShiftError::NoSuchGear(gear, self.n_gears));
        }
        if self.clutches[1].locked && gear - 1 != self.gear {
            self.refused_shifts += 1;
            return Err(ShiftError::Cl2Locked(gear));
        }
        self.gear_cmd = gear - 1;
        Ok(())
    }

    /// Enables the engine (it fires once turning above its firing speed) or stops it (it
    /// drags). A fixed-mode plant's engine always runs.
    pub fn set_engine_enabled(&mut self, on: bool) {
        if self.n_clutches > 0 {
            self.ice_enabled = on;
        }
    }

    /// Engaged gear, 1-based (a fixed-mode plant: the parameters' gear).
    pub fn gear(&self) -> usize {
        match &self.topo.switching {
            Some(_) => self.gear + 1,
            None => 0,
        }
    }

    /// The AMT's gears (a fixed-mode plant: 0).
    pub fn gears(&self) -> usize {
        match &self.topo.switching {
            Some(_) => self.n_gears,
            None => 0,
        }
    }

    /// Overall ratio AMT input to front wheels of the engaged gear.
    pub fn front_ratio(&self) -> f64 {
        match self.topo.axles.front {
            Some(a) => 1.0 / self.springs[a.half_shaft].inv_ratio,
            None => 0.0,
        }
    }

    /// Whether the engine runs (fires); a fixed-mode plant's always does.
    pub fn ice_running(&self) -> bool {
        self.ice_running
    }

    /// Whether `clutch` is locked (a fixed-mode plant: as its mode has it).
    pub fn clutch_locked(&self, clutch: Clutch) -> bool {
        match self.n_clutches {
            0 => match clutch {
                Clutch::Cl1 => self.topo.mode == Mode::CsParallel,
                Clutch::Cl2 => self.topo.mode != Mode::CsSeries,
            },
            _ => self.clutches[clutch as usize].locked,
        }
    }

    /// Slip speed of `clutch`, rad/s at its input shaft (input side minus output side); 0 when
    /// locked or on a fixed-mode plant.
    pub fn clutch_slip_rad_s(&self, clutch: Clutch) -> f64 {
        if self.n_clutches == 0 || self.clutches[clutch as usize].locked {
            return 0.0;
        }
        let sp = &self.springs[self.clutches[clutch as usize].spring];
        self.twist_rate(&self.x, self.clutches[clutch as usize].spring) / sp.inv_ratio
    }

    /// Torque `clutch` transmits now, Nm at its input shaft (from the input to the output side).
    pub fn clutch_torque_nm(&self, clutch: Clutch) -> f64 {
        if self.n_clutches == 0 {
            return 0.0;
        }
        let i = self.clutches[clutch as usize].spring;
        self.spring_torque(&self.x, i) * self.springs[i].inv_ratio
    }

    /// Capacity `clutch` had over the last step, Nm at its input shaft.
    pub fn clutch_capacity_nm(&self, clutch: Clutch) -> f64 {
        match self.n_clutches {
            0 => 0.0,
            _ => self.clutches[clutch as usize].cap_nm,
        }
    }

    /// Friction work `clutch` has turned into heat since the start, J.
    pub fn clutch_slip_energy_j(&self, clutch: Clutch) -> f64 {
        match self.n_clutches {
            0 => 0.0,
            _ => self.clutches[clutch as usize].slip_energy_j,
        }
    }

    /// How often `clutch` has locked up since the start.
    pub fn clutch_locks(&self, clutch: Clutch) -> u64 {
        match self.n_clutches {
            0 => 0,
            _ => self.clutches[clutch as usize].locks,
        }
    }

    /// Gear requests refused (Cl2 locked, no such gear).
    pub fn refused_shifts(&self) -> u64 {
        self.refused_shifts
    }

    fn set_gear_now(&mut self, g: usize) {
        self.gear = g;
        if let Some(sw) = &self.topo.switching {
            self.springs[sw.clutch_spring[1]].inv_ratio = self.gear_inv[g];
        }
    }

    /// The held inputs of the clutches, gear and engine for the step from `x`: capacities,
    /// a locked clutch whose torque its new capacity cannot hold breaks loose, a slipping one at
    /// zero slip locks.
    fn switching_inputs(&mut self, x: &[f64; MAX_STATES]) {
        if self.gear_cmd != self.gear && !self.clutches[1].locked {
            self.set_gear_now(self.gear_cmd);
        }
        if !self.ice_enabled {
            self.ice_running = false;
        }
        for j in 0..self.n_clutches {
            let cap = self.clutches[j].cap_cmd;
            self.clutches[j].cap_nm = cap;
            let i = self.clutches[j].spring;
            if self.clutches[j].locked {
                let t = self.spring_torque(x, i);
                if cap == 0.0 || t.abs() > cap / self.springs[i].inv_ratio {
                    let cl = &mut self.clutches[j];
                    cl.locked = false;
                    cl.dir = if t != 0.0 { t.signum() } else { 0.0 };
                }
            } else {
                let slip = self.twist_rate(x, i);
                if slip != 0.0 {
                    self.clutches[j].dir = slip.signum();
                } else if cap > 0.0 {
                    self.lock(x, j);
                }
            }
        }
    }

    /// Locks clutch `j` at state `x`: its spring's twist counts from here, preloaded with the
    /// friction torque it passed (the disc is massless), so the torque is continuous.
    fn lock(&mut self, x: &[f64; MAX_STATES], j: usize) {
        let i = self.clutches[j].spring;
        let t = self.clutches[j].cap_nm * self.clutches[j].dir / self.springs[i].inv_ratio;
        let sp = self.springs[i];
        let rate = self.twist_rate(x, i);
        let raw = x[sp.a] * sp.inv_ratio - x[sp.b];
        self.offset[i] = raw - (t - sp.d * rate) / sp.c - sp.alpha * self.clutches[j].dir;
        self.clutches[j].locked = true;
        self.clutches[j].locks += 1;
    }

    /// Whether a clutch changes state within a step from `x0` to `x1`: a slipping one's slip
    /// passes zero, a locked one's torque exceeds its capacity.
    fn clutch_event(&self, x1: &[f64]) -> bool {
        self.clutches[..self.n_clutches].iter().any(|c| {
            if c.locked {
                self.spring_torque(x1, c.spring).abs() > c.cap_nm / self.springs[c.spring].inv_ratio
            } else {
                c.cap_nm > 0.0 && self.twist_rate(x1, c.spring) * c.dir <= 0.0
            }
        })
    }

    /// After a (sub)step of `h` from `x0` to `x`: slip work, then lock-up and break-loose.
    fn clutch_after(&mut self, x0: &[f64; MAX_STATES], x: &[f64; MAX_STATES], h: f64) {
        for j in 0..self.n_clutches {
            let i = self.clutches[j].spring;
            if self.clutches[j].locked {
                let t = self.spring_torque(x, i);
                if t.abs() > self.clutches[j].cap_nm / self.springs[i].inv_ratio {
                    self.clutches[j].locked = false;
                    self.clutches[j].dir = t.signum();
                }
                continue;
            }
            let (s0, s1) = (self.twist_rate(x0, i), self.twist_rate(x, i));
            let c = self.clutches[j];
            // Friction torque (b side) times the slip rate (b side), trapezoidal over the step.
            let t = c.cap_nm * c.dir / self.springs[i].inv_ratio;
            self.clutches[j].slip_energy_j += t * 0.5 * (s0 + s1) * h;
            if c.cap_nm > 0.0 && c.dir != 0.0 && s1 * c.dir <= 0.0 {
                self.lock(x, j);
            } else if s1 != 0.0 && (c.cap_nm == 0.0 || c.dir == 0.0) {
                self.clutches[j].dir = s1.signum();
            }
        }
    }

    /// The ICE's torque over the step when it does not run: its motoring friction, against
    /// its motion.
    fn engine_inputs(&mut self, x: &[f64; MAX_STATES]) {
        if self.n_clutches == 0 || self.ice_running {
            return;
        }
        if let Some(node) = self.source_node[0] {
            self.applied[0] = -self.ice_drag_nm * sat_sign(x[self.n + node], 1.0);
            // An engine that does not fire has no torque in its manifold or its delay.
            self.actuators[0].reset();
        }
    }

    /// The torques the plant would apply for `input` now (each request within its machine's
    /// limit at the machine's current speed), without stepping: the last trace row's.
    pub fn limited_torques(&self, input: &PlantInput) -> MachineTorques {
        let topo = self.topology();
        let n = topo.n();
        let speeds = topo
            .source_nodes()
            .map(|_, node| node.map_or(0.0, |i| self.x[n + i]));
        let mut t = topo.limited(input.torque_request, &speeds);
        if !self.ideal_actuators {
            // What each actuator would give over the next step (a copy stepped).
            let mut a = t.to_array();
            for s in 0..3 {
                if let Some(node) = self.source_node[s] {
                    let mut act = self.actuators[s].clone();
                    a[s] = self.limits[s].apply(act.step(a[s]), self.x[n + node]);
                }
            }
            t = MachineTorques::from_array(a);
        }
        if let (false, Some(node)) = (self.ice_running, self.source_node[0]) {
            t.ice_nm = -self.ice_drag_nm * sat_sign(self.x[n + node], 1.0);
        }
        t
    }

    /// Each machine's admissible torque interval now, Nm at its shaft (at its
    /// current speed; `(0, 0)` for a source not connected in the mode).
    pub fn torque_bounds(&self) -> PerSource<(f64, f64)> {
        PerSource::from_fn(|s| match self.source_node[s as usize] {
            Some(node) => self.limits[s as usize].bounds(self.x[self.n + node]),
            None => (0.0, 0.0),
        })
    }

    /// Advances one step of `dt` with `input` held constant. Machine torques are clamped to
    /// their limits at the speed at the start of the step; non-finite inputs count as rejected
    /// and are replaced by zero. Returns the torques applied.
    pub fn step(&mut self, input: &PlantInput) -> MachineTorques {
        let req = input.torque_request.to_array();
        for s in 0..3 {
            let t = self.clean(req[s]);
            self.applied[s] = match self.source_node[s] {
                Some(node) => {
                    let w = self.x[self.n + node];
                    let t = self.limits[s].apply(t, w);
                    if self.ideal_actuators {
                        t
                    } else {
                        // The limit applies to what the machine can do now, so to the
                        // actuator's output as well as to what it is asked.
                        self.limits[s].apply(self.actuators[s].step(t), w)
                    }
                }
                None => 0.0,
            };
        }
        self.brake_nm = self.clean(input.brake_torque_nm).max(0.0);
        self.grade_rad = self.clean(input.grade_rad);

        let x0 = self.x;
        if self.n_clutches > 0 {
            self.switching_inputs(&x0);
            self.engine_inputs(&x0);
        }
        let mut f = [0.0; MAX_NODES];
        self.held_torques(&x0, true, &mut f);
        let cfg0 = self.contact(&x0);
        let mut x1 = [0.0; MAX_STATES];
        apply(
            &self.full[self.config_index(&cfg0)],
            self.n,
            &x0,
            &f,
            &mut x1,
        );
        if contact_eq(&cfg0, &self.contact(&x1))
            && !self.may_cross(&x0, &x1)
            && !self.clutch_event(&x1)
        {
            if self.n_clutches > 0 {
                self.clutch_after(&x0, &x1, self.dt);
            }
            self.x = x1;
        } else {
            self.substepped += 1;
            let h = self.dt / SUBSTEPS as f64;
            let mut x = x0;
            for _ in 0..SUBSTEPS {
                self.held_torques(&x, true, &mut f);
                let cfg = self.contact(&x);
                apply(&self.sub[self.config_index(&cfg)], self.n, &x, &f, &mut x1);
                if self.n_clutches > 0 {
                    self.clutch_after(&x, &x1, h);
                }
                x = x1;
            }
            self.x = x;
        }
        if self.road.stick {
            self.stick_after_step(&x0);
        }
        if let (true, Some(node)) = (
            self.n_clutches > 0 && self.ice_enabled && !self.ice_running,
            self.source_node[0],
        ) {
            self.ice_running = self.x[self.n + node] >= self.ice_firing_rad_s;
        }
        self.k += 1;
        MachineTorques::from_array(self.applied)
    }

    /// The measurement at the current step (see [`Sample`]).
    pub fn measure(&self) -> Sample {
        let n = self.n;
        let mut xdot = [0.0; MAX_STATES];
        self.derivatives(&self.x, &mut xdot);
        let mut speeds = [0.0; 3];
        for (s, node) in self.source_node.iter().enumerate() {
            if let Some(node) = node {
                speeds[s] = self.x[n + node];
            }
        }
        let mut twist = [0.0; MAX_SPRINGS];
        for (s, sp) in self.springs[..self.n_springs].iter().enumerate() {
            twist[s] = match self.slipping_torque(s) {
                // A slipping clutch's spring carries its friction torque (massless disc).
                Some(t) => t / sp.c + sp.alpha * t.signum(),
                None => self.deflection(&self.x, s),
            };
        }
        Sample {
            k: self.k,
            accel_mps2: xdot[n + self.body] * self.radius,
            speed_mps: self.x[n + self.body] * self.radius,
            applied: MachineTorques::from_array(self.applied),
            machine_speed_rad_s: speeds,
            wheel_speed_rad_s: self.wheel_node.map(|w| self.x[n + w]),
            twist_rad: twist,
        }
    }

    /// Deflection of spring `i` at state `x`, rad (b side): its twist from its origin.
    #[inline]
    fn deflection(&self, x: &[f64], i: usize) -> f64 {
        let sp = &self.springs[i];
        x[sp.a] * sp.inv_ratio - x[sp.b] - self.offset[i]
    }

    /// Twist rate of spring `i`, rad/s (b side); for a clutch's spring, its slip speed.
    #[inline]
    fn twist_rate(&self, x: &[f64], i: usize) -> f64 {
        let sp = &self.springs[i];
        x[self.n + sp.a] * sp.inv_ratio - x[self.n + sp.b]
    }

    /// The friction torque (b side) spring `i`'s clutch passes while it slips; `None` while the
    /// spring acts (no clutch, or locked).
    #[inline]
    fn slipping_torque(&self, i: usize) -> Option<f64> {
        let c = self.clutch_of[i];
        if c == NO_CLUTCH {
            return None;
        }
        let cl = &self.clutches[c as usize];
        if cl.locked {
            None
        } else {
            Some(cl.cap_nm * cl.dir / self.springs[i].inv_ratio)
        }
    }

    /// Torque spring `i` carries at state `x` (b side): spring and damper beyond the lash, or a
    /// slipping clutch's friction.
    #[inline]
    fn spring_torque(&self, x: &[f64], i: usize) -> f64 {
        if let Some(t) = self.slipping_torque(i) {
            return t;
        }
        let s = &self.springs[i];
        let tw = self.deflection(x, i);
        let rate = self.twist_rate(x, i);
        if s.alpha > 0.0 {
            match lash_state(tw, rate, s) {
                0 => 0.0,
                _ => s.c * (tw - s.alpha * tw.signum()) + s.d * rate,
            }
        } else {
            s.c * tw + s.d * rate
        }
    }

    /// The continuous nonlinear model `x' = f(x, u)` (eqs. 1-7 with backlash, friction and road
    /// loads) at state `x` with the currently held input. `x` and `xdot` hold `2 n` values.
    pub fn derivatives(&self, x: &[f64], xdot: &mut [f64]) {
        let n = self.n;
        let mut tau = [0.0; MAX_NODES];
        self.held_torques(x, false, &mut tau);
        for i in 0..n {
            tau[i] -= self.viscous[i] * x[n + i];
        }
        for (i, s) in self.springs[..self.n_springs].iter().enumerate() {
            let t = self.spring_torque(x, i);
            tau[s.b] += t;
            tau[s.a] -= t * s.inv_ratio;
        }
        for i in 0..n {
            xdot[i] = x[n + i];
            xdot[n + i] = tau[i] / self.inertia[i];
        }
    }

    /// Generalised torques other than the linear spring, damper and viscous terms: machines,
    /// Coulomb friction, road loads and brakes, and (with `offsets`, the terms the transition
    /// matrices do not have) the backlash offsets `-c alpha sign(x)` of the lashes in contact,
    /// the twist origins of locked clutches' springs and slipping clutches' friction.
    fn held_torques(&self, x: &[f64], offsets: bool, f: &mut [f64; MAX_NODES]) {
        let n = self.n;
        for i in 0..n {
            f[i] = -self.coulomb[i] * sat_sign(x[n + i], self.coulomb_eps[i]);
        }
        for (s, node) in self.source_node.iter().enumerate() {
            if let Some(node) = node {
                f[*node] += self.applied[s];
            }
        }
        let v = x[n + self.body] * self.radius;
        f[self.body] += if self.road.stick {
            self.stick_road_torque_nm(x)
        } else {
            self.road
                .body_torque_nm(v, self.radius, self.brake_nm, self.grade_rad)
        };
        if offsets {
            for &s in &self.backlash[..self.n_backlash] {
                if self.slipping_torque(s).is_some() {
                    continue;
                }
                let sp = &self.springs[s];
                let tw = self.deflection(x, s);
                let rate = self.twist_rate(x, s);
                if lash_state(tw, rate, sp) != 0 {
                    let off = -sp.c * sp.alpha * tw.signum();
                    f[sp.b] += off;
                    f[sp.a] -= off * sp.inv_ratio;
                }
            }
            for c in &self.clutches[..self.n_clutches] {
                let sp = &self.springs[c.spring];
                let t = match self.slipping_torque(c.spring) {
                    Some(t) => t,
                    // Locked: the twist origin, while the spring acts (its lash closed).
                    None if sp.alpha > 0.0
                        && lash_state(
                            self.deflection(x, c.spring),
                            self.twist_rate(x, c.spring),
                            sp,
                        ) == 0 =>
                    {
                        0.0
                    }
                    None => -sp.c * self.offset[c.spring],
                };
                f[sp.b] += t;
                f[sp.a] -= t * sp.inv_ratio;
            }
        }
    }

    /// The torque on the body from everything but rolling resistance and brakes: its springs
    /// (the tyres), its own losses, drag and grade, Nm. What the friction must hold at rest.
    fn body_drive_nm(&self, x: &[f64]) -> f64 {
        let (n, b) = (self.n, self.body);
        let mut t = -self.viscous[b] * x[n + b]
            - self.coulomb[b] * sat_sign(x[n + b], self.coulomb_eps[b])
            + self
                .road
                .loads_nm(x[n + b] * self.radius, self.radius, self.grade_rad);
        for (s, node) in self.source_node.iter().enumerate() {
            if *node == Some(b) {
                t += self.applied[s];
            }
        }
        for (i, s) in self.springs[..self.n_springs].iter().enumerate() {
            if s.a != b && s.b != b {
                continue;
            }
            let ts = self.spring_torque(x, i);
            if s.b == b {
                t += ts;
            }
            if s.a == b {
                t -= ts * s.inv_ratio;
            }
        }
        t
    }

    /// Road torque on the body with stick ([`crate::params::Standstill::Stick`]): moving,
    /// Coulomb friction against the motion; at rest, static friction up to its capacity.
    fn stick_road_torque_nm(&self, x: &[f64]) -> f64 {
        let v = x[self.n + self.body] * self.radius;
        let cap = self
            .road
            .friction_capacity_nm(self.radius, self.brake_nm, self.grade_rad);
        let loads = self.road.loads_nm(v, self.radius, self.grade_rad);
        let friction = if v > 0.0 {
            -cap
        } else if v < 0.0 {
            cap
        } else {
            -self.body_drive_nm(x).clamp(-cap, cap)
        };
        loads + friction
    }

    /// After a step with stick: a body at rest that the friction holds stays exactly where it
    /// was; a body whose speed passed through zero in the step stops there if the friction
    /// holds it (else it reverses, as the drive exceeds the capacity).
    fn stick_after_step(&mut self, x0: &[f64; MAX_STATES]) {
        let (n, b) = (self.n, self.body);
        let (v0, v1) = (x0[n + b], self.x[n + b]);
        let crossed = v0 != 0.0 && v1 != 0.0 && v0.signum() != v1.signum();
        if v0 != 0.0 && !crossed {
            return;
        }
        let mut at_rest = self.x;
        at_rest[n + b] = 0.0;
        let cap = self
            .road
            .friction_capacity_nm(self.radius, self.brake_nm, self.grade_rad);
        let holds = |p: &Plant, x: &[f64]| p.body_drive_nm(x).abs() <= cap;
        // Held at both ends of the step (the drive at its start may not be the drive the
        // machines have wound up by its end).
        let held_from_rest = v0 == 0.0 && holds(self, x0) && holds(self, &at_rest);
        if held_from_rest || (crossed && holds(self, &at_rest)) {
            self.x[n + b] = 0.0;
            if v0 == 0.0 {
                self.x[b] = x0[b];
            }
        }
    }

    /// Contact state of each lash: -1 (coast side), 0 (in the gap or behind a slipping
    /// clutch), +1 (drive side).
    fn contact(&self, x: &[f64]) -> [i8; MAX_BACKLASH] {
        let mut c = [0i8; MAX_BACKLASH];
        for (j, &s) in self.backlash[..self.n_backlash].iter().enumerate() {
            if self.slipping_torque(s).is_some() {
                continue;
            }
            c[j] = lash_state(
                self.deflection(x, s),
                self.twist_rate(x, s),
                &self.springs[s],
            );
        }
        c
    }

    /// The transition of these lash states with the clutches and gear as they are.
    #[inline]
    fn config_index(&self, c: &[i8; MAX_BACKLASH]) -> usize {
        let mut idx = config_index(c);
        for (j, cl) in self.clutches[..self.n_clutches].iter().enumerate() {
            if cl.locked {
                idx |= 1 << (self.n_backlash + j);
            }
        }
        idx | self.gear << (self.n_backlash + self.n_clutches)
    }

    /// Whether a lash may have changed state inside the step although its end states agree: the
    /// linear twist predictors from both ends of the step cross a boundary.
    fn may_cross(&self, x0: &[f64], x1: &[f64]) -> bool {
        self.backlash[..self.n_backlash].iter().any(|&s| {
            if self.slipping_torque(s).is_some() {
                return false;
            }
            let alpha = self.springs[s].alpha;
            let (t0, t1) = (self.deflection(x0, s), self.deflection(x1, s));
            let (r0, r1) = (self.twist_rate(x0, s), self.twist_rate(x1, s));
            gap_side(t0 + r0 * self.dt, alpha) != gap_side(t0, alpha)
                || gap_side(t1 - r1 * self.dt, alpha) != gap_side(t1, alpha)
        })
    }
}

/// Contact state of a lash: +1 drive side, -1 coast side, 0 open. A contact transmits no
/// tension: beyond the gap but with `c (x - alpha sign x) + d x'` of the opposite sign (the damper
/// pulling while the flanks separate), the lash counts as open.
#[inline]
fn lash_state(twist: f64, rate: f64, s: &SpringK) -> i8 {
    if twist >= s.alpha {
        if s.pulls || s.c * (twist - s.alpha) + s.d * rate > 0.0 {
            1
        } else {
            0
        }
    } else if twist <= -s.alpha {
        if s.pulls || s.c * (twist + s.alpha) + s.d * rate < 0.0 {
            -1
        } else {
            0
        }
    } else {
        0
    }
}

/// Which side of the gap boundaries a twist lies on (for the crossing predictor).
#[inline]
fn gap_side(twist: f64, alpha: f64) -> i8 {
    if twist >= alpha {
        1
    } else if twist <= -alpha {
        -1
    } else {
        0
    }
}

#[inline]
fn config_index(c: &[i8; MAX_BACKLASH]) -> usize {
    let mut idx = 0;
    for (j, s) in c.iter().enumerate() {
        if *s != 0 {
            idx |= 1 << j;
        }
    }
    idx
}

#[inline]
fn contact_eq(a: &[i8; MAX_BACKLASH], b: &[i8; MAX_BACKLASH]) -> bool {
    a == b
}

/// `out = Phi x + Gamma f` over the active `2n` states.
#[inline]
fn apply(
    t: &Transition,
    n: usize,
    x: &[f64; MAX_STATES],
    f: &[f64; MAX_NODES],
    out: &mut [f64; MAX_STATES],
) {
    let ns = 2 * n;
    for r in 0..ns {
        let phi = &t.phi[r];
        let gam = &t.gamma[r];
        let mut acc = 0.0;
        for c in 0..ns {
            acc += phi[c] * x[c];
        }
        for j in 0..n {
            acc += gam[j] * f[j];
        }
        out[r] = acc;
    }
}

/// Exact ZOH transition of `x' = A x + E f` over `h` for the springs in `mask`.
fn transition(topo: &Topology, mask: u32, h: f64) -> Result<Transition, ModelError> {
    let n = topo.n();
    let a = topo.a_matrix(mask);
    let e = topo.e_matrix();
    let m = 3 * n;
    let mut aug = nalgebra::DMatrix::<f64>::zeros(m, m);
    aug.view_mut((0, 0), (2 * n, 2 * n)).copy_from(&(a * h));
    aug.view_mut((0, 2 * n), (2 * n, n)).copy_from(&(e * h));
    let ex = aug.exp();
    let mut t = Transition {
        phi: [[0.0; MAX_STATES]; MAX_STATES],
        gamma: [[0.0; MAX_NODES]; MAX_STATES],
    };
    for r in 0..2 * n {
        for c in 0..2 * n {
            t.phi[r][c] = ex[(r, c)];
        }
        for j in 0..n {
            t.gamma[r][j] = ex[(r, 2 * n + j)];
        }
    }
    if ex.iter().all(|v| v.is_finite()) {
        Ok(t)
    } else {
        Err(ModelError::Discretisation(h))
    }
}

/// A fixed-step plant the bench's engine can drive: its own [`Plant`], or an imported model (a
/// plant FMU). `step` and `measure` must not allocate, lock or read a clock.
pub trait PlantModel: Send {
    /// The bench's structure of the vehicle (the uncontrolled split, the torque limits).
    fn topology(&self) -> &Topology;
    /// Whether the model reports its springs' twists ([`Sample::twist_rad`], trace columns).
    fn reports_twists(&self) -> bool {
        true
    }
    /// Sets every node rolling with the vehicle at `speed_mps` (before the first step).
    fn set_initial_speed(&mut self, speed_mps: f64);
    /// The measurement at the current step.
    fn measure(&self) -> Sample;
    /// One step with `input` held (`grade_pct` is `input.grade_rad` as the scenario gave it, for
    /// a model whose input is in %); the torques applied.
    fn step(&mut self, input: &PlantInput, grade_pct: f64) -> MachineTorques;
    /// The torques it would apply for `input` now, without stepping.
    fn limited_torques(&self, input: &PlantInput) -> MachineTorques;
    /// Each machine's admissible torque interval now.
    fn torque_bounds(&self) -> PerSource<(f64, f64)>;
    /// Steps that took a sub-stepped path.
    fn substepped_steps(&self) -> u64 {
        0
    }
    /// Why the model cannot go on (an FMU's failed call): the run ends with it.
    fn failure(&self) -> Option<&str> {
        None
    }
    /// The bench's plant with clutches and gears ([`Topology::switchable`]), for the
    /// vehicle's control unit ([`crate::Tcu`]) to act on; `None` for any other model.
    fn switchable_mut(&mut self) -> Option<&mut Plant> {
        None
    }
    /// The mode and gear a switchable plant is in now; `None` for a fixed-mode model.
    fn driveline(&self) -> Option<crate::Driveline> {
        None
    }
}

impl PlantModel for Plant {
    fn topology(&self) -> &Topology {
        Plant::topology(self)
    }
    fn set_initial_speed(&mut self, speed_mps: f64) {
        Plant::set_initial_speed(self, speed_mps)
    }
    fn measure(&self) -> Sample {
        Plant::measure(self)
    }
    fn step(&mut self, input: &PlantInput, _grade_pct: f64) -> MachineTorques {
        Plant::step(self, input)
    }
    fn limited_torques(&self, input: &PlantInput) -> MachineTorques {
        Plant::limited_torques(self, input)
    }
    fn torque_bounds(&self) -> PerSource<(f64, f64)> {
        Plant::torque_bounds(self)
    }
    fn substepped_steps(&self) -> u64 {
        Plant::substepped_steps(self)
    }
    fn switchable_mut(&mut self) -> Option<&mut Plant> {
        self.is_switchable().then_some(self)
    }
    fn driveline(&self) -> Option<crate::Driveline> {
        self.is_switchable().then(|| crate::Driveline {
            mode: self.current_mode(),
            gear: self.gear(),
        })
    }
}
