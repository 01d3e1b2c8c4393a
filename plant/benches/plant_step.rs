//! ns per 1 ms plant step, per mode: `cargo bench -p plant`.
//!
//! `plant_step/MODE` is an ordinary step (lash in contact); `plant_step_lash/MODE` is the worst
//! case, a step in which a lash changes contact and the step is sub-stepped.
//! `switchable/...`: the plant with clutches and gears (a run with transitions) and its control
//! unit: an ordinary step with both clutches locked (beside `plant_step/cs-parallel`), a step
//! with Cl1 slipping while the engine is cranked, and the control unit's step.
use criterion::{Criterion, criterion_group, criterion_main};
use plant::{Clutch, Mode, Params, Plant, PlantInput, Tcu, Topology};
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

fn switchable(c: &mut Criterion) {
    let params = Params {
        gear: 3,
        ..Params::default()
    };
    let mut plant =
        Plant::from_topology(Topology::switchable(&params, Mode::CsParallel), 0.001).unwrap();
    plant.set_initial_speed(10.0);
    let drive = PlantInput {
        torque_request: plant.topology().split_wheel_torque(1200.0),
        ..Default::default()
    };
    for _ in 0..2000 {
        plant.step(&drive);
    }
    c.bench_function("switchable/locked_step", |b| {
        b.iter(|| {
            plant.step(black_box(&drive));
            black_box(plant.measure())
        })
    });
    let mut crank =
        Plant::from_topology(Topology::switchable(&params, Mode::ChargeDepleting), 0.001).unwrap();
    crank.set_initial_speed(10.0);
    let cd = PlantInput {
        torque_request: crank.topology().split_wheel_torque(600.0),
        ..Default::default()
    };
    for _ in 0..2000 {
        crank.step(&cd);
    }
    crank.set_clutch_capacity(Clutch::Cl1, 45.0);
    crank.step(&cd);
    let slipping = crank.state().to_vec();
    c.bench_function("switchable/cl1_slipping_step", |b| {
        b.iter(|| {
            crank.set_state(black_box(&slipping));
            crank.step(black_box(&cd));
            black_box(crank.measure())
        })
    });
    let mut tcu = Tcu::for_plant(&plant).unwrap();
    c.bench_function("switchable/tcu_step", |b| {
        b.iter(|| black_box(tcu.step(&mut plant, black_box(1200.0))))
    });
}

criterion_group!(benches, bench, switchable);
criterion_main!(benches);
