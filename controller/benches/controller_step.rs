//! ns per controller step, per mode: `cargo bench -p controller`.
use controller::{
    Controller, ControllerConfig, ControllerInput, DriveController, PaperController, Scheduled,
};
use criterion::{Criterion, criterion_group, criterion_main};
use plant::{Driveline, Mode, Params};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let params = Params::default();
    // With the typical actuators and a filtered, late accelerometer: the observer's copies of
    // them step too (`dob.actuator_model`, `dob.sensor_model`).
    let mut real = params.with_typical_actuators();
    real.sensors.accel_filter_time_constant_s = 0.001;
    real.sensors.accel_delay_samples = 1;
    for (p, suffix) in [(&params, ""), (&real, "-real")] {
        bench_modes(c, p, suffix);
    }
    scheduled(c, &params);
    // With noise the default controller follows its copy of the vehicle (`crate::follow`): the
    // copy's plant step and sensor chain, the designed controller on it, the residual loops.
    following(c, &params.at_design_point());
}

fn following(c: &mut Criterion, params: &Params) {
    for mode in Mode::ALL {
        let mut ctl =
            PaperController::new(params, mode, &ControllerConfig::default(), 0.001).unwrap();
        assert_eq!(ctl.signal_names().len(), 11);
        let mut signals = [0.0; 11];
        let mut k = 0u64;
        c.bench_function(&format!("controller_step/{mode}-follow"), |b| {
            b.iter(|| {
                k += 1;
                // The copy drives on with the pedal held: start it again now and then, so
                // that the bench stays on a tip-in's speeds.
                if k.is_multiple_of(5000) {
                    ctl.reset();
                }
                let input = ControllerInput {
                    k,
                    pedal_pct: 40.0,
                    accel_mps2: 1.9,
                    speed_mps: 5.0,
                    machine_speed_rad_s: [200.0, 280.0, 110.0],
                    ..Default::default()
                };
                black_box(ctl.step(black_box(&input), &mut signals))
            })
        });
    }
}

fn bench_modes(c: &mut Criterion, params: &Params, suffix: &str) {
    for mode in Mode::ALL {
        let mut ctl = Controller::new(params, mode, &ControllerConfig::default(), 0.001).unwrap();
        let mut k = 0u64;
        c.bench_function(&format!("controller_step/{mode}{suffix}"), |b| {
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
                    driveline: None,
                })))
            })
        });
    }
}

fn scheduled(c: &mut Criterion, params: &Params) {
    // The controller for a switchable driveline: every design (cs-series, cd and cs-parallel
    // per gear) steps each step, one commands.
    let mut ctl = Scheduled::new(
        params,
        Mode::ChargeDepleting,
        &ControllerConfig::default(),
        0.001,
    )
    .unwrap();
    let mut signals = vec![0.0; ctl.signal_names().len()];
    let mut k = 0u64;
    c.bench_function("controller_step/scheduled", |b| {
        b.iter(|| {
            k += 1;
            let input = ControllerInput {
                k,
                pedal_pct: 40.0,
                accel_mps2: 1.9,
                speed_mps: 5.0,
                machine_speed_rad_s: [200.0, 280.0, 110.0],
                driveline: Some(Driveline {
                    mode: Mode::ChargeDepleting,
                    gear: 3,
                }),
                ..Default::default()
            };
            black_box(ctl.step(black_box(&input), &mut signals))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
