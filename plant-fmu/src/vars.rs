//! The exported plant's variables: value references, names and units, shared by the binary
//! (which serves them) and by `bench-server export-fmu` (which describes them), so the two
//! cannot disagree.

/// `time` (FMI 3.0's independent variable).
pub const VR_TIME: u32 = 0;

/// Inputs, value references 1-5, held over each communication step.
pub const INPUTS: [(&str, u32, &str, &str); 5] = [
    (
        "torque_req_ice_nm",
        1,
        "N.m",
        "ICE torque request (clamped to its limit at its speed)",
    ),
    ("torque_req_fem_nm", 2, "N.m", "FEM torque request"),
    ("torque_req_rem_nm", 3, "N.m", "REM torque request"),
    (
        "brake_torque_nm",
        4,
        "N.m",
        "Service brake torque at the wheels (>= 0)",
    ),
    ("grade_pct", 5, "%", "Road grade (positive uphill)"),
];

/// Outputs, value references 10-19: the plant's measurement at the communication point.
pub const OUTPUTS: [(&str, u32, &str, &str); 10] = [
    (
        "accel_mps2",
        10,
        "m/s2",
        "Longitudinal vehicle acceleration",
    ),
    ("speed_mps", 11, "m/s", "Vehicle speed"),
    (
        "speed_ice_rad_s",
        12,
        "rad/s",
        "ICE speed (0 when not connected)",
    ),
    ("speed_fem_rad_s", 13, "rad/s", "FEM speed"),
    ("speed_rem_rad_s", 14, "rad/s", "REM speed"),
    (
        "torque_ice_nm",
        15,
        "N.m",
        "ICE torque applied over the last step (after limits)",
    ),
    (
        "torque_fem_nm",
        16,
        "N.m",
        "FEM torque applied over the last step",
    ),
    (
        "torque_rem_nm",
        17,
        "N.m",
        "REM torque applied over the last step",
    ),
    ("wheel_speed_front_rad_s", 18, "rad/s", "Front wheel speed"),
    ("wheel_speed_rear_rad_s", 19, "rad/s", "Rear wheel speed"),
];

/// The vehicle's speed at t = 0 (every node rolling with it, shafts untwisted), m/s.
pub const VR_INITIAL_SPEED: u32 = 100;
/// Its name.
pub const INITIAL_SPEED: &str = "initial_speed_mps";

/// The parameter file's numbers, value references from here in [`parameter_leaves`] order.
pub const VR_PARAMS0: u32 = 1000;

/// The bench's fixed step, s: the transitions are precomputed for it; a communication step is
/// a whole number of them.
pub const DT_S: f64 = 0.001;

/// The resource holding the parameter file.
pub const PARAMS_RESOURCE: &str = "params.toml";
/// The resource holding the mode (`cs-series`, `cd`, `cs-parallel`).
pub const MODE_RESOURCE: &str = "mode";
/// The resource holding the instantiation token (GUID) the description was written with.
pub const TOKEN_RESOURCE: &str = "token";

/// The model identifier (binary name without extension).
pub const MODEL_IDENTIFIER: &str = "hev_plant";

/// One number of the parameter file: its dotted name (arrays 1-based, `ice.map_max_torque_nm[2]`,
/// the FMI structured naming convention) and value.
#[derive(Debug, Clone, PartialEq)]
pub struct Leaf {
    /// Structured name.
    pub name: String,
    /// Value.
    pub value: f64,
    /// Where it sits: table keys, then an array index.
    path: Vec<String>,
    index: Option<usize>,
    integer: bool,
}

/// Every number of a parameter file, in document order (keys sorted by TOML's table order).
pub fn parameter_leaves(t: &toml::Table) -> Vec<Leaf> {
    let mut out = Vec::new();
    walk(t, &mut Vec::new(), &mut out);
    out
}

fn walk(t: &toml::Table, path: &mut Vec<String>, out: &mut Vec<Leaf>) {
    for (k, v) in t {
        path.push(k.clone());
        let name = path.join(".");
        match v {
            toml::Value::Float(x) => out.push(Leaf {
                name,
                value: *x,
                path: path.clone(),
                index: None,
                integer: false,
            }),
            toml::Value::Integer(i) => out.push(Leaf {
                name,
                value: *i as f64,
                path: path.clone(),
                index: None,
                integer: true,
            }),
            toml::Value::Array(a) => {
                for (i, e) in a.iter().enumerate() {
                    let (value, integer) = match e {
                        toml::Value::Float(x) => (*x, false),
                        toml::Value::Integer(n) => (*n as f64, true),
                        _ => continue,
                    };
                    out.push(Leaf {
                        name: format!("{name}[{}]", i + 1),
                        value,
                        path: path.clone(),
                        index: Some(i),
                        integer,
                    });
                }
            }
            toml::Value::Table(sub) => walk(sub, path, out),
            _ => {}
        }
        path.pop();
    }
}

/// The parameter file with `leaf` set to `value` (an integer stays one when the value is whole).
pub fn set_leaf(t: &mut toml::Table, leaf: &Leaf, value: f64) {
    let new = if leaf.integer && value.fract() == 0.0 && value.abs() < 9.0e15 {
        toml::Value::Integer(value as i64)
    } else {
        toml::Value::Float(value)
    };
    let (last, parents) = leaf.path.split_last().expect("a leaf has a key");
    let mut cur = t;
    for p in parents {
        match cur.get_mut(p) {
            Some(toml::Value::Table(sub)) => cur = sub,
            _ => return,
        }
    }
    match (leaf.index, cur.get_mut(last)) {
        (None, Some(v)) => *v = new,
        (Some(i), Some(toml::Value::Array(a))) if i < a.len() => a[i] = new,
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leaves_round_trip_through_the_file() {
        let mut t: toml::Table = plant::params::DEFAULT_PARAMS_TOML.parse().unwrap();
        let leaves = parameter_leaves(&t);
        assert!(
            leaves.iter().any(|l| l.name == "vehicle.mass_kg"),
            "{leaves:?}"
        );
        assert!(leaves.iter().any(|l| l.name == "ice.map_max_torque_nm[1]"));
        let mass = leaves.iter().find(|l| l.name == "vehicle.mass_kg").unwrap();
        set_leaf(&mut t, mass, 2100.5);
        let p = plant::Params::from_toml_str(&toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(p.mass_kg, 2100.5);
        // Unchanged leaves give the same vehicle, bit for bit.
        let t0: toml::Table = plant::params::DEFAULT_PARAMS_TOML.parse().unwrap();
        let p0 = plant::Params::from_toml_str(&toml::to_string(&t0).unwrap()).unwrap();
        assert_eq!(format!("{p0:?}"), format!("{:?}", plant::Params::default()));
    }
}
