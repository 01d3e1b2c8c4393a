//! cannelloni's UDP format (version 2), so the bench can tunnel to a remote bus with the
//! cannelloni tool: a 5-byte header (version 2, op code 0 = DATA, sequence number, frame count as
//! a big-endian u16), then per frame the SocketCAN `can_id` (big endian, with the EFF 0x80000000,
//! RTR 0x40000000 and ERR 0x20000000 flags), the length byte (bit 7 set: CAN FD, then a flags
//! byte) and the data.
//!
//! ```
//! use io_bridge::{cannelloni, CanFrame};
//! let f = CanFrame::new(0x123, false, &[1, 2]).unwrap();
//! let mut p = Vec::new();
//! cannelloni::encode(7, &[f], &mut p);
//! assert_eq!(p, [2, 0, 7, 0, 1, 0, 0, 1, 0x23, 2, 1, 2]);
//! assert_eq!(cannelloni::decode(&p).unwrap(), (7, vec![f]));
//! ```

use crate::CanFrame;

/// Protocol version.
pub const VERSION: u8 = 2;
/// Op code of a data packet.
pub const OP_DATA: u8 = 0;
const EFF: u32 = 0x8000_0000;
const RTR: u32 = 0x4000_0000;
const ERR: u32 = 0x2000_0000;
const FD: u8 = 0x80;

/// A packet that is not a cannelloni data packet of classic frames.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CannelloniError {
    /// Shorter than its header or its frames.
    #[error("cannelloni packet truncated at byte {0}")]
    Truncated(usize),
    /// Not version 2.
    #[error("cannelloni version {0}, expected 2")]
    Version(u8),
    /// Not a DATA packet (ACK/NACK belong to the SCTP transport).
    #[error("cannelloni op code {0}, expected DATA (0)")]
    OpCode(u8),
    /// A CAN FD frame (skipped: the bench's frames are classic CAN).
    #[error("CAN FD frame in a cannelloni packet: skipped (classic CAN only)")]
    CanFd,
    /// Length above 8.
    #[error("frame length {0} above 8")]
    Length(u8),
    /// Bytes after the counted frames.
    #[error("{0} bytes after the last frame")]
    Trailing(usize),
    /// A standard frame's id above 11 bits.
    #[error("standard frame with id {0:#x} above 0x7FF")]
    StandardId(u32),
}

/// Appends a data packet of `frames` to `out`.
pub fn encode(seq: u8, frames: &[CanFrame], out: &mut Vec<u8>) {
    out.extend_from_slice(&[VERSION, OP_DATA, seq]);
    out.extend_from_slice(&(frames.len() as u16).to_be_bytes());
    for f in frames {
        let mut id = f.id;
        if f.extended {
            id |= EFF;
        }
        if f.rtr {
            id |= RTR;
        }
        if f.error {
            id |= ERR;
        }
        out.extend_from_slice(&id.to_be_bytes());
        if f.fd {
            // Length with the FD bit, then the flags byte (BRS 0x01, ESI 0x02, as CANFD_BRS and
            // CANFD_ESI of SocketCAN).
            out.push(f.dlc.min(64) | FD);
            out.push(u8::from(f.brs) | u8::from(f.esi) << 1);
        } else {
            out.push(f.dlc.min(8));
        }
        out.extend_from_slice(f.payload());
    }
}

/// A decoded data packet: the frames that were whole and valid, and what was wrong with the
/// rest (cannelloni keeps the good frames of a bad packet too).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    /// Sequence number.
    pub seq: u8,
    /// The good frames, in order.
    pub frames: Vec<CanFrame>,
    /// Frames skipped: a standard id above 0x7FF, a length above 8, a CAN FD frame.
    pub bad_frames: usize,
    /// The first problem met (frames skipped, a truncated tail, bytes after the last frame).
    pub problem: Option<CannelloniError>,
}

/// Decodes a data packet. A bad header is an error; past it, every frame that is whole and valid
/// is kept, the others are counted in [`Packet::bad_frames`], and decoding stops only where the
/// packet ends or a frame runs past it.
pub fn decode_packet(p: &[u8]) -> Result<Packet, CannelloniError> {
    if p.len() < 5 {
        return Err(CannelloniError::Truncated(p.len()));
    }
    if p[0] != VERSION {
        return Err(CannelloniError::Version(p[0]));
    }
    if p[1] != OP_DATA {
        return Err(CannelloniError::OpCode(p[1]));
    }
    let count = u16::from_be_bytes([p[3], p[4]]) as usize;
    let mut out = Packet {
        seq: p[2],
        frames: Vec::with_capacity(count.min(256)),
        bad_frames: 0,
        problem: None,
    };
    let note = |out: &mut Packet, e: CannelloniError| {
        out.problem.get_or_insert(e);
    };
    let mut i = 5;
    for _ in 0..count {
        if p.len() < i + 5 {
            note(&mut out, CannelloniError::Truncated(p.len()));
            return Ok(out);
        }
        let raw = u32::from_be_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
        let len_byte = p[i + 4];
        i += 5;
        let rtr = raw & RTR != 0;
        if len_byte & FD != 0 {
            // A flags byte, then the data (0-64 bytes).
            let len = (len_byte & !FD) as usize;
            if p.len() < i + 1 + len {
                note(&mut out, CannelloniError::Truncated(p.len()));
                return Ok(out);
            }
            let flags = p[i];
            let data = &p[i + 1..i + 1 + len];
            i += 1 + len;
            let extended = raw & EFF != 0;
            let id = raw & 0x1FFF_FFFF;
            if raw & (RTR | ERR) != 0 || (!extended && id > 0x7FF) || len > 64 {
                out.bad_frames += 1;
                note(&mut out, CannelloniError::StandardId(id));
                continue;
            }
            match CanFrame::new_fd(id, extended, data, flags & 0x01 != 0) {
                Ok(mut f) => {
                    f.esi = flags & 0x02 != 0;
                    out.frames.push(f);
                }
                Err(_) => {
                    out.bad_frames += 1;
                    note(&mut out, CannelloniError::Length(len_byte));
                }
            }
            continue;
        }
        let len = len_byte as usize;
        let carried = if rtr { 0 } else { len };
        if p.len() < i + carried {
            note(&mut out, CannelloniError::Truncated(p.len()));
            return Ok(out);
        }
        let data = &p[i..i + carried];
        i += carried;
        if len > 8 {
            out.bad_frames += 1;
            note(&mut out, CannelloniError::Length(len_byte));
            continue;
        }
        let extended = raw & EFF != 0;
        let id = raw & 0x1FFF_FFFF;
        if raw & ERR != 0 {
            let mut f =
                CanFrame::new(0, false, data).map_err(|_| CannelloniError::Length(len_byte))?;
            f.error = true;
            f.id = id;
            out.frames.push(f);
            continue;
        }
        if !extended && id > 0x7FF {
            out.bad_frames += 1;
            note(&mut out, CannelloniError::StandardId(id));
            continue;
        }
        let f = if rtr {
            CanFrame::remote(id, extended, len as u8)
        } else {
            CanFrame::new(id, extended, data)
        };
        match f {
            Ok(f) => out.frames.push(f),
            Err(_) => {
                out.bad_frames += 1;
                note(&mut out, CannelloniError::Length(len_byte));
            }
        }
    }
    if i != p.len() {
        note(&mut out, CannelloniError::Trailing(p.len() - i));
    }
    Ok(out)
}

/// Decodes a data packet that must be whole and valid: its sequence number and frames.
pub fn decode(p: &[u8]) -> Result<(u8, Vec<CanFrame>), CannelloniError> {
    let pk = decode_packet(p)?;
    match pk.problem {
        Some(e) => Err(e),
        None => Ok((pk.seq, pk.frames)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn several_frames_round_trip() {
        let fs = [
            CanFrame::new(0x1ABCDEF, true, &[9; 8]).unwrap(),
            CanFrame::remote(0x10, false, 3).unwrap(),
            CanFrame::new(0x7FF, false, &[]).unwrap(),
        ];
        let mut p = Vec::new();
        encode(255, &fs, &mut p);
        assert_eq!(decode(&p).unwrap(), (255, fs.to_vec()));
    }

    #[test]
    fn bad_packets_are_errors() {
        let mut p = Vec::new();
        encode(0, &[CanFrame::new(1, false, &[1, 2, 3]).unwrap()], &mut p);
        for cut in 0..p.len() {
            assert!(decode(&p[..cut]).is_err(), "cut at {cut}");
        }
        let mut q = p.clone();
        q.push(0);
        assert_eq!(decode(&q), Err(CannelloniError::Trailing(1)));
        let mut q = p.clone();
        q[0] = 1;
        assert_eq!(decode(&q), Err(CannelloniError::Version(1)));
    }

    #[test]
    fn the_good_frames_of_a_bad_packet_are_kept() {
        let good = [
            CanFrame::new(0x100, false, &[1]).unwrap(),
            CanFrame::new(0x200, false, &[2, 2]).unwrap(),
        ];
        let mut p = Vec::new();
        encode(3, &good, &mut p);
        // Trailing bytes: both frames, the problem said.
        let mut q = p.clone();
        q.extend([0, 0]);
        let pk = decode_packet(&q).unwrap();
        assert_eq!(pk.frames, good);
        assert_eq!(pk.problem, Some(CannelloniError::Trailing(2)));
        // A truncated last frame: the first kept.
        let pk = decode_packet(&p[..p.len() - 1]).unwrap();
        assert_eq!((pk.frames.len(), pk.frames[0]), (1, good[0]));
        // A standard id 0xFFF in the middle: rejected, counted, the next frame read.
        let mut q = p.clone();
        q[5..9].copy_from_slice(&0xFFFu32.to_be_bytes());
        let pk = decode_packet(&q).unwrap();
        assert_eq!((pk.frames.as_slice(), pk.bad_frames), (&good[1..], 1));
        assert_eq!(pk.problem, Some(CannelloniError::StandardId(0xFFF)));
        // An FD frame (flags byte, 12 bytes) between two classic ones: all three read.
        let mut q = vec![2, 0, 9, 0, 3];
        q.extend(0x100u32.to_be_bytes());
        q.extend([1, 1]);
        q.extend(0x555u32.to_be_bytes());
        q.extend([0x80 | 12, 0x01]);
        q.extend([7; 12]);
        q.extend(0x200u32.to_be_bytes());
        q.extend([2, 2, 2]);
        let pk = decode_packet(&q).unwrap();
        let fd = CanFrame::new_fd(0x555, false, &[7; 12], true).unwrap();
        assert_eq!(pk.frames, vec![good[0], fd, good[1]]);
        assert_eq!((pk.bad_frames, pk.problem), (0, None));
        // And FD frames round-trip, flags included.
        let mut e = CanFrame::new_fd(0x1ABCDEF, true, &[9; 64], false).unwrap();
        e.esi = true;
        let mut p = Vec::new();
        encode(1, &[fd, e], &mut p);
        assert_eq!(decode(&p).unwrap(), (1, vec![fd, e]));
    }
}
