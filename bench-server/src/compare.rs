//! Controlled against uncontrolled, side by side: the numbers behind issue 3's targets, and the
//! robustness grid (plant parameters off by +-20 % while the controller stays designed on the
//! nominal vehicle).

use controller::ControllerConfig;
use plant::{Mode, Params};

use crate::metrics::TipMetrics;
use crate::offline::{Drive, Run, RunError, RunSpec, run};
use controller::ControllerSpec;
use hil_runtime::scenario::Scenario;

/// One mode's comparison.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ModeComparison {
    /// Mode.
    pub mode: Mode,
    /// Uncontrolled tip-in.
    pub off_tip_in: Option<TipMetrics>,
    /// Controlled tip-in.
    pub on_tip_in: Option<TipMetrics>,
    /// Uncontrolled tip-out.
    pub off_tip_out: Option<TipMetrics>,
    /// Controlled tip-out.
    pub on_tip_out: Option<TipMetrics>,
    /// Controlled tip-in kick, m/s^2: at the default prominence, else at
    /// [`FINE_PROMINENCE_MPS2`], else that prominence (an upper bound).
    pub on_kick_mps2: Option<f64>,
    /// Controlled tip-in jerk, m/s^2, found the same way.
    pub on_jerk_mps2: Option<f64>,
    /// Tip-in kick off / on (a lower bound when `on_kick_mps2` is a bound).
    pub kick_ratio: Option<f64>,
    /// Tip-in jerk off / on (likewise).
    pub jerk_ratio: Option<f64>,
    /// Tip-in response time on - off, s.
    pub response_delta_s: Option<f64>,
    /// Tip-in bump on - off, deg.
    pub bump_delta_deg: Option<f64>,
    /// Largest machine torque magnitude relative to its peak limit over the controlled run (<= 1).
    pub peak_torque_fraction: f64,
    /// The torque rate the controller asks of each machine it drives (issue 14).
    pub torque_rates: Vec<TorqueRate>,
    /// Targets of issue 3 for this mode, each with whether it is met.
    pub targets: Vec<Target>,
}

/// How fast the controlled run asks a machine's torque to change: `|dT_req/dt|` between
/// consecutive steps of its request (what the controller needs, whatever the actuator then
/// does with it), beside the actuator's rate limit.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TorqueRate {
    /// `ice`, `fem` or `rem`.
    pub source: &'static str,
    /// 99th percentile, Nm/s.
    pub requested_p99_nm_per_s: f64,
    /// Largest, Nm/s.
    pub requested_max_nm_per_s: f64,
    /// The same of the torque applied (after the actuator and the limits), Nm/s.
    pub applied_max_nm_per_s: f64,
    /// The actuator's rate limit, Nm/s (`None`: none).
    pub limit_nm_per_s: Option<f64>,
}

/// The requested and applied torque rates of each machine connected in `mode` over `r`.
pub fn torque_rates(r: &Run, params: &Params, mode: Mode) -> Vec<TorqueRate> {
    let topo = plant::Topology::new(params, mode);
    let dt = hil_runtime::DT_S;
    let rates = |col: &str| -> Vec<f64> {
        let v = r.trace.column(col).expect("own column");
        v.windows(2).map(|w| (w[1] - w[0]).abs() / dt).collect()
    };
    plant::Source::ALL
        .into_iter()
        .filter(|s| topo.source_nodes()[*s].is_some())
        .map(|s| {
            let name = s.as_str();
            let mut req = rates(&format!("torque_req_{name}_nm"));
            let applied = rates(&format!("torque_{name}_nm"));
            req.sort_by(f64::total_cmp);
            let p99 = req
                .get(((req.len() as f64 * 0.99).ceil() as usize).saturating_sub(1))
                .copied()
                .unwrap_or(0.0);
            let limit = match s {
                plant::Source::Fem => params.fem.torque_rate_limit_nm_per_s,
                plant::Source::Rem => params.rem.torque_rate_limit_nm_per_s,
                plant::Source::Ice => 0.0,
            };
            TorqueRate {
                source: name,
                requested_p99_nm_per_s: p99,
                requested_max_nm_per_s: req.last().copied().unwrap_or(0.0),
                applied_max_nm_per_s: applied.iter().copied().fold(0.0, f64::max),
                limit_nm_per_s: (limit > 0.0).then_some(limit),
            }
        })
        .collect()
}

/// A target and its verdict.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Target {
    /// What.
    pub name: String,
    /// Measured value.
    pub value: Option<f64>,
    /// Limit.
    pub limit: f64,
    /// Met.
    pub pass: bool,
}

/// The prominence at which a controlled response without an oscillation at the default one is
/// looked at again, m/s^2: what is left below the default threshold is measured, and a response
/// with nothing even at this level is credited with a kick of this size (so a ratio is a lower
/// bound, never infinite).
pub const FINE_PROMINENCE_MPS2: f64 = 0.002;

fn ratio(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    }
}

/// The controlled tip-in's kick and jerk; when the default prominence finds no oscillation, the
/// values at [`FINE_PROMINENCE_MPS2`], or that prominence itself when even it finds none.
fn controlled_kick_jerk(on: &Run, scenario: &Scenario) -> (Option<f64>, Option<f64>) {
    let m = on.tip_in.as_ref();
    if let Some(k) = m.and_then(|m| m.kick_mps2) {
        return (Some(k), m.and_then(|m| m.jerk_mps2));
    }
    let (Some((t0, t1)), _) = scenario.tip_windows() else {
        return (None, None);
    };
    let cfg = crate::metrics::MetricsConfig {
        prominence_mps2: FINE_PROMINENCE_MPS2,
        ..Default::default()
    };
    let t = on.trace.column("t_s").expect("own column");
    let a = on.trace.column("accel_mps2").expect("own column");
    let fine = crate::metrics::tip_metrics(t, a, t0, t1, crate::metrics::Tip::In, &cfg).ok();
    let f = |v: Option<f64>| Some(v.unwrap_or(FINE_PROMINENCE_MPS2).max(FINE_PROMINENCE_MPS2));
    (
        f(fine.as_ref().and_then(|m| m.kick_mps2)),
        f(fine.as_ref().and_then(|m| m.jerk_mps2)),
    )
}

/// The largest drop of the controlled tip-in (a maximum to the following minimum, each found
/// as the kick's), m/s^2: the kick is the first drop only, and a controller that moves a
/// lash's impact after it (a machine joining late) passes the kick with a larger drop later;
/// 0 when none is left at the default prominence (the kick's bound then stands for it).
fn controlled_largest_drop(tip_in: Option<&TipMetrics>) -> f64 {
    tip_in.map_or(0.0, |m| m.drops_mps2.iter().copied().fold(0.0, f64::max))
}

fn diff(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    Some(a? - b?)
}

/// Runs one mode uncontrolled and controlled.
pub fn run_pair(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
) -> Result<(Run, Run), RunError> {
    let mk = |drive| RunSpec {
        params: params.clone(),
        mode,
        scenario: scenario.clone(),
        drive,
    };
    let off = run(&mk(Drive::Scenario(ControllerSpec::Uncontrolled {})))?;
    let on = run(&mk(Drive::Scenario(ControllerSpec::Paper(cfg.clone()))))?;
    Ok((off, on))
}

fn peak_fraction(r: &Run, params: &Params) -> f64 {
    let col = |n: &str| r.trace.column(n).expect("own column").to_vec();
    let mut worst: f64 = 0.0;
    for (name, limit) in [
        ("torque_fem_nm", params.fem.peak_torque_nm),
        ("torque_rem_nm", params.rem.peak_torque_nm),
        (
            "torque_ice_nm",
            params
                .ice
                .map_max_torque_nm
                .iter()
                .copied()
                .fold(0.0, f64::max),
        ),
    ] {
        for v in col(name) {
            worst = worst.max(v.abs() / limit);
        }
    }
    worst
}

/// Compares one mode on the nominal vehicle.
pub fn compare_mode(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
) -> Result<ModeComparison, RunError> {
    let (off, on) = run_pair(params, mode, scenario, cfg)?;
    let g = |m: &Option<TipMetrics>, f: fn(&TipMetrics) -> Option<f64>| m.as_ref().and_then(f);
    let (on_kick, on_jerk) = controlled_kick_jerk(&on, scenario);
    let kick_ratio = ratio(g(&off.tip_in, |m| m.kick_mps2), on_kick);
    let jerk_ratio = ratio(g(&off.tip_in, |m| m.jerk_mps2), on_jerk);
    let response_delta_s = diff(
        g(&on.tip_in, |m| m.response_time_s),
        g(&off.tip_in, |m| m.response_time_s),
    );
    let bump_delta_deg = diff(
        g(&on.tip_in, |m| m.bump_deg),
        g(&off.tip_in, |m| m.bump_deg),
    );
    let peak = peak_fraction(&on, params);
    let rates = torque_rates(&on, params, mode);
    let mut targets = Vec::new();
    let mut t = |name: &str, value: Option<f64>, limit: f64, pass: fn(f64, f64) -> bool| {
        targets.push(Target {
            name: name.to_string(),
            value,
            limit,
            pass: value.is_some_and(|v| pass(v, limit)),
        });
    };
    let ge = |v: f64, l: f64| v >= l;
    let le = |v: f64, l: f64| v <= l;
    match mode {
        Mode::CsSeries | Mode::ChargeDepleting => {
            t("kick_ratio >=", kick_ratio, 10.0, ge);
            t("jerk_ratio >=", jerk_ratio, 5.0, ge);
            t("response_delta_s <=", response_delta_s, 0.02, le);
            t("bump_loss_deg <=", bump_delta_deg.map(|d| -d), 2.0, le);
        }
        Mode::CsParallel => t("kick_ratio >=", kick_ratio, 5.0, ge),
    }
    t("peak_torque_fraction <=", Some(peak), 1.0 + 1e-12, le);
    // A controller that asks a machine for a faster torque than its actuator can give has
    // failed, whatever its figures (they are then the rate limit's).
    for r in &rates {
        if let Some(limit) = r.limit_nm_per_s {
            let name = format!("{}_requested_rate_max_nm_per_s <=", r.source);
            // To rounding: a controller that steps at its limit, `rate dt` a step, differs
            // from it in the last digits once divided by dt again.
            t(&name, Some(r.requested_max_nm_per_s), limit, |v, l| {
                v <= l * (1.0 + 1e-9)
            });
        }
    }
    Ok(ModeComparison {
        mode,
        off_tip_in: off.tip_in,
        on_tip_in: on.tip_in,
        off_tip_out: off.tip_out,
        on_tip_out: on.tip_out,
        on_kick_mps2: on_kick,
        on_jerk_mps2: on_jerk,
        kick_ratio,
        jerk_ratio,
        response_delta_s,
        bump_delta_deg,
        peak_torque_fraction: peak,
        torque_rates: rates,
        targets,
    })
}

/// One seed of a mode's comparison under sensor noise (`compare --seeds`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct SeedResult {
    /// The sensors' noise seed.
    pub seed: u64,
    /// Uncontrolled / controlled tip-in kick.
    pub kick_ratio: Option<f64>,
    /// Uncontrolled / controlled tip-in jerk.
    pub jerk_ratio: Option<f64>,
    /// Controlled minus uncontrolled response time, s.
    pub response_delta_s: Option<f64>,
    /// Controlled minus uncontrolled initial bump, degrees.
    pub bump_delta_deg: Option<f64>,
    /// The targets this seed failed (their names).
    pub failed: Vec<String>,
}

/// A mode compared over several noise seeds: every seed's result and the worst one's full
/// comparison, which is what the verdict takes (a target is met only if it is met on every seed).
#[derive(Debug, Clone, serde::Serialize)]
pub struct SeedSweep {
    /// Mode.
    pub mode: Mode,
    /// The seed whose comparison is reported: the most targets failed, then the smallest kick
    /// ratio.
    pub worst_seed: u64,
    /// Seeds that met every target.
    pub passed: usize,
    /// Every seed, in order.
    pub seeds: Vec<SeedResult>,
}

/// [`compare_mode`] with the sensors' seed `first`, `first + 1`, ... (`n` seeds): with noise
/// one seed is one sample of the closed loop, and a target holds only if it holds on every one.
/// Returns the worst seed's comparison, with the sweep. `jobs` seeds run at once (the results do
/// not depend on it).
pub fn compare_seeds(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
    (first, n): (u64, u64),
    jobs: usize,
) -> Result<(ModeComparison, SeedSweep), RunError> {
    let seeds: Vec<u64> = (first..first + n.max(1)).collect();
    let mut all = par_map::<_, _, RunError>(
        &seeds,
        jobs,
        &|&seed| {
            let mut p = params.clone();
            p.sensors.seed = seed;
            Ok((seed, compare_mode(&p, mode, scenario, cfg)?))
        },
        &mut |_, _| {},
    )?;
    let failed = |c: &ModeComparison| c.targets.iter().filter(|t| !t.pass).count();
    let worst = all
        .iter()
        .enumerate()
        .max_by(|(_, (_, a)), (_, (_, b))| {
            failed(a).cmp(&failed(b)).then_with(|| {
                // Smaller kick ratio is worse: reversed.
                let k = |c: &ModeComparison| c.kick_ratio.unwrap_or(f64::INFINITY);
                k(b).total_cmp(&k(a))
            })
        })
        .map(|(i, _)| i)
        .expect("at least one seed");
    let seeds = all
        .iter()
        .map(|(seed, c)| SeedResult {
            seed: *seed,
            kick_ratio: c.kick_ratio,
            jerk_ratio: c.jerk_ratio,
            response_delta_s: c.response_delta_s,
            bump_delta_deg: c.bump_delta_deg,
            failed: c
                .targets
                .iter()
                .filter(|t| !t.pass)
                .map(|t| t.name.clone())
                .collect(),
        })
        .collect::<Vec<_>>();
    let sweep = SeedSweep {
        mode,
        worst_seed: all[worst].0,
        passed: seeds.iter().filter(|s| s.failed.is_empty()).count(),
        seeds,
    };
    Ok((all.swap_remove(worst).1, sweep))
}

/// Scales the plant: every shaft and tyre stiffness by `ks`, every damping by `kd`, every rotating
/// inertia by `kj`, the vehicle mass by `km`.
pub fn perturb(p: &Params, ks: f64, kd: f64, kj: f64, km: f64) -> Params {
    let mut q = p.clone();
    for s in [
        &mut q.clutch_shaft,
        &mut q.fem_shaft,
        &mut q.front_half_shaft,
        &mut q.front_tyre,
        &mut q.rear_half_shaft,
        &mut q.rear_tyre,
    ] {
        s.stiffness_nm_per_rad *= ks;
        s.damping_nm_s_per_rad *= kd;
    }
    q.ice.inertia_kgm2 *= kj;
    q.fem.rotor_inertia_kgm2 *= kj;
    q.rem.rotor_inertia_kgm2 *= kj;
    q.input_inertia_kgm2 *= kj;
    q.front_wheels_inertia_kgm2 *= kj;
    q.rear_wheels_inertia_kgm2 *= kj;
    q.mass_kg *= km;
    q
}

/// A copy of `p` with every actuator's time constants and delay times `k` (its rate and spark
/// limits as they are).
pub fn scale_actuators(p: &Params, k: f64) -> Params {
    let mut q = p.clone();
    for m in [&mut q.fem, &mut q.rem] {
        m.torque_time_constant_s *= k;
    }
    q.ice.torque_delay_s *= k;
    q.ice.manifold_time_constant_s *= k;
    q
}

/// The actuator factors of the grid: ×0.5, 1, 2 of the vehicle's time constants when it has real
/// actuators (issue 14), else only 1.
pub fn actuator_levels(p: &Params) -> Vec<f64> {
    match p.ideal_actuators() {
        true => vec![1.0],
        false => vec![0.5, 1.0, 2.0],
    }
}

/// The acceleration delays of the grid: 0, 1, 2 samples when the vehicle has sensors (and its
/// own beyond them, so that its design point is on the grid), else only its own (none).
pub fn sensor_delay_levels(p: &Params) -> Vec<u32> {
    let own = p.sensors.accel_delay_samples;
    match p.sensors.is_off() {
        true => vec![own],
        false if own > 2 => vec![0, 1, 2, own],
        false => vec![0, 1, 2],
    }
}

/// One cell of the robustness grid.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RobustCase {
    /// Factors (stiffness, damping, inertia, mass).
    pub factors: [f64; 4],
    /// Factor on the actuators' time constants and delay (1 with ideal actuators).
    pub actuator_time_factor: f64,
    /// Delay of the measured acceleration, samples.
    pub sensor_delay_samples: u32,
    /// What its controller was designed on.
    pub design: GridDesign,
    /// Controlled tip-in kick, m/s^2 (0 when no oscillation is left).
    pub kick_mps2: f64,
    /// Controlled kick / nominal uncontrolled kick.
    pub kick_vs_nominal_uncontrolled: f64,
    /// Uncontrolled jerk of the same perturbed plant / controlled jerk.
    pub jerk_ratio: f64,
    /// The controlled run settled: bounded, its acceleration over the last 0.5 s of the tip-in
    /// window within 0.1 m/s^2 peak-to-peak, and either below [`SETTLED_FLOOR_P2P_MPS2`] or no
    /// larger than the half-second before (no growing oscillation).
    pub stable: bool,
    /// Controlled tip-out kick, m/s^2, measured as the tip-in's (NaN: the scenario has no
    /// tip-out). Reported, not judged: the grid's targets are the tip-in's.
    pub tip_out_kick_mps2: f64,
    /// Controlled tip-out kick / the nominal vehicle's uncontrolled tip-out kick.
    pub tip_out_kick_vs_nominal_uncontrolled: f64,
    /// The controlled tip-in's largest drop within its window, m/s^2, found as the kick is (the
    /// kick is its first drop; at least the kick). Reported, not judged: the grid's target is
    /// the paper's kick, and a drop larger than it later in the window (a lash closing after
    /// the first peak) is what a driver feels as well.
    pub largest_drop_mps2: f64,
    /// That drop / nominal uncontrolled kick.
    pub largest_drop_vs_nominal_uncontrolled: f64,
}

impl RobustCase {
    /// The grid's targets met by this case: settled, its kick below [`GRID_KICK_LIMIT`] of the
    /// nominal uncontrolled kick, its jerk ratio at least [`GRID_JERK_RATIO_LIMIT`] (a NaN
    /// meets none).
    pub fn meets_targets(&self) -> bool {
        self.stable
            && self.kick_vs_nominal_uncontrolled < GRID_KICK_LIMIT
            && self.jerk_ratio >= GRID_JERK_RATIO_LIMIT
    }
}

/// One row of `grid-MODE.csv`: a [`RobustCase`] with its factors in columns of their own.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GridRow {
    /// Factor on the shafts' stiffnesses.
    pub stiffness_factor: f64,
    /// Factor on the shafts' damping.
    pub damping_factor: f64,
    /// Factor on every inertia.
    pub inertia_factor: f64,
    /// Factor on the vehicle's mass.
    pub mass_factor: f64,
    /// Factor on the actuators' time constants and delay.
    pub actuator_time_factor: f64,
    /// Delay of the measured acceleration, samples.
    pub sensor_delay_samples: u32,
    /// What the case's controller was designed on (`nominal`: the grid's target).
    pub design: GridDesign,
    /// Controlled tip-in kick, m/s^2.
    pub kick_mps2: f64,
    /// Controlled kick / nominal uncontrolled kick (target < 0.25).
    pub kick_vs_nominal_uncontrolled: f64,
    /// Uncontrolled jerk / controlled jerk of this vehicle (target >= 4).
    pub jerk_ratio: f64,
    /// The controlled run settled.
    pub stable: bool,
    /// Controlled tip-out kick, m/s^2 (reported, not judged).
    pub tip_out_kick_mps2: f64,
    /// Controlled tip-out kick / nominal uncontrolled tip-out kick.
    pub tip_out_kick_vs_nominal_uncontrolled: f64,
    /// The controlled tip-in's largest drop, m/s^2 (reported, not judged).
    pub largest_drop_mps2: f64,
    /// That drop / nominal uncontrolled kick.
    pub largest_drop_vs_nominal_uncontrolled: f64,
}

impl From<&RobustCase> for GridRow {
    fn from(c: &RobustCase) -> Self {
        let [
            stiffness_factor,
            damping_factor,
            inertia_factor,
            mass_factor,
        ] = c.factors;
        Self {
            stiffness_factor,
            damping_factor,
            inertia_factor,
            mass_factor,
            actuator_time_factor: c.actuator_time_factor,
            sensor_delay_samples: c.sensor_delay_samples,
            design: c.design,
            kick_mps2: c.kick_mps2,
            kick_vs_nominal_uncontrolled: c.kick_vs_nominal_uncontrolled,
            jerk_ratio: c.jerk_ratio,
            stable: c.stable,
            tip_out_kick_mps2: c.tip_out_kick_mps2,
            tip_out_kick_vs_nominal_uncontrolled: c.tip_out_kick_vs_nominal_uncontrolled,
            largest_drop_mps2: c.largest_drop_mps2,
            largest_drop_vs_nominal_uncontrolled: c.largest_drop_vs_nominal_uncontrolled,
        }
    }
}

/// Writes every case of a grid as CSV (a header, then a [`GridRow`] a line): the whole grid, so
/// that a failed one can be read case by case (which factor the kick follows), not only its worst.
pub fn write_grid_csv<W: std::io::Write>(w: W, grid: &[RobustCase]) -> csv::Result<()> {
    let mut out = csv::Writer::from_writer(w);
    for c in grid {
        out.serialize(GridRow::from(c))?;
    }
    out.flush()?;
    Ok(())
}

/// The grid's kick target: every controlled kick below this fraction of the nominal vehicle's
/// uncontrolled kick (the controller issue: "a quarter of the nominal uncontrolled kick").
pub const GRID_KICK_LIMIT: f64 = 0.25;

/// The grid's jerk target: every perturbed vehicle's uncontrolled jerk at least this many times
/// its controlled jerk.
pub const GRID_JERK_RATIO_LIMIT: f64 = 4.0;

/// What each case's controller of a robustness grid is designed on.
///
/// The controller issue's grid designs on the nominal vehicle (the controller does not know
/// the perturbation): that is the target. The other two are diagnostics that tell a
/// robustness failure from a design limit: `mass` is what a perfect mass estimate would give
/// an adaptive design at best, `vehicle` what the design gives on a vehicle it knows exactly.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum GridDesign {
    /// The nominal vehicle (the grid's target).
    #[default]
    Nominal,
    /// The nominal vehicle with the case's mass.
    Mass,
    /// The case's vehicle: every factor known (its actuators and sensors too).
    Vehicle,
}

impl GridDesign {
    /// The parameters the controller is designed on for the case `plant` of the grid on
    /// `nominal` with mass factor `km`.
    pub fn design_params(self, nominal: &Params, plant: &Params, km: f64) -> Params {
        match self {
            GridDesign::Nominal => nominal.clone(),
            GridDesign::Mass => perturb(nominal, 1.0, 1.0, 1.0, km),
            GridDesign::Vehicle => plant.clone(),
        }
    }
}

impl Robustness {
    /// Whether this grid's verdict is the target's (designed on the nominal vehicle), or a
    /// diagnostic's, reported only.
    pub fn binding(&self) -> bool {
        self.design == GridDesign::Nominal
    }
}

impl std::fmt::Display for GridDesign {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            GridDesign::Nominal => "the nominal vehicle",
            GridDesign::Mass => "the nominal vehicle with the case's mass",
            GridDesign::Vehicle => "the case's vehicle",
        })
    }
}

/// The worst cases over the grid of one mode.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Robustness {
    /// Mode.
    pub mode: Mode,
    /// What each case's controller was designed on (the target: `nominal`).
    pub design: GridDesign,
    /// Which grid: the extended one (the target) or its design point alone.
    pub extent: GridExtent,
    /// Cases run.
    pub cases: usize,
    /// Every case stable.
    pub all_stable: bool,
    /// The cases that did not settle.
    pub unsettled: Vec<RobustCase>,
    /// Largest controlled kick over nominal uncontrolled kick (target < [`GRID_KICK_LIMIT`]).
    pub worst_kick_vs_nominal_uncontrolled: f64,
    /// The cases whose kick over the nominal uncontrolled kick is not below
    /// [`GRID_KICK_LIMIT`]: how far from its target a failed grid is, not only its worst.
    pub over_kick_limit: usize,
    /// Smallest jerk ratio (target >= 4).
    pub worst_jerk_ratio: f64,
    /// The case with the largest kick.
    pub worst_kick_case: RobustCase,
    /// The case with the smallest jerk ratio.
    pub worst_jerk_case: RobustCase,
    /// Largest controlled tip-out kick over the nominal vehicle's uncontrolled tip-out kick:
    /// reported, not judged (the grid's targets are the tip-in's).
    pub worst_tip_out_kick_vs_nominal_uncontrolled: f64,
    /// The case with that tip-out kick.
    pub worst_tip_out_case: RobustCase,
    /// Largest drop of a controlled tip-in over the nominal uncontrolled kick: reported, not
    /// judged ([`RobustCase::largest_drop_mps2`]).
    pub worst_largest_drop_vs_nominal_uncontrolled: f64,
    /// The case with that drop.
    pub worst_largest_drop_case: RobustCase,
    /// The cases within the kick limit whose largest drop is not: what the kick alone does
    /// not see.
    pub drop_over_kick_limit: usize,
    /// Both targets met and all stable.
    pub pass: bool,
    /// The same targets on the controller issue's grid alone (stiffness, damping, inertia,
    /// mass; 81 vehicles) at the vehicle's own actuators and acceleration delay: the part of
    /// the grid that is not the actuator and sensor extension (the whole grid when there is
    /// none); `None` only for a grid that does not hold the vehicle's own delay (this one always
    /// does: [`sensor_delay_levels`]).
    pub design_point: Option<DesignPointGrid>,
    /// Every case, in grid order (stiffness outermost, the sensor delay innermost): written as
    /// `grid-MODE.csv` by `compare --robustness`, not into the JSON report (729 rows a mode).
    #[serde(skip)]
    pub grid: Vec<RobustCase>,
}

/// The grid's targets over the vehicles at one actuator factor and acceleration delay.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DesignPointGrid {
    /// Factor on the actuators' time constants and delay of these cases.
    pub actuator_time_factor: f64,
    /// Delay of the measured acceleration of these cases, samples.
    pub sensor_delay_samples: u32,
    /// Cases.
    pub cases: usize,
    /// Every one stable.
    pub all_stable: bool,
    /// Largest controlled kick over the nominal uncontrolled kick (target < [`GRID_KICK_LIMIT`]).
    pub worst_kick_vs_nominal_uncontrolled: f64,
    /// Cases whose kick over the nominal uncontrolled one is not below [`GRID_KICK_LIMIT`].
    pub over_kick_limit: usize,
    /// Smallest jerk ratio (target >= [`GRID_JERK_RATIO_LIMIT`]).
    pub worst_jerk_ratio: f64,
    /// Both targets met and all stable.
    pub pass: bool,
}

impl DesignPointGrid {
    /// The cases of `grid` at `actuator_time_factor` and `sensor_delay_samples`, judged; `None`
    /// when there are none.
    pub fn of(
        grid: &[RobustCase],
        actuator_time_factor: f64,
        sensor_delay_samples: u32,
    ) -> Option<DesignPointGrid> {
        let at: Vec<&RobustCase> = grid
            .iter()
            .filter(|c| {
                c.actuator_time_factor == actuator_time_factor
                    && c.sensor_delay_samples == sensor_delay_samples
            })
            .collect();
        if at.is_empty() {
            return None;
        }
        let (worst_kick, worst_jerk) = (worst_kick_case(&at), worst_jerk_case(&at));
        let (over_kick_limit, all_stable, pass) = judge(&at, worst_kick, worst_jerk);
        Some(DesignPointGrid {
            actuator_time_factor,
            sensor_delay_samples,
            cases: at.len(),
            all_stable,
            worst_kick_vs_nominal_uncontrolled: worst_kick.kick_vs_nominal_uncontrolled,
            over_kick_limit,
            worst_jerk_ratio: worst_jerk.jerk_ratio,
            pass,
        })
    }
}

// The case with the largest kick over the nominal uncontrolled one (total_cmp: a NaN, no
// nominal kick to judge by, is the worst, not skipped). `cases` is not empty.
fn worst_kick_case<'a>(cases: &[&'a RobustCase]) -> &'a RobustCase {
    largest_by(cases, |c| c.kick_vs_nominal_uncontrolled)
}

// The case with the largest `key` (total_cmp: a NaN is the largest). `cases` is not empty.
fn largest_by<'a>(cases: &[&'a RobustCase], key: fn(&RobustCase) -> f64) -> &'a RobustCase {
    cases
        .iter()
        .copied()
        .max_by(|a, b| key(a).total_cmp(&key(b)))
        .expect("non-empty")
}

// The case with the smallest jerk ratio. `cases` is not empty.
fn worst_jerk_case<'a>(cases: &[&'a RobustCase]) -> &'a RobustCase {
    cases
        .iter()
        .copied()
        .min_by(|a, b| a.jerk_ratio.total_cmp(&b.jerk_ratio))
        .expect("non-empty")
}

// The grid's targets over `cases` with their worst: (cases over the kick limit, every one
// stable, all targets met).
fn judge(
    cases: &[&RobustCase],
    worst_kick: &RobustCase,
    worst_jerk: &RobustCase,
) -> (usize, bool, bool) {
    let over = cases
        .iter()
        .filter(|c| c.kick_vs_nominal_uncontrolled >= GRID_KICK_LIMIT)
        .count();
    let all_stable = cases.iter().all(|c| c.stable);
    // Every case on its own (a NaN ratio, which the worst-case search may pass over, fails).
    let pass = all_stable
        && worst_kick.kick_vs_nominal_uncontrolled < GRID_KICK_LIMIT
        && worst_jerk.jerk_ratio >= GRID_JERK_RATIO_LIMIT
        && cases.iter().all(|c| c.meets_targets());
    (over, all_stable, pass)
}

/// Below this peak-to-peak, m/s^2, over the last 0.5 s of the tip-in window a run has settled
/// whatever the half-second before it did. What is left is the accelerometer's noise that the
/// loops pass to the vehicle (about 0.005 m/s^2 RMS at the defaults' 0.03, a peak-to-peak of
/// 0.02-0.03 that varies by 0.01 from one half-second to the next), not an oscillation: the
/// tip-in excites every mode at about 1 m/s^2, and one that grows is far above this 4.5 s later.
/// (Without it, noise seed 24 read 17 of cd's 81 design-point vehicles as unsettled.)
pub const SETTLED_FLOOR_P2P_MPS2: f64 = 0.05;

/// Stability of a (nonlinear, saturating) closed-loop run, judged on its trace: bounded, and the
/// acceleration's peak-to-peak over the last 0.5 s of the tip-in window is small (< 0.1 m/s^2)
/// and either below [`SETTLED_FLOOR_P2P_MPS2`] or not larger than 0.5 s earlier: no sustained or
/// growing oscillation. (A steady offset from a saturated machine is not instability.)
fn settled(r: &Run, window: (f64, f64)) -> bool {
    let t = r.trace.column("t_s").expect("own");
    let a = r.trace.column("accel_mps2").expect("own");
    settled_trace(t, a, window)
}

/// [`settled`] on the columns.
fn settled_trace(t: &[f64], a: &[f64], window: (f64, f64)) -> bool {
    let p2p = |lo: f64, hi: f64| {
        let v: Vec<f64> = t
            .iter()
            .zip(a)
            .filter(|(ti, _)| **ti >= lo && **ti < hi)
            .map(|(_, x)| *x)
            .collect();
        v.iter().copied().fold(f64::MIN, f64::max) - v.iter().copied().fold(f64::MAX, f64::min)
    };
    let end = window.1;
    let late = p2p(end - 0.5, end);
    let earlier = p2p(end - 1.0, end - 0.5);
    a.iter().all(|v| v.is_finite() && v.abs() < 50.0)
        && late < 0.1
        && (late < SETTLED_FLOOR_P2P_MPS2 || late <= earlier + 0.01)
}

/// One case of the robustness grid, uncontrolled and controlled: the plant perturbed by `factors`
/// (stiffness, damping, inertia, mass, as [`perturb`]), its actuators' time constants times
/// `actuator_time_factor`, its acceleration delayed `sensor_delay_samples`; the controller
/// designed on what `design` says (the nominal `params`: it does not know the perturbation).
#[allow(clippy::too_many_arguments)] // the case's coordinates on the grid, one each
pub fn case_runs(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
    factors: [f64; 4],
    actuator_time_factor: f64,
    sensor_delay_samples: u32,
    design: GridDesign,
) -> Result<(Run, Run), RunError> {
    let [ks, kd, kj, km] = factors;
    let mut p = scale_actuators(&perturb(params, ks, kd, kj, km), actuator_time_factor);
    p.sensors.accel_delay_samples = sensor_delay_samples;
    let off = run(&RunSpec {
        params: p.clone(),
        mode,
        scenario: scenario.clone(),
        drive: Drive::Scenario(ControllerSpec::Uncontrolled {}),
    })?;
    let design = design.design_params(params, &p, km);
    let on = crate::offline::run_with_design(&p, &design, mode, scenario, cfg)?;
    Ok((off, on))
}

/// Where a vehicle of the robustness grid is: factors on stiffness, damping, inertia and mass,
/// on the actuators' time constants and delay, and the acceleration's delay in samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridPoint {
    /// Stiffness, damping, inertia, mass.
    pub factors: [f64; 4],
    /// The actuators' time constants and delay.
    pub actuator_time_factor: f64,
    /// The measured acceleration's delay, samples.
    pub sensor_delay_samples: u32,
}

/// One case of the robustness grid, judged as [`robustness`] judges it (its kick over the
/// nominal vehicle's uncontrolled kick): to look at one corner without running the 729.
pub fn robust_case(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
    at: GridPoint,
    design: GridDesign,
) -> Result<RobustCase, RunError> {
    let reference = grid_reference(params, mode, scenario, cfg)?;
    grid_case(params, mode, scenario, cfg, (at, design), reference)
}

// What every case of a grid is judged against: the nominal vehicle's uncontrolled tip-in kick
// (and, reported, its tip-out kick), and the tip-in window that `settled` looks at.
#[derive(Debug, Clone, Copy)]
struct GridReference {
    tip_in_kick: f64,
    tip_out_kick: f64,
    window: (f64, f64),
}

fn grid_reference(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
) -> Result<GridReference, RunError> {
    let (off_nominal, _) = run_pair(params, mode, scenario, cfg)?;
    let kick = |m: &Option<TipMetrics>| m.as_ref().and_then(|m| m.kick_mps2).unwrap_or(f64::NAN);
    let window = scenario
        .tip_windows()
        .0
        .unwrap_or((0.0, scenario.duration_s));
    Ok(GridReference {
        tip_in_kick: kick(&off_nominal.tip_in),
        tip_out_kick: kick(&off_nominal.tip_out),
        window,
    })
}

// The controlled tip-out's kick as the tip-in's is measured (at the fine prominence when the
// default finds nothing, an upper bound); NaN without a tip-out.
fn controlled_tip_out_kick(on: &Run, scenario: &Scenario) -> f64 {
    if let Some(k) = on.tip_out.as_ref().and_then(|m| m.kick_mps2) {
        return k;
    }
    let (_, Some((t0, t1))) = scenario.tip_windows() else {
        return f64::NAN;
    };
    let cfg = crate::metrics::MetricsConfig {
        prominence_mps2: FINE_PROMINENCE_MPS2,
        ..Default::default()
    };
    let t = on.trace.column("t_s").expect("own column");
    let a = on.trace.column("accel_mps2").expect("own column");
    crate::metrics::tip_metrics(t, a, t0, t1, crate::metrics::Tip::Out, &cfg)
        .ok()
        .and_then(|m| m.kick_mps2)
        .unwrap_or(FINE_PROMINENCE_MPS2)
        .max(FINE_PROMINENCE_MPS2)
}

fn grid_case(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
    (at, design): (GridPoint, GridDesign),
    reference: GridReference,
) -> Result<RobustCase, RunError> {
    let GridReference {
        tip_in_kick: nominal_kick,
        tip_out_kick: nominal_tip_out_kick,
        window,
    } = reference;
    let GridPoint {
        factors,
        actuator_time_factor,
        sensor_delay_samples,
    } = at;
    let (off, on) = case_runs(
        params,
        mode,
        scenario,
        cfg,
        factors,
        actuator_time_factor,
        sensor_delay_samples,
        design,
    )?;
    // As the nominal comparison measures it: below the default prominence at the fine one (an
    // upper bound), so no case reads 0 or an infinite ratio.
    let (kick, jerk_on) = controlled_kick_jerk(&on, scenario);
    let kick = kick.unwrap_or(0.0);
    let jerk_on = jerk_on.unwrap_or(0.0);
    let jerk_off = off.tip_in.as_ref().and_then(|m| m.jerk_mps2).unwrap_or(0.0);
    let tip_out = controlled_tip_out_kick(&on, scenario);
    let largest = controlled_largest_drop(on.tip_in.as_ref()).max(kick);
    Ok(RobustCase {
        factors,
        actuator_time_factor,
        sensor_delay_samples,
        design,
        kick_mps2: kick,
        kick_vs_nominal_uncontrolled: kick / nominal_kick,
        jerk_ratio: if jerk_on > 0.0 {
            jerk_off / jerk_on
        } else {
            f64::INFINITY
        },
        stable: settled(&on, window),
        tip_out_kick_mps2: tip_out,
        tip_out_kick_vs_nominal_uncontrolled: tip_out / nominal_tip_out_kick,
        largest_drop_mps2: largest,
        largest_drop_vs_nominal_uncontrolled: largest / nominal_kick,
    })
}

/// Runs the +-`spread` grid (3 levels per factor) on one mode; with real actuators also their
/// time constants ×0.5/1/2, with sensors the acceleration delay 0-2 samples (729 cases).
pub fn robustness(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
    spread: f64,
) -> Result<Robustness, RunError> {
    robustness_with(
        params,
        mode,
        scenario,
        cfg,
        &GridSpec::new(spread),
        &mut |_, _| {},
    )
}

/// Which robustness grid is run.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum GridExtent {
    /// The controller issue's 81 vehicles times the actuator time factors and acceleration
    /// delays of issue 14 ([`actuator_levels`], [`sensor_delay_levels`]; 729 cases with real
    /// actuators and sensors): the target.
    #[default]
    Extended,
    /// The 81 vehicles alone, at the vehicle's own actuators and acceleration delay (the
    /// extended grid's design point, ten times faster: for calibrating).
    DesignPoint,
}

impl std::fmt::Display for GridExtent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            GridExtent::Extended => "extended",
            GridExtent::DesignPoint => "design-point",
        })
    }
}

impl GridExtent {
    /// The actuator time factors and acceleration delays of this grid on the vehicle `p`.
    pub fn levels(self, p: &Params) -> (Vec<f64>, Vec<u32>) {
        match self {
            GridExtent::Extended => (actuator_levels(p), sensor_delay_levels(p)),
            GridExtent::DesignPoint => (vec![1.0], vec![p.sensors.accel_delay_samples]),
        }
    }
}

/// How a robustness grid is run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    /// Spread of each factor (fraction): the levels `1 - spread`, 1, `1 + spread`.
    pub spread: f64,
    /// What each case's controller is designed on.
    pub design: GridDesign,
    /// Which grid.
    pub extent: GridExtent,
    /// Cases run at once (threads; 1: all in the calling thread). The results do not depend on
    /// it: every case is a run of its own, and they come back in grid order.
    pub jobs: usize,
}

impl GridSpec {
    /// The controller issue's grid at `spread`, designed on the nominal vehicle, on every core.
    pub fn new(spread: f64) -> Self {
        GridSpec {
            spread,
            design: GridDesign::Nominal,
            extent: GridExtent::Extended,
            jobs: default_jobs(),
        }
    }
}

/// The machine's cores (1 when it cannot say).
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `f` over `items` on `jobs` threads, the results in the items' order; `progress(done, of)`
/// after each, in the calling thread. The first error in the items' order is returned (the
/// others stop taking items once one failed).
pub(crate) fn par_map<T: Sync, R: Send, E: Send>(
    items: &[T],
    jobs: usize,
    f: &(dyn Fn(&T) -> Result<R, E> + Sync),
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<R>, E> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let n = items.len();
    if jobs <= 1 || n <= 1 {
        let mut out = Vec::with_capacity(n);
        for it in items {
            out.push(f(it)?);
            progress(out.len(), n);
        }
        return Ok(out);
    }
    let (next, failed) = (AtomicUsize::new(0), AtomicBool::new(false));
    let mut slots: Vec<Option<R>> = (0..n).map(|_| None).collect();
    let mut first_error: Option<(usize, E)> = None;
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::channel();
        for _ in 0..jobs.min(n) {
            let (tx, next, failed) = (tx.clone(), &next, &failed);
            scope.spawn(move || {
                while !failed.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(it) = items.get(i) else { break };
                    let r = f(it);
                    if r.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    if tx.send((i, r)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut done = 0;
        for (i, r) in rx {
            match r {
                Ok(v) => {
                    slots[i] = Some(v);
                    done += 1;
                    progress(done, n);
                }
                Err(e) => {
                    if first_error.as_ref().is_none_or(|(j, _)| i < *j) {
                        first_error = Some((i, e));
                    }
                }
            }
        }
    });
    if let Some((_, e)) = first_error {
        return Err(e);
    }
    Ok(slots
        .into_iter()
        .map(|s| s.expect("every item ran: no error was sent"))
        .collect())
}

/// [`robustness`] as `spec` says (spread, design, threads), calling `progress(done, of)` after
/// each case (for a progress bar).
pub fn robustness_with(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
    spec: &GridSpec,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Robustness, RunError> {
    let GridSpec {
        spread,
        design,
        extent,
        jobs,
    } = *spec;
    let reference = grid_reference(params, mode, scenario, cfg)?;
    let levels = [1.0 - spread, 1.0, 1.0 + spread];
    let (act, delays) = extent.levels(params);
    let mut inner: Vec<(f64, f64, u32)> = Vec::new();
    for &km in &levels {
        for &ka in &act {
            for &dl in &delays {
                inner.push((km, ka, dl));
            }
        }
    }
    let mut points = Vec::new();
    for &ks in &levels {
        for &kd in &levels {
            for &kj in &levels {
                for &(km, ka, dl) in &inner {
                    points.push(GridPoint {
                        factors: [ks, kd, kj, km],
                        actuator_time_factor: ka,
                        sensor_delay_samples: dl,
                    });
                }
            }
        }
    }
    let cases = par_map(
        &points,
        jobs,
        &|&g| grid_case(params, mode, scenario, cfg, (g, design), reference),
        progress,
    )?;
    let all: Vec<&RobustCase> = cases.iter().collect();
    let (worst_kick, worst_jerk) = (worst_kick_case(&all), worst_jerk_case(&all));
    let (over_kick_limit, all_stable, pass) = judge(&all, worst_kick, worst_jerk);
    let (worst_kick, worst_jerk) = (worst_kick.clone(), worst_jerk.clone());
    // The tip-out, reported: the largest over the nominal uncontrolled tip-out kick (a NaN, no
    // tip-out, the worst as for the tip-in).
    let worst_tip_out = largest_by(&all, |c| c.tip_out_kick_vs_nominal_uncontrolled).clone();
    let worst_drop = largest_by(&all, |c| c.largest_drop_vs_nominal_uncontrolled).clone();
    let drop_over_kick_limit = all
        .iter()
        .filter(|c| {
            c.kick_vs_nominal_uncontrolled < GRID_KICK_LIMIT
                && c.largest_drop_vs_nominal_uncontrolled >= GRID_KICK_LIMIT
        })
        .count();
    let unsettled = cases.iter().filter(|c| !c.stable).cloned().collect();
    let design_point = DesignPointGrid::of(&cases, 1.0, params.sensors.accel_delay_samples);
    Ok(Robustness {
        design_point,
        mode,
        design,
        extent,
        cases: cases.len(),
        all_stable,
        unsettled,
        worst_kick_vs_nominal_uncontrolled: worst_kick.kick_vs_nominal_uncontrolled,
        worst_jerk_ratio: worst_jerk.jerk_ratio,
        over_kick_limit,
        pass,
        worst_kick_case: worst_kick,
        worst_jerk_case: worst_jerk,
        worst_tip_out_kick_vs_nominal_uncontrolled: worst_tip_out
            .tip_out_kick_vs_nominal_uncontrolled,
        worst_tip_out_case: worst_tip_out,
        worst_largest_drop_vs_nominal_uncontrolled: worst_drop.largest_drop_vs_nominal_uncontrolled,
        worst_largest_drop_case: worst_drop,
        drop_over_kick_limit,
        grid: cases,
    })
}

/// One noise seed of a robustness grid (`compare --robustness --seeds N`): its verdict and how
/// far from it, the whole grid's and its design point's.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GridSeed {
    /// The sensors' noise seed.
    pub seed: u64,
    /// Cases run.
    pub cases: usize,
    /// Every case settled.
    pub all_stable: bool,
    /// Cases whose kick over the nominal uncontrolled one is not below [`GRID_KICK_LIMIT`].
    pub over_kick_limit: usize,
    /// Largest controlled kick over the nominal uncontrolled kick.
    pub worst_kick_vs_nominal_uncontrolled: f64,
    /// Smallest jerk ratio.
    pub worst_jerk_ratio: f64,
    /// Cases within the kick limit whose largest drop is not (reported, not judged:
    /// [`RobustCase::largest_drop_mps2`]).
    pub drop_over_kick_limit: usize,
    /// Largest drop over the nominal uncontrolled kick (reported).
    pub worst_largest_drop_vs_nominal_uncontrolled: f64,
    /// The grid's targets met on this seed.
    pub pass: bool,
    /// The same at the vehicle's own actuators and acceleration delay (the controller issue's
    /// 81 vehicles).
    pub design_point: Option<DesignPointGrid>,
}

impl GridSeed {
    fn of(seed: u64, r: &Robustness) -> Self {
        GridSeed {
            seed,
            cases: r.cases,
            all_stable: r.all_stable,
            over_kick_limit: r.over_kick_limit,
            worst_kick_vs_nominal_uncontrolled: r.worst_kick_vs_nominal_uncontrolled,
            worst_jerk_ratio: r.worst_jerk_ratio,
            drop_over_kick_limit: r.drop_over_kick_limit,
            worst_largest_drop_vs_nominal_uncontrolled: r
                .worst_largest_drop_vs_nominal_uncontrolled,
            pass: r.pass,
            design_point: r.design_point.clone(),
        }
    }
}

/// A mode's robustness grid over noise seeds: a grid's target holds only if it holds on every
/// seed (with a noisy accelerometer one seed is one sample of each closed loop, and a kick
/// near the limit goes over on some seeds and not on others).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GridSeedSweep {
    /// Mode.
    pub mode: Mode,
    /// The seed whose grid is reported (`Robustness`, `grid-MODE.csv`, the worst case's traces):
    /// failed before passed, then the design point failed, then the most cases over the kick
    /// limit, then the largest worst kick.
    pub worst_seed: u64,
    /// Seeds on which the whole grid met its targets.
    pub passed: usize,
    /// Seeds on which the design point's 81 met them.
    pub design_point_passed: usize,
    /// Every seed, in order.
    pub seeds: Vec<GridSeed>,
}

/// A robustness grid run on several noise seeds ([`robustness_seeds`]).
#[derive(Debug, Clone)]
pub struct GridSeeds {
    /// Every seed's grid, in seed order.
    pub grids: Vec<(u64, Robustness)>,
    /// Their verdicts.
    pub sweep: GridSeedSweep,
    /// Where the worst seed's grid is in `grids` ([`GridSeedSweep::worst_seed`]).
    pub worst: usize,
}

/// [`robustness_with`] with the sensors' seed `first`, `first + 1`, ... (`n` seeds, one after
/// the other, each grid on `spec.jobs` threads). `progress(done, of)` counts cases over all
/// seeds.
pub fn robustness_seeds(
    params: &Params,
    mode: Mode,
    scenario: &Scenario,
    cfg: &ControllerConfig,
    spec: &GridSpec,
    (first, n): (u64, u64),
    progress: &mut dyn FnMut(usize, usize),
) -> Result<GridSeeds, RunError> {
    let n = n.max(1);
    let mut grids = Vec::new();
    for seed in first..first + n {
        let mut p = params.clone();
        p.sensors.seed = seed;
        let before = grids.len();
        let r = robustness_with(&p, mode, scenario, cfg, spec, &mut |done, of| {
            progress(before * of + done, n as usize * of)
        })?;
        grids.push((seed, r));
    }
    let seeds: Vec<GridSeed> = grids.iter().map(|(s, r)| GridSeed::of(*s, r)).collect();
    let dp_fails = |g: &GridSeed| g.design_point.as_ref().is_some_and(|d| !d.pass);
    let worst = seeds
        .iter()
        .enumerate()
        .max_by(|(_, a), (_, b)| {
            (!a.pass)
                .cmp(&!b.pass)
                .then(dp_fails(a).cmp(&dp_fails(b)))
                .then(a.over_kick_limit.cmp(&b.over_kick_limit))
                .then(
                    a.worst_kick_vs_nominal_uncontrolled
                        .total_cmp(&b.worst_kick_vs_nominal_uncontrolled),
                )
                // The first of equals (max_by takes the last).
                .then(b.seed.cmp(&a.seed))
        })
        .map(|(i, _)| i)
        .expect("at least one seed");
    let sweep = GridSeedSweep {
        mode,
        worst_seed: seeds[worst].seed,
        passed: seeds.iter().filter(|s| s.pass).count(),
        design_point_passed: seeds
            .iter()
            .filter(|s| s.design_point.as_ref().is_some_and(|d| d.pass))
            .count(),
        seeds,
    };
    Ok(GridSeeds {
        grids,
        sweep,
        worst,
    })
}

/// Writes the comparison figure of one mode (like the paper's Figs. 17-18): tip-in and tip-out
/// acceleration (reference, uncontrolled, controlled, and the measured one of a run with sensors), the controller's torque components at the
/// tip-in, and the machine torques of both runs at the tip-in and the tip-out. Legends name the
/// trace columns (`off:` the uncontrolled trace, `on:` the controlled one).
pub fn write_figure(
    path: &std::path::Path,
    mode: Mode,
    scenario: &Scenario,
    off: &Run,
    on: &Run,
) -> std::io::Result<()> {
    write_figure_titled(
        path,
        &format!("{mode}: uncontrolled (off) vs controlled (on)"),
        scenario,
        off,
        on,
    )
}

/// [`write_figure`] under a title of the caller's (which vehicle of a grid, say).
pub fn write_figure_titled(
    path: &std::path::Path,
    title: &str,
    scenario: &Scenario,
    off: &Run,
    on: &Run,
) -> std::io::Result<()> {
    use crate::plot::{PALETTE, Panel, Series, render};
    let (tin, tout) = scenario.tip_windows();
    let window = |w: Option<(f64, f64)>| w.map(|(t0, t1)| (t0 - 0.05, (t0 + 0.6).min(t1)));
    let series = |r: &Run, tag: &str, col: &str, w: (f64, f64), color, dashed| {
        let (x, y) = match (r.trace.column("t_s"), r.trace.column(col)) {
            (Ok(t), Ok(v)) => t
                .iter()
                .zip(v)
                .filter(|(ti, _)| **ti >= w.0 && **ti <= w.1)
                .map(|(a, b)| (*a, *b))
                .unzip(),
            _ => (Vec::new(), Vec::new()),
        };
        Series {
            label: format!("{tag}: {col}"),
            x,
            y,
            color,
            dashed,
        }
    };
    let machines = |w: (f64, f64)| -> Vec<Series> {
        let mut v = Vec::new();
        for (i, m) in ["ice", "fem", "rem"].iter().enumerate() {
            let col = format!("torque_{m}_nm");
            for (r, tag, dashed) in [(on, "on", false), (off, "off", true)] {
                let s = series(r, tag, &col, w, PALETTE[i], dashed);
                if s.y.iter().any(|v| *v != 0.0) {
                    v.push(s);
                }
            }
        }
        v
    };
    let mut panels = Vec::new();
    for (name, w) in [("tip-in", window(tin)), ("tip-out", window(tout))] {
        let Some(w) = w else { continue };
        panels.push(Panel {
            title: format!("{name}: vehicle acceleration (m/s2)"),
            // The measured acceleration (what the controller got) under the truth, where the
            // run had sensors.
            series: [
                series(on, "on", "accel_meas_mps2", w, PALETTE[6], false),
                series(on, "on", "accel_ref_mps2", w, PALETTE[5], true),
                series(off, "off", "accel_mps2", w, PALETTE[1], false),
                series(on, "on", "accel_mps2", w, PALETTE[0], false),
            ]
            .into_iter()
            .filter(|s| !s.x.is_empty())
            .collect(),
            ..Default::default()
        });
    }
    if let Some(w) = window(tin) {
        panels.push(Panel {
            title: "tip-in, controlled: torque components at the wheels (Nm)".into(),
            series: vec![
                series(on, "on", "u_ff_nm", w, PALETTE[0], false),
                series(on, "on", "u_dob_nm", w, PALETTE[3], false),
                series(on, "on", "u_pd_nm", w, PALETTE[2], false),
                series(on, "on", "u_damp_nm", w, PALETTE[4], false),
                series(on, "on", "u_applied_nm", w, PALETTE[5], true),
            ],
            ..Default::default()
        });
        panels.push(Panel {
            title: "tip-in: machine torques (Nm, within limits)".into(),
            series: machines(w),
            ..Default::default()
        });
    }
    if let Some(w) = window(tout) {
        panels.push(Panel {
            title: "tip-out: machine torques (Nm, within limits)".into(),
            series: machines(w),
            ..Default::default()
        });
    }
    render(path, title, "time (s)", &panels, 1200)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_parallel_grid_keeps_the_grids_order_and_its_first_error() {
        let items: Vec<u64> = (0..60).collect();
        let square = |&i: &u64| -> Result<u64, RunError> {
            // Later items finish first now and then: the order must not come from completion.
            std::thread::sleep(std::time::Duration::from_micros((60 - i) * 20 % 300));
            Ok(i * i)
        };
        let want: Vec<u64> = items.iter().map(|i| i * i).collect();
        for jobs in [1, 2, 3, 8, 100] {
            let mut calls = Vec::new();
            let got = par_map(&items, jobs, &square, &mut |done, of| {
                calls.push((done, of))
            })
            .unwrap();
            assert_eq!(got, want, "jobs {jobs}");
            assert_eq!(
                calls,
                (1..=60).map(|d| (d, 60)).collect::<Vec<_>>(),
                "jobs {jobs}"
            );
        }
        let failing = |&i: &u64| -> Result<u64, RunError> {
            if i == 37 || i == 41 {
                Err(RunError::TooLong {
                    steps: i,
                    columns: 0,
                    gib: 0.0,
                })
            } else {
                Ok(i)
            }
        };
        for jobs in [1, 2, 8] {
            match par_map(&items, jobs, &failing, &mut |_, _| {}) {
                Err(RunError::TooLong { steps, .. }) => assert_eq!(steps, 37, "jobs {jobs}"),
                other => panic!("jobs {jobs}: {other:?}"),
            }
        }
    }

    /// A tip-in whose first drop (the kick) is small and a later one large: the largest drop is
    /// the later one, the kick the first.
    #[test]
    fn the_largest_drop_is_the_later_one_the_kick_the_first() {
        // Piecewise linear, 1 kHz: up to 1 at 0.1 s, 0.1 down by 0.13 s, back up to 1.2 by
        // 0.2 s, then 0.4 down by 0.25 s, settled at 0.9.
        let knots = [
            (0.0, 0.0),
            (0.1, 1.0),
            (0.13, 0.9),
            (0.2, 1.2),
            (0.25, 0.8),
            (0.3, 0.9),
            (2.0, 0.9),
        ];
        let t: Vec<f64> = (0..2000).map(|k| k as f64 * 1e-3).collect();
        let a: Vec<f64> = t
            .iter()
            .map(|&x| {
                let i = knots.windows(2).position(|w| x <= w[1].0).unwrap();
                let ((t0, a0), (t1, a1)) = (knots[i], knots[i + 1]);
                a0 + (a1 - a0) * (x - t0) / (t1 - t0)
            })
            .collect();
        let m = crate::metrics::tip_metrics(
            &t,
            &a,
            0.0,
            2.0,
            crate::metrics::Tip::In,
            &Default::default(),
        )
        .unwrap();
        assert!((m.kick_mps2.unwrap() - 0.1).abs() < 1e-9, "{m:?}");
        assert!(
            (controlled_largest_drop(Some(&m)) - 0.4).abs() < 1e-9,
            "{m:?}"
        );
        assert_eq!(controlled_largest_drop(None), 0.0);
    }

    /// Settled: the noise the loops pass is not an oscillation (below the floor a late
    /// half-second noisier than the one before still settles); a growing oscillation above the
    /// floor, one over 0.1 m/s^2 and one that does not end are not.
    #[test]
    fn a_run_has_settled_when_what_is_left_is_noise_not_when_an_oscillation_grows() {
        let t: Vec<f64> = (0..6000).map(|k| k as f64 * 1e-3).collect();
        let window = (1.0, 6.0);
        let with = |f: &dyn Fn(f64) -> f64| t.iter().map(|&x| 1.8 + f(x)).collect::<Vec<f64>>();
        // A deterministic stand-in for noise: a 97 Hz ripple whose amplitude steps from 0.008 to
        // 0.014 at 5.5 s (peak-to-peak 0.016 -> 0.028: more than 0.01 larger).
        let noise = |x: f64| {
            let amp = if x < 5.5 { 0.008 } else { 0.014 };
            amp * (2.0 * std::f64::consts::PI * 97.0 * x).sin()
        };
        assert!(settled_trace(&t, &with(&noise), window));
        // The same step an order larger, 0.04 -> 0.07 peak-to-peak: above the floor, growing.
        let larger = |x: f64| 2.5 * noise(x);
        assert!(!settled_trace(&t, &with(&larger), window));
        // An oscillation growing at 1/s (an unstable pole): 0.06 peak-to-peak by 5.5 s.
        let growing =
            |x: f64| 0.03 * (x - 5.5).exp() * (2.0 * std::f64::consts::PI * 8.0 * x).sin();
        assert!(!settled_trace(&t, &with(&growing), window));
        // Sustained above the band: 0.12 peak-to-peak throughout.
        let sustained = |x: f64| 0.06 * (2.0 * std::f64::consts::PI * 8.0 * x).sin();
        assert!(!settled_trace(&t, &with(&sustained), window));
        // Sustained within it, not growing: settled (a steady limit cycle of 0.08 is judged by
        // the kick, not here).
        let small = |x: f64| 0.04 * (2.0 * std::f64::consts::PI * 8.0 * x).sin();
        assert!(settled_trace(&t, &with(&small), window));
        // Unbounded.
        let mut nan = with(&noise);
        nan[3000] = f64::NAN;
        assert!(!settled_trace(&t, &nan, window));
    }

    #[test]
    fn the_design_point_grid_judges_only_its_own_cases() {
        let case = |ka: f64, dl: u32, kick: f64, jerk: f64, stable: bool| RobustCase {
            factors: [1.0; 4],
            actuator_time_factor: ka,
            sensor_delay_samples: dl,
            design: GridDesign::Nominal,
            kick_mps2: kick,
            kick_vs_nominal_uncontrolled: kick,
            jerk_ratio: jerk,
            stable,
            tip_out_kick_mps2: 0.01,
            tip_out_kick_vs_nominal_uncontrolled: 0.01,
            largest_drop_mps2: kick,
            largest_drop_vs_nominal_uncontrolled: kick,
        };
        // The extension fails everything; the design point (x1, 1 sample) only its own.
        let mut grid = vec![
            case(2.0, 1, 0.9, 1.0, false),
            case(1.0, 2, 0.8, 2.0, false),
            case(0.5, 0, 0.7, 3.0, true),
        ];
        grid.push(case(1.0, 1, 0.1, 9.0, true));
        grid.push(case(1.0, 1, 0.2, 5.0, true));
        let d = DesignPointGrid::of(&grid, 1.0, 1).unwrap();
        assert_eq!(
            d,
            DesignPointGrid {
                actuator_time_factor: 1.0,
                sensor_delay_samples: 1,
                cases: 2,
                all_stable: true,
                worst_kick_vs_nominal_uncontrolled: 0.2,
                over_kick_limit: 0,
                worst_jerk_ratio: 5.0,
                pass: true,
            }
        );
        // Each target fails it on its own.
        for (bad, why) in [
            (
                case(1.0, 1, GRID_KICK_LIMIT, 9.0, true),
                "kick at the limit",
            ),
            (case(1.0, 1, 0.1, 3.9, true), "jerk ratio below 4"),
            (case(1.0, 1, 0.1, 9.0, false), "unsettled"),
            (
                case(1.0, 1, f64::NAN, 9.0, true),
                "no nominal kick to judge by",
            ),
        ] {
            let mut g = grid.clone();
            g.push(bad);
            let d = DesignPointGrid::of(&g, 1.0, 1).unwrap();
            assert!(!d.pass, "{why}: {d:?}");
            assert_eq!(d.cases, 3, "{why}");
        }
        // A delay the grid does not have: nothing to judge.
        assert_eq!(DesignPointGrid::of(&grid, 1.0, 3), None);
    }

    #[test]
    fn the_grid_spans_actuators_and_sensor_delays_only_where_the_vehicle_has_them() {
        let ideal = Params::paper();
        assert_eq!(actuator_levels(&ideal), vec![1.0]);
        assert_eq!(sensor_delay_levels(&ideal), vec![0]);
        let mut real = ideal.with_typical_actuators();
        real.sensors.accel_noise_rms_mps2 = 0.03;
        real.sensors.accel_delay_samples = 1;
        assert_eq!(actuator_levels(&real), vec![0.5, 1.0, 2.0]);
        assert_eq!(sensor_delay_levels(&real), vec![0, 1, 2]);
        // A vehicle with a longer delay has its own on the grid too (its design point).
        let mut late = real.clone();
        late.sensors.accel_delay_samples = 3;
        assert_eq!(sensor_delay_levels(&late), vec![0, 1, 2, 3]);
        // Time constants and delay scaled, limits kept.
        let slow = scale_actuators(&real, 2.0);
        assert_eq!(
            slow.rem.torque_time_constant_s,
            2.0 * real.rem.torque_time_constant_s
        );
        assert_eq!(
            slow.fem.torque_time_constant_s,
            2.0 * real.fem.torque_time_constant_s
        );
        assert_eq!(slow.ice.torque_delay_s, 2.0 * real.ice.torque_delay_s);
        assert_eq!(
            slow.ice.manifold_time_constant_s,
            2.0 * real.ice.manifold_time_constant_s
        );
        assert_eq!(
            slow.rem.torque_rate_limit_nm_per_s,
            real.rem.torque_rate_limit_nm_per_s
        );
        assert_eq!(
            slow.ice.spark_reduction_limit_nm,
            real.ice.spark_reduction_limit_nm
        );
        // Ideal stays ideal.
        assert!(scale_actuators(&ideal, 2.0).ideal_actuators());
    }
}
