//! ns per controller step, per mode: `cargo bench -p controller`.
use controller::{Controller, ControllerConfig, ControllerInput};
use criterion::{Criterion, criterion_group, criterion_main};
use plant::{Mode, Params};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let params = Params::default();
    for mode in Mode::ALL {
        let mut ctl = Controller::new(&params, mode, &ControllerConfig::default(), 0.001).unwrap();
        let mut k = 0u64;
        c.bench_function(&format!("controller_step/{mode}"), |b| {
            b.iter(|| {
                k += 1;
                black_box(ctl.step(black_box(&ControllerInput {
                    k,
                    pedal_pct: 40.0,
                    brake_torque_nm: 0.0,
                    accel_mps2: 1.9,
                    speed_mps: 5.0,
                    machine_speed_rad_s: [200.0, 280.0, 110.0],
                    wheel_torque_req_nm: None,
                    applied: None,
                })))
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
