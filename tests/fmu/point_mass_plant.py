"""A plant someone else wrote: a point-mass vehicle driven by the REM through a fixed gear, as a
PythonFMU (FMI 2.0) with names of its own, so that the bench reaches it through a mapping file:

    pythonfmu build -f tests/fmu/point_mass_plant.py --dest DIR   ->  DIR/PointMassPlant.fmu

    a = (T_rem * ratio / r - F_brake) / m,  v += a * dt  (explicit Euler inside each doStep)

`fail_at_s` (a parameter, default off) makes doStep fail from then on: the bench's handling of a
plant FMU that fails mid-run is tested with it.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class PointMassPlant(Fmi2Slave):
    author = "hev-hil-bench tests"
    description = "Point-mass vehicle, REM drive"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.T_rem = 0.0
        self.T_brake = 0.0
        self.a = 0.0
        self.v = 0.0
        self.w_rem = 0.0
        self.m = 1900.0
        self.r = 0.33
        self.ratio = 7.0
        self.fail_at_s = -1.0
        for name in ("T_rem", "T_brake"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("a", "v", "w_rem"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for name in ("m", "r", "ratio", "fail_at_s"):
            self.register_variable(
                Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
            )

    def do_step(self, current_time, step_size):
        if 0.0 <= self.fail_at_s <= current_time:
            return False
        brake = self.T_brake / self.r if self.v > 0.0 else 0.0
        self.a = (self.T_rem * self.ratio / self.r - brake) / self.m
        self.v += self.a * step_size
        self.w_rem = self.v / self.r * self.ratio
        return True
