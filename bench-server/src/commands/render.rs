//! Text rendering shared by the commands.

use bench_server::metrics::{Metric, NullReason, TipMetrics};

/// A number with `prec` decimals, or `-`.
pub fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.prec$}"))
}

/// The tip metrics table: a null metric says why (`<0.05`: no drop above the prominence;
/// `not reached`; an invalid window is named under the table).
pub fn print_tip_table(rows: &[(&str, &Option<TipMetrics>)]) {
    println!(
        "{:<9} {:>10} {:>10} {:>9} {:>15}",
        "", "kick m/s2", "jerk m/s2", "bump deg", "response time s"
    );
    let cell =
        |m: &TipMetrics, metric: Metric, v: Option<f64>, prec: usize| match (v, m.why_null(metric))
        {
            (Some(x), _) => format!("{x:.prec$}"),
            (None, Some(NullReason::BelowProminence { prominence_mps2 })) => {
                format!("<{prominence_mps2}")
            }
            (None, Some(NullReason::NotReached { .. })) => "not reached".into(),
            (None, Some(NullReason::InvalidWindow { .. })) => "INVALID".into(),
            (None, None) => "-".into(),
        };
    for (name, m) in rows {
        match m {
            Some(m) => {
                println!(
                    "{:<9} {:>10} {:>10} {:>9} {:>15}",
                    name,
                    cell(m, Metric::KickMps2, m.kick_mps2, 3),
                    cell(m, Metric::JerkMps2, m.jerk_mps2, 3),
                    cell(m, Metric::BumpDeg, m.bump_deg, 2),
                    cell(m, Metric::ResponseTimeS, m.response_time_s, 3)
                );
                if let Some(NullReason::InvalidWindow { why }) = m.why_null(Metric::KickMps2) {
                    println!("{:<9} invalid window: {why}", "");
                }
            }
            None => println!("{name:<9} (no such event in the scenario)"),
        }
    }
}

/// The transitions of a run, one line each (nothing without any).
pub fn print_transition_table(rows: &[bench_server::transitions::TransitionMetrics]) {
    if rows.is_empty() {
        return;
    }
    println!(
        "{:<22} {:>7} {:>8} {:>9} {:>9} {:>10} {:>11} {:>8} {:>7}",
        "transition",
        "t s",
        "dur s",
        "dip m/s2",
        "p-p m/s2",
        "p-p m/s3",
        "clunk m/s3",
        "slip J",
        "kick"
    );
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
    for m in rows {
        println!(
            "{:<22} {:>7.3} {:>8.3} {:>9.3} {:>9.3} {:>10.1} {:>11} {:>8.1} {:>7}",
            m.kind.label(),
            m.t_start_s,
            m.duration_s,
            m.torque_interruption_mps2,
            m.peak_to_peak_mps2,
            m.jerk_peak_to_peak_mps3,
            opt(m.lockup_jerk_mps3, 1),
            m.slip_energy_j,
            opt(m.kick_mps2, 3)
        );
    }
}
