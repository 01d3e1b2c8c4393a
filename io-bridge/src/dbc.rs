//! DBC databases (parsed with the `can-dbc` crate) turned into the bench's runtime form, and the
//! signal codec: both byte orders, signed and unsigned, factor and offset, min/max, value
//! tables, simple multiplexing, and each message's `GenMsgCycleTime`.
//!
//! Bit numbering is the DBC convention: for Intel (`@1`) the start bit is the least significant
//! bit and bits ascend through the bytes; for Motorola (`@0`) the start bit is the most significant
//! bit, bits descend within a byte and continue at bit 7 of the next byte.
//!
//! ```
//! let db = io_bridge::dbc::Database::bench_default();
//! let msg = db.message_by_name("VehicleState").unwrap();
//! let mut frame = msg.empty_frame();
//! msg.encode(&mut frame, "VehicleSpeed", 12.5).unwrap();
//! let back = msg.decode(&frame).unwrap();
//! assert!((back.value("VehicleSpeed").unwrap() - 12.5).abs() < 1e-5);
//! ```

use std::collections::HashMap;

use crate::CanFrame;

/// The embedded DBC of the bench's own messages.
pub const BENCH_DBC: &str = include_str!("bench.dbc");

/// Byte order of a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum ByteOrder {
    /// Little endian (`@1`).
    Intel,
    /// Big endian (`@0`).
    Motorola,
}

/// A signal's role in multiplexing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Mux {
    /// Always present.
    Plain,
    /// The (top) multiplexor switch.
    Multiplexor,
    /// Present when the switch has this value.
    Multiplexed(u64),
    /// Extended multiplexing (`m1M`): a switch of its own, present when its switch has this
    /// value ([`Signal::mux_parent`] says which switch and which values, from `SG_MUL_VAL_`).
    MultiplexedMultiplexor(u64),
}

/// Extended multiplexing (`SG_MUL_VAL_`): the switch a signal depends on and the raw values
/// (inclusive ranges) for which it is present.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct MuxParent {
    /// The switch: an index into the message's signals.
    pub switch: usize,
    /// Raw values of the switch, `(min, max)` inclusive.
    pub ranges: Vec<(u64, u64)>,
}

/// How a signal's raw bits are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum ValueKind {
    /// An integer, signed or not.
    #[default]
    Integer,
    /// IEEE 754 single (`SIG_VALTYPE_ .. : 1`, 32 bits).
    Float32,
    /// IEEE 754 double (`SIG_VALTYPE_ .. : 2`, 64 bits).
    Float64,
}

/// One signal.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Signal {
    /// Name.
    pub name: String,
    /// DBC start bit.
    pub start_bit: u16,
    /// Bits, 1-64.
    pub size: u16,
    /// Byte order.
    pub order: ByteOrder,
    /// Two's complement.
    pub signed: bool,
    /// physical = raw x factor + offset.
    pub factor: f64,
    /// physical = raw x factor + offset.
    pub offset: f64,
    /// Smallest physical value (min == max == 0: no range given).
    pub min: f64,
    /// Largest physical value.
    pub max: f64,
    /// Unit.
    pub unit: String,
    /// Value table: raw value to its name.
    pub values: Vec<(i64, String)>,
    /// Multiplexing.
    pub mux: Mux,
    /// Extended multiplexing: the switch this depends on (None: the simple rule of `mux`).
    pub mux_parent: Option<MuxParent>,
    /// Integer or IEEE float.
    pub kind: ValueKind,
}

/// One message.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Message {
    /// Identifier (without the extended flag).
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Name.
    pub name: String,
    /// Length, bytes.
    pub size: u8,
    /// `GenMsgCycleTime`, ms (None or 0: not cyclic).
    pub cycle_time_ms: Option<u32>,
    /// A CAN FD message (`VFrameFormat` `StandardCAN_FD`/`ExtendedCAN_FD`, or longer than 8
    /// bytes).
    pub fd: bool,
    /// A J1939 parameter group (`VFrameFormat` `J1939PG`): frames match it by PGN, whatever
    /// their priority and source address.
    pub j1939: bool,
    /// Signals.
    pub signals: Vec<Signal>,
}

/// A database: messages by id and by name.
#[derive(Debug, Clone, Default)]
pub struct Database {
    /// Messages in file order.
    pub messages: Vec<Message>,
    by_id: HashMap<(u32, bool), usize>,
    by_pgn: HashMap<u32, usize>,
}

/// The J1939 parameter group number of a 29-bit id: reserved and data page bits, the PDU format
/// and, for PDU2 formats (240 and up), the group extension; the priority and source address are
/// not part of it, nor is a PDU1 format's destination address (as `cantools.j1939` reads it).
pub fn j1939_pgn(id: u32) -> u32 {
    let pf = (id >> 16) & 0xFF;
    let ps = if pf >= 240 { (id >> 8) & 0xFF } else { 0 };
    (id >> 24 & 0x3) << 16 | pf << 8 | ps
}

/// A DBC that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct DbcError(pub String);

/// A value that cannot be encoded or a frame that cannot be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// No such signal in the message.
    #[error("message {message} has no signal {signal}")]
    NoSignal {
        /// Message name.
        message: String,
        /// Signal name.
        signal: String,
    },
    /// NaN or infinite.
    #[error("signal {0}: value is not finite")]
    NotFinite(String),
    /// The frame is shorter than the message.
    #[error("message {name}: frame has {dlc} bytes, the message {size}")]
    WrongDlc {
        /// Message name.
        name: String,
        /// Received length.
        dlc: u8,
        /// Expected length.
        size: u8,
    },
}

/// Bit positions (0 = bit 0 of byte 0) of a signal, most significant first.
fn bit_positions(start: u16, size: u16, order: ByteOrder) -> impl Iterator<Item = u16> {
    let mut pos = start as i32;
    let mut i = 0u16;
    std::iter::from_fn(move || {
        if i >= size {
            return None;
        }
        i += 1;
        match order {
            // LSB first in storage; report MSB first.
            ByteOrder::Intel => Some(start + size - i),
            ByteOrder::Motorola => {
                let p = pos;
                pos = if p % 8 == 0 { p + 15 } else { p - 1 };
                Some(p as u16)
            }
        }
    })
}

impl Signal {
    /// Whether every bit of the signal is inside a `bytes`-byte payload.
    pub fn fits(&self, bytes: u8) -> bool {
        (1..=64).contains(&self.size)
            && bit_positions(self.start_bit, self.size, self.order)
                .all(|p| (p as u32) < bytes as u32 * 8)
    }

    /// The raw value from a payload (bits past its end read as 0).
    pub fn raw(&self, data: &[u8]) -> u64 {
        // The bytes the signal spans as one integer, shifted and masked: a signal of up to 64
        // bits at any offset spans at most 9 bytes, which a u128 holds.
        let size = self.size as usize;
        if (1..=64).contains(&size) {
            let mask = |v: u128| (v as u64) & (u64::MAX >> (64 - size));
            let s = self.start_bit as usize;
            match self.order {
                ByteOrder::Intel => {
                    let (first, last) = (s / 8, (s + size - 1) / 8);
                    if last < data.len() {
                        let w = data[first..=last]
                            .iter()
                            .rev()
                            .fold(0u128, |w, b| w << 8 | u128::from(*b));
                        return mask(w >> (s % 8));
                    }
                }
                ByteOrder::Motorola => {
                    // Big-endian bit numbering: the MSB at `pos`, the LSB at `pos + size - 1`.
                    let pos = s / 8 * 8 + (7 - s % 8);
                    let (first, last) = (pos / 8, (pos + size - 1) / 8);
                    if last < data.len() {
                        let w = data[first..=last]
                            .iter()
                            .fold(0u128, |w, b| w << 8 | u128::from(*b));
                        let bits = (last - first + 1) * 8;
                        return mask(w >> (bits - pos % 8 - size));
                    }
                }
            }
        }
        self.raw_bits(data)
    }

    /// [`Signal::raw`] bit by bit (for a signal that runs past the payload, and the reference the
    /// fast path is tested against).
    fn raw_bits(&self, data: &[u8]) -> u64 {
        let mut v = 0u64;
        for p in bit_positions(self.start_bit, self.size, self.order) {
            let bit = (data.get((p / 8) as usize).copied().unwrap_or(0) >> (p % 8)) & 1;
            v = (v << 1) | bit as u64;
        }
        v
    }

    /// Writes a raw value into a payload (bits beyond `size` are ignored).
    pub fn put_raw(&self, data: &mut [u8], raw: u64) {
        // As `raw`: the spanned bytes as one integer, the field replaced, the bytes written back.
        let size = self.size as usize;
        if (1..=64).contains(&size) {
            let field = u128::from(raw & (u64::MAX >> (64 - size)));
            let ones = (1u128 << size) - 1;
            let s = self.start_bit as usize;
            match self.order {
                ByteOrder::Intel => {
                    let (first, last) = (s / 8, (s + size - 1) / 8);
                    if last < data.len() {
                        let span = &mut data[first..=last];
                        let w = span
                            .iter()
                            .rev()
                            .fold(0u128, |w, b| w << 8 | u128::from(*b));
                        let sh = s % 8;
                        let w = (w & !(ones << sh)) | field << sh;
                        for (i, b) in span.iter_mut().enumerate() {
                            *b = (w >> (8 * i)) as u8;
                        }
                        return;
                    }
                }
                ByteOrder::Motorola => {
                    let pos = s / 8 * 8 + (7 - s % 8);
                    let (first, last) = (pos / 8, (pos + size - 1) / 8);
                    if last < data.len() {
                        let span = &mut data[first..=last];
                        let w = span.iter().fold(0u128, |w, b| w << 8 | u128::from(*b));
                        let sh = span.len() * 8 - pos % 8 - size;
                        let w = (w & !(ones << sh)) | field << sh;
                        let n = span.len();
                        for (i, b) in span.iter_mut().enumerate() {
                            *b = (w >> (8 * (n - 1 - i))) as u8;
                        }
                        return;
                    }
                }
            }
        }
        self.put_raw_bits(data, raw)
    }

    /// [`Signal::put_raw`] bit by bit (past the payload's end, and the fast path's reference).
    fn put_raw_bits(&self, data: &mut [u8], raw: u64) {
        for (i, p) in bit_positions(self.start_bit, self.size, self.order).enumerate() {
            let bit = (raw >> (self.size as usize - 1 - i)) & 1;
            let (byte, b) = ((p / 8) as usize, p % 8);
            if let Some(x) = data.get_mut(byte) {
                *x = (*x & !(1 << b)) | ((bit as u8) << b);
            }
        }
    }

    /// The raw value as an integer (sign-extended when signed).
    pub fn raw_int(&self, raw: u64) -> i128 {
        if self.signed && self.size < 64 && raw >> (self.size - 1) & 1 == 1 {
            raw as i128 - (1i128 << self.size)
        } else if self.signed && self.size == 64 {
            raw as i64 as i128
        } else {
            raw as i128
        }
    }

    /// Physical value from a payload.
    pub fn decode(&self, data: &[u8]) -> f64 {
        let raw = self.raw(data);
        let x = match self.kind {
            ValueKind::Integer => self.raw_int(raw) as f64,
            ValueKind::Float32 => f64::from(f32::from_bits(raw as u32)),
            ValueKind::Float64 => f64::from_bits(raw),
        };
        x * self.factor + self.offset
    }

    /// The name of a raw value in the value table.
    pub fn value_name(&self, raw: i128) -> Option<&str> {
        self.values
            .iter()
            .find(|(v, _)| *v as i128 == raw)
            .map(|(_, n)| n.as_str())
    }

    fn raw_range(&self) -> (i128, i128) {
        if self.signed {
            (-(1i128 << (self.size - 1)), (1i128 << (self.size - 1)) - 1)
        } else {
            (0, (1i128 << self.size) - 1)
        }
    }

    /// The raw value for a physical value: rounded, clamped to `[min, max]` (when the DBC gives a
    /// range) and to what the bits hold. Returns the raw bits and whether it was clamped.
    pub fn to_raw(&self, value: f64) -> Result<(u64, bool), CodecError> {
        if !value.is_finite() {
            return Err(CodecError::NotFinite(self.name.clone()));
        }
        let mut clamped = false;
        let mut v = value;
        if self.min < self.max {
            if v < self.min {
                v = self.min;
                clamped = true;
            } else if v > self.max {
                v = self.max;
                clamped = true;
            }
        }
        let factor = if self.factor == 0.0 { 1.0 } else { self.factor };
        match self.kind {
            ValueKind::Float32 => {
                let x = ((v - self.offset) / factor) as f32;
                return Ok((u64::from(x.to_bits()), clamped));
            }
            ValueKind::Float64 => return Ok((((v - self.offset) / factor).to_bits(), clamped)),
            ValueKind::Integer => {}
        }
        // Half to even, as cantools rounds, so encodes are byte-identical; compared as integers
        // (an f64 cannot tell 2^64 - 1 from 2^64, nor 2^63 - 1 from 2^63).
        let r = ((v - self.offset) / factor).round_ties_even() as i128;
        let (raw, c) = self.clamp_raw(r);
        Ok((raw, clamped || c))
    }

    /// The raw bits of integer `r`, clamped to what the bits hold.
    fn clamp_raw(&self, r: i128) -> (u64, bool) {
        let (lo, hi) = self.raw_range();
        let c = r.clamp(lo, hi);
        let mask = if self.size >= 64 {
            u64::MAX
        } else {
            (1u64 << self.size) - 1
        };
        ((c as u64) & mask, c != r)
    }

    /// Whether physical values are integers exactly (factor 1, an integer offset): then
    /// [`Signal::decode_int`] and [`Signal::to_raw_int`] keep all 64 bits, which an f64 cannot.
    pub fn is_integer(&self) -> bool {
        self.kind == ValueKind::Integer
            && self.factor == 1.0
            && self.offset.fract() == 0.0
            && self.offset.abs() < 2f64.powi(63)
    }

    /// The physical value as an exact integer ([`Signal::is_integer`] signals).
    pub fn decode_int(&self, data: &[u8]) -> Option<i128> {
        self.is_integer()
            .then(|| self.raw_int(self.raw(data)) + self.offset as i128)
    }

    /// The raw bits for an exact integer physical value ([`Signal::is_integer`] signals; others
    /// go through [`Signal::to_raw`]), clamped to the DBC's range and the bits.
    pub fn to_raw_int(&self, value: i128) -> Result<(u64, bool), CodecError> {
        if !self.is_integer() {
            return self.to_raw(value as f64);
        }
        let mut v = value;
        let mut clamped = false;
        if self.min < self.max {
            // The range as integers (a 64-bit range's ends are not exact f64s: ceil/floor).
            let (lo, hi) = (self.min.ceil() as i128, self.max.floor() as i128);
            if v < lo || v > hi {
                v = v.clamp(lo, hi);
                clamped = true;
            }
        }
        let (raw, c) = self.clamp_raw(v - self.offset as i128);
        Ok((raw, clamped || c))
    }
}

/// A decoded frame: the signals present (multiplexing applied) with their physical values.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded<'m> {
    /// The message.
    pub message: &'m Message,
    /// Present signals and their physical values.
    pub signals: Vec<(&'m Signal, f64)>,
    /// Signals outside their DBC range (reported, not altered).
    pub out_of_range: Vec<&'m str>,
}

impl Decoded<'_> {
    /// A signal's physical value, if present.
    pub fn value(&self, name: &str) -> Option<f64> {
        self.signals
            .iter()
            .find(|(s, _)| s.name == name)
            .map(|(_, v)| *v)
    }
}

impl Message {
    /// A zeroed frame with this message's id and length.
    pub fn empty_frame(&self) -> CanFrame {
        if self.fd {
            let len = crate::frame::fd_dlc_code(self.size as usize)
                .map_or(64, |c| crate::frame::FD_LENGTHS[c as usize]);
            return CanFrame {
                id: self.id,
                extended: self.extended,
                dlc: len,
                fd: true,
                brs: true,
                ..Default::default()
            };
        }
        CanFrame {
            id: self.id,
            extended: self.extended,
            dlc: self.size.min(8),
            ..Default::default()
        }
    }

    /// A signal by name.
    pub fn signal(&self, name: &str) -> Option<&Signal> {
        self.signals.iter().find(|s| s.name == name)
    }

    fn multiplexor(&self) -> Option<&Signal> {
        self.signals.iter().find(|s| s.mux == Mux::Multiplexor)
    }

    /// Whether signal `i` is in a frame with `data`: extended multiplexing follows the chain of
    /// switches (each present, each value in range), simple multiplexing compares the top
    /// switch's value.
    fn present(&self, i: usize, data: &[u8], top: Option<u64>, depth: usize) -> bool {
        let s = &self.signals[i];
        if let Some(p) = &s.mux_parent {
            // A cycle in a broken file ends here.
            if depth > self.signals.len() || !self.present(p.switch, data, top, depth + 1) {
                return false;
            }
            let v = self.signals[p.switch].raw(data);
            return p.ranges.iter().any(|(lo, hi)| (*lo..=*hi).contains(&v));
        }
        match s.mux {
            Mux::Multiplexed(v) | Mux::MultiplexedMultiplexor(v) => top == Some(v),
            Mux::Plain | Mux::Multiplexor => true,
        }
    }

    /// Decodes a frame of this message. A frame shorter than the message is rejected.
    pub fn decode(&self, frame: &CanFrame) -> Result<Decoded<'_>, CodecError> {
        if frame.dlc < self.size {
            return Err(CodecError::WrongDlc {
                name: self.name.clone(),
                dlc: frame.dlc,
                size: self.size,
            });
        }
        let switch = self.multiplexor().map(|m| m.raw(&frame.data));
        let mut out = Decoded {
            message: self,
            signals: Vec::with_capacity(self.signals.len()),
            out_of_range: Vec::new(),
        };
        for (i, s) in self.signals.iter().enumerate() {
            if !self.present(i, &frame.data, switch, 0) {
                continue;
            }
            let v = s.decode(&frame.data);
            if s.min < s.max
                && (v < s.min - 1e-9 * s.min.abs().max(1.0)
                    || v > s.max + 1e-9 * s.max.abs().max(1.0))
            {
                out.out_of_range.push(&s.name);
            }
            out.signals.push((s, v));
        }
        Ok(out)
    }

    /// Encodes one signal into a frame; returns whether the value was clamped.
    pub fn encode(
        &self,
        frame: &mut CanFrame,
        signal: &str,
        value: f64,
    ) -> Result<bool, CodecError> {
        let s = self.signal(signal).ok_or_else(|| CodecError::NoSignal {
            message: self.name.clone(),
            signal: signal.to_string(),
        })?;
        let (raw, clamped) = s.to_raw(value)?;
        s.put_raw(&mut frame.data, raw);
        Ok(clamped)
    }

    /// [`Message::encode`] of an exact integer (all 64 bits of an integer signal).
    pub fn encode_int(
        &self,
        frame: &mut CanFrame,
        signal: &str,
        value: i128,
    ) -> Result<bool, CodecError> {
        let s = self.signal(signal).ok_or_else(|| CodecError::NoSignal {
            message: self.name.clone(),
            signal: signal.to_string(),
        })?;
        let (raw, clamped) = s.to_raw_int(value)?;
        s.put_raw(&mut frame.data, raw);
        Ok(clamped)
    }
}

fn numeric(v: &can_dbc::NumericValue) -> f64 {
    match v {
        can_dbc::NumericValue::Uint(u) => *u as f64,
        can_dbc::NumericValue::Int(i) => *i as f64,
        can_dbc::NumericValue::Double(d) => *d,
    }
}

fn attr_number(v: &can_dbc::AttributeValue) -> Option<f64> {
    match v {
        can_dbc::AttributeValue::Uint(u) => Some(*u as f64),
        can_dbc::AttributeValue::Int(i) => Some(*i as f64),
        can_dbc::AttributeValue::Double(d) => Some(*d),
        can_dbc::AttributeValue::String(_) => None,
    }
}

fn split_id(id: can_dbc::MessageId) -> (u32, bool) {
    match id {
        can_dbc::MessageId::Standard(s) => (s as u32, false),
        can_dbc::MessageId::Extended(e) => (e, true),
    }
}

/// The keywords after which a DBC names a message by its id.
const ID_KEYWORDS: [&str; 7] = [
    "BO_",
    "VAL_",
    "SG_",
    "SIG_VALTYPE_",
    "SG_MUL_VAL_",
    "BO_TX_BU_",
    "SIG_GROUP_",
];

/// Messages whose id needs 29 bits but lacks the extended flag (bit 31), as some tools write
/// them (123 messages in 16 opendbc files): read as extended ids, each with a warning naming the
/// message and its line (cantools refuses such files; a bench is more useful reading them). An id
/// beyond 29 bits is an error. Returns the text with the flag added wherever the DBC names those
/// messages (`BO_`, `VAL_`, `CM_ BO_`/`SG_`, `BA_ .. BO_`/`SG_`, `SIG_VALTYPE_`, `SG_MUL_VAL_`,
/// `BO_TX_BU_`, `SIG_GROUP_`), or None when nothing needs it.
fn flag_extended_ids(text: &str, warnings: &mut Vec<String>) -> Result<Option<String>, DbcError> {
    let mut ids: Vec<&str> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let mut t = line.split_whitespace();
        if t.next() != Some("BO_") {
            continue;
        }
        let (Some(id), Some(name)) = (t.next(), t.next()) else {
            continue;
        };
        let Ok(v) = id.parse::<u64>() else { continue };
        if v & (1 << 31) != 0 || v <= 0x7FF {
            continue;
        }
        let name = name.trim_end_matches(':');
        if v > 0x1FFF_FFFF {
            return Err(DbcError(format!(
                "line {}: message {name}: id {v} ({v:#x}) is beyond 29 bits",
                n + 1
            )));
        }
        warnings.push(format!(
            "line {}: message {name}: id {v:#x} needs 29 bits but lacks the extended flag (bit 31): read as an extended id",
            n + 1
        ));
        ids.push(id);
    }
    if ids.is_empty() {
        return Ok(None);
    }
    let mut out = String::with_capacity(text.len() + 16 * ids.len());
    for line in text.split_inclusive('\n') {
        let mut last = 0;
        let mut prev = "";
        for tok in line.split_whitespace() {
            let at = tok.as_ptr() as usize - line.as_ptr() as usize;
            if ID_KEYWORDS.contains(&prev) && ids.contains(&tok) {
                let v: u64 = tok.parse().unwrap_or(0);
                out.push_str(&line[last..at]);
                out.push_str(&(v | 1 << 31).to_string());
                last = at + tok.len();
            }
            prev = tok;
        }
        out.push_str(&line[last..]);
    }
    Ok(Some(out))
}

/// A DBC file's text: UTF-8, or else Windows-1252 (what Vector's tools write), with a warning.
pub fn dbc_text(bytes: &[u8]) -> (std::borrow::Cow<'_, str>, Option<String>) {
    match std::str::from_utf8(bytes) {
        Ok(s) => (
            std::borrow::Cow::Borrowed(s.strip_prefix('\u{feff}').unwrap_or(s)),
            None,
        ),
        Err(e) => {
            let (text, _, _) = encoding_rs::WINDOWS_1252.decode(bytes);
            (
                text,
                Some(format!(
                    "not UTF-8 (byte {:#04x} at offset {}): read as Windows-1252",
                    bytes[e.valid_up_to()],
                    e.valid_up_to()
                )),
            )
        }
    }
}

impl Database {
    /// The embedded database of the bench's own messages.
    pub fn bench_default() -> Database {
        Database::parse(BENCH_DBC)
            .expect("the embedded DBC is valid")
            .0
    }

    /// Parses a DBC text; returns the database and warnings (things that were skipped: value
    /// tables of signals that do not exist, float signals, signals that do not fit their message).
    pub fn parse(text: &str) -> Result<(Database, Vec<String>), DbcError> {
        let mut warnings = Vec::new();
        let fixed = flag_extended_ids(text, &mut warnings)?;
        let text = fixed.as_deref().unwrap_or(text);
        let dbc = can_dbc::Dbc::try_from(text).map_err(|e| DbcError(format!("{e}")))?;
        let default_cycle = dbc
            .attribute_defaults
            .iter()
            .find(|d| d.name == "GenMsgCycleTime")
            .and_then(|d| attr_number(&d.value));
        let mut db = Database::default();
        // `VFrameFormat`: an enum attribute; its value is the choice's index (or its name).
        let formats: Vec<String> =
            dbc.attribute_definitions
                .iter()
                .find_map(|d| match d {
                    can_dbc::AttributeDefinition::Message(
                        n,
                        can_dbc::AttributeValueType::Enum(c),
                    ) if n == "VFrameFormat" => Some(c.clone()),
                    _ => None,
                })
                .unwrap_or_default();
        let format_of = |v: &can_dbc::AttributeValue| -> Option<String> {
            match v {
                can_dbc::AttributeValue::String(s) => Some(s.clone()),
                other => attr_number(other).and_then(|i| formats.get(i as usize).cloned()),
            }
        };
        let default_format = dbc
            .attribute_defaults
            .iter()
            .find(|d| d.name == "VFrameFormat")
            .and_then(|d| format_of(&d.value));
        for m in &dbc.messages {
            let (id, extended) = split_id(m.id);
            let j1939 = extended
                && dbc
                    .attribute_values_message
                    .iter()
                    .find(|a| a.name == "VFrameFormat" && a.message_id == m.id)
                    .and_then(|a| format_of(&a.value))
                    .or(default_format.clone())
                    .is_some_and(|f| f == "J1939PG");
            let cycle = dbc
                .attribute_values_message
                .iter()
                .find(|a| a.name == "GenMsgCycleTime" && a.message_id == m.id)
                .and_then(|a| attr_number(&a.value))
                .or(default_cycle)
                .filter(|c| *c > 0.0)
                .map(|c| c.round() as u32);
            let format = dbc
                .attribute_values_message
                .iter()
                .find(|a| a.name == "VFrameFormat" && a.message_id == m.id)
                .and_then(|a| format_of(&a.value))
                .or(default_format.clone());
            let fd = m.size > 8 || format.as_deref().is_some_and(|f| f.ends_with("_FD"));
            if m.size > 64 {
                warnings.push(format!(
                    "message {} ({:#x}): {} bytes is more than CAN FD's 64, skipped",
                    m.name, id, m.size
                ));
                continue;
            }
            let mut signals = Vec::new();
            for s in &m.signals {
                let kind = dbc
                    .signal_extended_value_type_list
                    .iter()
                    .find(|x| x.message_id == m.id && x.signal_name == s.name)
                    .map_or(ValueKind::Integer, |x| match x.signal_extended_value_type {
                        can_dbc::SignalExtendedValueType::SignedOrUnsignedInteger => {
                            ValueKind::Integer
                        }
                        can_dbc::SignalExtendedValueType::IEEEfloat32Bit => ValueKind::Float32,
                        can_dbc::SignalExtendedValueType::IEEEdouble64bit => ValueKind::Float64,
                    });
                let width = match kind {
                    ValueKind::Integer => s.size,
                    ValueKind::Float32 => 32,
                    ValueKind::Float64 => 64,
                };
                if width != s.size {
                    warnings.push(format!(
                        "signal {}.{}: an IEEE float of {} bits must be {width} bits long, skipped",
                        m.name, s.name, s.size
                    ));
                    continue;
                }
                let mux = match s.multiplexer_indicator {
                    can_dbc::MultiplexIndicator::Plain => Mux::Plain,
                    can_dbc::MultiplexIndicator::Multiplexor => Mux::Multiplexor,
                    can_dbc::MultiplexIndicator::MultiplexedSignal(v) => Mux::Multiplexed(v),
                    can_dbc::MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => {
                        Mux::MultiplexedMultiplexor(v)
                    }
                };
                let values = dbc
                    .value_descriptions_for_signal(m.id, &s.name)
                    .map(|v| v.iter().map(|d| (d.id, d.description.clone())).collect())
                    .unwrap_or_default();
                let sig = Signal {
                    name: s.name.clone(),
                    start_bit: s.start_bit.min(u16::MAX as u64) as u16,
                    size: s.size.min(u16::MAX as u64) as u16,
                    order: match s.byte_order {
                        can_dbc::ByteOrder::LittleEndian => ByteOrder::Intel,
                        can_dbc::ByteOrder::BigEndian => ByteOrder::Motorola,
                    },
                    signed: s.value_type == can_dbc::ValueType::Signed,
                    factor: s.factor,
                    offset: s.offset,
                    min: numeric(&s.min),
                    max: numeric(&s.max),
                    unit: s.unit.clone(),
                    values,
                    mux,
                    mux_parent: None,
                    kind,
                };
                if !sig.fits(m.size as u8) {
                    warnings.push(format!(
                        "signal {}.{} ({}|{}@{}) does not fit the message's {} bytes, skipped",
                        m.name,
                        s.name,
                        s.start_bit,
                        s.size,
                        if sig.order == ByteOrder::Intel { 1 } else { 0 },
                        m.size
                    ));
                    continue;
                }
                signals.push(sig);
            }
            if db.by_id.contains_key(&(id, extended)) {
                warnings.push(format!(
                    "message {} ({id:#x}) defined twice, the second skipped",
                    m.name
                ));
                continue;
            }
            // Extended multiplexing: each entry names a signal's switch and its values.
            for e in dbc
                .extended_multiplex
                .iter()
                .filter(|e| e.message_id == m.id)
            {
                let sw = signals
                    .iter()
                    .position(|s| s.name == e.multiplexor_signal_name);
                let me = signals.iter().position(|s| s.name == e.signal_name);
                match (me, sw) {
                    (Some(me), Some(switch)) if me != switch => {
                        let ranges = e
                            .mappings
                            .iter()
                            .map(|r| (r.min_value, r.max_value))
                            .collect::<Vec<_>>();
                        match &mut signals[me].mux_parent {
                            // Several entries for one signal and switch: their ranges add up.
                            Some(p) if p.switch == switch => p.ranges.extend(ranges),
                            p => *p = Some(MuxParent { switch, ranges }),
                        }
                    }
                    _ => warnings.push(format!(
                        "SG_MUL_VAL_ {} {} {}: no such signal in message {}, ignored",
                        m.id.raw(),
                        e.signal_name,
                        e.multiplexor_signal_name,
                        m.name
                    )),
                }
            }
            if j1939 {
                db.by_pgn.entry(j1939_pgn(id)).or_insert(db.messages.len());
            }
            db.by_id.insert((id, extended), db.messages.len());
            db.messages.push(Message {
                id,
                extended,
                name: m.name.clone(),
                size: m.size as u8,
                cycle_time_ms: cycle,
                fd,
                j1939,
                signals,
            });
        }
        // Value tables naming signals that do not exist: load anyway, say so.
        for vd in &dbc.value_descriptions {
            if let can_dbc::ValueDescription::Signal {
                message_id, name, ..
            } = vd
            {
                let (id, ext) = split_id(*message_id);
                let known = db
                    .message(id, ext)
                    .is_some_and(|m| m.signal(name).is_some());
                if !known {
                    warnings.push(format!(
                        "value table for {name} in message {id:#x}: no such signal, ignored"
                    ));
                }
            }
        }
        Ok((db, warnings))
    }

    /// The message with this identifier.
    pub fn message(&self, id: u32, extended: bool) -> Option<&Message> {
        self.by_id.get(&(id, extended)).map(|&i| &self.messages[i])
    }

    /// The message of a frame.
    pub fn message_of(&self, frame: &CanFrame) -> Option<&Message> {
        self.message(frame.id, frame.extended).or_else(|| {
            // A J1939 group from any source, at any priority.
            (frame.extended && !self.by_pgn.is_empty())
                .then(|| self.by_pgn.get(&j1939_pgn(frame.id)))
                .flatten()
                .map(|&i| &self.messages[i])
        })
    }

    /// A message by name.
    pub fn message_by_name(&self, name: &str) -> Option<&Message> {
        self.messages.iter().find(|m| m.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sig(start: u16, size: u16, order: ByteOrder, signed: bool) -> Signal {
        Signal {
            name: "s".into(),
            start_bit: start,
            size,
            order,
            signed,
            factor: 1.0,
            offset: 0.0,
            min: 0.0,
            max: 0.0,
            unit: String::new(),
            values: vec![],
            mux: Mux::Plain,
            mux_parent: None,
            kind: ValueKind::Integer,
        }
    }

    #[test]
    fn the_word_at_a_time_read_equals_the_bit_by_bit_one_everywhere() {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let data: Vec<u8> = (0..64)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        let mut n = 0;
        for order in [ByteOrder::Intel, ByteOrder::Motorola] {
            for start in 0..512u16 {
                for size in 1..=64u16 {
                    let s = sig(start, size, order, false);
                    if !s.fits(64) {
                        continue;
                    }
                    assert_eq!(s.raw(&data), s.raw_bits(&data), "{order:?} {start}|{size}");
                    // Past the end of a shorter payload: the bits there read as 0.
                    assert_eq!(
                        s.raw(&data[..8]),
                        s.raw_bits(&data[..8]),
                        "{order:?} {start}|{size}"
                    );
                    // Writing: the same bytes as bit by bit, the neighbours untouched.
                    let v = s.raw(&data).rotate_left(7) ^ 0x5A5A_5A5A_5A5A_5A5A;
                    let (mut a, mut b) = (data.clone(), data.clone());
                    s.put_raw(&mut a, v);
                    s.put_raw_bits(&mut b, v);
                    assert_eq!(a, b, "{order:?} {start}|{size}");
                    let (mut a, mut b) = (data[..8].to_vec(), data[..8].to_vec());
                    s.put_raw(&mut a, v);
                    s.put_raw_bits(&mut b, v);
                    assert_eq!(a, b, "short {order:?} {start}|{size}");
                    n += 1;
                }
            }
        }
        assert!(n > 50_000, "{n} layouts");
    }

    #[test]
    fn motorola_sawtooth_matches_hand_worked_layouts() {
        // 7|16@0+: a big-endian u16 in bytes 0-1.
        let s = sig(7, 16, ByteOrder::Motorola, false);
        let mut d = [0u8; 8];
        s.put_raw(&mut d, 0x1234);
        assert_eq!(&d[..2], &[0x12, 0x34]);
        // 3|12@0+: high nibble in bits 3..0 of byte 0, the low byte in byte 1.
        let s = sig(3, 12, ByteOrder::Motorola, false);
        let mut d = [0u8; 8];
        s.put_raw(&mut d, 0xABC);
        assert_eq!(&d[..2], &[0x0A, 0xBC]);
        assert_eq!(s.raw(&d), 0xABC);
        // Intel 4|12@1+: low nibble in the high half of byte 0, then byte 1.
        let s = sig(4, 12, ByteOrder::Intel, false);
        let mut d = [0u8; 8];
        s.put_raw(&mut d, 0xABC);
        assert_eq!(&d[..2], &[0xC0, 0xAB]);
    }

    #[test]
    fn signed_values_and_clamping() {
        let mut s = sig(0, 8, ByteOrder::Intel, true);
        s.factor = 0.5;
        s.min = -10.0;
        s.max = 10.0;
        let (raw, c) = s.to_raw(-3.0).unwrap();
        assert_eq!((raw, c), (0xFA, false));
        let mut d = [0u8; 8];
        s.put_raw(&mut d, raw);
        assert_eq!(s.decode(&d), -3.0);
        assert_eq!(s.to_raw(100.0).unwrap(), (20, true));
        assert!(s.to_raw(f64::NAN).is_err());
        let u = sig(0, 4, ByteOrder::Intel, false);
        assert_eq!(u.to_raw(99.0).unwrap(), (15, true));
        assert_eq!(u.to_raw(-1.0).unwrap(), (0, true));
    }

    #[test]
    fn bench_dbc_loads_without_warnings() {
        let (db, w) = Database::parse(BENCH_DBC).unwrap();
        assert!(w.is_empty(), "{w:?}");
        assert_eq!(
            db.message_by_name("TorqueRequest").unwrap().cycle_time_ms,
            Some(1)
        );
        let ms = db.message_by_name("MachineSpeeds").unwrap();
        assert!(ms.signals.iter().any(|s| s.mux == Mux::Multiplexor));
    }

    #[test]
    fn multiplexed_signals_follow_the_switch() {
        let db = Database::bench_default();
        let m = db.message_by_name("MachineSpeeds").unwrap();
        let mut f = m.empty_frame();
        m.encode(&mut f, "SpeedPage", 1.0).unwrap();
        m.encode(&mut f, "SpeedRem", 123.4567).unwrap();
        let d = m.decode(&f).unwrap();
        assert!(d.value("SpeedIce").is_none());
        assert!((d.value("SpeedRem").unwrap() - 123.4567).abs() < 1e-4);
    }
}
