//! The fuzz targets' bodies on stable Rust: random bytes and mutations of valid inputs, a fixed
//! seed, a few hundred thousand cases per target. (Coverage-guided runs: `io-bridge/fuzz`, nightly.)

use io_bridge::fuzzing;

/// xorshift64*: deterministic, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// `n` inputs: half random bytes from `alphabet`, half mutations (flip, insert, delete, splice)
/// of the seeds.
fn cases(seeds: &[&[u8]], alphabet: &[u8], n: usize, mut f: impl FnMut(&[u8])) {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut buf = Vec::with_capacity(256);
    for i in 0..n {
        buf.clear();
        if i % 2 == 0 {
            let len = rng.below(64);
            buf.extend((0..len).map(|_| alphabet[rng.below(alphabet.len())]));
        } else {
            buf.extend_from_slice(seeds[rng.below(seeds.len())]);
            for _ in 0..1 + rng.below(4) {
                let pos = if buf.is_empty() {
                    0
                } else {
                    rng.below(buf.len())
                };
                match rng.below(4) {
                    0 if !buf.is_empty() => buf[pos] ^= 1 << rng.below(8),
                    1 => buf.insert(pos, alphabet[rng.below(alphabet.len())]),
                    2 if !buf.is_empty() => {
                        buf.remove(pos);
                    }
                    _ => {
                        let other = seeds[rng.below(seeds.len())];
                        let at = rng.below(other.len().max(1));
                        buf.extend_from_slice(&other[at.min(other.len())..]);
                    }
                }
            }
        }
        f(&buf);
    }
}

const HEXISH: &[u8] = b"0123456789ABCDEFabcdeftTrRSOCLVNFZz\r\n\x07#.() Rx-";

#[test]
fn slcan_parser_survives_garbage() {
    let seeds: &[&[u8]] = &[
        b"t1230\r",
        b"T1ABCDEF08DEADBEEF00112233\r",
        b"r1234\rO\rS6\r",
        b"t12310A1B2C\r\x07",
    ];
    cases(seeds, HEXISH, 1_000_000, fuzzing::slcan_lines);
}

#[test]
fn candump_parser_survives_garbage() {
    let seeds: &[&[u8]] = &[
        b"(1436509052.249713) vcan0 044#2A366C2BBA\n",
        b"(1.000000) can0 1ABCDEF0#R\n(2.5) can1 123#\n",
        b"(0.1) can0 20000040#0000000000000000 R\n",
    ];
    cases(seeds, HEXISH, 1_000_000, fuzzing::candump_lines);
}

#[test]
fn cannelloni_decoder_survives_garbage() {
    let seeds: &[&[u8]] = &[
        &[2, 0, 7, 0, 1, 0, 0, 1, 0x23, 2, 1, 2],
        &[
            2, 0, 0, 0, 2, 0x80, 0, 0, 1, 8, 1, 2, 3, 4, 5, 6, 7, 8, 0x40, 0, 0, 2, 3,
        ],
    ];
    let bytes: Vec<u8> = (0..=255).collect();
    cases(seeds, &bytes, 1_000_000, fuzzing::cannelloni_packet);
}

#[test]
fn signal_decoder_survives_garbage() {
    let db = io_bridge::dbc::Database::bench_default();
    let bytes: Vec<u8> = (0..=255).collect();
    let seeds: &[&[u8]] = &[
        &[0, 8, 1, 2, 3, 4, 5, 6, 7, 8],
        &[3, 8, 1, 0xFF, 0xFF, 0xFF, 0, 0, 0, 0],
    ];
    cases(seeds, &bytes, 1_000_000, |d| fuzzing::signal_decode(&db, d));
}

#[test]
fn dbc_parser_survives_garbage() {
    let text = io_bridge::dbc::BENCH_DBC.as_bytes();
    let seeds: &[&[u8]] = &[text, &text[..text.len() / 2]];
    cases(
        seeds,
        b"BO_ SG_ :|@+-()[]\"01234,;\n VAL_ BA_",
        3_000,
        fuzzing::dbc_text,
    );
}
