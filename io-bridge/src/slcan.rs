//! The Lawicel SLCAN ASCII protocol (CANable, CANtact, USBtin and the like), both ends: what a
//! host sends an adapter (`S6`, `O`, `tIIILDD..`) and what an adapter sends back (frames as
//! `tIIILDD..`, `\r` for OK, BEL for an error). Pure parsing and formatting; the serial ports are in
//! [`crate::backend`].
//!
//! ```
//! use io_bridge::slcan::{parse_line, Line};
//! let Line::Frame(f) = parse_line(b"t1C42ABCD").unwrap() else { panic!() };
//! assert_eq!((f.id, f.payload()), (0x1C4, &[0xAB, 0xCD][..]));
//! assert_eq!(io_bridge::slcan::frame_line(&f), "t1C42ABCD\r");
//! ```

use crate::CanFrame;

/// The OK response.
pub const OK: u8 = b'\r';
/// The error response (BEL).
pub const ERROR: u8 = 0x07;
/// Longest line the protocol has (`T` + 8 id + 1 dlc + 16 data + 4 timestamp), plus slack.
pub const MAX_LINE: usize = 160;

/// One line of the protocol (without its `\r`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// A data or remote frame (`t`, `T`, `r`, `R`; CAN FD `d`, `D`, and with bit-rate switch
    /// `b`, `B`, as the CANable 2.0 firmware and python-can write them; a trailing 4-digit
    /// timestamp is ignored).
    Frame(CanFrame),
    /// `Yn`: the CAN FD data bitrate, n Mbit/s.
    DataBitrate(u32),
    /// `O`: open the channel.
    Open,
    /// `L`: open listen-only.
    ListenOnly,
    /// `C`: close the channel.
    Close,
    /// `Sn`: one of the standard bitrates, bit/s.
    Bitrate(u32),
    /// `sXXYY`: bit-timing registers.
    BitTiming(String),
    /// `V`: version query (or an adapter's `Vhhss` answer).
    Version,
    /// `N`: serial number query.
    Serial,
    /// `F`: status flags query.
    Status,
    /// `Zn`: timestamps on or off.
    Timestamps(bool),
    /// An empty line: an adapter's OK.
    Ok,
    /// `z` / `Z` alone: an adapter's "frame queued" acknowledgement.
    Ack,
    /// Another command letter the bench does not act on.
    Other(char),
}

/// A line that is not valid SLCAN.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed slcan line {line:?}: {why}")]
pub struct SlcanError {
    /// The line, lossily decoded and cut to 40 characters.
    pub line: String,
    /// What is wrong.
    pub why: &'static str,
}

/// The `Sn` code of a bitrate (n = 0..8).
pub const BITRATES: [u32; 9] = [
    10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

/// The `Sn` command for a bitrate, if it is a standard one.
pub fn bitrate_command(bitrate: u32) -> Option<String> {
    BITRATES
        .iter()
        .position(|&b| b == bitrate)
        .map(|i| format!("S{i}\r"))
}

fn hex(b: &[u8]) -> Option<u32> {
    if b.is_empty() || b.len() > 8 || !b.iter().all(u8::is_ascii_hexdigit) {
        return None;
    }
    u32::from_str_radix(std::str::from_utf8(b).ok()?, 16).ok()
}

/// Parses one line (without the terminating `\r`).
pub fn parse_line(line: &[u8]) -> Result<Line, SlcanError> {
    let err = |why| SlcanError {
        line: String::from_utf8_lossy(&line[..line.len().min(40)]).into_owned(),
        why,
    };
    let Some(&c) = line.first() else {
        return Ok(Line::Ok);
    };
    let rest = &line[1..];
    match c {
        b't' | b'T' | b'r' | b'R' => {
            let ext = c == b'T' || c == b'R';
            let id_len = if ext { 8 } else { 3 };
            if rest.len() < id_len + 1 {
                return Err(err("too short for id and length"));
            }
            let id = hex(&rest[..id_len]).ok_or_else(|| err("identifier is not hex"))?;
            let dlc_c = rest[id_len];
            if !dlc_c.is_ascii_digit() || dlc_c > b'8' {
                return Err(err("length is not 0-8"));
            }
            let dlc = dlc_c - b'0';
            let data = &rest[id_len + 1..];
            let frame = if c == b'r' || c == b'R' {
                if !(data.is_empty() || data.len() == 4) {
                    return Err(err("trailing characters after a remote frame"));
                }
                CanFrame::remote(id, ext, dlc)
            } else {
                let n = dlc as usize * 2;
                if !(data.len() == n || data.len() == n + 4) {
                    return Err(err("data length does not match the length digit"));
                }
                let mut bytes = [0u8; 8];
                for (i, b) in bytes.iter_mut().take(dlc as usize).enumerate() {
                    *b = hex(&data[2 * i..2 * i + 2]).ok_or_else(|| err("data is not hex"))? as u8;
                }
                if data.len() == n + 4 && hex(&data[n..]).is_none() {
                    return Err(err("timestamp is not hex"));
                }
                CanFrame::new(id, ext, &bytes[..dlc as usize])
            };
            frame
                .map(Line::Frame)
                .map_err(|_| err("identifier out of range"))
        }
        b'd' | b'D' | b'b' | b'B' => {
            let ext = c == b'D' || c == b'B';
            let id_len = if ext { 8 } else { 3 };
            if rest.len() < id_len + 1 {
                return Err(err("too short for id and length"));
            }
            let id = hex(&rest[..id_len]).ok_or_else(|| err("identifier is not hex"))?;
            let code =
                hex(&rest[id_len..id_len + 1]).ok_or_else(|| err("length code is not hex"))?;
            let len = crate::frame::FD_LENGTHS[code as usize] as usize;
            let data = &rest[id_len + 1..];
            if !(data.len() == 2 * len || data.len() == 2 * len + 4) {
                return Err(err("data length does not match the length code"));
            }
            let mut bytes = [0u8; 64];
            for (i, b) in bytes.iter_mut().take(len).enumerate() {
                *b = hex(&data[2 * i..2 * i + 2]).ok_or_else(|| err("data is not hex"))? as u8;
            }
            CanFrame::new_fd(id, ext, &bytes[..len], c == b'b' || c == b'B')
                .map(Line::Frame)
                .map_err(|_| err("identifier out of range"))
        }
        b'Y' => match rest {
            [d @ b'1'..=b'9'] => Ok(Line::DataBitrate(u32::from(d - b'0') * 1_000_000)),
            _ => Err(err("Y needs one digit 1-9 (Mbit/s)")),
        },
        b'O' => Ok(Line::Open),
        b'L' => Ok(Line::ListenOnly),
        b'C' => Ok(Line::Close),
        b'S' => match rest {
            [d @ b'0'..=b'8'] => Ok(Line::Bitrate(BITRATES[(d - b'0') as usize])),
            _ => Err(err("S needs one digit 0-8")),
        },
        b's' => {
            if rest.len() == 4 && hex(rest).is_some() {
                Ok(Line::BitTiming(String::from_utf8_lossy(rest).into_owned()))
            } else {
                Err(err("s needs four hex digits"))
            }
        }
        b'V' | b'v' => Ok(Line::Version),
        b'N' => Ok(Line::Serial),
        b'F' => Ok(Line::Status),
        b'Z' if rest == b"1" => Ok(Line::Timestamps(true)),
        b'Z' if rest == b"0" => Ok(Line::Timestamps(false)),
        b'Z' | b'z' if rest.is_empty() => Ok(Line::Ack),
        c if c.is_ascii_alphabetic() => Ok(Line::Other(c as char)),
        _ => Err(err("unknown command")),
    }
}

/// A frame as the line an adapter sends (and a host transmits), with its `\r`.
pub fn frame_line(f: &CanFrame) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(MAX_LINE);
    let c = match (f.fd, f.brs, f.rtr, f.extended) {
        (true, false, _, false) => 'd',
        (true, false, _, true) => 'D',
        (true, true, _, false) => 'b',
        (true, true, _, true) => 'B',
        (false, _, false, false) => 't',
        (false, _, false, true) => 'T',
        (false, _, true, false) => 'r',
        (false, _, true, true) => 'R',
    };
    s.push(c);
    if f.extended {
        let _ = write!(s, "{:08X}", f.id);
    } else {
        let _ = write!(s, "{:03X}", f.id);
    }
    if f.fd {
        let _ = write!(
            s,
            "{:X}",
            crate::frame::fd_dlc_code(f.dlc as usize).unwrap_or(15)
        );
    } else {
        let _ = write!(s, "{}", f.dlc.min(8));
    }
    for b in f.payload() {
        let _ = write!(s, "{b:02X}");
    }
    s.push('\r');
    s
}

/// Splits a byte stream into lines at `\r` (and BEL, an adapter's error), keeping at most
/// [`MAX_LINE`] bytes of a line (a longer one is reported as malformed, not buffered forever).
#[derive(Debug, Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    overflow: bool,
}

/// One item of a byte stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Chunk {
    /// A complete line (without its terminator).
    Line(Vec<u8>),
    /// An adapter's BEL.
    Bell,
    /// A line longer than [`MAX_LINE`], dropped.
    TooLong,
}

impl LineSplitter {
    /// Feeds bytes; calls `out` for each complete item.
    pub fn feed(&mut self, bytes: &[u8], mut out: impl FnMut(Chunk)) {
        for &b in bytes {
            match b {
                b'\r' | b'\n' => {
                    if self.overflow {
                        out(Chunk::TooLong);
                    } else if !(b == b'\n' && self.buf.is_empty()) {
                        out(Chunk::Line(std::mem::take(&mut self.buf)));
                    }
                    self.buf.clear();
                    self.overflow = false;
                }
                ERROR => {
                    self.buf.clear();
                    self.overflow = false;
                    out(Chunk::Bell);
                }
                _ if self.buf.len() >= MAX_LINE => self.overflow = true,
                _ => self.buf.push(b),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() {
        for l in [
            "t1230",
            "t7FF80102030405060708",
            "T1ABCDEF04DEADBEEF",
            "r1234",
            "R000000010",
        ] {
            let Line::Frame(f) = parse_line(l.as_bytes()).unwrap() else {
                panic!("{l}")
            };
            assert_eq!(frame_line(&f), format!("{l}\r"));
        }
        // A timestamp after the data is accepted and dropped.
        let Line::Frame(f) = parse_line(b"t12310A1B2C").unwrap() else {
            panic!()
        };
        assert_eq!(f.payload(), &[0x0A]);
    }

    #[test]
    fn malformed_lines_are_errors() {
        for l in [
            &b"t12"[..],
            b"t1239",
            b"t12320",
            b"t123201",
            b"tXYZ0",
            b"t8000",
            b"T2000000000",
            b"S9",
            b"s12",
            b"\x00",
            b"t123100\xff",
        ] {
            assert!(parse_line(l).is_err(), "{l:?}");
        }
    }

    #[test]
    fn fd_lines_as_python_can_writes_them() {
        // python-can: f"b{id:03X}{len2dlc(dlc):X}" + data; 12 bytes is code 9.
        let l = b"b1239000102030405060708090A0B";
        let Line::Frame(f) = parse_line(l).unwrap() else {
            panic!("a frame")
        };
        assert_eq!((f.id, f.fd, f.brs, f.dlc), (0x123, true, true, 12));
        assert_eq!(frame_line(&f).as_bytes(), [&l[..], b"\r"].concat());
        let long = format!("D1ABCDEF0F{}", "5A".repeat(64));
        let Line::Frame(e) = parse_line(long.as_bytes()).unwrap() else {
            panic!("a frame")
        };
        assert_eq!(
            (e.extended, e.brs, e.dlc, e.data[63]),
            (true, false, 64, 0x5A)
        );
        assert_eq!(parse_line(b"Y5").unwrap(), Line::DataBitrate(5_000_000));
        assert!(
            parse_line(b"d1232001").is_err(),
            "2 bytes announced, 1 given"
        );
    }

    #[test]
    fn splitter_bounds_lines() {
        let mut s = LineSplitter::default();
        let mut got = Vec::new();
        s.feed(b"O\rt1230\r\x07", |c| got.push(c));
        s.feed(&[b'x'; MAX_LINE + 10], |c| got.push(c));
        s.feed(b"\rC\r", |c| got.push(c));
        assert_eq!(
            got,
            vec![
                Chunk::Line(b"O".to_vec()),
                Chunk::Line(b"t1230".to_vec()),
                Chunk::Bell,
                Chunk::TooLong,
                Chunk::Line(b"C".to_vec())
            ]
        );
    }
}
