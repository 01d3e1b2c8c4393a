//! Per-hop latency recording of a realtime run, and its files in HdrHistogram's own formats.
//!
//! Every figure of a run's timing is one [`Hop`]: the latency files, the budgets, the report and
//! the tests name hops by this one enum (its `snake_case` name is the file stem and the report key).
//!
//! A [`HopRecorder`] is allocated before the loop: one whole-run histogram (1 ns .. 10 s, 3 significant
//! digits) and one interval histogram per `interval` of the run (1 ns .. 1 s, 2 digits, values
//! above saturate), so [`Hop::record`] is an index and two counter increments: no allocation, no
//! lock, no I/O. After the run [`HopRecorder::write_files`] writes
//!
//! - `<hop>.hgrm`: the percentile distribution (`outputPercentileDistribution` text, values in
//!   microseconds), which HdrHistogram's plotter reads;
//! - `<hop>.hlog`: an interval log (V2 compressed histograms, base64, one line per interval, values
//!   in ns, `Interval_Max` in ms), which `HistogramLogProcessor` and the `hdrhistogram` crate's
//!   [`hdrhistogram::serialization::interval_log::IntervalLogIterator`] read.
//!
//! ```
//! use hil_runtime::latency::{Hop, HopRecorder};
//! let mut hop = HopRecorder::new(Hop::WakeUp, 3000, 1000);
//! hop.record(0, 20_000);
//! hop.record(2999, 55_000);
//! assert_eq!(hop.percentiles().count, 2);
//! ```

use std::path::Path;
use std::time::{Duration, SystemTime};

use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};

/// Most intervals a [`Hop`] keeps; longer runs get longer intervals.
pub const MAX_INTERVALS: u64 = 600;

/// A measured hop of a HIL run: where a latency or a duration is taken.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Hop {
    /// Plant: how late the loop woke after its absolute deadline (as cyclictest measures it).
    WakeUp,
    /// Plant: |time between two wake-ups - period|.
    PeriodJitter,
    /// One way, plant publish to controller receive (CLOCK_MONOTONIC across processes).
    PlantToController,
    /// Controller: receive of the state to publish of the command.
    ControllerCompute,
    /// One way, controller publish to plant receive.
    ControllerToPlant,
    /// Plant: state published to command received.
    RoundTrip,
    /// Plant: command received to the next step's start (integration, trace row).
    PlantCompute,
    /// io-bridge: state frames sent to the ECU's torque frame received.
    CanRoundTrip,
}

impl Hop {
    /// Every hop, in report order: the plant's, then the controller's, then the CAN bridge's.
    pub const ALL: [Hop; 8] = [
        Hop::WakeUp,
        Hop::PeriodJitter,
        Hop::PlantToController,
        Hop::ControllerCompute,
        Hop::ControllerToPlant,
        Hop::RoundTrip,
        Hop::PlantCompute,
        Hop::CanRoundTrip,
    ];

    /// The hop's name: file stem, report key, budget prefix.
    pub fn as_str(self) -> &'static str {
        match self {
            Hop::WakeUp => "wake_up",
            Hop::PeriodJitter => "period_jitter",
            Hop::PlantToController => "plant_to_controller",
            Hop::ControllerCompute => "controller_compute",
            Hop::ControllerToPlant => "controller_to_plant",
            Hop::RoundTrip => "round_trip",
            Hop::PlantCompute => "plant_compute",
            Hop::CanRoundTrip => "can_round_trip",
        }
    }

    /// The hop of a name.
    pub fn from_name(name: &str) -> Option<Hop> {
        Hop::ALL.into_iter().find(|h| h.as_str() == name)
    }

    /// Whether a run can measure it: every hop is a realtime figure (lockstep reads no clock),
    /// and the CAN round trip exists only with an ECU on a bus, the controller's hops only with
    /// a controller process.
    pub fn exists_in(self, realtime: bool, ecu: bool) -> bool {
        realtime
            && match self {
                Hop::CanRoundTrip => ecu,
                Hop::PlantToController | Hop::ControllerCompute => !ecu,
                _ => true,
            }
    }
}

impl std::fmt::Display for Hop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One hop's histograms.
pub struct HopRecorder {
    hop: Hop,
    total: Histogram<u64>,
    intervals: Vec<Histogram<u64>>,
    periods_per_interval: u64,
}

/// An interval histogram: 1 ns .. 1 s at 2 significant digits (about 24 KiB).
fn interval_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 1_000_000_000, 2).expect("valid bounds")
}

impl HopRecorder {
    /// A recorder for a run of `periods` periods, with intervals of `periods_per_interval` periods
    /// (lengthened so that there are at most [`MAX_INTERVALS`]).
    pub fn new(hop: Hop, periods: u64, periods_per_interval: u64) -> HopRecorder {
        let per = periods_per_interval
            .max(1)
            .max(periods.div_ceil(MAX_INTERVALS));
        let n = periods.div_ceil(per).max(1);
        HopRecorder {
            hop,
            total: latency_histogram(),
            intervals: (0..n).map(|_| interval_histogram()).collect(),
            periods_per_interval: per,
        }
    }

    /// The hop.
    pub fn hop(&self) -> Hop {
        self.hop
    }

    /// Records `value_ns` (clamped to at least 1 ns) at period `period`.
    #[inline]
    pub fn record(&mut self, period: u64, value_ns: u64) {
        let v = value_ns.max(1);
        self.total.saturating_record(v);
        let i = ((period / self.periods_per_interval) as usize).min(self.intervals.len() - 1);
        self.intervals[i].saturating_record(v);
    }

    /// The whole run's histogram.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.total
    }

    /// Whole-run percentiles, ns.
    pub fn percentiles(&self) -> Percentiles {
        Percentiles::of(&self.total)
    }

    /// Writes `<name>.hgrm` and `<name>.hlog` into `dir`; `start` is the wall-clock time of period
    /// 0 and `period` the loop period.
    pub fn write_files(
        &self,
        dir: &Path,
        start: SystemTime,
        period: Duration,
    ) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        std::fs::write(
            dir.join(format!("{}.hgrm", self.hop)),
            hgrm(&self.total, 1000.0),
        )?;
        let mut text = Vec::new();
        {
            let mut ser = V2DeflateSerializer::new();
            let mut w = IntervalLogWriterBuilder::new()
                .add_comment(&format!(
                    "HEV HIL bench: hop {}, values in ns, Interval_Max in ms",
                    self.hop
                ))
                .with_start_time(start)
                .with_base_time(start)
                .with_max_value_divisor(1e6)
                .begin_log_with(&mut text, &mut ser)?;
            let length = period * self.periods_per_interval as u32;
            let tag = Tag::new(self.hop.as_str());
            for (i, h) in self.intervals.iter().enumerate() {
                if h.is_empty() {
                    continue;
                }
                w.write_histogram(h, length * i as u32, length, tag)
                    .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
            }
        }
        std::fs::write(dir.join(format!("{}.hlog", self.hop)), text)
    }
}

/// One hop's percentile curve read back from its `.hgrm` text: `(percentile 0..1, value µs)`.
pub fn parse_hgrm(text: &str) -> Vec<(f64, f64)> {
    text.lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let v: f64 = f.next()?.parse().ok()?;
            let q: f64 = f.next()?.parse().ok()?;
            Some((q, v))
        })
        .collect()
}

/// Percentiles of a latency histogram, ns.
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct Percentiles {
    /// Samples recorded.
    pub count: u64,
    /// ns.
    pub min: u64,
    /// ns.
    pub p50: u64,
    /// ns.
    pub p90: u64,
    /// ns.
    pub p99: u64,
    /// ns.
    pub p999: u64,
    /// ns.
    pub max: u64,
}

impl Percentiles {
    /// From a histogram.
    pub fn of(h: &Histogram<u64>) -> Percentiles {
        Percentiles {
            count: h.len(),
            min: h.min(),
            p50: h.value_at_quantile(0.50),
            p90: h.value_at_quantile(0.90),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
        }
    }
}

/// A latency histogram for 1 ns .. 10 s at 3 significant digits, allocated up front.
pub fn latency_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}

/// The histogram as HdrHistogram's percentile-distribution text (`.hgrm`, as written by
/// `outputPercentileDistribution` and read by its plotter), values divided by `scale` (1000 for
/// microseconds from nanoseconds), five ticks per half distance.
pub fn hgrm(h: &Histogram<u64>, scale: f64) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    let mut total = 0u64;
    for v in h.iter_quantiles(5) {
        total += v.count_since_last_iteration();
        let q = v.quantile_iterated_to();
        let inv = if q < 1.0 {
            format!("{:14.2}", 1.0 / (1.0 - q))
        } else {
            format!("{:>14}", "inf")
        };
        let _ = writeln!(
            s,
            "{:12.3} {:2.12} {:10} {}",
            h.highest_equivalent(v.value_iterated_to()) as f64 / scale,
            q,
            total,
            inv
        );
    }
    let _ = writeln!(
        s,
        "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]",
        h.mean() / scale,
        h.stdev() / scale
    );
    let _ = writeln!(
        s,
        "#[Max     = {:12.3}, Total count    = {:12}]",
        h.max() as f64 / scale,
        h.len()
    );
    // Sub-buckets per bucket: the power of two that holds 2 x 10^sigfig (2048 at 3 digits).
    let sub_buckets = (2.0 * 10f64.powi(h.sigfig() as i32)).log2().ceil().exp2() as u64;
    let _ = writeln!(
        s,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        sub_buckets
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdrhistogram::serialization::Deserializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

    #[test]
    fn files_read_back_with_the_reference_reader() {
        let mut hop = HopRecorder::new(Hop::RoundTrip, 5000, 1000);
        for k in 0..5000u64 {
            hop.record(k, 1000 + (k % 97) * 10);
        }
        let dir = std::env::temp_dir().join(format!("latency-test-{}", std::process::id()));
        hop.write_files(&dir, SystemTime::now(), Duration::from_millis(1))
            .unwrap();
        let log = std::fs::read(dir.join("round_trip.hlog")).unwrap();
        let mut de = Deserializer::new();
        let mut count = 0u64;
        let mut intervals = 0;
        let mut total_max = 0u64;
        for e in IntervalLogIterator::new(&log) {
            if let LogEntry::Interval(ih) = e.unwrap() {
                intervals += 1;
                assert_eq!(ih.tag().map(|t| t.as_str()), Some("round_trip"));
                assert_eq!(ih.duration(), Duration::from_secs(1));
                let raw = base64_decode(ih.encoded_histogram());
                let h: Histogram<u64> = de.deserialize(&mut raw.as_slice()).unwrap();
                count += h.len();
                total_max = total_max.max(h.max());
            }
        }
        assert_eq!(intervals, 5);
        assert_eq!(count, 5000);
        // The intervals keep 2 significant digits, the whole-run histogram 3.
        let m = hop.histogram().max() as f64;
        assert!(
            (total_max as f64 - m).abs() / m < 0.01,
            "{total_max} vs {m}"
        );
        let curve = parse_hgrm(&std::fs::read_to_string(dir.join("round_trip.hgrm")).unwrap());
        let last = curve.last().unwrap();
        assert_eq!(last.0, 1.0);
        // Values in µs: max 1000 + 96 * 10 ns = 1.96 µs.
        assert!((last.1 - 1.96).abs() < 0.01, "{last:?}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn long_runs_get_longer_intervals() {
        let hop = HopRecorder::new(Hop::WakeUp, 3_600_000, 1000);
        assert!(hop.intervals.len() as u64 <= MAX_INTERVALS);
        assert_eq!(hop.periods_per_interval, 6000);
    }

    /// Standard base64 (the log's encoding), decoded here so the test does not reuse the writer's
    /// encoder.
    fn base64_decode(s: &str) -> Vec<u8> {
        let val = |c: u8| -> u32 {
            match c {
                b'A'..=b'Z' => (c - b'A') as u32,
                b'a'..=b'z' => (c - b'a' + 26) as u32,
                b'0'..=b'9' => (c - b'0' + 52) as u32,
                b'+' => 62,
                b'/' => 63,
                _ => panic!("not base64: {c}"),
            }
        };
        let bytes: Vec<u8> = s.bytes().filter(|&c| c != b'=').collect();
        let mut out = Vec::new();
        for chunk in bytes.chunks(4) {
            let mut acc = 0u32;
            for (i, &c) in chunk.iter().enumerate() {
                acc |= val(c) << (18 - 6 * i);
            }
            for i in 0..chunk.len().saturating_sub(1) {
                out.push((acc >> (16 - 8 * i)) as u8);
            }
        }
        out
    }

    #[test]
    fn hgrm_has_the_standard_layout_and_totals() {
        let mut h = latency_histogram();
        for v in 1..=1000u64 {
            h.record(v * 1000).unwrap(); // 1..1000 us in ns
        }
        let text = hgrm(&h, 1000.0);
        let mut lines = text.lines();
        let header = lines.next().unwrap();
        assert!(
            header.contains("Value")
                && header.contains("Percentile")
                && header.contains("TotalCount")
        );
        let rows: Vec<Vec<&str>> = text
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#') && !l.contains("Value"))
            .map(|l| l.split_whitespace().collect())
            .collect();
        let last = rows.last().unwrap();
        assert_eq!(last[2], "1000", "the last row counts every sample");
        assert_eq!(last[3], "inf");
        let median = rows
            .iter()
            .find(|r| r[1].parse::<f64>().unwrap() >= 0.5)
            .unwrap();
        let v: f64 = median[0].parse().unwrap();
        assert!((v - 500.0).abs() < 1.0, "median {v} us");
        assert!(text.contains("#[Max     =") && text.contains("Total count    =         1000"));
        assert!(text.contains("SubBuckets     =         2048"), "{text}");
    }
}
