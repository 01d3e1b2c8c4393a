//! Text rendering shared by the commands.

use bench_server::metrics::{MetricsConfig, TipMetrics};

/// A number with `prec` decimals, or `-`.
pub fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.prec$}"))
}

/// The tip metrics table.
pub fn print_tip_table(rows: &[(&str, &Option<TipMetrics>)]) {
    println!(
        "{:<9} {:>10} {:>10} {:>9} {:>15}",
        "", "kick m/s2", "jerk m/s2", "bump deg", "response time s"
    );
    // No drop above the prominence: say so instead of a bare dash.
    let below = format!("<{}", MetricsConfig::default().prominence_mps2);
    let drop = |v: Option<f64>| v.map_or(below.clone(), |x| format!("{x:.3}"));
    for (name, m) in rows {
        match m {
            Some(m) => println!(
                "{:<9} {:>10} {:>10} {:>9} {:>15}",
                name,
                drop(m.kick_mps2),
                drop(m.jerk_mps2),
                fmt_opt(m.bump_deg, 2),
                fmt_opt(m.response_time_s, 3)
            ),
            None => println!("{name:<9} (no such event in the scenario)"),
        }
    }
}
