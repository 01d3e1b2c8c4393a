//! A counting global allocator shows that the plant's step and measurement allocate nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use plant::{Mode, Params, Plant, PlantInput};

struct Counting;

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

// SAFETY-free: forwarding to the system allocator is the only thing done; counting uses a
// thread-local so other test threads do not disturb the count.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        COUNT.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        COUNT.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    COUNT.with(|c| c.get())
}

#[test]
fn step_and_measure_do_not_allocate() {
    let params = Params::default();
    for mode in Mode::ALL {
        let mut plant = Plant::new(&params, mode, 0.001).unwrap();
        let tip_in = PlantInput {
            torque_request: plant.topology().split_wheel_torque(2000.0),
            brake_torque_nm: 0.0,
            grade_rad: 0.03,
        };
        let tip_out = PlantInput::default();
        let before = allocations();
        let mut acc = 0.0;
        // Tip-in, tip-out and a bad (NaN) input: plain steps and sub-stepped lash crossings.
        for k in 0..4000 {
            let mut u = if k < 2000 { tip_in } else { tip_out };
            if k == 3000 {
                u.torque_request.rem_nm = f64::NAN;
            }
            plant.step(&u);
            acc += plant.measure().accel_mps2;
        }
        let after = allocations();
        assert_eq!(after - before, 0, "{mode}: step allocated");
        assert!(
            plant.substepped_steps() > 0,
            "{mode}: the lash path was not exercised"
        );
        assert_eq!(plant.rejected_inputs(), 1);
        assert!(acc.is_finite());
    }
    // The controller's step too, through its lash-crossing transients.
    for mode in Mode::ALL {
        let mut plant = Plant::new(&params, mode, 0.001).unwrap();
        let mut ctl = controller::Controller::new(
            &params,
            mode,
            &controller::ControllerConfig::default(),
            0.001,
        )
        .unwrap();
        let before = allocations();
        for k in 0..3000u64 {
            let y = plant.measure();
            let o = ctl.step(&controller::ControllerInput {
                k,
                pedal_pct: if (500..2000).contains(&k) { 60.0 } else { 0.0 },
                brake_torque_nm: 0.0,
                accel_mps2: y.accel_mps2,
                speed_mps: y.speed_mps,
                machine_speed_rad_s: y.machine_speed_rad_s,
                wheel_torque_req_nm: None,
                applied: None,
                driveline: None,
            });
            plant.step(&PlantInput {
                torque_request: o.torque,
                ..Default::default()
            });
        }
        assert_eq!(
            allocations() - before,
            0,
            "{mode}: controller step allocated"
        );
    }
    // The counter works: building a plant allocates.
    let before = allocations();
    let _p = Plant::new(&params, Mode::CsSeries, 0.001).unwrap();
    assert!(allocations() > before);
}

/// The switchable plant, the vehicle's control unit and the controller designed per mode and
/// gear, through a shift, an engine start with its lock-up and a mode switch, allocate nothing
/// either.
#[test]
fn transitions_do_not_allocate() {
    use controller::DriveController;
    use plant::{PlantModel, Request, Tcu, Topology};
    let params = Params {
        gear: 2,
        ..Params::default()
    };
    let mut plant =
        Plant::from_topology(Topology::switchable(&params, Mode::ChargeDepleting), 0.001).unwrap();
    plant.set_initial_speed(8.0);
    let mut tcu = Tcu::for_plant(&plant).unwrap();
    let mut ctl = controller::Scheduled::new(
        &params,
        Mode::ChargeDepleting,
        &controller::ControllerConfig::default(),
        0.001,
    )
    .unwrap();
    let mut signals = vec![0.0; ctl.signal_names().len()];
    let before = allocations();
    let mut acc = 0.0;
    for k in 0..6000 {
        match k {
            500 => assert!(tcu.request(Request::Gear(3))),
            2000 => assert!(tcu.request(Request::Mode(Mode::CsParallel))),
            4500 => assert!(tcu.request(Request::Mode(Mode::CsSeries))),
            _ => {}
        }
        let y = plant.measure();
        let cmd = ctl.step(
            &controller::ControllerInput {
                k,
                pedal_pct: 30.0,
                accel_mps2: y.accel_mps2,
                speed_mps: y.speed_mps,
                machine_speed_rad_s: y.machine_speed_rad_s,
                driveline: plant.driveline(),
                ..Default::default()
            },
            &mut signals,
        );
        let t = tcu.step_trimmed(&mut plant, cmd.wheel_torque_req_nm, &cmd.trim);
        plant.step(&PlantInput {
            torque_request: t,
            ..Default::default()
        });
        acc += plant.measure().accel_mps2;
    }
    assert_eq!(allocations() - before, 0, "a transition allocated");
    assert_eq!(tcu.completed(), 3);
    assert!(ctl.switches() >= 3, "{} design switches", ctl.switches());
    assert_eq!(plant.current_mode(), Mode::CsSeries);
    assert_eq!(plant.gear(), 3);
    assert!(acc.is_finite());
}

/// The model-following controller ([`controller::follow`]) steps its copy of the vehicle, the
/// copy's sensor chain and the residual loops: none of it allocates, through a tip-in, a tip-out,
/// a safe-state episode and a gap in the steps (a stall: the copy put where the vehicle is,
/// `Plant::set_loaded`), with noise, typical actuators and the whole chain.
#[test]
fn the_follower_does_not_allocate() {
    let params = Params::default().at_design_point();
    let cfg = controller::ControllerConfig::default();
    assert!(cfg.follow.active(&params));
    for mode in Mode::ALL {
        let mut plant = Plant::new(&params, mode, 0.001).unwrap();
        let mut sensors = plant::sensor::Sensors::new(params.sensors, 0.001).unwrap();
        let mut ctl = controller::follow::Follower::new(&params, mode, &cfg, 0.001).unwrap();
        let before = allocations();
        let mut acc = 0.0;
        for k in 0..3000u64 {
            let y = sensors.measure(&plant.measure());
            // The controller is not asked for steps 1200-1249 (stalled): the plant holds.
            if (1200..1250).contains(&k) {
                plant.step(&PlantInput {
                    torque_request: y.applied,
                    ..Default::default()
                });
                continue;
            }
            let safe = (2500..2600).contains(&k);
            let (torque, _, signals) = ctl.step(&controller::ControllerInput {
                k,
                pedal_pct: if (500..2000).contains(&k) { 60.0 } else { 0.0 },
                accel_mps2: y.accel_mps2,
                speed_mps: y.speed_mps,
                machine_speed_rad_s: y.machine_speed_rad_s,
                applied: safe.then_some(controller::Applied {
                    torque_nm: plant::MachineTorques::default(),
                    by: controller::Fallback::Safe,
                }),
                ..Default::default()
            });
            plant.step(&PlantInput {
                torque_request: if safe {
                    plant::MachineTorques::default()
                } else {
                    torque
                },
                ..Default::default()
            });
            acc += signals[0];
        }
        assert_eq!(allocations() - before, 0, "{mode}: the follower allocated");
        assert_eq!(ctl.resyncs(), 1, "{mode}: the gap was not seen");
        assert!(
            acc.is_finite() && acc != 0.0,
            "{mode}: no correction at all"
        );
    }
}
