//! The one frame type of every backend: a classic CAN 2.0 frame (data, remote or error), and its
//! compact text form `ID#DATA` (as `candump -L` and `cansend` write it).

use std::fmt;

/// Error-frame class bit of the SocketCAN error id: the controller went bus-off.
pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;

/// A classic CAN frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFrame {
    /// 11-bit or 29-bit identifier (for an error frame: the SocketCAN error class bits).
    pub id: u32,
    /// Whether `id` is a 29-bit extended identifier.
    pub extended: bool,
    /// Remote transmission request (no payload; `dlc` is the requested length).
    pub rtr: bool,
    /// An error frame reported by the controller (not a frame on the bus).
    pub error: bool,
    /// Data length code, 0-8.
    pub dlc: u8,
    /// Payload; bytes past `dlc` are zero.
    pub data: [u8; 8],
}

/// A frame that cannot exist, or text that is not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Identifier beyond 11 bits (standard) or 29 bits (extended).
    #[error("CAN identifier {0:#x} out of range")]
    IdOutOfRange(u32),
    /// More than 8 data bytes.
    #[error("{0} data bytes, a classic CAN frame has at most 8")]
    TooLong(usize),
    /// Not `ID#DATA`.
    #[error("not a frame `ID#DATA`: {0}")]
    Syntax(String),
}

impl CanFrame {
    /// A data frame with a checked identifier and payload.
    ///
    /// ```
    /// let f = io_bridge::CanFrame::new(0x1C4, false, &[0, 0xFE]).unwrap();
    /// assert_eq!(f.dlc, 2);
    /// assert!(io_bridge::CanFrame::new(0x800, false, &[]).is_err());
    /// ```
    pub fn new(id: u32, extended: bool, payload: &[u8]) -> Result<CanFrame, FrameError> {
        let max = if extended { 0x1FFF_FFFF } else { 0x7FF };
        if id > max {
            return Err(FrameError::IdOutOfRange(id));
        }
        if payload.len() > 8 {
            return Err(FrameError::TooLong(payload.len()));
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Ok(CanFrame {
            id,
            extended,
            dlc: payload.len() as u8,
            data,
            ..Default::default()
        })
    }

    /// A remote frame asking for `dlc` bytes.
    pub fn remote(id: u32, extended: bool, dlc: u8) -> Result<CanFrame, FrameError> {
        if dlc > 8 {
            return Err(FrameError::TooLong(dlc as usize));
        }
        let mut f = CanFrame::new(id, extended, &[])?;
        f.rtr = true;
        f.dlc = dlc;
        Ok(f)
    }

    /// The payload (empty for remote frames).
    pub fn payload(&self) -> &[u8] {
        if self.rtr {
            &[]
        } else {
            &self.data[..self.dlc.min(8) as usize]
        }
    }

    /// An error frame reporting bus-off.
    pub fn is_bus_off(&self) -> bool {
        self.error && self.id & CAN_ERR_BUSOFF != 0
    }

    /// Parses `ID#DATA`: 3 hex digits for a standard id, 8 for an extended one (with bit 29 set:
    /// an error frame), `ID#R` or `ID#R5` for a remote frame.
    ///
    /// ```
    /// use io_bridge::CanFrame;
    /// let f = CanFrame::parse_compact("1C4#0000000000FE0000").unwrap();
    /// assert_eq!((f.id, f.dlc, f.data[5]), (0x1C4, 8, 0xFE));
    /// assert_eq!(f.to_string(), "1C4#0000000000FE0000");
    /// ```
    pub fn parse_compact(text: &str) -> Result<CanFrame, FrameError> {
        let bad = || FrameError::Syntax(text.to_string());
        let (id_s, data_s) = text.trim().split_once('#').ok_or_else(bad)?;
        if id_s.is_empty() || !id_s.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad());
        }
        let raw = u32::from_str_radix(id_s, 16).map_err(|_| bad())?;
        let (extended, error, id) = match id_s.len() {
            1..=3 => (false, false, raw),
            8 if raw & 0x2000_0000 != 0 => (false, true, raw & 0x1FFF_FFFF),
            8 => (true, false, raw),
            _ => return Err(bad()),
        };
        if let Some(r) = data_s
            .strip_prefix('R')
            .or_else(|| data_s.strip_prefix('r'))
        {
            let dlc = if r.is_empty() {
                0
            } else {
                r.parse::<u8>().map_err(|_| bad())?
            };
            return CanFrame::remote(id, extended, dlc);
        }
        let hex: String = data_s.chars().filter(|c| *c != '.').collect();
        if !hex.len().is_multiple_of(2)
            || hex.len() > 16
            || !hex.bytes().all(|b| b.is_ascii_hexdigit())
        {
            return Err(bad());
        }
        let bytes: Vec<u8> = (0..hex.len() / 2)
            .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|_| bad()))
            .collect::<Result<_, _>>()?;
        if error {
            let mut f = CanFrame::new(0, false, &bytes)?;
            f.id = id;
            f.error = true;
            return Ok(f);
        }
        CanFrame::new(id, extended, &bytes)
    }
}

impl fmt::Display for CanFrame {
    /// The compact form `ID#DATA` (`ID#R` for remote frames).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.error {
            write!(f, "{:08X}#", self.id | 0x2000_0000)?;
        } else if self.extended {
            write!(f, "{:08X}#", self.id)?;
        } else {
            write!(f, "{:03X}#", self.id)?;
        }
        if self.rtr {
            return if self.dlc > 0 {
                write!(f, "R{}", self.dlc)
            } else {
                f.write_str("R")
            };
        }
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compact_form_round_trips() {
        for t in [
            "123#",
            "7FF#0102030405060708",
            "1ABCDEF0#DEADBEEF",
            "123#R",
            "123#R4",
            "20000040#0000000000000000",
        ] {
            let f = CanFrame::parse_compact(t).unwrap();
            assert_eq!(f.to_string(), t);
        }
        assert!(CanFrame::parse_compact("20000040#00").unwrap().is_bus_off());
    }

    #[test]
    fn bad_text_is_rejected_not_panicked() {
        for t in [
            "",
            "#",
            "800#",
            "123",
            "12345#00",
            "123#0",
            "123#0G",
            "123#001122334455667788",
            "123#Rx",
            "123#R9",
            "1#\u{fe}\u{fe}",
        ] {
            assert!(CanFrame::parse_compact(t).is_err(), "{t:?}");
        }
    }
}
