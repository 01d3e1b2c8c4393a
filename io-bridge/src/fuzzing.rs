//! The bodies of the fuzz targets (`io-bridge/fuzz`, run with `cargo +nightly fuzz run NAME`),
//! shared with the stable-Rust smoke test that feeds them random and mutated inputs in CI. Each
//! takes arbitrary bytes, must not panic, and checks that whatever parses round-trips.

use crate::dbc::Database;
use crate::{CanFrame, candump, cannelloni, slcan};

/// SLCAN: the splitter and the line parser; a parsed frame formats and parses back to itself.
pub fn slcan_lines(data: &[u8]) {
    let mut split = slcan::LineSplitter::default();
    split.feed(data, |c| {
        if let slcan::Chunk::Line(l) = c {
            assert!(l.len() <= slcan::MAX_LINE);
            if let Ok(slcan::Line::Frame(f)) = slcan::parse_line(&l) {
                let text = slcan::frame_line(&f);
                let back = slcan::parse_line(text.trim_end_matches('\r').as_bytes());
                assert_eq!(back, Ok(slcan::Line::Frame(f)));
            }
        }
    });
}

/// candump: every line; a parsed line formats and parses back to itself.
pub fn candump_lines(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    for line in text.lines() {
        if let Ok(l) = candump::parse_line(line) {
            let again = candump::format_line(l.t_us, &l.iface, &l.frame);
            assert_eq!(candump::parse_line(&again).as_ref(), Ok(&l));
        }
    }
}

/// cannelloni: a decoded packet encodes back to the same bytes.
pub fn cannelloni_packet(data: &[u8]) {
    if let Ok((seq, frames)) = cannelloni::decode(data) {
        let mut out = Vec::new();
        cannelloni::encode(seq, &frames, &mut out);
        assert_eq!(cannelloni::decode(&out), Ok((seq, frames)));
    }
}

/// The signal decoder: the first bytes pick a message of the bench's DBC and a length, the rest
/// is the payload; decoding never panics and gives finite values, and re-encoding in-range values
/// reproduces the signals' bits.
pub fn signal_decode(db: &Database, data: &[u8]) {
    let (Some(&pick), Some(&len)) = (data.first(), data.get(1)) else {
        return;
    };
    let m = &db.messages[pick as usize % db.messages.len()];
    let payload = &data[2..data.len().min(10)];
    let Ok(mut f) = CanFrame::new(m.id, m.extended, payload) else {
        return;
    };
    f.dlc = len % 9;
    match m.decode(&f) {
        Err(_) => assert!(f.dlc < m.size),
        Ok(d) => {
            let mut g = m.empty_frame();
            for (s, v) in &d.signals {
                assert!(v.is_finite(), "{}", s.name);
                if s.mux == crate::dbc::Mux::Multiplexor {
                    m.encode(&mut g, &s.name, *v).unwrap();
                }
            }
            if d.out_of_range.is_empty() {
                for (s, v) in &d.signals {
                    m.encode(&mut g, &s.name, *v).unwrap();
                }
                for (s, _) in &d.signals {
                    assert_eq!(s.raw(&g.data), s.raw(&f.data), "{}", s.name);
                }
            }
        }
    }
}

/// DBC text: parsing arbitrary text never panics.
pub fn dbc_text(data: &[u8]) {
    let _ = Database::parse(&String::from_utf8_lossy(data));
}
