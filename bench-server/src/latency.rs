//! Per-hop latency recording of a realtime run, and its files in HdrHistogram's own formats.
//!
//! A [`Hop`] is allocated before the loop: one whole-run histogram (1 ns .. 10 s, 3 significant
//! digits) and one interval histogram per `interval` of the run (1 ns .. 1 s, 2 digits, values
//! above saturate), so [`Hop::record`] is an index and two counter increments: no allocation, no
//! lock, no I/O. After the run [`Hop::write_files`] writes
//!
//! - `<hop>.hgrm`: the percentile distribution (`outputPercentileDistribution` text, values in
//!   microseconds), which HdrHistogram's plotter reads;
//! - `<hop>.hlog`: an interval log (V2 compressed histograms, base64, one line per interval, values
//!   in ns, `Interval_Max` in ms), which `HistogramLogProcessor` and the `hdrhistogram` crate's
//!   [`hdrhistogram::serialization::interval_log::IntervalLogIterator`] read.
//!
//! ```
//! let mut hop = bench_server::latency::Hop::new("wake_up", 3000, 1000);
//! hop.record(0, 20_000);
//! hop.record(2999, 55_000);
//! assert_eq!(hop.percentiles().count, 2);
//! ```

use std::path::Path;
use std::time::{Duration, SystemTime};

use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};

use crate::bench::{Percentiles, hgrm, latency_histogram};

/// Most intervals a [`Hop`] keeps; longer runs get longer intervals.
pub const MAX_INTERVALS: u64 = 600;

/// One hop's histograms.
pub struct Hop {
    name: &'static str,
    total: Histogram<u64>,
    intervals: Vec<Histogram<u64>>,
    periods_per_interval: u64,
}

/// An interval histogram: 1 ns .. 1 s at 2 significant digits (about 24 KiB).
fn interval_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 1_000_000_000, 2).expect("valid bounds")
}

impl Hop {
    /// A hop for a run of `periods` periods, with intervals of `periods_per_interval` periods
    /// (lengthened so that there are at most [`MAX_INTERVALS`]).
    pub fn new(name: &'static str, periods: u64, periods_per_interval: u64) -> Hop {
        let per = periods_per_interval
            .max(1)
            .max(periods.div_ceil(MAX_INTERVALS));
        let n = periods.div_ceil(per).max(1);
        Hop {
            name,
            total: latency_histogram(),
            intervals: (0..n).map(|_| interval_histogram()).collect(),
            periods_per_interval: per,
        }
    }

    /// The hop's name (file stem).
    pub fn name(&self) -> &'static str {
        self.name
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
            dir.join(format!("{}.hgrm", self.name)),
            hgrm(&self.total, 1000.0),
        )?;
        let mut text = Vec::new();
        {
            let mut ser = V2DeflateSerializer::new();
            let mut w = IntervalLogWriterBuilder::new()
                .add_comment(&format!(
                    "HEV HIL bench: hop {}, values in ns, Interval_Max in ms",
                    self.name
                ))
                .with_start_time(start)
                .with_base_time(start)
                .with_max_value_divisor(1e6)
                .begin_log_with(&mut text, &mut ser)?;
            let length = period * self.periods_per_interval as u32;
            let tag = Tag::new(self.name);
            for (i, h) in self.intervals.iter().enumerate() {
                if h.is_empty() {
                    continue;
                }
                w.write_histogram(h, length * i as u32, length, tag)
                    .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
            }
        }
        std::fs::write(dir.join(format!("{}.hlog", self.name)), text)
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

/// Renders the percentile plot of several hops' `.hgrm` curves (x: percentile as "nines",
/// log10(1/(1-p)): 1 = p90, 2 = p99, 3 = p99.9; y: log10 of the latency in µs) to a PNG.
pub fn plot_percentiles(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<(f64, f64)>)],
) -> std::io::Result<()> {
    use crate::plot::{PALETTE, Panel, Series, render};
    let series = curves
        .iter()
        .enumerate()
        .filter(|(_, (_, c))| !c.is_empty())
        .map(|(i, (name, c))| {
            let pts: Vec<(f64, f64)> = c
                .iter()
                .filter(|(q, v)| *q < 1.0 && *v > 0.0)
                .map(|(q, v)| ((1.0 / (1.0 - q)).log10(), v.log10()))
                .collect();
            Series {
                label: name.clone(),
                x: pts.iter().map(|p| p.0).collect(),
                y: pts.iter().map(|p| p.1).collect(),
                color: PALETTE[i % PALETTE.len()],
                dashed: i >= PALETTE.len(),
            }
        })
        .collect();
    render(
        path,
        title,
        "percentile as nines: log10(1/(1-p)); 1 = p90, 2 = p99, 3 = p99.9, 4 = p99.99",
        &[Panel {
            title: "latency: log10(us) (0 = 1 us, 1 = 10 us, 2 = 100 us, 3 = 1 ms)".into(),
            series,
        }],
        900,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdrhistogram::serialization::Deserializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

    #[test]
    fn files_read_back_with_the_reference_reader() {
        let mut hop = Hop::new("round_trip", 5000, 1000);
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
        let hop = Hop::new("x", 3_600_000, 1000);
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
}
