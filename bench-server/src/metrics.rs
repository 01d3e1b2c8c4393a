//! Drivability metrics (paper §2, Fig. 2) and model-validation metrics (paper §5, eqs. 15-16),
//! on any acceleration trace, simulated or measured.
//!
//! # Definitions
//!
//! All tip-in metrics are taken on `s(t) = a(t) - a(t0)` over the window `t0 <= t < t_end`, where
//! `a(t0)` is the sample at the input time (the last sample at or before `t0`). Tip-out metrics are
//! the same on the mirrored signal `s(t) = -(a(t) - a(t0))`.
//!
//! - **Turning points.** A zig-zag filter with a prominence `delta` (default 0.05 m/s^2, see
//!   [`MetricsConfig`]) finds alternating maxima and minima of `s`: a maximum is confirmed once `s`
//!   has fallen `delta` below it, a minimum once `s` has risen `delta` above it. Ripples smaller
//!   than `delta` are ignored; the first maximum must also rise at least `delta` above the
//!   baseline, so a dip right after the input is not taken for an oscillation.
//! - **Drops.** A drop runs from a maximum to the following minimum, counted only down to its
//!   lowest point on the oscillation's time scale, and only if that part is at least `delta`:
//!   within twice the rise time to the first maximum, `t_peak + 2 (t_first_peak - t0)`, or for
//!   a later maximum twice the time from the one before, `t_peak + 2 (t_peak - t_prev_peak)`,
//!   the longer. An oscillation's next minimum comes about half a period (about one rise time)
//!   after its maximum, while a slow decline over seconds is the operating point
//!   drifting (the pedal map's acceleration falls as the speed rises, road load grows), not "the
//!   acceleration oscillation" the paper's kick is the amplitude of. This holds whether the
//!   descent is still under way at the end of the window or turns at last (a decline of 0.08
//!   m/s^2 over a second that then rises by `delta` is no kick of 0.08).
//! - **kick**: the first drop, from the first maximum to the following minimum, m/s^2.
//! - **jerk**: the sum of the first five drops (maximum to following minimum), m/s^2. (The paper's
//!   figures, kick 2.66 and jerk 4.58 m/s^2, only fit a sum, not a mean or a maximum.)
//! - **initial bump**: `atan(slope)` in degrees, with `slope` in (m/s^2)/s taken as the mean slope
//!   of the initial rise between the 10 % and 90 % crossings of the first maximum's height
//!   (crossing times interpolated linearly between samples); 90 deg for a rise within one sample.
//! - **response time**: from `t0` to the first time `s` reaches 0.5 m/s^2 (interpolated), s.
//!
//! Validation: `|a|rms = sqrt(1/T int (a_meas - a_sim)^2 dt)` (eq. 15) and
//! `|v|rel = 1/T int |v_meas - v_sim| / |v_meas| dt` (eq. 16, in %), trapezoidal over the measured
//! time grid with the simulated trace interpolated onto it; samples with `|v_meas|` below
//! [`V_REL_MIN_SPEED_MPS`] are left out of eq. 16, where it divides by zero. The model is valid
//! when `|a|rms < 0.5 m/s^2` and `|v|rel < 5 %` (the paper's limits).
//!
//! The dominant oscillation frequency is the highest peak of the amplitude spectrum of the jerk
//! `da/dt` (finite differences, Hann window, evaluated on a 0.05 Hz grid from 0.5 to 50 Hz): the
//! derivative whitens the steps of a tip-in, whose 1/f spectrum would otherwise mask the driveline
//! peaks seen in the paper's Figs. 10, 12 and 14.

/// Tuning of the metric definitions.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MetricsConfig {
    /// Smallest oscillation that counts, m/s^2.
    pub prominence_mps2: f64,
    /// The response threshold, m/s^2 (paper: 0.5).
    pub response_threshold_mps2: f64,
    /// Drops summed into jerk (paper: 5).
    pub jerk_drops: usize,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            prominence_mps2: 0.05,
            response_threshold_mps2: 0.5,
            jerk_drops: 5,
        }
    }
}

/// Below this measured speed (m/s) a sample is left out of `|v|rel`.
pub const V_REL_MIN_SPEED_MPS: f64 = 0.5;

/// Tip-in or tip-out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Tip {
    /// Pedal pressed: metrics on `a`.
    In,
    /// Pedal released: metrics on `-a`.
    Out,
}

/// Which acceleration of a trace a figure was computed on (issue 14: drivability on the truth,
/// validation on the measurement).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum AccelSignal {
    /// `accel_mps2`: the plant's true acceleration (a vehicle log's only one).
    #[serde(rename = "accel_mps2")]
    True,
    /// `accel_meas_mps2`: what the sensors gave the controller (a run with sensors or sensor
    /// faults).
    #[serde(rename = "accel_meas_mps2")]
    Measured,
}

impl AccelSignal {
    /// The trace column.
    pub fn column(self) -> &'static str {
        match self {
            AccelSignal::True => "accel_mps2",
            AccelSignal::Measured => "accel_meas_mps2",
        }
    }

    /// The measured acceleration of a trace that records one, else its only one.
    pub fn measured_of(trace: &hil_runtime::trace::Table) -> AccelSignal {
        match trace.column(AccelSignal::Measured.column()) {
            Ok(_) => AccelSignal::Measured,
            Err(_) => AccelSignal::True,
        }
    }
}

/// Metrics of one tip-in or tip-out. `None` where the signal does not have the feature (no
/// oscillation, never reaches the threshold).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct TipMetrics {
    /// Input time, s.
    pub t0_s: f64,
    /// Window end, s.
    pub t_end_s: f64,
    /// m/s^2.
    pub kick_mps2: Option<f64>,
    /// m/s^2.
    pub jerk_mps2: Option<f64>,
    /// deg.
    pub bump_deg: Option<f64>,
    /// Slope behind `bump_deg`, (m/s^2)/s.
    pub bump_slope_mps3: Option<f64>,
    /// s.
    pub response_time_s: Option<f64>,
    /// Every drop found (maximum to following minimum), m/s^2.
    pub drops_mps2: Vec<f64>,
    /// Height of the first maximum above the baseline, m/s^2.
    pub first_peak_mps2: Option<f64>,
    /// Why each null metric is null (one entry per null metric, in field order).
    pub why_null: Vec<NullMetric>,
    /// The acceleration they were computed on: drivability is the true one's, always.
    pub accel_signal: AccelSignal,
}

/// A metric of [`TipMetrics`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// `kick_mps2`.
    KickMps2,
    /// `jerk_mps2`.
    JerkMps2,
    /// `bump_deg`.
    BumpDeg,
    /// `response_time_s`.
    ResponseTimeS,
}

/// Why a metric has no value.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum NullReason {
    /// No oscillation (or first rise) larger than the prominence: nothing to measure.
    BelowProminence {
        /// The prominence used, m/s^2.
        prominence_mps2: f64,
    },
    /// The response never reached the threshold within the window.
    NotReached {
        /// The threshold, m/s^2.
        threshold_mps2: f64,
    },
    /// The window holds steps where the plant did not apply the controller's command (held,
    /// safe state, ramping back) or injected faults: its metrics would describe the bench's
    /// fallback, not the controller.
    InvalidWindow {
        /// What the window holds.
        why: String,
    },
}

/// A null metric and its reason.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct NullMetric {
    /// Which.
    pub metric: Metric,
    /// Why.
    #[serde(flatten)]
    pub reason: NullReason,
}

impl TipMetrics {
    /// Every metric nulled with `why` (a window that cannot be rated: fail closed).
    pub fn invalidate(&mut self, why: String) {
        self.kick_mps2 = None;
        self.jerk_mps2 = None;
        self.bump_deg = None;
        self.bump_slope_mps3 = None;
        self.response_time_s = None;
        self.drops_mps2.clear();
        self.first_peak_mps2 = None;
        self.why_null = [
            Metric::KickMps2,
            Metric::JerkMps2,
            Metric::BumpDeg,
            Metric::ResponseTimeS,
        ]
        .into_iter()
        .map(|metric| NullMetric {
            metric,
            reason: NullReason::InvalidWindow { why: why.clone() },
        })
        .collect();
    }

    /// The reason `metric` is null (None: it has a value).
    pub fn why_null(&self, metric: Metric) -> Option<&NullReason> {
        self.why_null
            .iter()
            .find(|n| n.metric == metric)
            .map(|n| &n.reason)
    }
}

/// Why the window `[t0, t_end)` of a trace cannot be rated: the steps in it whose command the
/// plant did not apply (`command_state` 1 held, 2 safe, 3 ramping, 4 derated) or with injected
/// `faults`.
/// None when it is clean or the trace has neither column (a measured trace).
pub fn window_problem(
    t: &[f64],
    command_state: Option<&[f64]>,
    faults: Option<&[f64]>,
    t0: f64,
    t_end: f64,
) -> Option<String> {
    let idx: Vec<usize> = (0..t.len())
        .filter(|&i| t[i] >= t0 && t[i] < t_end)
        .collect();
    let count =
        |col: Option<&[f64]>, v: f64| col.map_or(0, |c| idx.iter().filter(|&&i| c[i] == v).count());
    let (held, safe, ramp, derated) = (
        count(command_state, 1.0),
        count(command_state, 2.0),
        count(command_state, 3.0),
        count(command_state, 4.0),
    );
    let faulted = faults.map_or(0, |c| idx.iter().filter(|&&i| c[i] != 0.0).count());
    if held + safe + ramp + derated + faulted == 0 {
        return None;
    }
    let mut parts = Vec::new();
    for (n, what) in [
        (held, "held-command"),
        (safe, "safe-state"),
        (ramp, "ramping"),
        (derated, "derated"),
        (faulted, "faulted"),
    ] {
        if n > 0 {
            parts.push(format!("{n} {what}"));
        }
    }
    Some(format!("{} steps in [{t0}, {t_end}) s", parts.join(", ")))
}

/// Metrics that cannot be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct MetricsError(pub String);

/// Linear interpolation of the time at which the segment (t0, y0)-(t1, y1) reaches `level`.
fn cross_time(t0: f64, y0: f64, t1: f64, y1: f64, level: f64) -> f64 {
    if y1 == y0 {
        t1
    } else {
        t0 + (t1 - t0) * (level - y0) / (y1 - y0)
    }
}

/// Tip-in or tip-out metrics of `(t, a)` for an input at `t0`, over `t0 <= t < t_end`.
pub fn tip_metrics(
    t: &[f64],
    a: &[f64],
    t0: f64,
    t_end: f64,
    tip: Tip,
    cfg: &MetricsConfig,
) -> Result<TipMetrics, MetricsError> {
    if t.len() != a.len() {
        return Err(MetricsError(
            "time and acceleration differ in length".into(),
        ));
    }
    if t_end.is_nan() || t0.is_nan() || t_end <= t0 {
        return Err(MetricsError(format!(
            "window is empty: t_end {t_end} <= t0 {t0}"
        )));
    }
    let start = match t.iter().rposition(|&ti| ti <= t0) {
        Some(i) => i,
        None => {
            return Err(MetricsError(format!(
                "t0 = {t0} s is before the first sample ({} s)",
                t.first().copied().unwrap_or(f64::NAN)
            )));
        }
    };
    let end = t.partition_point(|&ti| ti < t_end);
    if end < start + 3 {
        return Err(MetricsError(format!(
            "too short: {} samples in [{t0}, {t_end}) s, need at least 3",
            end.saturating_sub(start)
        )));
    }
    let sign = match tip {
        Tip::In => 1.0,
        Tip::Out => -1.0,
    };
    let base = a[start];
    let s = |i: usize| sign * (a[i] - base);

    // Response time.
    let thr = cfg.response_threshold_mps2;
    let mut response = None;
    for i in start + 1..end {
        if s(i) >= thr {
            let tc = cross_time(t[i - 1], s(i - 1), t[i], s(i), thr);
            response = Some(tc - t0);
            break;
        }
    }

    // Zig-zag turning points.
    let delta = cfg.prominence_mps2;
    // The drop from the maximum at `peak` (`peak_v`) to the lowest point of `peak..until` on the
    // oscillation's time scale after it (module docs), if at least `delta`: within twice the
    // rise time to the first maximum, or twice the time from the maximum before, the longer.
    let on_scale = |first: Option<(usize, f64)>,
                    prev: Option<usize>,
                    peak: usize,
                    peak_v: f64,
                    until: usize| {
        let (ip, _) = first?;
        let rise = t[ip] - t0;
        let scale = 2.0 * prev.map_or(rise, |p| rise.max(t[peak] - t[p]));
        let horizon = t[peak] + scale;
        let low = (peak..until)
            .take_while(|&i| t[i] <= horizon)
            .map(s)
            .fold(f64::INFINITY, f64::min);
        (peak_v - low >= delta).then_some(peak_v - low)
    };
    let mut drops = Vec::new();
    let mut first_peak: Option<(usize, f64)> = None;
    let mut rising = true;
    let mut ext_i = start;
    let mut ext_v = s(start);
    let mut peak_v = f64::NAN;
    let mut peak_i = start;
    let mut prev_peak: Option<usize> = None;
    for i in start + 1..end {
        let v = s(i);
        if rising {
            if v > ext_v {
                ext_i = i;
                ext_v = v;
            } else if v < ext_v - delta && ext_v >= delta {
                if first_peak.is_none() {
                    first_peak = Some((ext_i, ext_v));
                }
                peak_v = ext_v;
                if first_peak.is_some_and(|(ip, _)| ip != ext_i) {
                    prev_peak = Some(peak_i);
                }
                peak_i = ext_i;
                rising = false;
                ext_i = i;
                ext_v = v;
            }
        } else if v < ext_v {
            ext_i = i;
            ext_v = v;
        } else if v > ext_v + delta {
            // A minimum confirmed long after its maximum (a slow decline that turns at last)
            // counts, like an unfinished descent, only on the oscillation's time scale.
            if let Some(d) = on_scale(first_peak, prev_peak, peak_i, peak_v, ext_i + 1) {
                drops.push(d);
            }
            rising = true;
            ext_i = i;
            ext_v = v;
        }
    }
    if !rising && let Some(d) = on_scale(first_peak, prev_peak, peak_i, peak_v, end) {
        // An unfinished descent: only its part on the oscillation's time scale (module docs).
        drops.push(d);
    }

    // Initial bump between the 10 % and 90 % crossings of the first maximum.
    let (bump_slope, bump_deg) = match first_peak {
        Some((ip, h)) => {
            let mut t10 = None;
            let mut t90 = None;
            for i in start + 1..=ip {
                if t10.is_none() && s(i) >= 0.1 * h {
                    t10 = Some(cross_time(t[i - 1], s(i - 1), t[i], s(i), 0.1 * h));
                }
                if t90.is_none() && s(i) >= 0.9 * h {
                    t90 = Some(cross_time(t[i - 1], s(i - 1), t[i], s(i), 0.9 * h));
                }
            }
            match (t10, t90) {
                (Some(a10), Some(a90)) if a90 > a10 => {
                    let slope = 0.8 * h / (a90 - a10);
                    (Some(slope), Some(slope.atan().to_degrees()))
                }
                (Some(_), Some(_)) => (Some(f64::INFINITY), Some(90.0)),
                _ => (None, None),
            }
        }
        None => (None, None),
    };
    let n = cfg.jerk_drops.min(drops.len());
    let below = || NullReason::BelowProminence {
        prominence_mps2: cfg.prominence_mps2,
    };
    let mut why_null = Vec::new();
    if drops.is_empty() {
        for metric in [Metric::KickMps2, Metric::JerkMps2] {
            why_null.push(NullMetric {
                metric,
                reason: below(),
            });
        }
    }
    if bump_deg.is_none() {
        why_null.push(NullMetric {
            metric: Metric::BumpDeg,
            reason: below(),
        });
    }
    if response.is_none() {
        why_null.push(NullMetric {
            metric: Metric::ResponseTimeS,
            reason: NullReason::NotReached {
                threshold_mps2: thr,
            },
        });
    }
    Ok(TipMetrics {
        why_null,
        accel_signal: AccelSignal::True,
        t0_s: t0,
        t_end_s: t_end,
        kick_mps2: drops.first().copied(),
        jerk_mps2: if drops.is_empty() {
            None
        } else {
            Some(drops[..n].iter().sum())
        },
        bump_deg,
        bump_slope_mps3: bump_slope.filter(|v| v.is_finite()),
        response_time_s: response,
        drops_mps2: drops,
        first_peak_mps2: first_peak.map(|p| p.1),
    })
}

/// Linear interpolation of `(xs, ys)` at `x`, clamped at the ends; `xs` increasing.
pub use plant::model::interp_clamped as interp;

/// Result of a model validation (paper §5).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Validation {
    /// Eq. (15), m/s^2.
    pub a_rms_mps2: f64,
    /// Eq. (16), %; `None` without speed columns.
    pub v_rel_pct: Option<f64>,
    /// `a_rms < 0.5` and `v_rel < 5 %` (where available).
    pub valid: bool,
    /// Dominant frequency of the measured acceleration, Hz.
    pub measured_freq_hz: Option<f64>,
    /// Dominant frequency of the simulated acceleration, Hz.
    pub simulated_freq_hz: Option<f64>,
    /// Up to three highest spectral peaks of the measured trace, Hz.
    pub measured_peaks_hz: Vec<f64>,
    /// Up to three highest spectral peaks of the simulated trace, Hz.
    pub simulated_peaks_hz: Vec<f64>,
}

/// The paper's validity limits.
pub const A_RMS_LIMIT_MPS2: f64 = 0.5;
/// The paper's validity limit on eq. (16), %.
pub const V_REL_LIMIT_PCT: f64 = 5.0;

/// Validates a simulated trace against a measured one, on the measured time grid.
pub fn validate(
    t_meas: &[f64],
    a_meas: &[f64],
    v_meas: Option<&[f64]>,
    t_sim: &[f64],
    a_sim: &[f64],
    v_sim: Option<&[f64]>,
) -> Result<Validation, MetricsError> {
    if t_meas.len() < 3 || t_sim.len() < 3 {
        return Err(MetricsError("need at least 3 samples in each trace".into()));
    }
    let n = t_meas.len();
    let span = t_meas[n - 1] - t_meas[0];
    let mut sq = 0.0;
    for i in 1..n {
        let e0 = a_meas[i - 1] - interp(t_sim, a_sim, t_meas[i - 1]);
        let e1 = a_meas[i] - interp(t_sim, a_sim, t_meas[i]);
        sq += 0.5 * (e0 * e0 + e1 * e1) * (t_meas[i] - t_meas[i - 1]);
    }
    let a_rms = (sq / span).sqrt();
    let v_rel = match (v_meas, v_sim) {
        (Some(vm), Some(vs)) => {
            let rel = |i: usize| {
                if vm[i].abs() < V_REL_MIN_SPEED_MPS {
                    None
                } else {
                    Some((vm[i] - interp(t_sim, vs, t_meas[i])).abs() / vm[i].abs())
                }
            };
            let mut acc = 0.0;
            let mut dur = 0.0;
            for i in 1..n {
                if let (Some(r0), Some(r1)) = (rel(i - 1), rel(i)) {
                    let dt = t_meas[i] - t_meas[i - 1];
                    acc += 0.5 * (r0 + r1) * dt;
                    dur += dt;
                }
            }
            if dur > 0.0 {
                Some(100.0 * acc / dur)
            } else {
                None
            }
        }
        _ => None,
    };
    let mp = spectral_peaks(t_meas, a_meas, 3);
    let sp = spectral_peaks(t_sim, a_sim, 3);
    Ok(Validation {
        a_rms_mps2: a_rms,
        v_rel_pct: v_rel,
        valid: a_rms < A_RMS_LIMIT_MPS2 && v_rel.is_none_or(|v| v < V_REL_LIMIT_PCT),
        measured_freq_hz: mp.first().copied(),
        simulated_freq_hz: sp.first().copied(),
        measured_peaks_hz: mp,
        simulated_peaks_hz: sp,
    })
}

/// Amplitude spectrum of the jerk of `(t, a)` on `freqs_hz` (Hann window; non-uniform sampling
/// is handled by evaluating the transform at the sample times).
pub fn jerk_spectrum(t: &[f64], a: &[f64], freqs_hz: &[f64]) -> Vec<f64> {
    let n = t.len();
    if n < 3 {
        return vec![0.0; freqs_hz.len()];
    }
    let mid: Vec<f64> = (1..n).map(|i| 0.5 * (t[i] + t[i - 1])).collect();
    let jerk: Vec<f64> = (1..n)
        .map(|i| (a[i] - a[i - 1]) / (t[i] - t[i - 1]))
        .collect();
    let dts: Vec<f64> = (1..n).map(|i| t[i] - t[i - 1]).collect();
    let (t0, t1) = (mid[0], mid[mid.len() - 1]);
    let span = (t1 - t0).max(f64::MIN_POSITIVE);
    let w: Vec<f64> = mid
        .iter()
        .map(|&tm| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * (tm - t0) / span).cos())
        .collect();
    freqs_hz
        .iter()
        .map(|&f| {
            let om = 2.0 * std::f64::consts::PI * f;
            let (mut re, mut im) = (0.0, 0.0);
            for i in 0..mid.len() {
                let (s, c) = (om * mid[i]).sin_cos();
                let v = w[i] * jerk[i] * dts[i];
                re += v * c;
                im -= v * s;
            }
            (re * re + im * im).sqrt()
        })
        .collect()
}

/// The `count` highest local maxima of [`jerk_spectrum`] between 0.5 and 50 Hz (limited to the
/// Nyquist frequency), highest first.
pub fn spectral_peaks(t: &[f64], a: &[f64], count: usize) -> Vec<f64> {
    if t.len() < 8 {
        return Vec::new();
    }
    let mean_dt = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    let f_hi = 50.0f64.min(0.45 / mean_dt);
    let step = 0.05;
    let freqs: Vec<f64> = (0..)
        .map(|i| 0.5 + step * i as f64)
        .take_while(|&f| f <= f_hi)
        .collect();
    let spec = jerk_spectrum(t, a, &freqs);
    let mut peaks: Vec<(f64, f64)> = (1..spec.len().saturating_sub(1))
        .filter(|&i| spec[i] > spec[i - 1] && spec[i] >= spec[i + 1])
        .map(|i| (freqs[i], spec[i]))
        .collect();
    peaks.sort_by(|x, y| y.1.total_cmp(&x.1));
    peaks.into_iter().take(count).map(|p| p.0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, dt: f64) -> Vec<f64> {
        (0..n).map(|i| i as f64 * dt).collect()
    }

    /// A step response of a second-order system with a known analytic overshoot sequence.
    #[test]
    fn kick_and_jerk_of_damped_oscillation_match_analytic_drops() {
        let dt = 1e-4;
        let t = grid(40000, dt);
        let (zeta, wn, amp, t0) = (0.1f64, 2.0 * std::f64::consts::PI * 10.0, 2.0, 0.5);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let phi = (zeta / (1.0 - zeta * zeta).sqrt()).atan();
        let a: Vec<f64> = t
            .iter()
            .map(|&ti| {
                if ti < t0 {
                    0.0
                } else {
                    let x = ti - t0;
                    amp * (1.0 - (-zeta * wn * x).exp() * (wd * x - phi).cos() / phi.cos())
                }
            })
            .collect();
        let m = tip_metrics(&t, &a, t0, 4.0, Tip::In, &MetricsConfig::default()).unwrap();
        // Extrema at x = k pi / wd: overshoot ratio r = exp(-zeta pi / sqrt(1 - zeta^2)).
        let r = (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        let peak = |k: i32| amp * (1.0 - (-r.powi(1)).powi(k)); // k-th extremum value
        let expected_kick = peak(1) - peak(2);
        assert!(
            (m.kick_mps2.unwrap() - expected_kick).abs() < 1e-3,
            "{m:?} vs {expected_kick}"
        );
        let expected_jerk: f64 = (0..5).map(|j| peak(2 * j + 1) - peak(2 * j + 2)).sum();
        assert!(
            (m.jerk_mps2.unwrap() - expected_jerk).abs() < 2e-3,
            "{m:?} vs {expected_jerk}"
        );
        // Response: first time a >= 0.5 m/s^2, from the analytic curve by bisection.
        let f =
            |x: f64| amp * (1.0 - (-zeta * wn * x).exp() * (wd * x - phi).cos() / phi.cos()) - 0.5;
        let (mut lo, mut hi) = (0.0, 0.02);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if f(mid) < 0.0 { lo = mid } else { hi = mid }
        }
        assert!((m.response_time_s.unwrap() - lo).abs() < 2e-5);
        assert!(m.bump_deg.unwrap() > 80.0 && m.bump_deg.unwrap() < 90.0);
    }

    #[test]
    fn a_slow_drift_after_a_clean_rise_is_no_kick_but_an_overshoot_is() {
        let t = grid(6000, 0.001);
        // First-order rise to 2 m/s^2 (tau 30 ms), then the operating point drifts down by
        // 0.02 m/s^2 per second for 5 s: no oscillation, no kick (a drop to the window's end
        // would report 0.1).
        let a: Vec<f64> = t
            .iter()
            .map(|&x| {
                if x < 0.5 {
                    0.0
                } else {
                    2.0 * (1.0 - (-(x - 0.5) / 0.03).exp()) - 0.02 * (x - 0.5)
                }
            })
            .collect();
        let m = tip_metrics(&t, &a, 0.5, 6.0, Tip::In, &MetricsConfig::default()).unwrap();
        assert_eq!(m.kick_mps2, None, "{:?}", m.drops_mps2);
        // An overshoot that settles without a confirmed undershoot (second order, zeta 0.7):
        // its fall to the settled level is a kick, within the horizon.
        let (wn, z) = (2.0 * std::f64::consts::PI * 5.0, 0.7f64);
        let wd = wn * (1.0 - z * z).sqrt();
        let step = |x: f64| {
            1.0 - (-z * wn * x).exp() * ((wd * x).cos() + z / (1.0 - z * z).sqrt() * (wd * x).sin())
        };
        let a: Vec<f64> = t
            .iter()
            .map(|&x| if x < 0.5 { 0.0 } else { 2.0 * step(x - 0.5) })
            .collect();
        let m = tip_metrics(&t, &a, 0.5, 6.0, Tip::In, &MetricsConfig::default()).unwrap();
        // Overshoot of zeta 0.7: exp(-pi z / sqrt(1 - z^2)) = 4.6 %; the following minimum, the
        // undershoot of 0.2 % (os^2), lies inside the horizon: drop 2 (os + os^2).
        let os = (-std::f64::consts::PI * z / (1.0 - z * z).sqrt()).exp();
        let want = 2.0 * (os + os * os);
        assert!(
            (m.kick_mps2.unwrap() - want).abs() < 2e-3,
            "{:?} vs {want}",
            m.kick_mps2
        );
    }

    #[test]
    fn a_slow_decline_that_turns_at_last_is_no_kick_but_a_late_long_swing_is_a_drop() {
        let t = grid(6000, 0.001);
        // First-order rise to 2 m/s^2 (tau 30 ms), a decline of 0.05 m/s^2 per second for 3 s,
        // then a rise of 0.1: the minimum is confirmed, 3 s after the maximum. A drop to it
        // would report a kick of 0.15; on the oscillation's time scale there is none.
        let a: Vec<f64> = t
            .iter()
            .map(|&x| match x {
                x if x < 0.5 => 0.0,
                x if x < 3.5 => 2.0 * (1.0 - (-(x - 0.5) / 0.03).exp()) - 0.05 * (x - 0.5),
                x => 2.0 - 0.15 + 0.1 * ((x - 3.5) / 0.1).min(1.0),
            })
            .collect();
        let m = tip_metrics(&t, &a, 0.5, 6.0, Tip::In, &MetricsConfig::default()).unwrap();
        assert_eq!(m.kick_mps2, None, "{:?}", m.drops_mps2);
        // The same at the fine prominence `compare` looks again with (0.002): what it finds is
        // the decline within twice the rise time, not the 0.15 of the whole second.
        let fine = MetricsConfig {
            prominence_mps2: 0.002,
            ..Default::default()
        };
        let m = tip_metrics(&t, &a, 0.5, 6.0, Tip::In, &fine).unwrap();
        let k = m.kick_mps2.unwrap();
        assert!(k < 0.05, "{:?}", m.drops_mps2);
        // A small fast first swing, then a long one (the parallel mode's lash, then its
        // engine), piecewise linear through (u s, m/s^2): the second maximum falls for 0.14 s,
        // longer than twice the rise time to the first (0.04 s), but within twice the time from
        // the first maximum (0.15 s), so all of it counts.
        let knots = [
            (0.0, 0.0),
            (0.02, 1.0),
            (0.035, 0.6),
            (0.095, 3.0),
            (0.235, 0.6),
            (0.35, 2.0),
        ];
        let pwl = |u: f64| {
            if u <= 0.0 {
                return 0.0;
            }
            for w in knots.windows(2) {
                let ((u0, v0), (u1, v1)) = (w[0], w[1]);
                if u <= u1 {
                    return v0 + (v1 - v0) * (u - u0) / (u1 - u0);
                }
            }
            2.0
        };
        let b: Vec<f64> = t.iter().map(|&x| pwl(x - 0.5)).collect();
        let m = tip_metrics(&t, &b, 0.5, 6.0, Tip::In, &MetricsConfig::default()).unwrap();
        assert_eq!(m.drops_mps2.len(), 2, "{:?}", m.drops_mps2);
        assert!((m.drops_mps2[0] - 0.4).abs() < 1e-9, "{:?}", m.drops_mps2);
        assert!((m.drops_mps2[1] - 2.4).abs() < 1e-9, "{:?}", m.drops_mps2);
    }

    #[test]
    fn bump_of_a_ramp_is_its_slope_angle() {
        let dt = 1e-3;
        let t = grid(3000, dt);
        // Ramp 0 -> 2 m/s^2 over 0.2 s starting at 1 s (slope 10), a short dip, then flat.
        let a: Vec<f64> = (0..t.len())
            .map(|i| match i {
                0..=1000 => 0.0,
                1001..=1200 => 10.0 * (i - 1000) as f64 * dt,
                1201..=1300 => 1.5,
                _ => 2.0,
            })
            .collect();
        let m = tip_metrics(&t, &a, 1.0, 3.0, Tip::In, &MetricsConfig::default()).unwrap();
        assert!((m.bump_slope_mps3.unwrap() - 10.0).abs() < 1e-6, "{m:?}");
        assert!((m.bump_deg.unwrap() - 10f64.atan().to_degrees()).abs() < 1e-6);
        assert!((m.kick_mps2.unwrap() - 0.5).abs() < 1e-9);
        assert!((m.response_time_s.unwrap() - 0.05).abs() < 1e-9);
        assert_eq!(m.drops_mps2.len(), 1);
    }

    #[test]
    fn ripples_below_prominence_are_ignored_and_tip_out_mirrors() {
        let dt = 1e-3;
        let t = grid(2000, dt);
        let a: Vec<f64> = t
            .iter()
            .map(|&ti| {
                let ripple = 0.01 * (2.0 * std::f64::consts::PI * 40.0 * ti).sin();
                if ti <= 0.5 { 2.0 + ripple } else { ripple }
            })
            .collect();
        let cfg = MetricsConfig::default();
        let m = tip_metrics(&t, &a, 0.5, 2.0, Tip::Out, &cfg).unwrap();
        assert!(m.kick_mps2.is_none(), "ripple counted: {m:?}");
        assert!(m.response_time_s.unwrap() <= 0.001 + 1e-12);
        let tin = tip_metrics(&t, &a, 0.5, 2.0, Tip::In, &cfg).unwrap();
        assert!(tin.response_time_s.is_none());
    }

    #[test]
    fn rejects_bad_windows() {
        let t = grid(10, 0.1);
        let a = vec![0.0; 10];
        let cfg = MetricsConfig::default();
        assert!(
            tip_metrics(&t, &a, -1.0, 1.0, Tip::In, &cfg)
                .unwrap_err()
                .0
                .contains("before the first")
        );
        assert!(
            tip_metrics(&t, &a, 0.85, 1.0, Tip::In, &cfg)
                .unwrap_err()
                .0
                .contains("too short")
        );
        assert!(
            tip_metrics(&t, &a, 0.5, 0.4, Tip::In, &cfg)
                .unwrap_err()
                .0
                .contains("empty")
        );
    }

    /// A window is judged by what the plant did with each of its steps' commands and by the
    /// faults: every state but 0 and every fault bit is named with its count.
    #[test]
    fn a_window_with_a_fallback_or_a_fault_is_named_step_by_step() {
        let t = grid(10, 0.1);
        let clean = vec![0.0; 10];
        assert_eq!(
            window_problem(&t, Some(&clean), Some(&clean), 0.0, 1.0),
            None
        );
        assert_eq!(window_problem(&t, None, None, 0.0, 1.0), None);
        let state = [0.0, 1.0, 1.0, 2.0, 3.0, 4.0, 4.0, 4.0, 0.0, 0.0];
        let faults = [0.0, 0.0, 0.0, 0.0, 0.0, 64.0, 64.0, 64.0, 64.0, 0.0];
        assert_eq!(
            window_problem(&t, Some(&state), Some(&faults), 0.0, 1.0).unwrap(),
            "2 held-command, 1 safe-state, 1 ramping, 3 derated, 4 faulted steps in [0, 1) s"
        );
        // Only the window's steps count.
        assert_eq!(
            window_problem(&t, Some(&state), Some(&faults), 0.55, 1.0).unwrap(),
            "2 derated, 3 faulted steps in [0.55, 1) s"
        );
    }

    #[test]
    fn validation_metrics_against_hand_values() {
        let t = grid(1001, 0.001);
        let am: Vec<f64> = t.iter().map(|_| 1.0).collect();
        let asim: Vec<f64> = t.iter().map(|_| 1.3).collect();
        let vm: Vec<f64> = t.iter().map(|&x| 10.0 + x).collect();
        let vs: Vec<f64> = vm.iter().map(|v| v * 1.02).collect();
        let r = validate(&t, &am, Some(&vm), &t, &asim, Some(&vs)).unwrap();
        assert!((r.a_rms_mps2 - 0.3).abs() < 1e-12);
        assert!((r.v_rel_pct.unwrap() - 2.0).abs() < 1e-9);
        assert!(r.valid);
        let worse: Vec<f64> = t.iter().map(|_| 1.6).collect();
        assert!(!validate(&t, &am, None, &t, &worse, None).unwrap().valid);
    }

    #[test]
    fn spectrum_finds_two_superposed_modes() {
        let dt = 1e-3;
        let t = grid(8000, dt);
        let a: Vec<f64> = t
            .iter()
            .map(|&x| {
                let s = if x > 1.0 { 2.0 } else { 0.0 };
                let y = (x - 1.0).max(0.0);
                s + 0.5 * (-0.5 * y).exp() * (2.0 * std::f64::consts::PI * 4.2 * y).sin()
                    + 0.4 * (-2.0 * y).exp() * (2.0 * std::f64::consts::PI * 11.0 * y).sin()
            })
            .collect();
        let p = spectral_peaks(&t, &a, 2);
        let mut sorted = p.clone();
        sorted.sort_by(f64::total_cmp);
        assert!(
            (sorted[0] - 4.2).abs() < 0.15 && (sorted[1] - 11.0).abs() < 0.3,
            "{p:?}"
        );
    }
}
