//! `recorder`: the trace writer of a HIL run. It subscribes to the plant's trace rows over
//! iceoryx2 at low priority (nice, SCHED_OTHER; a third core where the host has one), writes
//! `trace.csv` as the rows arrive, and proves from the sequence numbers that none was lost.
//! Started by `bench-server run`.
//!
//! The CSV bytes are those of `bench-server simulate` for the same rows (one formatter), so a
//! lockstep run's `trace_sha256` equals the offline one. Realtime rows are formatted and written
//! as they arrive; lockstep rows (arriving at hundreds of thousands per second) are held raw and
//! formatted in batches of 256 MiB and at the end. If the plant dies, everything received is on
//! disk and the summary says the trace is incomplete.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use serde_json::json;
use sha2::{Digest, Sha256};

use bench_server::offline::{self, trace_columns};
use bench_server::shm::{Link, TraceDelivery};
use bench_server::{files, rt, trace};
use hil_samples::{FLAG_ABORTED, FLAG_END};
use plant::{Mode, Topology};

#[derive(Parser)]
#[command(
    name = "recorder",
    about = "Trace recorder of a HIL run (started by bench-server run)"
)]
struct Args {
    /// Run id that scopes the shared-memory services.
    #[arg(long)]
    run_id: String,
    /// Operating mode (for the trace's columns).
    #[arg(long)]
    mode: String,
    /// Parameter TOML (default: embedded).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Run this long instead of the scenario's duration_s, s (the inputs hold their last value).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Scenario TOML (default: embedded; for the tip windows of the metrics).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Output directory for trace.csv.
    #[arg(long)]
    out: PathBuf,
    /// The run's timing: `lockstep` (lossless trace: the plant waits for the recorder) or
    /// `realtime` (the plant never waits; a lost row is counted).
    #[arg(long, default_value = "lockstep")]
    timing: String,
    /// Pin to this core.
    #[arg(long)]
    core: Option<usize>,
    /// Nice value (lower priority than the loop).
    #[arg(long, default_value_t = 10)]
    nice: i32,
    /// Give up when no row arrives for this long, ms.
    #[arg(long, default_value_t = 15_000)]
    timeout_ms: u64,
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("recorder: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Buffered CSV output that hashes exactly the bytes it writes.
struct CsvSink {
    file: std::io::BufWriter<std::fs::File>,
    hash: Sha256,
    buf: String,
}

impl CsvSink {
    fn flush_buf(&mut self) -> std::io::Result<()> {
        self.hash.update(self.buf.as_bytes());
        self.file.write_all(self.buf.as_bytes())?;
        self.buf.clear();
        Ok(())
    }
}

/// Raw values a lockstep recorder holds before formatting them (256 MiB).
const DEFER_VALUES: usize = 32 << 20;

/// Formats the held raw rows (`n` values each) into the sink and empties the batch.
fn format_rows(sink: &mut CsvSink, raw: &mut Vec<f64>, n: usize) -> std::io::Result<()> {
    for row in raw.chunks_exact(n) {
        trace::push_csv_row(&mut sink.buf, row);
        if sink.buf.len() > (1 << 16) {
            sink.flush_buf()?;
        }
    }
    raw.clear();
    Ok(())
}

fn run(args: Args) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let mode: Mode = args.mode.parse()?;
    let params = files::params(args.params.as_deref())?;
    let mut scenario = files::scenario(args.scenario.as_deref())?;
    if let Some(d) = args.duration_s {
        scenario.duration_s = d;
    }
    let pinned = args.core.map(bench_server::bench::pin_to_core);
    let nice = rt::set_nice(args.nice).err();
    let cols = trace_columns(&Topology::new(&params, mode));
    let i_t = cols.iter().position(|c| c == "t_s").context("t_s column")?;
    let i_a = cols
        .iter()
        .position(|c| c == "accel_mps2")
        .context("accel_mps2 column")?;
    let delivery = match args.timing.as_str() {
        "lockstep" => TraceDelivery::Lossless,
        "realtime" => TraceDelivery::NeverBlock,
        other => bail!("--timing must be lockstep or realtime (got {other:?})"),
    };
    let mut link = Link::open(&args.run_id)?;
    let mut inbox = link.trace_inbox(delivery)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let path = args.out.join("trace.csv");
    let file =
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    let mut sink = CsvSink {
        file: std::io::BufWriter::with_capacity(1 << 20, file),
        hash: Sha256::new(),
        buf: String::with_capacity(1 << 17),
    };
    trace::push_csv_header(&mut sink.buf, &cols);
    let expected = offline::scenario_steps(&scenario) + 1;
    let mut t = Vec::with_capacity(expected as usize);
    let mut a = Vec::with_capacity(expected as usize);
    let mut rows = 0u64;
    let mut wrong_width = 0u64;
    let mut ended = false;
    let mut aborted = false;
    let mut seen_publisher = false;
    let mut last = Instant::now();
    let timeout = Duration::from_millis(args.timeout_ms);
    let mut idle = 0u32;
    let defer = delivery == TraceDelivery::Lossless;
    let mut raw: Vec<f64> = Vec::new();
    let why_incomplete = loop {
        match inbox.try_receive()? {
            Some(r) => {
                idle = 0;
                last = Instant::now();
                if r.flags & FLAG_END != 0 {
                    ended = true;
                    aborted = r.flags & FLAG_ABORTED != 0;
                    break None;
                }
                let n = r.n_values as usize;
                if n != cols.len() {
                    wrong_width += 1;
                    continue;
                }
                let v = &r.values[..n];
                t.push(v[i_t]);
                a.push(v[i_a]);
                rows += 1;
                if defer {
                    // Lockstep: keep the raw row (a copy), format when the batch is full or the
                    // run is over, so the recorder never holds the loop up.
                    raw.extend_from_slice(v);
                    if raw.len() >= DEFER_VALUES {
                        format_rows(&mut sink, &mut raw, n)
                            .with_context(|| format!("writing {}", path.display()))?;
                    }
                } else {
                    trace::push_csv_row(&mut sink.buf, v);
                    if sink.buf.len() > (1 << 16) {
                        sink.flush_buf()
                            .with_context(|| format!("writing {}", path.display()))?;
                    }
                }
            }
            None => {
                let alive = link.trace_publisher_alive();
                seen_publisher |= alive;
                if seen_publisher && !alive {
                    // Drain what is still buffered before concluding.
                    if inbox.try_receive()?.is_none() {
                        break Some("the plant's trace publisher disappeared before the end");
                    }
                    continue;
                }
                if last.elapsed() > timeout {
                    break Some("no trace row within the timeout");
                }
                if rt::stop_requested() && last.elapsed() > Duration::from_secs(2) {
                    break Some("stopped by a signal before the plant's end of run");
                }
                // Not real-time: a short spin after a row, then sleep instead of spinning (the
                // buffer holds seconds of rows).
                idle += 1;
                if idle > 64 {
                    std::thread::sleep(Duration::from_micros(500));
                } else {
                    std::hint::spin_loop();
                }
            }
        }
    };
    format_rows(&mut sink, &mut raw, cols.len())
        .and_then(|_| sink.flush_buf())
        .and_then(|_| sink.file.flush())
        .with_context(|| format!("writing {}", path.display()))?;
    let sha: String = sink
        .hash
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let (tip_in, tip_out) = offline::tip_pair(&scenario, &t, &a);
    let summary = json!({
        "trace_csv": path.display().to_string(),
        "trace_sha256": sha,
        "rows": rows,
        "samples_lost": inbox.lost(),
        "wrong_width_rows": wrong_width,
        "complete": ended && !aborted,
        "ended_by_plant": ended,
        "aborted": aborted,
        "tip_in": tip_in,
        "tip_out": tip_out,
        "pinned": pinned,
        "nice_error": nice,
        "peak_rss_kib": rt::peak_rss_kib(),
    });
    println!("{summary}");
    if let Some(why) = why_incomplete {
        bail!(
            "{why}: trace {} holds the {rows} rows received (incomplete)",
            path.display()
        );
    }
    Ok(())
}
