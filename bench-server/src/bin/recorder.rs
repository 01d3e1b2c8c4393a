//! `recorder`: the trace writer of a HIL run (started by `bench-server run --plan`). It
//! subscribes to the plant's trace rows at low priority (nice, SCHED_OTHER), writes `trace.csv`
//! and proves from the sequence numbers that no row was lost.
//!
//! The CSV bytes are those of `bench-server simulate` for the same rows (one formatter), so a
//! lockstep run's `trace_sha256` equals the offline one. Realtime rows are written as they
//! arrive; lockstep rows (hundreds of thousands per second) are spilled raw to `trace.rows` and
//! formatted at the end, so the recorder never holds the loop up and its memory is bounded. Both
//! reach the OS every 100 ms; a full disk cuts the file at its last whole row and fails the
//! trace with the count of rows saved.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;

use hil_runtime::files;
use hil_runtime::plan::RunPlan;
use hil_runtime::rt;
use hil_runtime::shm::{Link, TraceDelivery};
use hil_runtime::summary::{RecorderSummary, write_summary_reserved};
use hil_runtime::trace::{RowSpill, TraceWriteError, TraceWriter};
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

/// Nice value: below the loop's processes.
const NICE: i32 = 10;
/// Whole rows reach the OS at least this often (checked every 16 rows: within 100 ms at 1 kHz).
const FLUSH_EVERY: Duration = Duration::from_millis(80);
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
    // Room for the summary, whatever fills the disk meanwhile.
    let reserve = files::Reserve::take(&plan.out, "recorder", 64 << 10);
    // Realtime: CSV as the rows come, handed to the OS every 100 ms. Lockstep: the raw rows
    // spilled (a copy, not a formatting, per row: the loop runs at hundreds of thousands of
    // steps per second), formatted into the CSV at the end; bench-server formats the spill if
    // this process dies.
    let spill_path = plan.out.join(hil_runtime::trace::SPILL_FILE);
    let mut sink = if delivery == TraceDelivery::Lossless {
        Sink::Spill(
            RowSpill::create(&spill_path, n)
                .with_context(|| format!("creating {}", spill_path.display()))?,
        )
    } else {
        Sink::Csv(
            TraceWriter::create(&path, &plan.trace_columns)
                .with_context(|| format!("creating {}", path.display()))?,
        )
    };
    let (mut rows, mut wrong_width) = (0u64, 0u64);
    let (mut ended, mut aborted, mut seen_publisher) = (false, false, false);
    let mut write_error: Option<TraceWriteError> = None;
    let mut last = Instant::now();
    let mut idle = 0u32;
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
                if write_error.is_some() {
                    // The disk is full: go on receiving (the plant must not wait on a dead
                    // writer); the rows received and not written are counted at the end.
                    continue;
                }
                let v = &r.values[..n];
                let mut w = sink.push(v);
                // Every row older than 100 ms is on the OS's side, whatever dies next.
                if w.is_ok() && rows.is_multiple_of(16) && last_flush.elapsed() >= FLUSH_EVERY {
                    w = sink.flush();
                    last_flush = Instant::now();
                }
                if let Err(e) = w {
                    eprintln!("recorder: {e}");
                    write_error = Some(e);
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
                    if last_flush.elapsed() >= FLUSH_EVERY && write_error.is_none() {
                        if let Err(e) = sink.flush() {
                            write_error = Some(e);
                        }
                        last_flush = Instant::now();
                    }
                    std::thread::sleep(Duration::from_micros(500));
                } else {
                    std::hint::spin_loop();
                }
            }
        }
    };
    let mut spill_kept = false;
    let (written, sha) = match (sink, &write_error) {
        (Sink::Csv(w), None) => match w.finish() {
            Ok(sha) => (rows, sha),
            Err(e) => {
                let r = (e.rows, String::new());
                write_error = Some(e);
                r
            }
        },
        (Sink::Csv(w), Some(_)) => (w.rows_written(), w.hash_so_far()),
        (Sink::Spill(mut sp), _) => {
            if write_error.is_none()
                && let Err(e) = sp.flush()
            {
                write_error = Some(e);
            }
            drop(sp);
            match hil_runtime::trace::spill_to_csv(&spill_path, &path, &plan.trace_columns) {
                Ok((written, sha)) => {
                    let _ = std::fs::remove_file(&spill_path);
                    (written, sha)
                }
                Err(e) => {
                    // The spill stays, its whole rows safe; the CSV holds what fitted.
                    eprintln!(
                        "recorder: {e}; the raw rows stay in {}",
                        spill_path.display()
                    );
                    spill_kept = true;
                    let r = (e.rows, String::new());
                    write_error.get_or_insert(e);
                    r
                }
            }
        }
    };
    let error = match (&write_error, why_incomplete) {
        (Some(e), _) => Some(format!(
            "{e}{}{}",
            if spill_kept {
                format!(
                    "; the raw rows stay in {} (native-endian f64, {n} per row)",
                    hil_runtime::trace::SPILL_FILE
                )
            } else {
                String::new()
            },
            if rows > written {
                format!(
                    "; {} of the {rows} rows received are not in it",
                    rows - written
                )
            } else {
                String::new()
            }
        )),
        (None, w) => w.map(str::to_string),
    };
    let summary = RecorderSummary {
        trace_csv: path.clone(),
        trace_sha256: sha,
        rows: written,
        rows_lost: inbox.lost(),
        wrong_width_rows: wrong_width,
        complete: ended && !aborted && inbox.lost() == 0 && error.is_none() && written == rows,
        ended_by_plant: ended,
        aborted,
        pinned,
        nice_error,
        peak_rss_kib: rt::peak_rss_kib(),
        error: error.clone(),
    };
    write_summary_reserved(reserve, &plan.out, "recorder", &summary)
        .context("writing the recorder's summary")?;
    if let Some(why) = error {
        bail!(
            "{why}: trace {} holds {written} of the {rows} rows received (incomplete)",
            path.display()
        );
    }
    Ok(())
}

/// Where the rows go.
enum Sink {
    Csv(TraceWriter),
    Spill(RowSpill),
}

impl Sink {
    fn push(&mut self, row: &[f64]) -> Result<(), TraceWriteError> {
        match self {
            Sink::Csv(w) => w.push(row),
            Sink::Spill(s) => s.push(row),
        }
    }

    fn flush(&mut self) -> Result<(), TraceWriteError> {
        match self {
            Sink::Csv(w) => w.flush_to_os(),
            Sink::Spill(s) => s.flush(),
        }
    }
}
