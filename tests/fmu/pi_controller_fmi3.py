"""The PI controller of pi_controller.py as an FMI 3.0 co-simulation FMU, exported by a second
third-party tool (pythonfmu3), with units on its variables and a machine torque output:

    pythonfmu3 build -f tests/fmu/pi_controller_fmi3.py --dest DIR   ->  DIR/PiControllerFmi3.fmu

It commands the REM directly (torque_req_rem_nm, through the REM's gear ratio, cs-series), so the
bench checks its units (m/s2, %, N.m against its own) and drives the machine outputs of an FMI 3.0
controller.
"""

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64
from pythonfmu3.unit import Unit


class PiControllerFmi3(Fmi3Slave):
    author = "hev-hil-bench tests"
    description = "PI on acceleration, REM torque output"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.register_units([
            Unit("m/s2", m=1, s=-2),
            Unit("%", factor=0.01),
            Unit("N.m", kg=1, m=2, s=-2),
        ])
        self.time = 0.0
        self.accel_mps2 = 0.0
        self.pedal_pct = 0.0
        self.torque_req_rem_nm = 0.0
        self.u_i_nm = 0.0
        self.kp_nm_per_mps2 = 600.0
        self.ki_nm_per_m = 6000.0
        self.accel_max_mps2 = 3.0
        self.rem_ratio = 7.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("accel_mps2", causality=Fmi3Causality.input, start=0.0, unit="m/s2"))
        self.register_variable(Float64("pedal_pct", causality=Fmi3Causality.input, start=0.0, unit="%"))
        self.register_variable(Float64("torque_req_rem_nm", causality=Fmi3Causality.output, unit="N.m"))
        self.register_variable(Float64("u_i_nm", causality=Fmi3Causality.output, unit="N.m"))
        for name in ("kp_nm_per_mps2", "ki_nm_per_m", "accel_max_mps2", "rem_ratio"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.tunable))

    def do_step(self, current_time, step_size):
        e = self.pedal_pct / 100.0 * self.accel_max_mps2 - self.accel_mps2
        self.u_i_nm += self.ki_nm_per_m * e * step_size
        self.torque_req_rem_nm = (self.kp_nm_per_mps2 * e + self.u_i_nm) / self.rem_ratio
        return True
