//! can-utils log files (`candump -l`, read by `canplayer`, `socketcan::dump` and python-can's
//! `can.player`): one frame per line, `(SECONDS.MICROS) IFACE ID#DATA`.
//!
//! ```
//! use io_bridge::candump::{parse_line, format_line};
//! let l = parse_line("(1436509052.249713) vcan0 044#2A366C2BBA").unwrap();
//! assert_eq!((l.t_us, l.iface.as_str(), l.frame.id), (1436509052249713, "vcan0", 0x44));
//! assert_eq!(format_line(l.t_us, &l.iface, &l.frame), "(1436509052.249713) vcan0 044#2A366C2BBA");
//! ```

use crate::CanFrame;

/// One line of a log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Timestamp, µs since the epoch (or since the recording's start).
    pub t_us: u64,
    /// Interface name.
    pub iface: String,
    /// The frame.
    pub frame: CanFrame,
}

/// A line that is not a candump log line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed candump line {line:?}: {why}")]
pub struct CandumpError {
    /// The line, cut to 60 characters.
    pub line: String,
    /// What is wrong.
    pub why: String,
}

/// Whether a line carries no frame: blank, or a `#` comment (canplayer skips both).
pub fn is_comment(line: &str) -> bool {
    let t = line.trim_start();
    t.is_empty() || t.starts_with('#')
}

/// Parses one line.
pub fn parse_line(line: &str) -> Result<LogLine, CandumpError> {
    let err = |why: &str| CandumpError {
        line: line.chars().take(60).collect(),
        why: why.to_string(),
    };
    let mut parts = line.split_whitespace();
    let ts = parts.next().ok_or_else(|| err("empty"))?;
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| err("timestamp not in parentheses"))?;
    let (sec, frac) = ts
        .split_once('.')
        .ok_or_else(|| err("timestamp without '.'"))?;
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return Err(err("timestamp fraction is not 1-9 digits"));
    }
    let sec: u64 = sec.parse().map_err(|_| err("timestamp seconds"))?;
    let frac_us: u64 = format!("{frac:0<6}")[..6]
        .parse()
        .map_err(|_| err("timestamp fraction"))?;
    let t_us = sec
        .checked_mul(1_000_000)
        .and_then(|s| s.checked_add(frac_us))
        .ok_or_else(|| err("timestamp out of range"))?;
    let iface = parts.next().ok_or_else(|| err("no interface"))?.to_string();
    let f = parts.next().ok_or_else(|| err("no frame"))?;
    let frame = CanFrame::parse_compact(f).map_err(|e| err(&e.to_string()))?;
    // A trailing direction flag (`T`/`R`, candump -x) is allowed; anything else is not.
    match parts.next() {
        None | Some("T") | Some("R") => {}
        Some(_) => return Err(err("unexpected text after the frame")),
    }
    Ok(LogLine { t_us, iface, frame })
}

/// Formats one line (without newline).
pub fn format_line(t_us: u64, iface: &str, frame: &CanFrame) -> String {
    format!(
        "({}.{:06}) {iface} {frame}",
        t_us / 1_000_000,
        t_us % 1_000_000
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip() {
        for l in [
            "(0.000001) can0 123#",
            "(1700000000.500000) slcan0 1ABCDEF0#0102030405060708",
            "(12.000000) vcan0 7FF#R",
            "(13.000000) can1 123##1000102030405060708090A0B",
        ] {
            let p = parse_line(l).unwrap();
            assert_eq!(format_line(p.t_us, &p.iface, &p.frame), l);
        }
        assert_eq!(parse_line("(1.5) can0 123#00").unwrap().t_us, 1_500_000);
    }

    #[test]
    fn malformed_lines_are_errors() {
        for l in [
            "",
            "1.0 can0 123#00",
            "(1) can0 123#00",
            "(1.x) can0 123#00",
            "(1.0) can0",
            "(1.0) can0 123#0",
            "(1.0) can0 123##G112",
            "(1.0) can0 123#00 extra",
            "(99999999999999999999.0) can0 123#00",
        ] {
            assert!(parse_line(l).is_err(), "{l:?}");
        }
    }
}
