//! A co-simulation FMU as the run's plant.

/// The bench variables a plant FMU reads.
pub const PLANT_INPUTS: [&str; 5] = [
    "torque_req_ice_nm",
    "torque_req_fem_nm",
    "torque_req_rem_nm",
    "brake_torque_nm",
    "grade_pct",
];

/// The bench variables a plant FMU writes.
pub const PLANT_OUTPUTS: [&str; 5] = [
    "accel_mps2",
    "speed_mps",
    "speed_ice_rad_s",
    "speed_fem_rad_s",
    "speed_rem_rad_s",
];

/// A plant FMU.
pub struct FmuPlant;
