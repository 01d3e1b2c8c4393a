//! `recorder`: the trace writer of a HIL run (started by `bench-server run --plan`). It
//! subscribes to the plant's trace rows at low priority (nice, SCHED_OTHER), writes `trace.csv`
//! and proves from the sequence numbers that no row was lost.
//!
//! The CSV bytes are those of `bench-server simulate` for the same rows (one formatter), so a
//! lockstep run's `trace_sha256` equals the offline one. Realtime rows are written as they
//! arrive; lockstep rows (hundreds of thousands per second) are held raw in a bounded batch and
//! formatted when it is full and at the end, so the recorder never holds the loop up.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;

use hil_runtime::plan::RunPlan;
use hil_runtime::rt;
use hil_runtime::shm::{Link, TraceDelivery};
use hil_runtime::summary::{RecorderSummary, write_summary};
use hil_runtime::trace::TraceWriter;
use hil_samples::{FLAG_ABORTED, FLAG_END};

#[derive(Parser)]
#[command(
    name = "recorder",
    about = "Trace recorder of a HIL run (started by bench-server run)"
)]
struct Args {
    /// The run plan (`plan.json` in the run directory).
    #[arg(long)]
    plan: PathBuf,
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

/// Raw values a lockstep recorder holds before formatting them (256 MiB).
const DEFER_VALUES: usize = 32 << 20;
/// Nice value: below the loop's processes.
const NICE: i32 = 10;
/// Realtime: whole rows reach the file at least this often.
const FLUSH_EVERY: Duration = Duration::from_millis(100);
/// Give up when no row arrives for this long.
const NO_ROW_TIMEOUT: Duration = Duration::from_secs(15);

fn run(args: Args) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let plan = RunPlan::read(&args.plan)?;
    rt::die_with_parent(plan.supervisor_pid).map_err(anyhow::Error::msg)?;
    let pinned = plan.cores.recorder.map(rt::pin_to_core);
    let nice_error = rt::set_nice(NICE).err();
    let n = plan.trace_columns.len();
    let delivery = if plan.realtime() {
        TraceDelivery::NeverBlock
    } else {
        TraceDelivery::Lossless
    };
    let mut link = Link::open(&plan.run_id)?;
    let mut inbox = link.trace_inbox(delivery)?;
    let path = plan.out.join("trace.csv");
    let mut sink = TraceWriter::create(&path, &plan.trace_columns)
        .with_context(|| format!("creating {}", path.display()))?;
    let io = |e: std::io::Error| anyhow::anyhow!("writing {}: {e}", path.display());
    let (mut rows, mut wrong_width) = (0u64, 0u64);
    let (mut ended, mut aborted, mut seen_publisher) = (false, false, false);
    let mut last = Instant::now();
    let mut idle = 0u32;
    let defer = delivery == TraceDelivery::Lossless;
    let mut raw: Vec<f64> = Vec::new();
    let mut last_flush = Instant::now();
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
                if r.n_values as usize != n {
                    wrong_width += 1;
                    continue;
                }
                rows += 1;
                let v = &r.values[..n];
                if defer {
                    raw.extend_from_slice(v);
                    if raw.len() >= DEFER_VALUES {
                        raw.chunks_exact(n)
                            .try_for_each(|row| sink.push(row))
                            .map_err(io)?;
                        raw.clear();
                    }
                } else {
                    sink.push(v).map_err(io)?;
                    // Realtime: every row older than 100 ms is in the file, whatever dies next.
                    if last_flush.elapsed() >= FLUSH_EVERY {
                        sink.flush_to_os().map_err(io)?;
                        last_flush = Instant::now();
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
                if last.elapsed() > NO_ROW_TIMEOUT {
                    break Some("no trace row within the timeout");
                }
                if rt::stop_requested() && last.elapsed() > Duration::from_millis(500) {
                    break Some("stopped by a signal before the plant's end of run");
                }
                // Not real-time: a short spin after a row, then sleep (the buffer holds seconds).
                idle += 1;
                if idle > 64 {
                    std::thread::sleep(Duration::from_micros(500));
                } else {
                    std::hint::spin_loop();
                }
            }
        }
    };
    raw.chunks_exact(n)
        .try_for_each(|row| sink.push(row))
        .map_err(io)?;
    let sha = sink.finish().map_err(io)?;
    let summary = RecorderSummary {
        trace_csv: path.clone(),
        trace_sha256: sha,
        rows,
        rows_lost: inbox.lost(),
        wrong_width_rows: wrong_width,
        complete: ended && !aborted && inbox.lost() == 0,
        ended_by_plant: ended,
        aborted,
        pinned,
        nice_error,
        peak_rss_kib: rt::peak_rss_kib(),
        error: why_incomplete.map(str::to_string),
    };
    write_summary(&plan.out, "recorder", &summary).context("writing the recorder's summary")?;
    if let Some(why) = why_incomplete {
        bail!(
            "{why}: trace {} holds the {rows} rows received (incomplete)",
            path.display()
        );
    }
    Ok(())
}
