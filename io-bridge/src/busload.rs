//! Bus load as `canbusload -e` counts it: every frame's length on the wire in bits, with the
//! stuff bits of its own content (CRC included) counted exactly, plus the fixed trailer and the
//! 3-bit interframe space.
//!
//! ```
//! use io_bridge::{CanFrame, busload::frame_bits};
//! let f = CanFrame::new(0x123, false, &[0x11, 0x22]).unwrap();
//! let bits = frame_bits(&f);
//! // 2 data bytes: 63 bits unstuffed, at most 9 stuff bits.
//! assert!((63..=72).contains(&bits), "{bits}");
//! ```

use crate::CanFrame;

/// CRC-15/CAN (polynomial 0x4599) over `bits`.
fn crc15(bits: &[bool]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bits {
        let next = b ^ (crc & 0x4000 != 0);
        crc = (crc << 1) & 0x7FFF;
        if next {
            crc ^= 0x4599;
        }
    }
    crc
}

fn push(bits: &mut Vec<bool>, value: u64, n: u32) {
    for i in (0..n).rev() {
        bits.push(value >> i & 1 == 1);
    }
}

/// Stuff bits a CAN controller inserts in `bits`: one after each run of five equal bits (the
/// stuff bit starts the next run).
fn stuff_bits(bits: &[bool]) -> u32 {
    let (mut n, mut run, mut last) = (0, 0, None);
    for &b in bits {
        if Some(b) == last {
            run += 1;
        } else {
            run = 1;
            last = Some(b);
        }
        if run == 5 {
            n += 1;
            // The complement is inserted: a run of one of the other value.
            last = Some(!b);
            run = 1;
        }
    }
    n
}

/// A frame's length on the wire, bits: start of frame to the end of the interframe space (an
/// error frame: 0). A CAN FD frame is counted as if all of it went at the nominal bit rate (its
/// data phase is shorter with a bit-rate switch: an upper bound), its CRC-17/21 field with the
/// fixed stuff bits of ISO 11898-1:2015 and the stuff count.
pub fn frame_bits(f: &CanFrame) -> u32 {
    if f.error {
        return 0;
    }
    if f.fd {
        let mut bits = Vec::with_capacity(600);
        bits.push(false); // SOF
        if f.extended {
            push(&mut bits, u64::from(f.id >> 18), 11);
            bits.push(true); // SRR
            bits.push(true); // IDE
            push(&mut bits, u64::from(f.id & 0x3FFFF), 18);
        } else {
            push(&mut bits, u64::from(f.id & 0x7FF), 11);
        }
        bits.push(false); // RRS
        if !f.extended {
            bits.push(false); // IDE
        }
        bits.push(true); // FDF
        bits.push(false); // res
        bits.push(f.brs);
        bits.push(f.esi);
        push(
            &mut bits,
            u64::from(crate::frame::fd_dlc_code(f.dlc as usize).unwrap_or(15)),
            4,
        );
        for b in f.payload() {
            push(&mut bits, u64::from(*b), 8);
        }
        let crc_len = if f.dlc <= 16 { 17 } else { 21 };
        // Stuff count (4) and CRC, with a fixed stuff bit before and every 4 bits after.
        let fixed = 4 + crc_len;
        return bits.len() as u32 + stuff_bits(&bits) + fixed + fixed.div_ceil(4) + 13;
    }
    let mut bits = Vec::with_capacity(160);
    bits.push(false); // SOF
    if f.extended {
        push(&mut bits, u64::from(f.id >> 18), 11);
        bits.push(true); // SRR
        bits.push(true); // IDE
        push(&mut bits, u64::from(f.id & 0x3FFFF), 18);
        bits.push(f.rtr);
        bits.push(false); // r1
        bits.push(false); // r0
    } else {
        push(&mut bits, u64::from(f.id & 0x7FF), 11);
        bits.push(f.rtr);
        bits.push(false); // IDE
        bits.push(false); // r0
    }
    push(&mut bits, u64::from(f.dlc.min(15)), 4);
    if !f.rtr {
        for b in f.payload() {
            push(&mut bits, u64::from(*b), 8);
        }
    }
    let crc = crc15(&bits);
    push(&mut bits, u64::from(crc), 15);
    // CRC delimiter, ACK slot and delimiter, end of frame (7), interframe space (3): not stuffed.
    bits.len() as u32 + stuff_bits(&bits) + 13
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_stay_within_the_unstuffed_and_worst_case_bounds() {
        for n in 0..=8usize {
            for (id, byte) in [(0x000, 0x00u8), (0x7FF, 0xFF), (0x555, 0xAA), (0x123, 0x0F)] {
                let f = CanFrame::new(id, false, &vec![byte; n]).unwrap();
                let b = frame_bits(&f);
                let raw = 47 + 8 * n as u32;
                // Worst case for a standard frame: 8n + 44 + floor((34 + 8n - 1) / 4) + 3.
                let worst = 8 * n as u32 + 47 + (34 + 8 * n as u32 - 1) / 4;
                assert!((raw..=worst).contains(&b), "id {id:#x} {n}x{byte:#x}: {b}");
                let e = CanFrame::new(id << 18 | 0x2AAAA, true, &vec![byte; n]).unwrap();
                let be = frame_bits(&e);
                let raw = 67 + 8 * n as u32;
                let worst = 8 * n as u32 + 67 + (54 + 8 * n as u32 - 1) / 4;
                assert!((raw..=worst).contains(&be), "ext {n}: {be}");
            }
        }
        // All zeros: a stuff bit every four bits after the first five.
        let z = CanFrame::new(0, false, &[0; 8]).unwrap();
        assert!(frame_bits(&z) > 47 + 64 + 15, "{}", frame_bits(&z));
    }

    #[test]
    fn an_fd_frame_is_longer_than_its_classic_twin_and_grows_with_its_data() {
        let c = CanFrame::new(0x123, false, &[0x55; 8]).unwrap();
        let f8 = CanFrame::new_fd(0x123, false, &[0x55; 8], false).unwrap();
        let f64 = CanFrame::new_fd(0x123, false, &[0x55; 64], false).unwrap();
        let (bc, b8, b64) = (frame_bits(&c), frame_bits(&f8), frame_bits(&f64));
        assert!(b8 > bc && b64 > b8 + 8 * 56, "{bc} {b8} {b64}");
        // 64 bytes: at least the 512 data bits, the 21-bit CRC and the fixed fields.
        assert!((512 + 21 + 40..700).contains(&b64), "{b64}");
    }

    #[test]
    fn stuffing_counts_runs_of_five_with_the_stuff_bit_starting_the_next() {
        assert_eq!(stuff_bits(&[false; 4]), 0);
        assert_eq!(stuff_bits(&[false; 5]), 1);
        // 00000 [1] 0000: the stuff bit breaks the run, four more 0s are not five...
        assert_eq!(stuff_bits(&[false; 9]), 1);
        // ... a fifth is.
        assert_eq!(stuff_bits(&[false; 10]), 2);
        assert_eq!(stuff_bits(&[true, true, true, true, false]), 0);
    }

    #[test]
    fn crc15_of_nothing_is_zero_and_catches_one_flipped_bit() {
        assert_eq!(crc15(&[]), 0);
        let a: Vec<bool> = (0..40).map(|i| i % 3 == 0).collect();
        let mut b = a.clone();
        b[17] = !b[17];
        assert_ne!(crc15(&a), crc15(&b));
    }
}
