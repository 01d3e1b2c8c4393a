//! The disturbance observer takes as applied what the plant's actuators apply (issue 14 item 3).

use controller::{Applied, Controller, ControllerConfig, ControllerInput, Fallback};
use plant::{MachineTorques, Mode, Params, Plant, PlantInput, Source};

/// With real actuators (machine lag and rate limit, the engine's delay, manifold and spark
/// path) the torque the controller's DOB takes as applied at each step is the torque the
/// plant's actuators applied over it, to rounding, also across steps where the plant held the
/// last command instead of the one sent: the observer compares the measured
/// acceleration with the torque that caused it, not with the request. (Active damping off: its
/// share is the plant's by design and not in the DOB's torque.)
#[test]
fn the_observer_takes_as_applied_what_the_actuators_applied() {
    let params = Params::default().with_typical_actuators();
    let mut cfg = ControllerConfig::default();
    cfg.damping.enabled = false;
    for mode in [Mode::CsSeries, Mode::ChargeDepleting, Mode::CsParallel] {
        let mut ctl = Controller::new(&params, mode, &cfg, 0.001).unwrap();
        let mut plant = Plant::new(&params, mode, 0.001).unwrap();
        let ratio = *plant.topology().wheel_ratios();
        let connected = |s| plant.topology().connected(s);
        let conn: Vec<Source> = Source::ALL.into_iter().filter(|&s| connected(s)).collect();
        let mut worst: f64 = 0.0;
        let mut lagged = false;
        // Every 37th step the plant holds the last command instead of the one sent (a late
        // command) and says so at the next step, as the runtime does.
        let mut held: Option<MachineTorques> = None;
        let mut last = MachineTorques::default();
        for k in 0..1500u64 {
            let s = plant.measure();
            // (Right after a hold the controller has not heard of it yet: it does in this
            // step, and every step after it must agree again.)
            if k > 0 && held.is_none() {
                let applied = s.applied.per_source();
                let truth: f64 = conn.iter().map(|&src| applied[src] * ratio[src]).sum();
                worst = worst.max((ctl.applied_wheel_nm() - truth).abs());
            }
            let out = ctl.step(&ControllerInput {
                k,
                pedal_pct: if k >= 100 { 40.0 } else { 0.0 },
                accel_mps2: s.accel_mps2,
                speed_mps: s.speed_mps,
                machine_speed_rad_s: s.machine_speed_rad_s,
                applied: held.take().map(|torque_nm| Applied {
                    torque_nm,
                    by: Fallback::Held,
                }),
                ..Default::default()
            });
            // The request is not what acts: the lag is there to be modelled.
            if k > 100 && (out.u_applied_nm - ctl.applied_wheel_nm()).abs() > 1.0 {
                lagged = true;
            }
            let request = if k % 37 == 20 {
                held = Some(last);
                last
            } else {
                out.torque
            };
            plant.step(&PlantInput {
                torque_request: request,
                ..Default::default()
            });
            last = request;
        }
        assert!(
            lagged,
            "{mode}: the requests and the applied torque never differed"
        );
        assert!(
            worst < 1e-6,
            "{mode}: DOB's applied torque off by {worst} Nm"
        );
    }
}
