//! Frames per second through the bridge's codec: `cargo bench -p io-bridge`.
//!
//! `decode_frame`: a VehicleState frame decoded with the bench's DBC (all signals);
//! `encode_state_step`: one step's state frames (three) from plant values;
//! `decode_torque`: a torque request through the mapping (what the bridge does per answer);
//! `slcan_parse`: one `t...` line parsed.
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
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
