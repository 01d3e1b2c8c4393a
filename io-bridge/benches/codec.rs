//! Frames per second through the bridge's codec: `cargo bench -p io-bridge`.
//!
//! `decode_frame`: a VehicleState frame decoded with the bench's DBC (all signals);
//! `encode_state_step`: one step's state frames (three) from plant values;
//! `decode_torque`: a torque request through the mapping (what the bridge does per answer);
//! `slcan_parse`: one `t...` line parsed;
//! `decode_fd_frame`: a 64-byte CAN FD frame with 16 signals (one 64-bit) decoded;
//! `slcan_parse_fd`: its `b...` line parsed.
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use io_bridge::mapping::{Mapping, PlantValues, TorqueRequest};
use io_bridge::slcan;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let m = Mapping::bench_default();
    let db = m.database().clone();
    let v = PlantValues {
        step: 1234,
        speed_mps: 12.345,
        accel_mps2: 1.234,
        pedal_pct: 40.0,
        machine_speed_rad_s: [0.0, 123.4, 321.0],
        wheel_speed_rad_s: [30.1, 30.2],
        status: 0.0,
    };
    let mut frames = Vec::with_capacity(8);
    m.encode_state(&v, &mut frames);
    let state = *frames.last().unwrap();
    let msg = db.message_of(&state).unwrap().clone();
    let mut g = c.benchmark_group("codec");
    g.throughput(Throughput::Elements(1));
    g.bench_function("decode_frame", |b| {
        b.iter(|| black_box(msg.decode(black_box(&state)).unwrap().signals.len()))
    });
    g.bench_function("encode_state_step", |b| {
        b.iter(|| {
            frames.clear();
            black_box(m.encode_state(black_box(&v), &mut frames))
        })
    });
    let t = m
        .encode_torque(&TorqueRequest {
            torque_nm: [0.0, 12.3, 45.6],
            counter: 3,
        })
        .unwrap();
    g.bench_function("decode_torque", |b| {
        b.iter(|| black_box(m.decode_torque(black_box(&t)).unwrap().unwrap()))
    });
    let line = slcan::frame_line(&state);
    let line = line.trim_end_matches('\r').as_bytes().to_vec();
    g.bench_function("slcan_parse", |b| {
        b.iter(|| black_box(slcan::parse_line(black_box(&line)).unwrap()))
    });
    // CAN FD: a 64-byte message, 16 signals of 32 bits (the last a 64-bit one), Intel.
    let mut text =
        String::from("VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\nBO_ 1200 Radar: 64 ECU\n");
    for i in 0..15 {
        text.push_str(&format!(
            " SG_ S{i} : {}|32@1- (0.01,0) [0|0] \"\" ECU\n",
            i * 32
        ));
    }
    text.push_str(" SG_ Tail : 480|32@1+ (1,0) [0|0] \"\" ECU\n");
    let (fd_db, _) = io_bridge::dbc::Database::parse(&text).unwrap();
    let fd_msg = fd_db.message_by_name("Radar").unwrap().clone();
    let payload: Vec<u8> = (0..64u32).map(|i| (i * 37 + 11) as u8).collect();
    let fd = io_bridge::CanFrame::new_fd(1200, false, &payload, true).unwrap();
    g.bench_function("decode_fd_frame", |b| {
        b.iter(|| black_box(fd_msg.decode(black_box(&fd)).unwrap().signals.len()))
    });
    let fd_line = slcan::frame_line(&fd);
    let fd_line = fd_line.trim_end_matches('\r').as_bytes().to_vec();
    g.bench_function("slcan_parse_fd", |b| {
        b.iter(|| black_box(slcan::parse_line(black_box(&fd_line)).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
