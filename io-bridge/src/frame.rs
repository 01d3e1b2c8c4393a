//! The one frame type of every backend: a classic CAN 2.0 frame (data, remote or error) or a
//! CAN FD frame (0-64 bytes, bit-rate switch and error-state flags), and its compact text form
//! `ID#DATA` / `ID##FDATA` (as `candump -L` and `cansend` write them).

/// The lengths a CAN FD frame can have (its DLC codes 0-15).
pub const FD_LENGTHS: [u8; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// The DLC code (0-15) of a payload length (the smallest that holds it).
pub fn fd_dlc_code(len: usize) -> Option<u8> {
    FD_LENGTHS
        .iter()
        .position(|l| *l as usize >= len)
        .map(|i| i as u8)
}

use std::fmt;

/// Error-frame class bit of the SocketCAN error id: the controller went bus-off.
pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;

/// A CAN frame, classic or FD.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    /// 11-bit or 29-bit identifier (for an error frame: the SocketCAN error class bits).
    pub id: u32,
    /// Whether `id` is a 29-bit extended identifier.
    pub extended: bool,
    /// Remote transmission request (no payload; `dlc` is the requested length).
    pub rtr: bool,
    /// An error frame reported by the controller (not a frame on the bus).
    pub error: bool,
    /// Length: 0-8 bytes (classic; a remote frame's requested length), or one of
    /// [`FD_LENGTHS`] (FD).
    pub dlc: u8,
    /// Payload; bytes past `dlc` are zero.
    pub data: [u8; 64],
    /// A CAN FD frame.
    pub fd: bool,
    /// FD: the data phase at the data bit rate (BRS).
    pub brs: bool,
    /// FD: the sender was error passive (ESI).
    pub esi: bool,
}

impl Default for CanFrame {
    fn default() -> Self {
        CanFrame {
            id: 0,
            extended: false,
            rtr: false,
            error: false,
            dlc: 0,
            data: [0; 64],
            fd: false,
            brs: false,
            esi: false,
        }
    }
}

/// A frame that cannot exist, or text that is not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Identifier beyond 11 bits (standard) or 29 bits (extended).
    #[error("CAN identifier {0:#x} out of range")]
    IdOutOfRange(u32),
    /// More than 8 data bytes (classic) or 64 (FD).
    #[error("{0} data bytes: a classic CAN frame has at most 8, an FD frame 64")]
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
        let mut data = [0u8; 64];
        data[..payload.len()].copy_from_slice(payload);
        Ok(CanFrame {
            id,
            extended,
            dlc: payload.len() as u8,
            data,
            ..Default::default()
        })
    }

    /// A CAN FD frame; a payload between the FD lengths is padded with zeros to the next one
    /// (as the kernel does).
    ///
    /// ```
    /// let f = io_bridge::CanFrame::new_fd(0x123, false, &[1; 10], true).unwrap();
    /// assert_eq!((f.dlc, f.fd, f.brs), (12, true, true));
    /// assert_eq!(f.to_string(), "123##1010101010101010101010000");
    /// ```
    pub fn new_fd(
        id: u32,
        extended: bool,
        payload: &[u8],
        brs: bool,
    ) -> Result<CanFrame, FrameError> {
        let max = if extended { 0x1FFF_FFFF } else { 0x7FF };
        if id > max {
            return Err(FrameError::IdOutOfRange(id));
        }
        let code = fd_dlc_code(payload.len()).ok_or(FrameError::TooLong(payload.len()))?;
        let mut data = [0u8; 64];
        data[..payload.len()].copy_from_slice(payload);
        Ok(CanFrame {
            id,
            extended,
            dlc: FD_LENGTHS[code as usize],
            data,
            fd: true,
            brs,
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
            &self.data[..self.dlc.min(64) as usize]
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
        // `ID##F...`: an FD frame, F its flags nibble (1 BRS, 2 ESI).
        let fd_flags = match data_s.strip_prefix('#') {
            Some(rest) => {
                let mut c = rest.chars();
                let flags = c.next().and_then(|x| x.to_digit(16)).ok_or_else(bad)?;
                Some((flags, c.as_str()))
            }
            None => None,
        };
        let data_s = fd_flags.map_or(data_s, |(_, rest)| rest);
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
        if let Some((flags, _)) = fd_flags {
            // No remote or error frames in FD.
            if error || data_s.starts_with(['R', 'r']) {
                return Err(bad());
            }
            let hex: String = data_s.chars().filter(|c| *c != '.').collect();
            if !hex.len().is_multiple_of(2)
                || hex.len() > 128
                || !hex.bytes().all(|b| b.is_ascii_hexdigit())
            {
                return Err(bad());
            }
            let bytes: Vec<u8> = (0..hex.len() / 2)
                .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|_| bad()))
                .collect::<Result<_, _>>()?;
            let mut f = CanFrame::new_fd(id, extended, &bytes, flags & 1 != 0)?;
            f.esi = flags & 2 != 0;
            return Ok(f);
        }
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
        let max_hex = if fd_flags.is_some() { 128 } else { 16 };
        if !hex.len().is_multiple_of(2)
            || hex.len() > max_hex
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
        if self.fd {
            write!(f, "#{:X}", u8::from(self.brs) | u8::from(self.esi) << 1)?;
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
            "123##0",
            "123##1DEADBEEF",
            "1ABCDEF0##3000102030405060708090A0B",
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
            "123##",
            "123##G00",
            "123##1R",
            &format!("123##0{}", "00".repeat(65)),
        ] {
            assert!(CanFrame::parse_compact(t).is_err(), "{t:?}");
        }
    }
}
