//! Vector ASC logs (the text format of CANalyzer and CANoe, read by python-can, `asc2log` and
//! most CAN tools) for classic frames: a header (`date`, `base hex|dec  timestamps
//! absolute|relative`), then one event per line, `TIME CHANNEL ID[x] Rx|Tx d DLC DATA...`,
//! remote frames `... r [DLC]`, `TIME CHANNEL ErrorFrame`, CAN FD frames `TIME CANFD CHANNEL
//! Rx|Tx ID[x] [NAME] BRS ESI DLC LENGTH DATA... [timing fields]`. Other events (status,
//! statistics, comments) are no frames.
//!
//! ```
//! use io_bridge::{CanFrame, asc};
//! let f = CanFrame::new(0x18FEF100, true, &[1, 2]).unwrap();
//! let line = asc::format_frame(1.5, 1, &f, false);
//! assert_eq!(line, "   1.500000 1  18FEF100x       Rx   d 2 01 02");
//! let mut r = asc::AscReader::default();
//! assert_eq!(r.line(&line).unwrap(), asc::Event::Frame { t_s: 1.5, channel: 1, frame: f });
//! ```

use crate::CanFrame;

/// What one line of an ASC log is.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A classic frame (or an error frame), at `t_s` seconds from the start.
    Frame {
        /// Seconds from the start of the measurement.
        t_s: f64,
        /// Channel (1-based).
        channel: u32,
        /// The frame.
        frame: CanFrame,
    },
    /// Header, trigger block, comment, status or statistics: no frame.
    Other,
}

/// A line that looks like a frame and is not one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed ASC line {line:?}: {why}")]
pub struct AscError {
    /// The line, cut to 60 characters.
    pub line: String,
    /// What is wrong.
    pub why: String,
}

/// Reads a log line by line: the header's number base and timestamp mode apply to what follows.
#[derive(Debug, Clone, Default)]
pub struct AscReader {
    decimal: bool,
    relative: bool,
    last_t: f64,
}

impl AscReader {
    /// Reads one line.
    pub fn line(&mut self, line: &str) -> Result<Event, AscError> {
        let err = |why: &str| AscError {
            line: line.chars().take(60).collect(),
            why: why.to_string(),
        };
        let t: Vec<&str> = line.split_whitespace().collect();
        let Some(first) = t.first() else {
            return Ok(Event::Other);
        };
        if *first == "base" {
            self.decimal = t.get(1) == Some(&"dec");
            self.relative = t.get(3) == Some(&"relative");
            return Ok(Event::Other);
        }
        let Ok(time) = first.parse::<f64>() else {
            return Ok(Event::Other); // date, Begin/End Triggerblock, // comments
        };
        if !time.is_finite() || time < 0.0 {
            return Err(err("time is not a number of seconds"));
        }
        let t_s = if self.relative {
            self.last_t + time
        } else {
            time
        };
        self.last_t = t_s;
        let Some(second) = t.get(1) else {
            return Ok(Event::Other);
        };
        if *second == "CANFD" {
            return self.fd_line(&t, t_s).map_err(err);
        }
        let Ok(channel) = second.parse::<u32>() else {
            return Ok(Event::Other); // "Start of measurement", "Statistic:", ...
        };
        let Some(third) = t.get(2) else {
            return Ok(Event::Other);
        };
        if *third == "ErrorFrame" {
            let frame = CanFrame {
                error: true,
                ..Default::default()
            };
            return Ok(Event::Frame {
                t_s,
                channel,
                frame,
            });
        }
        // `ID[x] Rx|Tx d|r ...`; anything else on a channel (status lines) is no frame.
        let (Some(dir), Some(kind)) = (t.get(3), t.get(4)) else {
            return Ok(Event::Other);
        };
        if !matches!(*dir, "Rx" | "Tx") || !matches!(*kind, "d" | "r") {
            return Ok(Event::Other);
        }
        let (id_text, extended) = match third.strip_suffix(['x', 'X']) {
            Some(i) => (i, true),
            None => (*third, false),
        };
        let radix = if self.decimal { 10 } else { 16 };
        let id = u32::from_str_radix(id_text, radix).map_err(|_| err("identifier"))?;
        let dlc = match t.get(5) {
            Some(d) => u8::from_str_radix(d, 16).map_err(|_| err("DLC"))?,
            None if *kind == "r" => 0,
            None => return Err(err("no DLC")),
        };
        if dlc > 8 {
            return Err(err("DLC above 8 in a classic frame"));
        }
        let frame = if *kind == "r" {
            CanFrame::remote(id, extended, dlc)
        } else {
            let bytes: Result<Vec<u8>, _> = t
                .iter()
                .skip(6)
                .take(dlc as usize)
                .map(|b| u8::from_str_radix(b, radix))
                .collect();
            let bytes = bytes.map_err(|_| err("data byte"))?;
            if bytes.len() != dlc as usize {
                return Err(err("fewer data bytes than the DLC"));
            }
            CanFrame::new(id, extended, &bytes)
        }
        .map_err(|e| err(&e.to_string()))?;
        Ok(Event::Frame {
            t_s,
            channel,
            frame,
        })
    }
}

impl AscReader {
    fn fd_line(&self, t: &[&str], t_s: f64) -> Result<Event, &'static str> {
        let channel: u32 = t.get(2).and_then(|c| c.parse().ok()).ok_or("channel")?;
        let id_tok = *t.get(4).ok_or("identifier")?;
        if id_tok.eq_ignore_ascii_case("errorframe") {
            let frame = CanFrame {
                error: true,
                ..Default::default()
            };
            return Ok(Event::Frame {
                t_s,
                channel,
                frame,
            });
        }
        let (id_text, extended) = match id_tok.strip_suffix(['x', 'X']) {
            Some(i) => (i, true),
            None => (id_tok, false),
        };
        let radix = if self.decimal { 10 } else { 16 };
        let id = u32::from_str_radix(id_text, radix).map_err(|_| "identifier")?;
        // An optional symbolic name before the BRS flag.
        let mut i = 5;
        if t.get(i)
            .is_some_and(|x| !x.bytes().all(|b| b.is_ascii_digit()))
        {
            i += 1;
        }
        let flag = |k: usize| t.get(k).map(|x| *x == "1").ok_or("BRS/ESI");
        let (brs, esi) = (flag(i)?, flag(i + 1)?);
        let len: usize = t
            .get(i + 3)
            .and_then(|x| x.parse().ok())
            .ok_or("data length")?;
        if len > 64 {
            return Err("data length above 64");
        }
        let bytes: Result<Vec<u8>, _> = t
            .iter()
            .skip(i + 4)
            .take(len)
            .map(|b| u8::from_str_radix(b, radix))
            .collect();
        let bytes = bytes.map_err(|_| "data byte")?;
        if bytes.len() != len {
            return Err("fewer data bytes than the length");
        }
        let mut frame = CanFrame::new_fd(id, extended, &bytes, brs).map_err(|_| "frame")?;
        frame.esi = esi;
        Ok(Event::Frame {
            t_s,
            channel,
            frame,
        })
    }
}

/// The header of a log that starts at `unix_s` (seconds since the epoch, UTC), with absolute
/// timestamps in hex, as CANoe writes it.
pub fn header(unix_s: u64) -> String {
    format!(
        "date {}\nbase hex  timestamps absolute\nno internal events logged\n// version 9.0.0\nBegin Triggerblock {}\n   0.000000 Start of measurement\n",
        date(unix_s),
        date(unix_s)
    )
}

/// The line that ends a log.
pub const FOOTER: &str = "End TriggerBlock\n";

/// One frame's line (without newline), `t_s` seconds after the start.
pub fn format_frame(t_s: f64, channel: u32, f: &CanFrame, tx: bool) -> String {
    if f.error {
        return format!("{t_s:11.6} {channel}  ErrorFrame");
    }
    let id = if f.extended {
        format!("{:X}x", f.id)
    } else {
        format!("{:X}", f.id)
    };
    let dir = if tx { "Tx" } else { "Rx" };
    if f.fd {
        // CANoe's layout; the timing fields after the data (duration, bit count, flags, CRC,
        // bit timings) are not known here: 0.
        let code = crate::frame::fd_dlc_code(f.dlc as usize).unwrap_or(15);
        let mut s = format!(
            "{t_s:11.6} CANFD {channel:>3} {dir:<4} {id:>8} {} {} {code:X} {:>2}",
            u8::from(f.brs),
            u8::from(f.esi),
            f.dlc
        );
        for b in f.payload() {
            s.push_str(&format!(" {b:02X}"));
        }
        // Flags: 0x1000 EDL (an FD frame), 0x2000 BRS, 0x4000 ESI (asc2log reads them here).
        let flags = 0x1000 | u32::from(f.brs) << 13 | u32::from(f.esi) << 14;
        s.push_str(&format!(
            "        0    0 {flags:>8X}        0        0        0        0        0"
        ));
        return s;
    }
    if f.rtr {
        return format!("{t_s:11.6} {channel}  {id:<15} {dir}   r {:X}", f.dlc);
    }
    let data: Vec<String> = f.payload().iter().map(|b| format!("{b:02X}")).collect();
    let mut s = format!("{t_s:11.6} {channel}  {id:<15} {dir}   d {:X}", f.dlc);
    for d in data {
        s.push(' ');
        s.push_str(&d);
    }
    s
}

/// `Wed Dec 16 11:22:33.000 pm 2026`, the date of an ASC header (UTC).
fn date(unix_s: u64) -> String {
    const DAYS: [&str; 7] = ["Thu", "Fri", "Sat", "Sun", "Mon", "Tue", "Wed"];
    const MONTHS: [&str; 12] = [
        "Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec",
    ];
    let days = unix_s / 86_400;
    let secs = unix_s % 86_400;
    // Civil from days (Howard Hinnant's algorithm), days since 1970-01-01.
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let (h, min, s) = (secs / 3600, secs / 60 % 60, secs % 60);
    let (h12, ampm) = match h {
        0 => (12, "am"),
        1..=11 => (h, "am"),
        12 => (12, "pm"),
        _ => (h - 12, "pm"),
    };
    format!(
        "{} {} {d:02} {h12:02}:{min:02}:{s:02}.000 {ampm} {y}",
        DAYS[(days % 7) as usize],
        MONTHS[(m - 1) as usize]
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_other_lines_are_no_frames() {
        let fs = [
            CanFrame::new(0x123, false, &[0x11, 0x22]).unwrap(),
            CanFrame::new(0x18FEF100, true, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
            CanFrame::remote(0x321, false, 4).unwrap(),
            CanFrame::new(0x7FF, false, &[]).unwrap(),
        ];
        let mut r = AscReader::default();
        for l in header(1_700_000_000).lines() {
            assert_eq!(r.line(l).unwrap(), Event::Other, "{l}");
        }
        for (i, f) in fs.iter().enumerate() {
            let t = i as f64 * 0.25;
            let l = format_frame(t, 2, f, i % 2 == 0);
            assert_eq!(
                r.line(&l).unwrap(),
                Event::Frame {
                    t_s: t,
                    channel: 2,
                    frame: *f
                },
                "{l}"
            );
        }
        assert_eq!(r.line(FOOTER).unwrap(), Event::Other);
        assert!(matches!(
            r.line("   1.000000 1  ErrorFrame").unwrap(),
            Event::Frame { frame, .. } if frame.error
        ));
        let fd =
            CanFrame::new_fd(0x123, false, &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12], true).unwrap();
        assert_eq!(
            r.line("   2.0 CANFD 1 Rx 123 1 0 9 12 01 02 03 04 05 06 07 08 09 0A 0B 0C 0 0 0 0 0")
                .unwrap(),
            Event::Frame {
                t_s: 2.0,
                channel: 1,
                frame: fd
            }
        );
        // With a symbolic name, and written back as it is read.
        assert_eq!(
            r.line("   2.5 CANFD 1 Tx 123 Name 1 0 9 12 01 02 03 04 05 06 07 08 09 0A 0B 0C 0")
                .unwrap(),
            Event::Frame {
                t_s: 2.5,
                channel: 1,
                frame: fd
            }
        );
        let l = format_frame(3.0, 1, &fd, false);
        assert_eq!(
            r.line(&l).unwrap(),
            Event::Frame {
                t_s: 3.0,
                channel: 1,
                frame: fd
            },
            "{l}"
        );
        assert!(r.line("   2.0 1  12G Rx d 1 00").is_err());
        assert!(r.line("   2.0 1  123 Rx d 2 00").is_err());
    }

    #[test]
    fn decimal_base_and_relative_timestamps_follow_the_header() {
        let mut r = AscReader::default();
        r.line("base dec  timestamps relative").unwrap();
        let a = r.line("0.5 1 291 Rx d 1 255").unwrap();
        let b = r.line("0.25 1 291 Rx d 1 16").unwrap();
        let f = |d| CanFrame::new(291, false, &[d]).unwrap();
        assert_eq!(
            a,
            Event::Frame {
                t_s: 0.5,
                channel: 1,
                frame: f(255)
            }
        );
        assert_eq!(
            b,
            Event::Frame {
                t_s: 0.75,
                channel: 1,
                frame: f(16)
            }
        );
    }

    #[test]
    fn the_header_date_is_the_calendar_s() {
        // 2023-11-14 22:13:20 UTC was a Tuesday.
        assert_eq!(date(1_700_000_000), "Tue Nov 14 10:13:20.000 pm 2023");
        assert_eq!(date(0), "Thu Jan 01 12:00:00.000 am 1970");
    }
}
