//! Real-time budgets: limits on a run's timing figures, with a verdict per budget.
//!
//! ```toml
//! [[budget]]
//! name = "round_trip_p99_ns"   # <hop>_<p50|p90|p99|p999|max>_ns, or deadline_misses,
//! limit = 20000                # late_commands, samples_lost; pass when value <= limit
//! ```
//!
//! A budget file given on the command line is enforced (a failing budget makes `bench-server run`
//! exit non-zero). The embedded defaults, sized for a PREEMPT_RT host, are enforced only where
//! `doctor` finds the host real-time capable, and otherwise reported.

use serde::Deserialize;
use serde_json::Value;

/// The embedded defaults.
pub const DEFAULT_BUDGETS_TOML: &str = r#"# Budgets for a 1 kHz loop on a PREEMPT_RT host with isolated cores.
[[budget]]
name = "wake_up_p999_ns"
limit = 100000
[[budget]]
name = "round_trip_p99_ns"
limit = 20000
[[budget]]
name = "plant_compute_max_ns"
limit = 100000
[[budget]]
name = "deadline_misses"
limit = 0
[[budget]]
name = "samples_lost"
limit = 0
"#;

/// One budget of a file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BudgetSpec {
    /// Metric key.
    pub name: String,
    /// Largest admissible value.
    pub limit: f64,
}

/// A budget file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BudgetFile {
    /// Budgets.
    pub budget: Vec<BudgetSpec>,
}

/// A budget's verdict.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Verdict {
    /// Metric key.
    pub name: String,
    /// Limit.
    pub limit: f64,
    /// Measured value (None: the run does not measure it, e.g. latencies in lockstep).
    pub value: Option<f64>,
    /// value <= limit (a budget without a value passes only if not enforced).
    pub pass: bool,
    /// Whether a failure fails the run.
    pub enforced: bool,
}

/// A budget file that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct BudgetError(pub String);

const HOPS: [&str; 4] = ["wake_up", "round_trip", "plant_compute", "period_jitter"];
const STATS: [&str; 5] = ["p50", "p90", "p99", "p999", "max"];
const COUNTS: [&str; 3] = ["deadline_misses", "late_commands", "samples_lost"];

impl BudgetFile {
    /// Parses and checks the metric names.
    pub fn from_toml_str(text: &str) -> Result<BudgetFile, BudgetError> {
        let f: BudgetFile = toml::from_str(text).map_err(|e| BudgetError(e.to_string()))?;
        for (i, b) in f.budget.iter().enumerate() {
            if lookup_key(&b.name).is_none() {
                return Err(BudgetError(format!(
                    "budget[{i}].name: unknown metric {:?} (use <hop>_<stat>_ns with hop in {HOPS:?}, stat in {STATS:?}, or one of {COUNTS:?})",
                    b.name
                )));
            }
            if !b.limit.is_finite() || b.limit < 0.0 {
                return Err(BudgetError(format!(
                    "budget[{i}].limit must be >= 0 (got {})",
                    b.limit
                )));
            }
        }
        Ok(f)
    }

    /// The embedded defaults.
    pub fn defaults() -> BudgetFile {
        BudgetFile::from_toml_str(DEFAULT_BUDGETS_TOML).expect("embedded budgets are valid")
    }

    /// Judges a run report's `timing` and `latency` objects.
    pub fn judge(&self, timing: &Value, latency: &Value, enforced: bool) -> Vec<Verdict> {
        self.budget
            .iter()
            .map(|b| {
                let value = match lookup_key(&b.name) {
                    Some(Key::Count(c)) => timing[c].as_f64(),
                    Some(Key::Latency(hop, stat)) => latency[hop][stat].as_f64(),
                    None => None,
                };
                Verdict {
                    name: b.name.clone(),
                    limit: b.limit,
                    value,
                    pass: value.is_some_and(|v| v <= b.limit),
                    enforced,
                }
            })
            .collect()
    }
}

enum Key {
    Count(&'static str),
    Latency(&'static str, &'static str),
}

fn lookup_key(name: &str) -> Option<Key> {
    if let Some(c) = COUNTS.iter().find(|c| **c == name) {
        return Some(Key::Count(c));
    }
    let rest = name.strip_suffix("_ns")?;
    for hop in HOPS {
        for stat in STATS {
            if rest == format!("{hop}_{stat}") {
                return Some(Key::Latency(hop, stat));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn judges_counts_and_latencies_and_rejects_unknown_keys() {
        let f = BudgetFile::from_toml_str(
            "[[budget]]\nname = \"round_trip_p99_ns\"\nlimit = 5000\n[[budget]]\nname = \"deadline_misses\"\nlimit = 0\n",
        )
        .unwrap();
        let v = f.judge(
            &json!({"deadline_misses": 3}),
            &json!({"round_trip": {"p99": 4000}}),
            true,
        );
        assert!(v[0].pass && !v[1].pass);
        assert_eq!(v[1].value, Some(3.0));
        let v = f.judge(&json!({"deadline_misses": 0}), &Value::Null, true);
        assert!(
            !v[0].pass && v[0].value.is_none(),
            "no latency measured: not a pass"
        );
        let e = BudgetFile::from_toml_str("[[budget]]\nname = \"rtt\"\nlimit = 1\n").unwrap_err();
        assert!(e.0.contains("budget[0].name"), "{e}");
        assert_eq!(BudgetFile::defaults().budget.len(), 5);
    }
}
