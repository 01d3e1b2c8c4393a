//! The driveline as inertias joined by geared spring-dampers (paper §3.2.2-3.2.4, eqs. 1-7).
//!
//! Each operating mode is a [`Topology`]: nodes (rotating inertias in their own physical
//! coordinates, so a machine node turns at the machine's speed) and springs between them. A spring
//! from node `a` to node `b` with ratio `i` has the twist `x = phi_a / i - phi_b` (b side) and
//! carries the torque `T = c x + d x'` (eq. 1, eq. 4 with `phi* = phi i`); it acts with `+T` on `b`
//! and with `-T / i` on `a` (eqs. 2-4). Half-shafts carry the per-axle lumped backlash as a dead zone
//! of half-width `alpha` (Lagerberg & Egardt 2007): `T = 0` while `|x| < alpha`, otherwise
//! `T = c (x - alpha sign x) + d x'`, except that a contact transmits no tension: while that
//! expression has the opposite sign of `x` (the damper would pull the separating flanks together)
//! the lash is open and `T = 0`. This keeps the torque continuous when the flanks separate, where a
//! plain dead zone with damping jumps and can chatter at the boundary. The vehicle body is a node of inertia `m r^2`; road loads and
//! brakes act on it (eqs. 5-7).
//!
//! Symbol table (paper symbol, field, unit):
//!
//! | symbol | field | unit |
//! |---|---|---|
//! | J_k | [`Node::inertia_kgm2`] | kg m^2 |
//! | c_k | [`Spring::stiffness_nm_per_rad`] (b side) | Nm/rad |
//! | d_k | [`Spring::damping_nm_s_per_rad`] (b side) | Nm s/rad |
//! | i_k | [`Spring::ratio`] | - |
//! | phi_k, phi_k' | state `x[k]`, `x[n + k]` | rad, rad/s |
//! | r_dyn | [`Topology::tyre_radius_m`] | m |
//! | m_veh | `m_veh = J_body / r_dyn^2` | kg |
//! | T_b | [`crate::PlantInput::brake_torque_nm`] | Nm at the wheels |
//! | theta | [`crate::PlantInput::grade_rad`] | rad |
//!
//! Node layout per mode (Figs. 4-6, with the FEM shaft of Table 1 kept; the AMT and REM shafts are
//! lumped as in §3.2.3):
//!
//! ```text
//! cs-parallel (7):  ICE =clutch shaft= AMT input =FEM shaft/belt= FEM
//!                   AMT input =front half-shafts, lash= front wheels =front tyres= BODY
//!                   REM =rear half-shafts, lash= rear wheels =rear tyres= BODY
//! cd (6):           as cs-parallel with the ICE declutched (Cl1 open)
//! cs-series (3):    REM, rear wheels, BODY (front powertrain declutched at Cl2; the free-rolling
//!                   front wheels are lumped into the body)
//! ```

use nalgebra::DMatrix;

use crate::mode::Mode;
use crate::params::{GRAVITY_MPS2, Params};

/// Most nodes of any mode.
pub const MAX_NODES: usize = 7;
/// Most states (angles and speeds) of any mode.
pub const MAX_STATES: usize = 2 * MAX_NODES;
/// Most springs of any mode.
pub const MAX_SPRINGS: usize = 6;
/// Most springs with backlash (one per axle).
pub const MAX_BACKLASH: usize = 2;

/// The three torque sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Source {
    /// Internal combustion engine.
    Ice = 0,
    /// Front electric machine.
    Fem = 1,
    /// Rear electric machine.
    Rem = 2,
}

impl Source {
    /// All sources, in the order of [`MachineTorques`].
    pub const ALL: [Source; 3] = [Source::Ice, Source::Fem, Source::Rem];
    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Source::Ice => "ice",
            Source::Fem => "fem",
            Source::Rem => "rem",
        }
    }
}

/// One torque per source (ICE, FEM, REM), Nm at the machine shaft.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct MachineTorques {
    /// ICE torque, Nm.
    pub ice_nm: f64,
    /// FEM torque, Nm.
    pub fem_nm: f64,
    /// REM torque, Nm.
    pub rem_nm: f64,
}

impl MachineTorques {
    /// As an array in [`Source::ALL`] order.
    pub fn to_array(self) -> [f64; 3] {
        [self.ice_nm, self.fem_nm, self.rem_nm]
    }
    /// From an array in [`Source::ALL`] order.
    pub fn from_array(a: [f64; 3]) -> Self {
        MachineTorques {
            ice_nm: a[0],
            fem_nm: a[1],
            rem_nm: a[2],
        }
    }
}

/// A rotating inertia.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Node {
    /// Name used in traces and exports.
    pub name: &'static str,
    /// kg m^2.
    pub inertia_kgm2: f64,
    /// Viscous friction to ground, Nm s/rad.
    pub viscous_nm_s_per_rad: f64,
    /// Coulomb friction to ground, Nm; regularised linearly below `coulomb_speed_rad_s`.
    pub coulomb_nm: f64,
    /// Speed below which Coulomb friction fades in linearly, rad/s.
    pub coulomb_speed_rad_s: f64,
}

/// A geared spring-damper between two nodes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Spring {
    /// Name used in traces (`twist_<name>_rad`).
    pub name: &'static str,
    /// Input-side node (turns `ratio` times faster than `b`).
    pub a: usize,
    /// Output-side node.
    pub b: usize,
    /// Speed ratio a/b.
    pub ratio: f64,
    /// Nm/rad, referred to the b side.
    pub stiffness_nm_per_rad: f64,
    /// Nm s/rad, referred to the b side.
    pub damping_nm_s_per_rad: f64,
    /// Half-width of the dead zone, rad (0: no backlash).
    pub backlash_half_rad: f64,
}

/// Torque limits of one source.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Limit {
    /// Electric machine: |T| <= min(T_peak, P / |w|), fading to zero in the last 2 % below w_max.
    Electric {
        /// Nm.
        peak_torque_nm: f64,
        /// W.
        peak_power_w: f64,
        /// rad/s.
        max_speed_rad_s: f64,
    },
    /// Engine: -T_drag <= T <= map(|w|), linear interpolation, clamped at the map ends.
    Engine {
        /// rad/s.
        map_speed_rad_s: Vec<f64>,
        /// Nm.
        map_max_torque_nm: Vec<f64>,
        /// Nm, positive.
        max_drag_torque_nm: f64,
    },
}

impl Limit {
    /// The admissible torque interval `(min, max)` at speed `w` (rad/s).
    pub fn bounds(&self, w: f64) -> (f64, f64) {
        let w = w.abs();
        match self {
            Limit::Electric {
                peak_torque_nm,
                peak_power_w,
                max_speed_rad_s,
            } => {
                let mut t = if w > 0.0 {
                    peak_torque_nm.min(peak_power_w / w)
                } else {
                    *peak_torque_nm
                };
                let fade_start = 0.98 * max_speed_rad_s;
                if w >= *max_speed_rad_s {
                    t = 0.0;
                } else if w > fade_start {
                    t *= (max_speed_rad_s - w) / (max_speed_rad_s - fade_start);
                }
                (-t, t)
            }
            Limit::Engine {
                map_speed_rad_s,
                map_max_torque_nm,
                max_drag_torque_nm,
            } => (
                -max_drag_torque_nm,
                interp_clamped(map_speed_rad_s, map_max_torque_nm, w),
            ),
        }
    }

    /// Clamps `t` (Nm) into the admissible interval at speed `w`.
    pub fn apply(&self, t: f64, w: f64) -> f64 {
        let (lo, hi) = self.bounds(w);
        t.clamp(lo, hi)
    }
}

/// Piecewise-linear interpolation of `ys` over increasing `xs`, constant beyond the ends: the
/// workspace's one linear interpolation (engine maps, pedal maps, traces on another time axis).
pub fn interp_clamped(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let n = xs.len();
    if x <= xs[0] {
        return ys[0];
    }
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    // The first breakpoint at or above x (at a breakpoint, the segment that ends there).
    let j = xs.partition_point(|&v| v < x);
    let f = (x - xs[j - 1]) / (xs[j] - xs[j - 1]);
    ys[j - 1] + f * (ys[j] - ys[j - 1])
}

/// Regularised sign: x / eps clamped to [-1, 1]. Continuous, so the reference solver and the fixed
/// step integrator see the same model at standstill.
#[inline]
pub fn sat_sign(x: f64, eps: f64) -> f64 {
    (x / eps).clamp(-1.0, 1.0)
}

/// Road-load constants of the body node.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RoadLoad {
    /// kg.
    pub mass_kg: f64,
    /// 0.5 rho c_d A, N s^2/m^2.
    pub drag_n_s2_per_m2: f64,
    /// Rolling resistance coefficient.
    pub rolling_coefficient: f64,
    /// m/s, regularisation of sign(v).
    pub standstill_speed_mps: f64,
}

impl RoadLoad {
    /// Torque on the body node (at the wheels, Nm): drag, rolling resistance, grade and brakes
    /// (eqs. 6-7), at speed `v` (m/s).
    #[inline]
    pub fn body_torque_nm(&self, v: f64, r: f64, brake_nm: f64, grade_rad: f64) -> f64 {
        let s = sat_sign(v, self.standstill_speed_mps);
        let (sin_g, cos_g) = grade_rad.sin_cos();
        let f_drag = self.drag_n_s2_per_m2 * v * v.abs();
        let f_roll = self.rolling_coefficient * self.mass_kg * GRAVITY_MPS2 * cos_g * s;
        let f_grade = self.mass_kg * GRAVITY_MPS2 * sin_g;
        -(f_drag + f_roll + f_grade) * r - brake_nm.max(0.0) * s
    }
}

/// One operating mode's structure and parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Topology {
    /// Operating mode.
    pub mode: Mode,
    /// Inertias; node `i` has states `x[i]` (angle) and `x[n + i]` (speed).
    pub nodes: Vec<Node>,
    /// Spring-dampers.
    pub springs: Vec<Spring>,
    /// Index of the body node.
    pub body: usize,
    /// Node of each source (ICE, FEM, REM) in this mode, if connected.
    pub source_node: [Option<usize>; 3],
    /// Torque limit of each source.
    pub limits: [Limit; 3],
    /// Wheel torque per unit machine torque for each source (overall ratio to the wheels).
    pub wheel_ratio: [f64; 3],
    /// Dynamic tyre radius, m.
    pub tyre_radius_m: f64,
    /// Road loads on the body.
    pub road: RoadLoad,
    /// Share of a wheel-torque request each source takes in this mode (sums to 1).
    pub split: [f64; 3],
}

impl Topology {
    /// Builds the reduced model of `mode` from validated parameters.
    pub fn new(p: &Params, mode: Mode) -> Topology {
        let r = p.tyre_radius_m;
        let j_body_translational = p.mass_kg * r * r;
        let wheel_eps = p.standstill_speed_mps / r;
        let mut nodes = Vec::new();
        let mut springs = Vec::new();
        let mut add = |n: Node| {
            nodes.push(n);
            nodes.len() - 1
        };
        let rem = add(Node {
            name: "rem",
            inertia_kgm2: p.rem.rotor_inertia_kgm2,
            viscous_nm_s_per_rad: p.rem.viscous_friction_nm_s_per_rad,
            coulomb_nm: p.rem.coulomb_friction_nm,
            coulomb_speed_rad_s: 1.0,
        });
        let wr = add(Node {
            name: "rear_wheels",
            inertia_kgm2: p.rear_wheels_inertia_kgm2,
            viscous_nm_s_per_rad: p.rear_viscous_nm_s_per_rad,
            coulomb_nm: p.rear_coulomb_nm,
            coulomb_speed_rad_s: wheel_eps,
        });
        let series = mode == Mode::CsSeries;
        let body = add(Node {
            name: "body",
            // Series: the free-rolling front wheels and AMT output turn with the body.
            inertia_kgm2: j_body_translational
                + if series {
                    p.front_wheels_inertia_kgm2
                } else {
                    0.0
                },
            viscous_nm_s_per_rad: if series {
                p.front_viscous_nm_s_per_rad
            } else {
                0.0
            },
            coulomb_nm: if series { p.front_coulomb_nm } else { 0.0 },
            coulomb_speed_rad_s: wheel_eps,
        });
        springs.push(Spring {
            name: "rear_half_shaft",
            a: rem,
            b: wr,
            ratio: p.rear_gear_ratio,
            stiffness_nm_per_rad: p.rear_half_shaft.stiffness_nm_per_rad,
            damping_nm_s_per_rad: p.rear_half_shaft.damping_nm_s_per_rad,
            backlash_half_rad: p.rear_half_shaft.backlash_rad / 2.0,
        });
        springs.push(Spring {
            name: "rear_tyre",
            a: wr,
            b: body,
            ratio: 1.0,
            stiffness_nm_per_rad: p.rear_tyre.stiffness_nm_per_rad,
            damping_nm_s_per_rad: p.rear_tyre.damping_nm_s_per_rad,
            backlash_half_rad: 0.0,
        });
        let mut source_node = [None, None, Some(rem)];
        if !series {
            let inp = add(Node {
                name: "amt_input",
                inertia_kgm2: p.input_inertia_kgm2,
                viscous_nm_s_per_rad: 0.0,
                coulomb_nm: 0.0,
                coulomb_speed_rad_s: 1.0,
            });
            let fem = add(Node {
                name: "fem",
                inertia_kgm2: p.fem.rotor_inertia_kgm2,
                viscous_nm_s_per_rad: p.fem.viscous_friction_nm_s_per_rad,
                coulomb_nm: p.fem.coulomb_friction_nm,
                coulomb_speed_rad_s: 1.0,
            });
            let wf = add(Node {
                name: "front_wheels",
                inertia_kgm2: p.front_wheels_inertia_kgm2,
                viscous_nm_s_per_rad: p.front_viscous_nm_s_per_rad,
                coulomb_nm: p.front_coulomb_nm,
                coulomb_speed_rad_s: wheel_eps,
            });
            let ib = p.belt_ratio;
            springs.push(Spring {
                name: "fem_shaft",
                a: fem,
                b: inp,
                ratio: ib,
                // Table 1 values are physical (rotor side); refer them to the AMT input side.
                stiffness_nm_per_rad: p.fem_shaft.stiffness_nm_per_rad * ib * ib,
                damping_nm_s_per_rad: p.fem_shaft.damping_nm_s_per_rad * ib * ib,
                backlash_half_rad: 0.0,
            });
            springs.push(Spring {
                name: "front_half_shaft",
                a: inp,
                b: wf,
                ratio: p.front_overall_ratio(),
                stiffness_nm_per_rad: p.front_half_shaft.stiffness_nm_per_rad,
                damping_nm_s_per_rad: p.front_half_shaft.damping_nm_s_per_rad,
                backlash_half_rad: p.front_half_shaft.backlash_rad / 2.0,
            });
            springs.push(Spring {
                name: "front_tyre",
                a: wf,
                b: body,
                ratio: 1.0,
                stiffness_nm_per_rad: p.front_tyre.stiffness_nm_per_rad,
                damping_nm_s_per_rad: p.front_tyre.damping_nm_s_per_rad,
                backlash_half_rad: 0.0,
            });
            source_node[Source::Fem as usize] = Some(fem);
            if mode == Mode::CsParallel {
                let ice = add(Node {
                    name: "ice",
                    inertia_kgm2: p.ice.inertia_kgm2,
                    viscous_nm_s_per_rad: p.ice.viscous_friction_nm_s_per_rad,
                    coulomb_nm: 0.0,
                    coulomb_speed_rad_s: 1.0,
                });
                springs.push(Spring {
                    name: "clutch_shaft",
                    a: ice,
                    b: inp,
                    ratio: 1.0,
                    stiffness_nm_per_rad: p.clutch_shaft.stiffness_nm_per_rad,
                    damping_nm_s_per_rad: p.clutch_shaft.damping_nm_s_per_rad,
                    backlash_half_rad: 0.0,
                });
                source_node[Source::Ice as usize] = Some(ice);
            }
        }
        let electric = |m: &crate::params::Machine| Limit::Electric {
            peak_torque_nm: m.peak_torque_nm,
            peak_power_w: m.peak_power_w,
            max_speed_rad_s: m.max_speed_rad_s,
        };
        let front = p.front_overall_ratio();
        let split = match mode {
            Mode::CsSeries => [0.0, 0.0, 1.0],
            Mode::ChargeDepleting => [0.0, 1.0 - p.cd_rear_share, p.cd_rear_share],
            Mode::CsParallel => p.parallel_shares,
        };
        Topology {
            mode,
            nodes,
            springs,
            body,
            source_node,
            limits: [
                Limit::Engine {
                    map_speed_rad_s: p.ice.map_speed_rad_s.clone(),
                    map_max_torque_nm: p.ice.map_max_torque_nm.clone(),
                    max_drag_torque_nm: p.ice.max_drag_torque_nm,
                },
                electric(&p.fem),
                electric(&p.rem),
            ],
            wheel_ratio: [front, front * p.belt_ratio, p.rear_gear_ratio],
            tyre_radius_m: r,
            road: RoadLoad {
                mass_kg: p.mass_kg,
                drag_n_s2_per_m2: 0.5
                    * p.air_density_kg_per_m3
                    * p.drag_coefficient
                    * p.frontal_area_m2,
                rolling_coefficient: p.rolling_resistance_coefficient,
                standstill_speed_mps: p.standstill_speed_mps,
            },
            split,
        }
    }

    /// The spring-dampers, in twist-column order.
    pub fn springs(&self) -> &[Spring] {
        &self.springs
    }

    /// Number of nodes (degrees of freedom).
    pub fn n(&self) -> usize {
        self.nodes.len()
    }

    /// The uncontrolled input path: splits a wheel-torque request (Nm at the wheels) into machine
    /// torque requests by this mode's split (series: all REM; cd: k REM, 1 - k FEM; parallel: b).
    /// Machine limits are applied by the plant, not here.
    pub fn split_wheel_torque(&self, wheel_torque_nm: f64) -> MachineTorques {
        let mut t = [0.0; 3];
        for s in 0..3 {
            if self.source_node[s].is_some() {
                t[s] = self.split[s] * wheel_torque_nm / self.wheel_ratio[s];
            }
        }
        MachineTorques::from_array(t)
    }

    /// Largest wheel torque the connected sources can deliver together at standstill, Nm.
    pub fn max_wheel_torque_nm(&self) -> f64 {
        (0..3)
            .filter(|&s| self.source_node[s].is_some())
            .map(|s| self.limits[s].bounds(0.0).1 * self.wheel_ratio[s])
            .sum()
    }

    /// Linear dynamics matrix `A` (2n x 2n) with the springs in `contact_mask` (bit per spring
    /// index) acting and the others open; viscous friction included, nothing else. State order as
    /// in eq. (8): all angles, then all speeds.
    pub fn a_matrix(&self, contact_mask: u32) -> DMatrix<f64> {
        let n = self.n();
        let mut a = DMatrix::zeros(2 * n, 2 * n);
        for i in 0..n {
            a[(i, n + i)] = 1.0;
            a[(n + i, n + i)] -= self.nodes[i].viscous_nm_s_per_rad / self.nodes[i].inertia_kgm2;
        }
        for (s, sp) in self.springs.iter().enumerate() {
            if contact_mask & (1 << s) == 0 {
                continue;
            }
            // Twist x = g . phi with g_a = 1/i, g_b = -1; torque on node j is -g_j T.
            let mut g = [(sp.a, 1.0 / sp.ratio), (sp.b, -1.0)];
            if sp.a == sp.b {
                g[1].1 = 0.0;
            }
            for &(j, gj) in &g {
                let jj = self.nodes[j].inertia_kgm2;
                for &(l, gl) in &g {
                    a[(n + j, l)] -= gj * sp.stiffness_nm_per_rad * gl / jj;
                    a[(n + j, n + l)] -= gj * sp.damping_nm_s_per_rad * gl / jj;
                }
            }
        }
        a
    }

    /// Input matrix of generalised torques: `E` (2n x n), zero on the angle rows, 1/J_i on the
    /// speed rows.
    pub fn e_matrix(&self) -> DMatrix<f64> {
        let n = self.n();
        let mut e = DMatrix::zeros(2 * n, n);
        for i in 0..n {
            e[(n + i, i)] = 1.0 / self.nodes[i].inertia_kgm2;
        }
        e
    }

    /// Mask with every spring in contact (the linear model).
    pub fn all_contact(&self) -> u32 {
        (1u32 << self.springs.len()) - 1
    }
}
