//! The bench's bridge to CAN: frames from a real or virtual pedal or ECU in, vehicle state frames
//! out. This crate currently holds the frame type; backends (SocketCAN, SLCAN, cannelloni UDP,
//! candump logs) and DBC mapping arrive with issue 5.

/// A classic CAN frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFrame {
    /// 11-bit or 29-bit identifier.
    pub id: u32,
    /// Whether `id` is a 29-bit extended identifier.
    pub extended: bool,
    /// Data length code, 0-8.
    pub dlc: u8,
    /// Payload; bytes past `dlc` are zero.
    pub data: [u8; 8],
}

/// A frame that cannot exist.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameError {
    /// Identifier beyond 11 bits (standard) or 29 bits (extended).
    IdOutOfRange(u32),
    /// More than 8 data bytes.
    TooLong(usize),
}

impl std::fmt::Display for FrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameError::IdOutOfRange(id) => write!(f, "CAN identifier {id:#x} out of range"),
            FrameError::TooLong(n) => {
                write!(f, "{n} data bytes, a classic CAN frame has at most 8")
            }
        }
    }
}

impl std::error::Error for FrameError {}

impl CanFrame {
    /// A frame with a checked identifier and payload.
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
        })
    }
}
