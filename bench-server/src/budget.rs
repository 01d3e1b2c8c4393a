//! Real-time budgets: limits on a run's timing figures, with a verdict per budget.
//!
//! ```toml
//! [[budget]]
//! name = "round_trip_p99_ns"   # <hop>_<p50|p90|p99|p999|max>_ns for every hop of the report,
//! limit = 20000                # or deadline_misses, late_commands, safe_state_steps,
//!                              # samples_lost; pass when value <= limit
//! ```
//!
//! A budget file given on the command line is enforced (a failing budget makes `bench-server run`
//! exit non-zero). The embedded defaults, sized for a PREEMPT_RT host, are enforced only where
//! `doctor` finds the host real-time capable, and otherwise reported.

use serde::Deserialize;

use hil_runtime::latency::{Hop, Percentiles};

use crate::report::{Count, Counts, RunReport};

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
"#;

/// The limits every run is held to, on any host (a budget file may set them otherwise): a run
/// whose controller was late for more than 1 % of its steps, or that entered the safe state, has
/// not shown what its controller does. (Lost samples and an incomplete trace always fail a run;
/// they are not budgets.)
pub const VERDICT_BUDGETS_TOML: &str = r#"# Enforced on every host.
[[budget]]
name = "late_commands_pct"
limit = 1.0
[[budget]]
name = "safe_state_steps"
limit = 0
[[budget]]
name = "can_frames_dropped"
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
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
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

const STATS: [&str; 5] = ["p50", "p90", "p99", "p999", "max"];

impl BudgetFile {
    /// Parses and checks the metric names.
    pub fn from_toml_str(text: &str) -> Result<BudgetFile, BudgetError> {
        let f: BudgetFile = toml::from_str(text).map_err(|e| BudgetError(e.to_string()))?;
        for (i, b) in f.budget.iter().enumerate() {
            if lookup_key(&b.name).is_none() {
                let hops: Vec<&str> = Hop::ALL.iter().map(|h| h.as_str()).collect();
                return Err(BudgetError(format!(
                    "budget[{i}].name: unknown metric {:?} (use <hop>_<stat>_ns with hop in {hops:?}, stat in {STATS:?}, or one of {:?})",
                    b.name,
                    Count::ALL.map(|c| c.1)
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

    /// The limits enforced on every host ([`VERDICT_BUDGETS_TOML`]) that this file does not set.
    pub fn verdict_limits_not_in(&self) -> BudgetFile {
        let mut f =
            BudgetFile::from_toml_str(VERDICT_BUDGETS_TOML).expect("embedded budgets are valid");
        f.budget
            .retain(|b| !self.budget.iter().any(|mine| mine.name == b.name));
        f
    }

    /// Checks a user's file against the run: a budget on a hop the run cannot measure (a latency
    /// in lockstep, the CAN round trip without an ECU) is an error naming it.
    pub fn check_hops(&self, hops: &[Hop], what: &str) -> Result<(), BudgetError> {
        for (i, b) in self.budget.iter().enumerate() {
            if let Some(Key::Latency(h, _)) = lookup_key(&b.name)
                && !hops.contains(&h)
            {
                return Err(BudgetError(format!(
                    "budget[{i}].name: {:?}: this run ({what}) does not measure the hop {h} (it measures {:?})",
                    b.name,
                    hops.iter().map(|h| h.as_str()).collect::<Vec<_>>()
                )));
            }
        }
        Ok(())
    }

    /// Keeps only the budgets the run can measure (the embedded defaults on a lockstep run).
    pub fn only_hops(mut self, hops: &[Hop]) -> BudgetFile {
        self.budget.retain(|b| match lookup_key(&b.name) {
            Some(Key::Latency(h, _)) => hops.contains(&h),
            _ => true,
        });
        self
    }

    /// The latency budgets: (name, hop, limit ns), for drawing them.
    pub fn latency_limits(&self) -> Vec<(String, Hop, f64)> {
        self.budget
            .iter()
            .filter_map(|b| match lookup_key(&b.name) {
                Some(Key::Latency(h, _)) => Some((b.name.clone(), h, b.limit)),
                _ => None,
            })
            .collect()
    }

    /// Judges a run report's timing counts and latencies.
    pub fn judge(&self, report: &RunReport, enforced: bool) -> Vec<Verdict> {
        self.judge_parts(&report.timing.counts(), &report.latency, enforced)
    }

    /// Judges counts and latencies.
    pub fn judge_parts(
        &self,
        counts: &Counts,
        latency: &std::collections::BTreeMap<Hop, Percentiles>,
        enforced: bool,
    ) -> Vec<Verdict> {
        self.budget
            .iter()
            .map(|b| {
                let value = match lookup_key(&b.name) {
                    Some(Key::Count(c)) => Some(counts.get(c)),
                    Some(Key::Latency(hop, stat)) => {
                        // A hop with no sample (no answer ever came back) is not measured.
                        latency
                            .get(&hop)
                            .filter(|p| p.count > 0)
                            .map(|p| stat_of(p, stat) as f64)
                    }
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

fn stat_of(p: &Percentiles, stat: &str) -> u64 {
    match stat {
        "p50" => p.p50,
        "p90" => p.p90,
        "p99" => p.p99,
        "p999" => p.p999,
        _ => p.max,
    }
}

enum Key {
    Count(Count),
    Latency(Hop, &'static str),
}

fn lookup_key(name: &str) -> Option<Key> {
    if let Some((c, _)) = Count::ALL.iter().find(|c| c.1 == name) {
        return Some(Key::Count(*c));
    }
    let rest = name.strip_suffix("_ns")?;
    for hop in Hop::ALL {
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

    #[test]
    fn judges_counts_and_latencies_and_rejects_unknown_keys() {
        let f = BudgetFile::from_toml_str(
            "[[budget]]\nname = \"round_trip_p99_ns\"\nlimit = 5000\n[[budget]]\nname = \"deadline_misses\"\nlimit = 0\n[[budget]]\nname = \"can_round_trip_max_ns\"\nlimit = 1\n",
        )
        .unwrap();
        let counts = Counts {
            deadline_misses: 3,
            ..Default::default()
        };
        let p = Percentiles {
            count: 1,
            min: 1,
            p50: 1,
            p90: 1,
            p99: 4000,
            p999: 1,
            max: 1,
        };
        let lat = [(Hop::RoundTrip, p)].into_iter().collect();
        let v = f.judge_parts(&counts, &lat, true);
        assert!(v[0].pass && !v[1].pass);
        assert_eq!(v[1].value, Some(3.0));
        assert!(
            !v[2].pass && v[2].value.is_none(),
            "no latency measured: not a pass"
        );
        let e = BudgetFile::from_toml_str("[[budget]]\nname = \"rtt\"\nlimit = 1\n").unwrap_err();
        assert!(e.0.contains("budget[0].name"), "{e}");
        assert_eq!(BudgetFile::defaults().budget.len(), 4);
        // late_commands_pct is a share of the steps executed.
        let c = Counts {
            late_commands: 30,
            steps: 1000,
            ..Default::default()
        };
        assert_eq!(c.get(Count::LateCommandsPct), 3.0);
        let limits = BudgetFile::defaults().verdict_limits_not_in();
        assert_eq!(limits.budget.len(), 3);
        let mine =
            BudgetFile::from_toml_str("[[budget]]\nname = \"late_commands_pct\"\nlimit = 5\n")
                .unwrap()
                .verdict_limits_not_in();
        assert_eq!(
            mine.budget.len(),
            2,
            "the file's own limit replaces the default"
        );
        assert_eq!(mine.budget[0].name, "safe_state_steps");
        assert_eq!(mine.budget[1].name, "can_frames_dropped");
        // A bus that lost frames fails its budget.
        let c = Counts {
            can_frames_dropped: 2,
            ..Default::default()
        };
        let v = limits.judge_parts(&c, &Default::default(), true);
        assert!(
            !v.iter()
                .find(|x| x.name == "can_frames_dropped")
                .unwrap()
                .pass
        );
        // Every hop of the report can be budgeted; one the run cannot measure is refused.
        for h in Hop::ALL {
            assert!(lookup_key(&format!("{h}_p99_ns")).is_some(), "{h}");
        }
        let e = f.check_hops(&[Hop::RoundTrip], "realtime").unwrap_err();
        assert!(e.0.contains("can_round_trip"), "{e}");
        assert!(
            f.check_hops(&[Hop::RoundTrip, Hop::CanRoundTrip], "realtime")
                .is_ok()
        );
    }
}
