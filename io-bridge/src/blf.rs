//! Vector BLF logs (the binary format of CANalyzer and CANoe): a 144-byte file header (`LOGG`),
//! then objects (`LOBJ`) inside log containers whose content is zlib-compressed. Frames are read
//! from `CAN_MESSAGE` (1), `CAN_MESSAGE2` (86), `CAN_FD_MESSAGE` (100), `CAN_FD_MESSAGE_64`
//! (101) and `CAN_ERROR_EXT` (73) objects; other objects are skipped. Written as `CAN_MESSAGE`
//! and `CAN_FD_MESSAGE` objects (and `CAN_ERROR_EXT` for error frames) in containers of up to
//! 128 KiB, timestamps in nanoseconds from the file's start.
//!
//! ```
//! use io_bridge::{CanFrame, blf};
//! let f = CanFrame::new(0x123, false, &[1, 2]).unwrap();
//! let mut w = blf::BlfWriter::new(Vec::new(), 1_700_000_000_000_000);
//! w.write(1_700_000_000_000_500, 1, &f).unwrap();
//! let bytes = w.finish().unwrap();
//! let r = blf::read(&bytes).unwrap();
//! assert_eq!(r.frames, vec![(500_000, 1, f)]); // ns from the start
//! ```

use std::io::Write;

use crate::CanFrame;

const FILE_HEADER_SIZE: usize = 144;
const OBJ_BASE: usize = 16;
const OBJ_V1: usize = 32;
const CAN_MESSAGE: u32 = 1;
const LOG_CONTAINER: u32 = 10;
const CAN_ERROR_EXT: u32 = 73;
const CAN_MESSAGE2: u32 = 86;
const CAN_FD_MESSAGE: u32 = 100;
const CAN_FD_MESSAGE_64: u32 = 101;
/// Object header flags: timestamp units.
const TIME_TEN_MICS: u32 = 1;
const TIME_ONE_NANS: u32 = 2;
/// Extended id flag of a BLF arbitration id.
const EXT: u32 = 0x8000_0000;
/// Uncompressed bytes per container.
const CONTAINER: usize = 128 * 1024;

/// A file that is not a BLF log, or a broken one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("BLF: {0}")]
pub struct BlfError(pub String);

/// What a BLF file holds: frames as (ns from the file's start, channel, frame).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BlfLog {
    /// The measurement's start, µs since the epoch (from the header's date, UTC).
    pub start_us: u64,
    /// Frames in file order.
    pub frames: Vec<(u64, u16, CanFrame)>,
    /// Objects skipped (not frames, or malformed).
    pub skipped: u64,
}

fn u16_at(b: &[u8], i: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(i..i + 2)?.try_into().ok()?))
}
fn u32_at(b: &[u8], i: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?))
}
fn u64_at(b: &[u8], i: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(i..i + 8)?.try_into().ok()?))
}

/// Days from 1970-01-01 to a civil date (Howard Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

fn civil_from_days(days: i64) -> (i64, i64, i64) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// A SYSTEMTIME (8 u16: year, month, weekday, day, hour, minute, second, ms) of `t_us`.
fn systemtime(t_us: u64) -> [u16; 8] {
    let s = (t_us / 1_000_000) as i64;
    let (days, secs) = (s.div_euclid(86_400), s.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    [
        y as u16,
        m as u16,
        ((days + 4).rem_euclid(7)) as u16,
        d as u16,
        (secs / 3600) as u16,
        (secs / 60 % 60) as u16,
        (secs % 60) as u16,
        (t_us / 1000 % 1000) as u16,
    ]
}

fn systemtime_us(b: &[u8], i: usize) -> Option<u64> {
    let f = |k: usize| u16_at(b, i + 2 * k).map(i64::from);
    let (y, m, d) = (f(0)?, f(1)?, f(3)?);
    if y == 0 || !(1..=12).contains(&m) {
        return Some(0);
    }
    let days = days_from_civil(y, m, d);
    let secs = days * 86_400 + f(4)? * 3600 + f(5)? * 60 + f(6)?;
    Some((secs.max(0) as u64) * 1_000_000 + f(7)? as u64 * 1000)
}

/// Reads a whole BLF file.
pub fn read(bytes: &[u8]) -> Result<BlfLog, BlfError> {
    if bytes.get(..4) != Some(b"LOGG") {
        return Err(BlfError("no LOGG signature: not a BLF file".into()));
    }
    let header = u32_at(bytes, 4).unwrap_or(0) as usize;
    if header < 72 || header > bytes.len() {
        return Err(BlfError(format!("file header of {header} bytes")));
    }
    let mut log = BlfLog {
        start_us: systemtime_us(bytes, 40).unwrap_or(0),
        ..Default::default()
    };
    // The outer objects are containers; their content is one stream of objects, which may
    // cross from one container into the next.
    let mut stream = Vec::new();
    let mut i = header;
    while i + OBJ_BASE <= bytes.len() {
        if &bytes[i..i + 4] != b"LOBJ" {
            // Some writers pad between objects: find the next one.
            match bytes[i..].windows(4).position(|w| w == b"LOBJ") {
                Some(k) => {
                    i += k;
                    continue;
                }
                None => break,
            }
        }
        let size = u32_at(bytes, i + 8).unwrap_or(0) as usize;
        let kind = u32_at(bytes, i + 12).unwrap_or(0);
        if size < OBJ_BASE || i + size > bytes.len() {
            return Err(BlfError(format!("object at byte {i} runs past the file")));
        }
        let obj = &bytes[i..i + size];
        if kind == LOG_CONTAINER {
            let method = u16_at(obj, OBJ_BASE).unwrap_or(0);
            let data = obj.get(OBJ_BASE + 16..).unwrap_or(&[]);
            match method {
                0 => stream.extend_from_slice(data),
                2 => {
                    let mut z = flate2::read::ZlibDecoder::new(data);
                    std::io::Read::read_to_end(&mut z, &mut stream)
                        .map_err(|e| BlfError(format!("container at byte {i}: {e}")))?;
                }
                m => return Err(BlfError(format!("container compression {m}"))),
            }
        } else {
            log.skipped += 1;
        }
        i += size + size % 4;
    }
    parse_objects(&stream, &mut log);
    Ok(log)
}

fn parse_objects(s: &[u8], log: &mut BlfLog) {
    let mut i = 0;
    while i + OBJ_BASE <= s.len() {
        if &s[i..i + 4] != b"LOBJ" {
            match s[i..].windows(4).position(|w| w == b"LOBJ") {
                Some(k) => {
                    i += k;
                    continue;
                }
                None => return,
            }
        }
        let head = u16_at(s, i + 4).unwrap_or(0) as usize;
        let version = u16_at(s, i + 6).unwrap_or(0);
        let size = u32_at(s, i + 8).unwrap_or(0) as usize;
        let kind = u32_at(s, i + 12).unwrap_or(0);
        if size < OBJ_BASE || i + size > s.len() {
            log.skipped += 1;
            return;
        }
        let obj = &s[i..i + size];
        i += size + size % 4;
        // Header version 1: flags, client index, object version, timestamp; version 2 has the
        // timestamp at the same place.
        let (flags, t) = match version {
            1 | 2 => (u32_at(obj, 16).unwrap_or(0), u64_at(obj, 24).unwrap_or(0)),
            _ => {
                log.skipped += 1;
                continue;
            }
        };
        let t_ns = match flags {
            TIME_TEN_MICS => t.saturating_mul(10_000),
            _ => t,
        };
        let body = obj.get(head..).unwrap_or(&[]);
        match frame_of(kind, body) {
            Some((ch, f)) => log.frames.push((t_ns, ch, f)),
            None => log.skipped += 1,
        }
    }
}

fn frame_of(kind: u32, b: &[u8]) -> Option<(u16, CanFrame)> {
    let id_of = |raw: u32| (raw & 0x1FFF_FFFF, raw & EXT != 0);
    match kind {
        CAN_MESSAGE | CAN_MESSAGE2 => {
            let ch = u16_at(b, 0)?;
            let flags = *b.get(2)?;
            let dlc = (*b.get(3)?).min(8);
            let (id, ext) = id_of(u32_at(b, 4)?);
            let f = if flags & 0x80 != 0 {
                CanFrame::remote(id, ext, dlc)
            } else {
                CanFrame::new(id, ext, b.get(8..8 + dlc as usize)?)
            };
            Some((ch, f.ok()?))
        }
        CAN_FD_MESSAGE => {
            let ch = u16_at(b, 0)?;
            let flags = *b.get(2)?;
            let dlc = *b.get(3)?;
            let (id, ext) = id_of(u32_at(b, 4)?);
            // Frame length (u32) at 8, bit count at 12, then the FD flags and the data length.
            let fd_flags = *b.get(13)?;
            let len = (*b.get(14)?).min(64) as usize;
            let data = b.get(20..20 + len)?;
            let f = if fd_flags & 0x1 == 0 {
                // EDL clear: a classic frame in an FD object.
                if flags & 0x80 != 0 {
                    CanFrame::remote(id, ext, dlc.min(8))
                } else {
                    CanFrame::new(id, ext, &data[..len.min(8)])
                }
            } else {
                CanFrame::new_fd(id, ext, data, fd_flags & 0x2 != 0).map(|mut f| {
                    f.esi = fd_flags & 0x4 != 0;
                    f
                })
            };
            Some((ch, f.ok()?))
        }
        CAN_FD_MESSAGE_64 => {
            // channel u8, dlc u8, valid bytes u8, tx count u8, id u32, frame length u32,
            // flags u32, bit timings 3 x u32, time offsets 2 x u32, bit count u16, dir u8,
            // ext data offset u8, crc u32, then the data.
            let ch = u16::from(*b.first()?);
            let len = (*b.get(2)?).min(64) as usize;
            let (id, ext) = id_of(u32_at(b, 4)?);
            let flags = u32_at(b, 12)?;
            let data = b.get(40..40 + len)?;
            let edl = flags & 0x1000 != 0;
            let f = if !edl {
                if flags & 0x10 != 0 {
                    CanFrame::remote(id, ext, (*b.get(1)?).min(8))
                } else {
                    CanFrame::new(id, ext, &data[..len.min(8)])
                }
            } else {
                CanFrame::new_fd(id, ext, data, flags & 0x2000 != 0).map(|mut f| {
                    f.esi = flags & 0x4000 != 0;
                    f
                })
            };
            Some((ch, f.ok()?))
        }
        CAN_ERROR_EXT => {
            let ch = u16_at(b, 0)?;
            Some((
                ch,
                CanFrame {
                    error: true,
                    ..Default::default()
                },
            ))
        }
        _ => None,
    }
}

/// Writes a BLF log: objects gathered into zlib-compressed containers; the file header's
/// counts, size and stop time are written by [`BlfWriter::finish`].
pub struct BlfWriter<W: Write> {
    out: W,
    start_us: u64,
    last_us: u64,
    pending: Vec<u8>,
    objects: u32,
    written: u64,
    uncompressed: u64,
    header_done: bool,
}

impl<W: Write> BlfWriter<W> {
    /// A writer for a measurement that starts at `start_us` (µs since the epoch).
    pub fn new(out: W, start_us: u64) -> BlfWriter<W> {
        BlfWriter {
            out,
            start_us,
            last_us: start_us,
            pending: Vec::with_capacity(CONTAINER + 256),
            objects: 0,
            written: 0,
            uncompressed: 0,
            header_done: false,
        }
    }

    fn header(&self, file_size: u64) -> Vec<u8> {
        let mut h = Vec::with_capacity(FILE_HEADER_SIZE);
        h.extend_from_slice(b"LOGG");
        h.extend_from_slice(&(FILE_HEADER_SIZE as u32).to_le_bytes());
        // Application id 5 (another logger), its version 1.0.0, BL API 2.1.0.0.
        h.extend_from_slice(&[5, 1, 0, 0, 2, 1, 0, 0]);
        h.extend_from_slice(&file_size.to_le_bytes());
        h.extend_from_slice(&self.uncompressed.to_le_bytes());
        h.extend_from_slice(&self.objects.to_le_bytes());
        h.extend_from_slice(&0u32.to_le_bytes());
        for t in [self.start_us, self.last_us] {
            for x in systemtime(t) {
                h.extend_from_slice(&x.to_le_bytes());
            }
        }
        h.resize(FILE_HEADER_SIZE, 0);
        h
    }

    /// Writes one frame received at `t_us` (µs since the epoch) on `channel` (1-based).
    pub fn write(&mut self, t_us: u64, channel: u16, f: &CanFrame) -> std::io::Result<()> {
        if !self.header_done {
            let h = self.header(0);
            self.out.write_all(&h)?;
            self.written = h.len() as u64;
            self.header_done = true;
        }
        self.last_us = self.last_us.max(t_us);
        let t_ns = t_us.saturating_sub(self.start_us) * 1000;
        let mut body = Vec::with_capacity(96);
        let kind = if f.error {
            body.extend_from_slice(&channel.to_le_bytes());
            body.resize(32, 0);
            CAN_ERROR_EXT
        } else if f.fd {
            body.extend_from_slice(&channel.to_le_bytes());
            body.push(0); // flags
            body.push(crate::frame::fd_dlc_code(f.dlc as usize).unwrap_or(15));
            let id = f.id | if f.extended { EXT } else { 0 };
            body.extend_from_slice(&id.to_le_bytes());
            body.extend_from_slice(&0u32.to_le_bytes()); // frame length, ns
            body.push(0); // bit count
            body.push(0x1 | u8::from(f.brs) << 1 | u8::from(f.esi) << 2);
            body.push(f.dlc);
            body.extend_from_slice(&[0; 5]);
            let mut data = [0u8; 64];
            data[..f.payload().len()].copy_from_slice(f.payload());
            body.extend_from_slice(&data);
            CAN_FD_MESSAGE
        } else {
            body.extend_from_slice(&channel.to_le_bytes());
            body.push(if f.rtr { 0x80 } else { 0 });
            body.push(f.dlc.min(8));
            let id = f.id | if f.extended { EXT } else { 0 };
            body.extend_from_slice(&id.to_le_bytes());
            let mut data = [0u8; 8];
            let p = f.payload();
            data[..p.len()].copy_from_slice(p);
            body.extend_from_slice(&data);
            CAN_MESSAGE
        };
        let size = OBJ_V1 + body.len();
        let o = &mut self.pending;
        o.extend_from_slice(b"LOBJ");
        o.extend_from_slice(&(OBJ_V1 as u16).to_le_bytes());
        o.extend_from_slice(&1u16.to_le_bytes());
        o.extend_from_slice(&(size as u32).to_le_bytes());
        o.extend_from_slice(&kind.to_le_bytes());
        o.extend_from_slice(&TIME_ONE_NANS.to_le_bytes());
        o.extend_from_slice(&0u16.to_le_bytes()); // client index
        o.extend_from_slice(&0u16.to_le_bytes()); // object version
        o.extend_from_slice(&t_ns.to_le_bytes());
        o.extend_from_slice(&body);
        o.resize(o.len() + size % 4, 0);
        self.objects += 1;
        if self.pending.len() >= CONTAINER {
            self.flush_container()?;
        }
        Ok(())
    }

    fn flush_container(&mut self) -> std::io::Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&self.pending)?;
        let data = z.finish()?;
        let size = OBJ_BASE + 16 + data.len();
        let mut c = Vec::with_capacity(size + 4);
        c.extend_from_slice(b"LOBJ");
        c.extend_from_slice(&(OBJ_BASE as u16).to_le_bytes());
        c.extend_from_slice(&1u16.to_le_bytes());
        c.extend_from_slice(&(size as u32).to_le_bytes());
        c.extend_from_slice(&LOG_CONTAINER.to_le_bytes());
        c.extend_from_slice(&2u16.to_le_bytes()); // zlib
        c.extend_from_slice(&[0; 6]);
        c.extend_from_slice(&(self.pending.len() as u32).to_le_bytes());
        c.extend_from_slice(&[0; 4]);
        c.extend_from_slice(&data);
        c.resize(c.len() + size % 4, 0);
        self.out.write_all(&c)?;
        self.written += c.len() as u64;
        self.uncompressed += (self.pending.len() + OBJ_BASE + 16) as u64;
        self.pending.clear();
        Ok(())
    }

    /// Writes what is pending; the file is whole up to here except its header's counts (a
    /// reader that trusts the objects reads every frame).
    pub fn flush(&mut self) -> std::io::Result<()> {
        if !self.header_done {
            let h = self.header(0);
            self.out.write_all(&h)?;
            self.written = h.len() as u64;
            self.header_done = true;
        }
        self.flush_container()?;
        self.out.flush()
    }

    /// Writes what is pending and returns the output; the caller rewrites the header with
    /// [`BlfWriter::final_header`] when it can seek (a file).
    pub fn finish(mut self) -> std::io::Result<W> {
        self.flush()?;
        Ok(self.out)
    }

    /// The file header with the final counts, size and stop time (to write at offset 0).
    pub fn final_header(&self) -> Vec<u8> {
        self.header(self.written + self.pending.len() as u64)
    }

    /// The output.
    pub fn get_mut(&mut self) -> &mut W {
        &mut self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_of_every_kind_round_trip_through_containers() {
        let mut frames = vec![
            CanFrame::new(0x123, false, &[1, 2, 3]).unwrap(),
            CanFrame::new(0x18FEF100, true, &[9; 8]).unwrap(),
            CanFrame::remote(0x321, false, 4).unwrap(),
            CanFrame::new_fd(0x7FF, false, &[7; 64], true).unwrap(),
            CanFrame {
                error: true,
                ..Default::default()
            },
        ];
        // Enough to fill several containers.
        for i in 0..10_000u32 {
            frames.push(CanFrame::new(0x200, false, &i.to_le_bytes()).unwrap());
        }
        let start = 1_700_000_000_000_000;
        let mut w = BlfWriter::new(Vec::new(), start);
        for (i, f) in frames.iter().enumerate() {
            w.write(start + i as u64 * 10, 2, f).unwrap();
        }
        let bytes = w.finish().unwrap();
        let log = read(&bytes).unwrap();
        assert_eq!(log.skipped, 0);
        assert_eq!(log.start_us, start / 1_000_000 * 1_000_000);
        assert_eq!(log.frames.len(), frames.len());
        for (i, (g, f)) in log.frames.iter().zip(&frames).enumerate() {
            assert!(g.2 == *f, "frame {i}: {} vs {}", g.2, f);
        }
        assert!(
            log.frames
                .iter()
                .enumerate()
                .all(|(i, x)| x.0 == i as u64 * 10_000 && x.1 == 2)
        );
        assert!(read(b"LOGX").is_err());
    }

    #[test]
    fn the_header_date_round_trips() {
        for t in [0u64, 1_700_000_000_123_000, 951_782_400_000_000] {
            let st = systemtime(t);
            let mut b = Vec::new();
            for x in st {
                b.extend_from_slice(&x.to_le_bytes());
            }
            assert_eq!(systemtime_us(&b, 0), Some(t / 1000 * 1000), "{st:?}");
        }
        // 2023-11-14 was a Tuesday (2).
        assert_eq!(systemtime(1_700_000_000_000_000)[2], 2);
    }
}
