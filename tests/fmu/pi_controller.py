"""A PI controller on acceleration, as a third-party tool (PythonFMU) exports it: an FMI 2.0
co-simulation FMU with the bench's variable names, so it needs no mapping file.

    pythonfmu build -f tests/fmu/pi_controller.py --dest DIR   ->  DIR/PiController.fmu

The pedal maps linearly to a desired acceleration (pedal_pct / 100 * accel_max_mps2); the PI
acts on the acceleration error and commands a wheel-torque request, which the bench splits over
the machines as for the uncontrolled vehicle (on a run with mode or gear requests, the vehicle's
control unit splits it). It reads the driveline's state (`driveline_mode`, `driveline_gear`) and
echoes it as `driveline_seen` = 10 mode + gear, so a test sees what the bench told it. `fail_at_s` (a parameter, default off) makes
doStep fail from that time on, `nan_at_s` makes its torque output NaN from then, `slow_at_s` makes each doStep take
3 ms (an overrun of the 1 ms period) from then: the bench's
handling of a misbehaving FMU is tested with a real third-party FMU.
"""

import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class PiController(Fmi2Slave):
    author = "hev-hil-bench tests"
    description = "PI on acceleration, wheel-torque output"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.accel_mps2 = 0.0
        self.pedal_pct = 0.0
        self.speed_mps = 0.0
        self.wheel_torque_req_nm = 0.0
        self.accel_desired_mps2 = 0.0
        self.u_i_nm = 0.0
        self.driveline_mode = 0.0
        self.driveline_gear = 0.0
        self.driveline_seen = 0.0
        self.kp_nm_per_mps2 = 600.0
        self.ki_nm_per_m = 6000.0
        self.accel_max_mps2 = 3.0
        self.fail_at_s = -1.0
        self.nan_at_s = -1.0
        self.slow_at_s = -1.0
        for name in ("accel_mps2", "pedal_pct", "speed_mps", "driveline_mode", "driveline_gear"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("wheel_torque_req_nm", "accel_desired_mps2", "u_i_nm", "driveline_seen"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for name in ("kp_nm_per_mps2", "ki_nm_per_m", "accel_max_mps2", "fail_at_s", "nan_at_s", "slow_at_s"):
            self.register_variable(
                Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
            )

    def do_step(self, current_time, step_size):
        if 0.0 <= self.fail_at_s <= current_time:
            return False
        if 0.0 <= self.slow_at_s <= current_time:
            time.sleep(0.003)  # overruns the 1 ms period
        self.driveline_seen = 10.0 * self.driveline_mode + self.driveline_gear
        self.accel_desired_mps2 = self.pedal_pct / 100.0 * self.accel_max_mps2
        e = self.accel_desired_mps2 - self.accel_mps2
        self.u_i_nm += self.ki_nm_per_m * e * step_size
        self.wheel_torque_req_nm = self.kp_nm_per_mps2 * e + self.u_i_nm
        if 0.0 <= self.nan_at_s <= current_time:
            self.wheel_torque_req_nm = float("nan")
        return True
