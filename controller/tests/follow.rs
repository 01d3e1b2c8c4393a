//! Model following ([`controller::follow`]): the designed controller on the controller's copy of
//! the vehicle, the vehicle made to follow it by loops on the residual (issue 14 item 3).

use controller::follow::FollowWhen;
use controller::{
    Applied, ControllerConfig, ControllerInput, DriveCommand, DriveController, Fallback,
    PaperController,
};
use plant::sensor::Sensors;
use plant::{MachineTorques, Mode, Params, Plant, PlantInput};

fn cfg(when: FollowWhen) -> ControllerConfig {
    let mut c = ControllerConfig::default();
    c.follow.when = when;
    c
}

/// The typical actuators and the design point's sensor chain, with `noise` m/s^2 RMS.
fn vehicle(noise: f64) -> Params {
    let mut p = Params::default().at_design_point();
    p.sensors.accel_noise_rms_mps2 = noise;
    p.sensors.seed = 5;
    p
}

/// A closed loop of `steps` (pedal 40 % from step 100) of the plant `truth` measured through its
/// chain and the controller designed for `design`; `fault(k, command)` is what the plant applies
/// at step k and what it reports of it (None: nothing). Returns per step the command and the
/// signals.
fn closed_loop(
    design: &Params,
    truth: &Params,
    mode: Mode,
    cfg: &ControllerConfig,
    steps: u64,
    grade_rad: f64,
    fault: impl Fn(u64, MachineTorques) -> (MachineTorques, Option<Fallback>),
) -> Vec<(DriveCommand, Vec<f64>, f64)> {
    let mut c = PaperController::new(design, mode, cfg, 0.001).unwrap();
    let mut plant = Plant::new(truth, mode, 0.001).unwrap();
    let mut sensors = Sensors::new(truth.sensors, 0.001).unwrap();
    let mut signals = vec![0.0; c.signal_names().len()];
    let mut out = Vec::new();
    let mut applied = None;
    for k in 0..steps {
        let y = plant.measure();
        let m = sensors.measure(&y);
        let cmd = c.step(
            &ControllerInput {
                k,
                pedal_pct: if k >= 100 { 40.0 } else { 0.0 },
                accel_mps2: m.accel_mps2,
                speed_mps: m.speed_mps,
                machine_speed_rad_s: m.machine_speed_rad_s,
                applied: applied.take(),
                ..Default::default()
            },
            &mut signals,
        );
        let (request, by) = fault(k, cmd.torque);
        applied = by.map(|by| Applied {
            torque_nm: request,
            by,
        });
        plant.step(&PlantInput {
            torque_request: request,
            grade_rad,
            ..Default::default()
        });
        out.push((cmd, signals.clone(), y.accel_mps2));
    }
    out
}

/// On the vehicle it was designed for, without noise, the copy and the vehicle measure alike,
/// the residual is zero and the follower commands exactly what the designed controller does:
/// bit for bit, every mode, typical actuators and the whole sensor chain (filter, delay,
/// encoders, held wheel speeds).
#[test]
fn on_its_own_vehicle_the_follower_is_the_designed_controller_bit_for_bit() {
    let p = vehicle(0.0);
    for mode in Mode::ALL {
        let on = closed_loop(&p, &p, mode, &cfg(FollowWhen::On), 2000, 0.0, |_, t| {
            (t, None)
        });
        let off = closed_loop(&p, &p, mode, &cfg(FollowWhen::Off), 2000, 0.0, |_, t| {
            (t, None)
        });
        assert_eq!(
            on[0].1.len(),
            off[0].1.len() + 3,
            "{mode}: the follower's signals"
        );
        let mut moved = false;
        for (k, (a, b)) in on.iter().zip(&off).enumerate() {
            for (x, y) in a.0.torque.to_array().iter().zip(b.0.torque.to_array()) {
                assert_eq!(x.to_bits(), y.to_bits(), "{mode} k {k}: {x} vs {y}");
            }
            // u_follow_nm and the residual: zero.
            assert_eq!(a.1[8], 0.0, "{mode} k {k}");
            assert_eq!(a.1[10], 0.0, "{mode} k {k}");
            moved |= a.2 > 0.5;
        }
        assert!(moved, "{mode}: the vehicle never accelerated");
    }
}

/// The follower corrects what its copy does not know: on a vehicle 10 % heavier with a 1 %
/// grade the residual observer takes the acceleration back to the copy's once the fast
/// observer has faded in after the tip (`tip_release_s` = 1.5): within 0.05 m/s^2 from 1.8 s
/// after the tip-in; with no trim through the tip (`tip_trim_hz` = 0) within a second
/// (without the observer, the vehicle would settle about 0.3 m/s^2 short).
#[test]
fn the_follower_takes_the_vehicle_to_its_copy() {
    let design = vehicle(0.03);
    let mut heavy = design.clone();
    heavy.mass_kg *= 1.1;
    let mut no_trim = cfg(FollowWhen::On);
    no_trim.follow.tip_trim_hz = 0.0;
    for (cfg, from) in [(cfg(FollowWhen::On), 1900), (no_trim, 1100)] {
        for mode in Mode::ALL {
            follows_its_copy(&design, &heavy, mode, &cfg, from);
        }
    }
}

/// On `heavy` (a grade of 0.01 rad), the controller designed for `design`: the vehicle within
/// 0.05 m/s^2 of its copy from step `from` on, and the correction's mean above 50 Nm.
fn follows_its_copy(
    design: &Params,
    heavy: &Params,
    mode: Mode,
    cfg: &ControllerConfig,
    from: usize,
) {
    let run = closed_loop(design, heavy, mode, cfg, 3000, 0.01, |_, t| (t, None));
    let tail = &run[from..];
    // signals[9]: the copy's true acceleration; signals[8]: the correction, Nm.
    let err = tail
        .iter()
        .map(|(_, s, a)| (a - s[9]).abs())
        .fold(0.0f64, f64::max);
    let follow = tail.iter().map(|(_, s, _)| s[8]).sum::<f64>() / tail.len() as f64;
    assert!(
        err < 0.05,
        "{mode}: the vehicle is {err} m/s^2 off its copy from step {from}"
    );
    assert!(
        follow > 50.0,
        "{mode}: the correction is only {follow} Nm on average"
    );
}

/// While the vehicle stands held by static friction the residual observer has no loop to close
/// and stays at zero (it would integrate the accelerometer's noise into a torque the tip-in
/// then starts with); once the vehicle moves it acts.
#[test]
fn standing_still_the_residual_observer_does_not_integrate_the_noise() {
    let p = vehicle(0.05);
    for mode in Mode::ALL {
        let run = closed_loop(&p, &p, mode, &cfg(FollowWhen::On), 400, 0.0, |_, t| {
            (t, None)
        });
        for (k, (_, s, _)) in run.iter().take(100).enumerate() {
            assert_eq!(s[8], 0.0, "{mode} k {k}: u_follow_nm {} at rest", s[8]);
        }
        assert!(
            run[150..].iter().any(|(_, s, _)| s[8].abs() > 0.1),
            "{mode}: the observer never acted"
        );
    }
}

/// Through the safe state (the plant applied zero for 200 steps, and said so) the copy gets what
/// the vehicle got and stays with it, and the vehicle is back on its reference within 0.4 s of
/// the end, the copy beside it.
#[test]
fn through_the_safe_state_the_copy_stays_with_the_vehicle() {
    let p = vehicle(0.03);
    for mode in Mode::ALL {
        let run = closed_loop(
            &p,
            &p,
            mode,
            &cfg(FollowWhen::On),
            3000,
            0.0,
            |k, t| match (1000..1200).contains(&k) {
                true => (MachineTorques::default(), Some(Fallback::Safe)),
                false => (t, None),
            },
        );
        for (k, (cmd, s, a)) in run.iter().enumerate().skip(1000) {
            assert!(
                cmd.torque.to_array().iter().all(|t| t.is_finite()),
                "{mode} k {k}"
            );
            // signals[9]: the copy's true acceleration.
            assert!(
                (a - s[9]).abs() < 0.15,
                "{mode} k {k}: vehicle {a}, copy {}",
                s[9]
            );
        }
        for (k, (_, s, a)) in run.iter().enumerate().skip(1600) {
            // signals[1]: the shaped reference.
            assert!(
                (a - s[1]).abs() < 0.1,
                "{mode} k {k}: {a} vs reference {}",
                s[1]
            );
        }
    }
}

/// A machine derated (the REM's request cut to 75 Nm for 0.2 s from 1.5 s, in cs-series) is
/// what the vehicle could not follow its copy through: reported (`Fallback::Derated`, the
/// torques applied), the copy gets them and the vehicle is within 0.01 m/s^2 of it from 0.3 s
/// after the end (0.0014), even with a slow trim as the residual observer (0.1 Hz, the angle
/// forgetting at 0.5 Hz); unreported, the trim leaves it 0.1 off (the copy accelerated on and
/// the trim takes seconds to follow; the 8 Hz observer would: README "Model following").
#[test]
fn a_reported_derating_leaves_the_copy_with_the_vehicle() {
    let p = vehicle(0.03);
    let mut trim = cfg(FollowWhen::On);
    trim.follow.q_cutoff_hz_by_mode.cs_series = Some(0.1);
    trim.follow.twist_forget_hz = 0.5;
    let gap_after = |report: bool| {
        let run = closed_loop(&p, &p, Mode::CsSeries, &trim, 2500, 0.0, |k, t| {
            if !(1500..1700).contains(&k) || t.rem_nm <= 75.0 {
                return (t, None);
            }
            let cut = MachineTorques { rem_nm: 75.0, ..t };
            (cut, report.then_some(Fallback::Derated))
        });
        // signals[9]: the copy's true acceleration.
        run[2000..]
            .iter()
            .map(|(_, s, a)| (a - s[9]).abs())
            .fold(0.0f64, f64::max)
    };
    let (reported, silent) = (gap_after(true), gap_after(false));
    assert!(reported < 0.01, "reported: {reported} m/s^2 off the copy");
    assert!(
        silent > 0.05,
        "unreported: only {silent} m/s^2 off the copy"
    );
}

/// What a tip-in's rise holds (`tip_rise_fraction`) is the fast observer's trend
/// (`tip_hold_trend_hz`), not its last sample: on its own vehicle, where the only residual is
/// the accelerometer's noise and the right correction is none, the torque held through the tip
/// is that noise's. Over eight noise seeds the correction's mean in the 0.3 s after the rise
/// (its hold, the slow trim and the damping) spreads at least twice as wide with the last
/// sample held as with the trend, and the vehicle's acceleration with it.
#[test]
fn what_the_rise_holds_is_the_observers_trend_not_one_noisy_sample() {
    for bad in [-1.0, 500.0, f64::NAN] {
        let mut c = cfg(FollowWhen::On);
        c.follow.tip_hold_trend_hz = bad;
        let e = PaperController::new(&vehicle(0.03), Mode::ChargeDepleting, &c, 0.001)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("follow.tip_hold_trend_hz"), "{bad}: {e}");
    }
    for mode in [Mode::ChargeDepleting, Mode::CsSeries] {
        let spread = |trend_hz: f64| {
            let mut c = cfg(FollowWhen::On);
            c.follow.tip_hold_trend_hz = trend_hz;
            let (mut u, mut a) = (Vec::new(), Vec::new());
            for seed in 1..=8 {
                let mut p = vehicle(0.03);
                p.sensors.seed = seed;
                let run = closed_loop(&p, &p, mode, &c, 500, 0.0, |_, t| (t, None));
                let tail = &run[200..500];
                let n = tail.len() as f64;
                // signals[8]: the correction, Nm; signals[9]: the copy's true acceleration.
                u.push(tail.iter().map(|(_, s, _)| s[8]).sum::<f64>() / n);
                a.push(tail.iter().map(|(_, s, a)| a - s[9]).sum::<f64>() / n);
            }
            let sd = |v: &[f64]| {
                let m = v.iter().sum::<f64>() / v.len() as f64;
                (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
            };
            (sd(&u), sd(&a))
        };
        let (u_sample, a_sample) = spread(0.0);
        let (u_trend, a_trend) = spread(20.0);
        eprintln!(
            "{mode}: held sample {u_sample:.2} Nm {a_sample:.4} m/s^2, trend {u_trend:.2} Nm {a_trend:.4} m/s^2"
        );
        assert!(
            u_trend < 0.5 * u_sample && a_trend < 0.5 * a_sample,
            "{mode}: over the seeds the held correction spreads {u_trend} Nm with the trend, \
             {u_sample} Nm with the sample ({a_trend} / {a_sample} m/s^2 at the vehicle)"
        );
    }
}
