//! Drivability of transitions: gear shifts, mode switches and engine starts (issue 13), on any
//! trace with the switchable plant's columns (`mode`, `gear`, `tcu_phase`, the clutches' slip,
//! lock and torque: [`hil_runtime::stepper::SWITCHING_COLUMNS`]).
//!
//! # Finding the transitions
//!
//! A transition is a run of rows whose `tcu_phase` is not 0 (the vehicle's control unit is
//! sequencing one); a trace without that column (a measurement) has one wherever `mode` or
//! `gear` changes, spanning the [`CHANGE_WINDOW_S`] around it. Its kind is what differs between
//! its first row and the row where it has settled: the gear (a shift), the mode (a switch), or
//! neither (an engine start, or a request that changed nothing).
//!
//! # Metrics
//!
//! On the acceleration `a(t)` over the window from the transition's start `t0` to its end `t1`
//! plus [`SETTLE_S`] (the lock-up's oscillation; cut at the next transition or the trace's end):
//!
//! - **duration**: `t1 - t0`, request to completion (the "shift time" of List & Schoeggl 1998,
//!   "Objective evaluation of vehicle driveability", SAE 980204, and AVL Drive 2010);
//! - **torque interruption**: the acceleration before the transition (mean over the 0.1 s
//!   before `t0`) minus the lowest within `[t0, t1]`, m/s², and as % of the one before (the
//!   "torque hole" of a shift, Wei & Rizzoni 2004, SAE 2004-01-1338; List & Schoeggl 1998);
//! - **peak-to-peak acceleration** over the window, m/s², and **peak-to-peak jerk**, m/s³, with
//!   the jerk `da/dt` as the difference over ±5 ms (a first-order look at the driver's
//!   sensation that 1 ms noise would swamp; Wei & Rizzoni 2004 rate jerk in m/s³);
//! - **lock-up jerk** ("clunk"): the largest `|da/dt|` within ±[`LOCKUP_WINDOW_S`] of a clutch
//!   lock-up (a `locked_cl*` column going 0 → 1): the dynamic torque when the slip ends, the
//!   engagement-quality criterion of Szadkowski 1991, "Shiftability and shift quality issues in
//!   clutch-transmission systems", SAE 912697; Hwang et al. 2011 for an HEV's engine clutch);
//! - **clutch slip energy**: `sum over clutches of integral |T_cl * slip_cl| dt`, J (Szadkowski
//!   1991: the engagement's heat, its wear);
//! - the paper's **kick** and **jerk** (§2, [`crate::metrics`]) on the window, taken as a tip-in
//!   when the acceleration's largest excursion from `a(t0)` is up and as a tip-out when down.

use hil_runtime::trace::Table;
use plant::Mode;

use crate::metrics::{MetricsConfig, Tip, tip_metrics};

/// Settling time counted after a transition completes, s.
pub const SETTLE_S: f64 = 0.5;
/// Half-width of the window around a lock-up in which its jerk is taken, s.
pub const LOCKUP_WINDOW_S: f64 = 0.05;
/// Window of a transition found by a `mode`/`gear` change alone: this long before and after, s.
pub const CHANGE_WINDOW_S: f64 = 0.5;
/// Half-width of the difference that makes the jerk, s.
pub const JERK_HALF_WIDTH_S: f64 = 0.005;

/// What changed.
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum TransitionKind {
    /// The AMT changed gear.
    Shift {
        /// Gear before.
        from_gear: u32,
        /// Gear after.
        to_gear: u32,
    },
    /// The operating mode changed.
    ModeSwitch {
        /// Mode before.
        from: Mode,
        /// Mode after.
        to: Mode,
    },
    /// Neither: an engine start (or a request that changed nothing).
    EngineStart,
}

impl TransitionKind {
    /// A short name: `shift 2-3`, `cd -> cs-parallel`, `engine start`.
    pub fn label(&self) -> String {
        match self {
            TransitionKind::Shift { from_gear, to_gear } => format!("shift {from_gear}-{to_gear}"),
            TransitionKind::ModeSwitch { from, to } => format!("{from} -> {to}"),
            TransitionKind::EngineStart => "engine start".into(),
        }
    }
}

/// The drivability of one transition (see the module docs for each definition).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct TransitionMetrics {
    /// What changed.
    pub kind: TransitionKind,
    /// Start (request), s.
    pub t_start_s: f64,
    /// Completion, s.
    pub t_end_s: f64,
    /// s.
    pub duration_s: f64,
    /// Mean acceleration over the 0.1 s before the start, m/s².
    pub accel_before_mps2: f64,
    /// m/s².
    pub torque_interruption_mps2: f64,
    /// % of the acceleration before (None when that is below 0.1 m/s²).
    pub torque_interruption_pct: Option<f64>,
    /// m/s².
    pub peak_to_peak_mps2: f64,
    /// m/s³.
    pub jerk_peak_to_peak_mps3: f64,
    /// Clutch lock-ups in the window.
    pub lockups: u32,
    /// Largest |jerk| around a lock-up, m/s³ (None without one).
    pub lockup_jerk_mps3: Option<f64>,
    /// J.
    pub slip_energy_j: f64,
    /// The paper's kick on the window, m/s² (None: no oscillation above the prominence).
    pub kick_mps2: Option<f64>,
    /// The paper's jerk (sum of five drops) on the window, m/s².
    pub jerk_mps2: Option<f64>,
}

/// The transitions of a trace and their metrics; empty for a trace without `mode`/`gear`.
pub fn transitions(trace: &Table) -> Vec<TransitionMetrics> {
    let (Ok(t), Ok(a)) = (trace.column("t_s"), trace.column("accel_mps2")) else {
        return Vec::new();
    };
    let (Ok(mode), Ok(gear)) = (trace.column("mode"), trace.column("gear")) else {
        return Vec::new();
    };
    let n = t.len();
    if n < 3 {
        return Vec::new();
    }
    let dt = (t[n - 1] - t[0]) / (n - 1) as f64;
    let steps = |s: f64| (s / dt).round() as usize;
    // [start, end] row ranges.
    let mut spans: Vec<(usize, usize)> = Vec::new();
    match trace.column("tcu_phase") {
        Ok(phase) => {
            let mut i = 0;
            while i < n {
                if phase[i] != 0.0 {
                    let s = i;
                    while i + 1 < n && phase[i + 1] != 0.0 {
                        i += 1;
                    }
                    spans.push((s, i));
                }
                i += 1;
            }
        }
        Err(_) => {
            for i in 1..n {
                if mode[i] != mode[i - 1] || gear[i] != gear[i - 1] {
                    let s = i.saturating_sub(steps(CHANGE_WINDOW_S));
                    let e = (i + steps(CHANGE_WINDOW_S)).min(n - 1);
                    match spans.last_mut() {
                        Some(last) if s <= last.1 => last.1 = e,
                        _ => spans.push((s, e)),
                    }
                }
            }
        }
    }
    let jerk_hw = steps(JERK_HALF_WIDTH_S).max(1);
    let jerk = |i: usize| {
        let (lo, hi) = (i.saturating_sub(jerk_hw), (i + jerk_hw).min(n - 1));
        (a[hi] - a[lo]) / (t[hi] - t[lo])
    };
    let locked: Vec<&[f64]> = ["locked_cl1", "locked_cl2"]
        .iter()
        .filter_map(|c| trace.column(c).ok())
        .collect();
    let slip_power: Vec<(&[f64], &[f64])> = [
        ("torque_cl1_nm", "slip_cl1_rad_s"),
        ("torque_cl2_nm", "slip_cl2_rad_s"),
    ]
    .iter()
    .filter_map(|(tq, sl)| Some((trace.column(tq).ok()?, trace.column(sl).ok()?)))
    .collect();
    let mut out = Vec::with_capacity(spans.len());
    for (k, &(s, e)) in spans.iter().enumerate() {
        let next = spans.get(k + 1).map_or(n, |x| x.0);
        let w_end = (e + steps(SETTLE_S))
            .min(next.saturating_sub(1))
            .min(n - 1)
            .max(e);
        let before: Vec<f64> = a[s.saturating_sub(steps(0.1))..s.max(1)].to_vec();
        let accel_before = before.iter().sum::<f64>() / before.len() as f64;
        let min_during = a[s..=e].iter().cloned().fold(f64::INFINITY, f64::min);
        let interruption = (accel_before - min_during).max(0.0);
        let win = &a[s..=w_end];
        let max = win.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let min = win.iter().cloned().fold(f64::INFINITY, f64::min);
        let (mut jmax, mut jmin) = (f64::NEG_INFINITY, f64::INFINITY);
        for i in s..=w_end {
            let j = jerk(i);
            jmax = jmax.max(j);
            jmin = jmin.min(j);
        }
        let mut lockups = 0;
        let mut lockup_jerk: Option<f64> = None;
        for col in &locked {
            for i in s.max(1)..=w_end {
                if col[i - 1] == 0.0 && col[i] == 1.0 {
                    lockups += 1;
                    let lw = steps(LOCKUP_WINDOW_S);
                    let peak = (i.saturating_sub(lw)..=(i + lw).min(n - 1))
                        .map(|j| jerk(j).abs())
                        .fold(0.0, f64::max);
                    lockup_jerk = Some(lockup_jerk.map_or(peak, |x: f64| x.max(peak)));
                }
            }
        }
        let mut energy = 0.0;
        for (tq, sl) in &slip_power {
            for i in s..w_end {
                let p0 = (tq[i] * sl[i]).abs();
                let p1 = (tq[i + 1] * sl[i + 1]).abs();
                energy += 0.5 * (p0 + p1) * (t[i + 1] - t[i]);
            }
        }
        let up = max - a[s] >= a[s] - min;
        let tip = if up { Tip::In } else { Tip::Out };
        let paper = tip_metrics(
            t,
            a,
            t[s],
            t[w_end] + 0.5 * dt,
            tip,
            &MetricsConfig::default(),
        )
        .ok();
        let g = |i: usize| gear[i].round().max(0.0) as u32;
        let m = |i: usize| Mode::ALL.get(mode[i].round().max(0.0) as usize).copied();
        let kind = if g(s) != g(w_end) {
            TransitionKind::Shift {
                from_gear: g(s),
                to_gear: g(w_end),
            }
        } else {
            match (m(s), m(w_end)) {
                (Some(from), Some(to)) if from != to => TransitionKind::ModeSwitch { from, to },
                _ => TransitionKind::EngineStart,
            }
        };
        out.push(TransitionMetrics {
            kind,
            t_start_s: t[s],
            t_end_s: t[e],
            duration_s: t[e] - t[s],
            accel_before_mps2: accel_before,
            torque_interruption_mps2: interruption,
            torque_interruption_pct: (accel_before > 0.1)
                .then(|| 100.0 * interruption / accel_before),
            peak_to_peak_mps2: max - min,
            jerk_peak_to_peak_mps3: jmax - jmin,
            lockups,
            lockup_jerk_mps3: lockup_jerk,
            slip_energy_j: energy,
            kick_mps2: paper.as_ref().and_then(|p| p.kick_mps2),
            jerk_mps2: paper.as_ref().and_then(|p| p.jerk_mps2),
        });
    }
    out
}
