//! The transmission and hybrid control unit: every transition completes in the mode and gear
//! asked for, within the machines' limits, and the REM's fill shrinks a shift's dip.

use plant::{Clutch, Mode, Params, Phase, Plant, PlantInput, Request, Tcu, TcuConfig, Topology};

struct Drive {
    plant: Plant,
    tcu: Tcu,
    accel: Vec<f64>,
    speed: Vec<f64>,
    phases: Vec<Phase>,
}

fn drive(mode: Mode, gear: u32, speed_mps: f64, cfg: TcuConfig) -> Drive {
    let p = Params {
        gear,
        tcu: cfg,
        ..Params::default()
    };
    let mut plant = Plant::from_topology(Topology::switchable(&p, mode), 0.001).unwrap();
    plant.set_initial_speed(speed_mps);
    Drive {
        tcu: Tcu::for_plant(&plant).unwrap(),
        plant,
        accel: Vec::new(),
        speed: Vec::new(),
        phases: Vec::new(),
    }
}

impl Drive {
    fn run(&mut self, steps: usize, wheel_nm: f64) {
        for _ in 0..steps {
            let t = self.tcu.step(&mut self.plant, wheel_nm);
            let input = PlantInput {
                torque_request: t,
                ..Default::default()
            };
            self.phases.push(self.tcu.phase());
            self.plant.step(&input);
            let y = self.plant.measure();
            self.accel.push(y.accel_mps2);
            self.speed.push(y.speed_mps);
        }
    }
}

fn peak_to_peak(x: &[f64]) -> f64 {
    let max = x.iter().cloned().fold(f64::MIN, f64::max);
    let min = x.iter().cloned().fold(f64::MAX, f64::min);
    max - min
}

#[test]
fn every_mode_switch_and_a_shift_end_where_they_were_asked_to() {
    let cases: &[(Mode, u32, Request, Mode, usize)] = &[
        (
            Mode::ChargeDepleting,
            2,
            Request::Gear(3),
            Mode::ChargeDepleting,
            3,
        ),
        (Mode::CsParallel, 3, Request::Gear(4), Mode::CsParallel, 4),
        (
            Mode::ChargeDepleting,
            3,
            Request::Mode(Mode::CsParallel),
            Mode::CsParallel,
            3,
        ),
        (
            Mode::CsParallel,
            3,
            Request::Mode(Mode::ChargeDepleting),
            Mode::ChargeDepleting,
            3,
        ),
        (
            Mode::CsParallel,
            3,
            Request::Mode(Mode::CsSeries),
            Mode::CsSeries,
            3,
        ),
        (
            Mode::CsSeries,
            3,
            Request::Mode(Mode::CsParallel),
            Mode::CsParallel,
            3,
        ),
        (
            Mode::ChargeDepleting,
            3,
            Request::Mode(Mode::CsSeries),
            Mode::CsSeries,
            3,
        ),
        (
            Mode::CsSeries,
            3,
            Request::Mode(Mode::ChargeDepleting),
            Mode::ChargeDepleting,
            3,
        ),
        (Mode::CsSeries, 3, Request::Gear(2), Mode::CsSeries, 2),
    ];
    for &(from, gear, req, to, gear_after) in cases {
        let mut d = drive(from, gear, 10.0, TcuConfig::default());
        d.run(1500, 800.0);
        assert!(d.tcu.request(req));
        d.run(3000, 800.0);
        let what = format!("{from} gear {gear} -> {req:?}");
        assert_eq!(d.tcu.phase(), Phase::Idle, "{what}: still in a transition");
        assert_eq!(d.tcu.completed(), 1, "{what}");
        assert_eq!(d.plant.current_mode(), to, "{what}");
        assert_eq!(d.plant.gear(), gear_after, "{what}");
        assert_eq!(d.plant.rejected_inputs(), 0, "{what}");
        let engine = d.plant.ice_running();
        assert_eq!(
            engine,
            to != Mode::ChargeDepleting,
            "{what}: engine running {engine}"
        );
        if to == Mode::CsSeries {
            // The generator set idles under the governor, about 900 rpm.
            let w = d.plant.measure().machine_speed_rad_s[0] * 30.0 / std::f64::consts::PI;
            assert!((w - 900.0).abs() < 60.0, "{what}: engine at {w} rpm");
        }
        // The vehicle drove on: faster at the end, no step in its speed.
        assert!(d.speed.last().unwrap() > &10.0, "{what}");
        for w in d.speed.windows(2) {
            assert!((w[1] - w[0]).abs() < 0.01, "{what}: speed jumps");
        }
        eprintln!(
            "{what}: {} ms in transition, accel p-p {:.3} m/s2",
            d.phases.iter().filter(|p| **p != Phase::Idle).count(),
            peak_to_peak(&d.accel[1500..])
        );
    }
}

#[test]
fn an_engine_start_in_charge_depleting_leaves_the_engine_idling_declutched() {
    let mut d = drive(Mode::ChargeDepleting, 3, 10.0, TcuConfig::default());
    d.run(1500, 600.0);
    assert!(!d.plant.ice_running());
    d.tcu.request(Request::EngineStart);
    d.run(2500, 600.0);
    assert!(d.plant.ice_running());
    assert!(!d.plant.clutch_locked(Clutch::Cl1));
    assert_eq!(d.plant.current_mode(), Mode::ChargeDepleting);
    assert!(d.phases.contains(&Phase::Crank));
    let w = d.plant.measure().machine_speed_rad_s[0] * 30.0 / std::f64::consts::PI;
    assert!((w - 900.0).abs() < 60.0, "idles at {w} rpm");
}

/// With the REM filling the front's share, a 2 -> 3 shift in charge depleting at constant
/// wheel torque dips far less: the target is 3x smaller peak-to-peak acceleration.
#[test]
fn the_rem_fill_makes_a_shift_at_least_three_times_smoother() {
    let mut pp = Vec::new();
    for fill in [false, true] {
        let mut d = drive(
            Mode::ChargeDepleting,
            2,
            8.0,
            TcuConfig {
                rem_fill: fill,
                ..TcuConfig::default()
            },
        );
        d.run(1500, 1000.0);
        d.tcu.request(Request::Gear(3));
        d.run(2000, 1000.0);
        assert_eq!(d.plant.gear(), 3);
        let (first, last) = (
            d.phases.iter().position(|p| *p != Phase::Idle).unwrap(),
            d.phases.iter().rposition(|p| *p != Phase::Idle).unwrap(),
        );
        pp.push(peak_to_peak(&d.accel[first..last + 300]));
    }
    eprintln!(
        "shift accel p-p unfilled {:.3}, filled {:.3} m/s2",
        pp[0], pp[1]
    );
    assert!(pp[0] > 3.0 * pp[1], "{pp:?}");
}
