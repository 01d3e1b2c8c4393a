//! ns per 1 ms plant step, per mode: `cargo bench -p plant`.
//!
//! `plant_step/MODE` is an ordinary step (lash in contact); `plant_step_lash/MODE` is the worst
//! case, a step in which a lash changes contact and the step is sub-stepped.
use criterion::{Criterion, criterion_group, criterion_main};
use plant::{Mode, Params, Plant, PlantInput};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let params = Params::default();
    for mode in Mode::ALL {
        let mut plant = Plant::new(&params, mode, 0.001).unwrap();
        let drive = PlantInput {
            torque_request: plant.topology().split_wheel_torque(1200.0),
            ..Default::default()
        };
        // Find the state just before the first sub-stepped step of a tip-in from rest.
        let mut before = plant.state().to_vec();
        while plant.substepped_steps() == 0 {
            before = plant.state().to_vec();
            plant.step(&drive);
        }
        let mut lash = plant.clone();
        // Settle onto the drive side of the lash for ordinary steps.
        for _ in 0..2000 {
            plant.step(&drive);
        }
        c.bench_function(&format!("plant_step/{mode}"), |b| {
            b.iter(|| {
                plant.step(black_box(&drive));
                black_box(plant.measure())
            })
        });
        c.bench_function(&format!("plant_step_lash/{mode}"), |b| {
            b.iter(|| {
                lash.set_state(black_box(&before));
                lash.step(black_box(&drive));
                black_box(lash.measure())
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
