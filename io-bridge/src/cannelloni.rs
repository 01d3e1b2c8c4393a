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
    /// A CAN FD frame (the bench is classic CAN).
    #[error("CAN FD frame in a cannelloni packet: not supported")]
    CanFd,
    /// Length above 8.
    #[error("frame length {0} above 8")]
    Length(u8),
    /// Bytes after the counted frames.
    #[error("{0} bytes after the last frame")]
    Trailing(usize),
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
        out.push(f.dlc.min(8));
        out.extend_from_slice(f.payload());
    }
}

/// Decodes a data packet: its sequence number and frames.
pub fn decode(p: &[u8]) -> Result<(u8, Vec<CanFrame>), CannelloniError> {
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
    let mut frames = Vec::with_capacity(count.min(256));
    let mut i = 5;
    for _ in 0..count {
        if p.len() < i + 5 {
            return Err(CannelloniError::Truncated(p.len()));
        }
        let raw = u32::from_be_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
        let len = p[i + 4];
        i += 5;
        if len & FD != 0 {
            return Err(CannelloniError::CanFd);
        }
        if len > 8 {
            return Err(CannelloniError::Length(len));
        }
        let extended = raw & EFF != 0;
        let id = raw & if extended { 0x1FFF_FFFF } else { 0x7FF };
        let mut f = if raw & RTR != 0 {
            CanFrame::remote(id, extended, len).map_err(|_| CannelloniError::Length(len))?
        } else {
            if p.len() < i + len as usize {
                return Err(CannelloniError::Truncated(p.len()));
            }
            let f = CanFrame::new(id, extended, &p[i..i + len as usize])
                .map_err(|_| CannelloniError::Length(len))?;
            i += len as usize;
            f
        };
        if raw & ERR != 0 {
            f.error = true;
            f.extended = false;
            f.id = raw & 0x1FFF_FFFF;
        }
        frames.push(f);
    }
    if i != p.len() {
        return Err(CannelloniError::Trailing(p.len() - i));
    }
    Ok((p[2], frames))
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
        let mut q = p.clone();
        q[9] = 0x83;
        assert_eq!(decode(&q), Err(CannelloniError::CanFd));
    }
}
