//! The can-utils habits on any of the bench's buses: `send` (cansend), `replay` (canplayer),
//! `dump` (candump, with the DBC's signals decoded) and `busload` (canbusload -e). Each prints a
//! JSON line of counts when it ends, with the bus's counters (drops included).

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::json;

use crate::can_process::{DbcFiles, load_db, open_bus, wait_ready};
use hil_runtime::rt;
use io_bridge::CanFrame;
use io_bridge::backend::Bus;

/// After sending: give a slow peer up to a second to take what waits for it.
fn linger(bus: &mut dyn Bus) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(1);
    while bus.pending_tx() > 0 && Instant::now() < until && !rt::stop_requested() {
        while bus.recv(Duration::from_millis(1))?.is_some() {}
    }
    Ok(())
}

/// Opens `spec` for sending: a virtual adapter waits for its host.
fn open_for_sending(spec: &str) -> Result<Box<dyn Bus>> {
    let mut bus = open_bus(spec, Duration::from_secs(10))?;
    wait_ready(&mut *bus)?;
    Ok(bus)
}

/// Sends `frames` (`ID#DATA`, `ID#R`), `count` times, one round every `every_ms` (0: as fast
/// as the bus takes them); with `counter`, the first four data bytes carry the round number
/// (little-endian), so a receiver can tell which arrived.
pub fn send(spec: &str, frames: &[String], count: u64, every_ms: f64, counter: bool) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    if frames.is_empty() {
        bail!("send: give at least one frame, e.g. 123#DEADBEEF");
    }
    if !(every_ms.is_finite() && every_ms >= 0.0) {
        bail!("--every-ms must be >= 0 (got {every_ms})");
    }
    let parsed: Vec<CanFrame> = frames
        .iter()
        .map(|f| CanFrame::parse_compact(f).with_context(|| format!("frame {f:?}")))
        .collect::<Result<_>>()?;
    if counter && let Some(f) = parsed.iter().find(|f| f.rtr || f.dlc < 4) {
        bail!(
            "--counter needs 4 data bytes in every frame ({f} has {})",
            f.dlc
        );
    }
    let mut bus = open_for_sending(spec)?;
    let start = rt::monotonic_ns();
    let mut sent = 0u64;
    for i in 0..count {
        if rt::stop_requested() {
            break;
        }
        if every_ms > 0.0 {
            rt::sleep_until_ns(start + (i as f64 * every_ms * 1e6) as u64);
        }
        for f in &parsed {
            let mut f = *f;
            if counter {
                f.data[..4].copy_from_slice(&(i as u32).to_le_bytes());
            }
            bus.send(&f)?;
            sent += 1;
        }
        // Take what comes back (a virtual adapter's acks), so no buffer fills on our side.
        while bus.recv(Duration::ZERO)?.is_some() {}
    }
    linger(&mut *bus)?;
    println!(
        "{}",
        json!({ "frames": sent, "rounds": sent / parsed.len() as u64, "bus": bus.stats(),
                "waiting": bus.pending_tx() })
    );
    Ok(())
}

/// Plays a candump log onto a bus at its recorded timing divided by `speed` (as canplayer
/// does; comments and blank lines skipped), `loops` times (0: until stopped).
pub fn replay(log: &Path, spec: &str, speed: f64, loops: u64) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    if !(speed.is_finite() && speed > 0.0) {
        bail!("--speed must be > 0 (got {speed})");
    }
    // candump or ASC, by extension; malformed lines are skipped (counted, warned).
    let (frames, skipped) = io_bridge::backend::read_log(&log.to_string_lossy())?;
    let Some(&(t0, _)) = frames.first() else {
        bail!("{}: no frames", log.display());
    };
    let span_ns = frames.last().map_or(0, |l| l.0.saturating_sub(t0)) * 1000;
    let mut bus = open_for_sending(spec)?;
    let start = rt::monotonic_ns();
    let (mut sent, mut done) = (0u64, 0u64);
    'outer: while loops == 0 || done < loops {
        // Each loop starts one frame gap (1 ms) after the last one's time.
        let base = start + ((done * (span_ns + 1_000_000)) as f64 / speed) as u64;
        for (t, f) in &frames {
            if rt::stop_requested() {
                break 'outer;
            }
            rt::sleep_until_ns(base + ((t - t0) as f64 * 1000.0 / speed) as u64);
            bus.send(f)?;
            sent += 1;
            while bus.recv(Duration::ZERO)?.is_some() {}
        }
        done += 1;
    }
    linger(&mut *bus)?;
    let s = (rt::monotonic_ns() - start) as f64 / 1e9;
    println!(
        "{}",
        json!({ "frames": sent, "loops": done, "seconds": s, "skipped_lines": skipped,
                "frames_per_s": sent as f64 / s.max(1e-9), "bus": bus.stats() })
    );
    Ok(())
}

/// A `ID[:MASK]` filter (hex): a frame passes when `id & mask == want & mask`; without a mask,
/// the id exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Filter {
    want: u32,
    mask: u32,
}

impl Filter {
    /// Parses `ID[:MASK]`.
    pub fn parse(s: &str) -> Result<Filter> {
        let (id, mask) = s.split_once(':').unwrap_or((s, "1FFFFFFF"));
        let hex = |x: &str, what: &str| {
            u32::from_str_radix(x, 16)
                .with_context(|| format!("filter {s:?}: {what} {x:?} is not hex"))
        };
        Ok(Filter {
            want: hex(id, "id")?,
            mask: hex(mask, "mask")?,
        })
    }

    /// Whether `f` passes.
    pub fn passes(&self, f: &CanFrame) -> bool {
        f.id & self.mask == self.want & self.mask
    }
}

/// Prints the frames of a bus as they come, with the DBC's signals of each known message.
pub fn dump(
    spec: &str,
    files: &DbcFiles,
    filters: &[String],
    count: Option<u64>,
    duration_s: Option<f64>,
    json_out: bool,
) -> Result<()> {
    use std::io::Write;
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let db = load_db(files)?;
    let filters: Vec<Filter> = filters
        .iter()
        .map(|f| Filter::parse(f))
        .collect::<Result<_>>()?;
    let mut bus = open_bus(spec, Duration::from_secs(10))?;
    let start = Instant::now();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let (mut shown, mut seen) = (0u64, 0u64);
    let replay = spec.starts_with("log:");
    let mut quiet = Instant::now();
    loop {
        if rt::stop_requested()
            || count.is_some_and(|c| shown >= c)
            || duration_s.is_some_and(|d| start.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        let Some(f) = bus.recv(Duration::from_millis(20))? else {
            if replay && (bus.finished() || quiet.elapsed() > Duration::from_millis(500)) {
                break;
            }
            out.flush()?;
            continue;
        };
        quiet = Instant::now();
        seen += 1;
        if !filters.is_empty() && !filters.iter().any(|x| x.passes(&f)) {
            continue;
        }
        shown += 1;
        let t_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        let decoded = db.message_of(&f).and_then(|m| m.decode(&f).ok());
        if json_out {
            let signals: serde_json::Map<String, serde_json::Value> = decoded
                .iter()
                .flat_map(|d| d.signals.iter())
                .map(|(s, v)| (s.name.clone(), json!(v)))
                .collect();
            writeln!(
                out,
                "{}",
                json!({ "t_us": t_us, "frame": f.to_string(),
                        "message": decoded.as_ref().map(|d| d.message.name.clone()),
                        "signals": signals })
            )?;
        } else {
            writeln!(out, "{}", io_bridge::candump::format_line(t_us, "can0", &f))?;
            if let Some(d) = decoded {
                let sig: Vec<String> = d
                    .signals
                    .iter()
                    .map(|(s, v)| {
                        format!("{}={}{}", s.name, shown_value(*v, s.factor), unit(&s.unit))
                    })
                    .collect();
                writeln!(out, "  {}: {}", d.message.name, sig.join(", "))?;
            }
        }
        // Interactive: a line as it comes; piped: every frame still ends up written.
        if shown.is_multiple_of(64) || count.is_some_and(|c| shown >= c) {
            out.flush()?;
        }
    }
    out.flush()?;
    drop(out);
    eprintln!(
        "{}",
        json!({ "frames": seen, "shown": shown, "bus": bus.stats() })
    );
    Ok(())
}

/// `v` with the decimals its signal's resolution has (0.00258, not 0.0025800000000000003).
fn shown_value(v: f64, factor: f64) -> String {
    let decimals: usize = (0..=12usize)
        .find(|d| {
            let scaled = factor * 10f64.powi(*d as i32);
            (scaled - scaled.round()).abs() < 1e-9 * scaled.abs().max(1.0)
        })
        .unwrap_or(12);
    let s = format!("{v:.decimals$}");
    s.parse::<f64>().map_or(s, |x| x.to_string())
}

fn unit(u: &str) -> String {
    if u.is_empty() {
        String::new()
    } else {
        format!(" {u}")
    }
}

/// The bus's load each `interval_ms`: frames, bits on the wire (stuff bits counted exactly,
/// `io_bridge::busload`) and the share of `bitrate` they took.
pub fn busload(spec: &str, bitrate: u32, interval_ms: u64, duration_s: Option<f64>) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    if bitrate == 0 || interval_ms == 0 {
        bail!("--bitrate and --interval-ms must be > 0");
    }
    let mut bus = open_bus(spec, Duration::from_secs(10))?;
    let start = Instant::now();
    let interval = Duration::from_millis(interval_ms);
    let mut next = start + interval;
    let mut last = start;
    let (mut frames, mut bits, mut total_bits, mut total_frames, mut peak) =
        (0u64, 0u64, 0u64, 0u64, 0.0f64);
    let replay = spec.starts_with("log:");
    loop {
        let now = Instant::now();
        let over = rt::stop_requested()
            || duration_s.is_some_and(|d| now.duration_since(start).as_secs_f64() >= d)
            || (replay && bus.finished());
        if now >= next || over {
            let secs = now.duration_since(last).as_secs_f64().max(1e-9);
            last = now;
            let load = bits as f64 / (bitrate as f64 * secs) * 100.0;
            peak = peak.max(load);
            println!(
                "{}",
                json!({ "t_s": now.duration_since(start).as_secs_f64(), "frames": frames,
                        "bits": bits, "load_pct": load })
            );
            (frames, bits) = (0, 0);
            while next <= now {
                next += interval;
            }
        }
        if over {
            break;
        }
        while Instant::now() < next
            && let Some(f) = bus.recv(Duration::from_millis(1))?
        {
            let b = u64::from(io_bridge::busload::frame_bits(&f));
            bits += b;
            total_bits += b;
            frames += 1;
            total_frames += 1;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "{}",
        json!({ "frames": total_frames, "bits": total_bits, "seconds": secs,
                "mean_load_pct": total_bits as f64 / (bitrate as f64 * secs.max(1e-9)) * 100.0,
                "peak_load_pct": peak, "bus": bus.stats() })
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_match_as_candump_s() {
        let f = |id| CanFrame::new(id, false, &[]).unwrap();
        let exact = Filter::parse("123").unwrap();
        assert!(exact.passes(&f(0x123)) && !exact.passes(&f(0x124)));
        let masked = Filter::parse("100:700").unwrap();
        assert!(masked.passes(&f(0x1FF)) && !masked.passes(&f(0x200)));
        assert!(Filter::parse("12G").is_err());
    }
}
