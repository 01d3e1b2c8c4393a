#!/usr/bin/env python3
"""Event-located reference of the switchable driveline: clutches with stick and slip, AMT gears.

Independent of the Rust code: it rebuilds the equations of `reference.py` (same nodes, springs,
lash rule and road loads, read from the topology JSON) and adds the two friction clutches of
`Topology::switchable` as the bench documents them:

- a clutch sits in series with a spring (Cl1: the clutch shaft; Cl2: the front half-shaft, whose
  ratio is the engaged gear's) with a massless disc: slipping, the spring passes the friction
  torque `capacity * sign(slip) * ratio` (b side); locked, the spring acts with its twist counted
  from where the clutch locked, preloaded with the friction torque it passed;
- lock-up when the slip speed passes through zero with a capacity > 0 (event), break-loose when a
  locked spring's torque exceeds the capacity (event); at the start of each 1 ms step the new
  capacity and gear apply (a locked clutch that the new capacity cannot hold breaks loose; a gear
  changes only while Cl2 does not lock).

Integrated with scipy's Radau at rtol 1e-10, atol 1e-12, with event location at every lash and
clutch switch, restarting at each event and at each 1 ms step. The held inputs per step (the
torques the plant applied, brake, grade, both capacities, gear) come from a CSV; the initial state
from the case JSON.

usage: clutch.py CASE.json INPUTS.csv OUT.csv
"""

import json
import math
import os
import sys

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reference import NUDGE_S, Model  # noqa: E402


class ClutchModel(Model):
    def __init__(self, topo, locked, dirs):
        super().__init__(topo)
        sw = topo["switching"]
        for i, s in enumerate(self.springs):
            s["_i"] = i
        self.cl_spring = list(sw["clutch_spring"])
        self.gear_ratios = list(sw["gear_ratios"])
        self.locked = list(locked)
        self.cdir = [float(d) for d in dirs]
        self.cap = [0.0, 0.0]
        self.offset = [0.0] * len(self.springs)
        self.locks = [0, 0]

    def clutch_of(self, s):
        i = s["_i"]
        return self.cl_spring.index(i) if i in self.cl_spring else None

    def twist(self, y, s):
        return y[s["a"]] / s["ratio"] - y[s["b"]] - self.offset[s["_i"]]

    def slip(self, y, j):
        s = self.springs[self.cl_spring[j]]
        return y[self.n + s["a"]] / s["ratio"] - y[self.n + s["b"]]

    def friction(self, j):
        s = self.springs[self.cl_spring[j]]
        return self.cap[j] * self.cdir[j] * s["ratio"]

    def spring_torque(self, y, s):
        j = self.clutch_of(s)
        if j is not None and not self.locked[j]:
            return self.friction(j)
        return super().spring_torque(y, s)

    def active_lash(self):
        out = []
        for s in self.lash:
            j = self.clutch_of(s)
            if j is None or self.locked[j]:
                out.append(s)
        return out

    def events(self):
        evs = super().events()
        for j in range(2):
            if self.locked[j]:
                def ev(t, y, u, j=j):
                    s = self.springs[self.cl_spring[j]]
                    return abs(super(ClutchModel, self).spring_torque(y, s)) - self.cap[j] * s["ratio"]
                ev.direction = 1.0
            elif self.cap[j] > 0.0 and self.cdir[j] != 0.0:
                def ev(t, y, u, j=j):
                    return self.slip(y, j)
                ev.direction = -self.cdir[j]
            else:
                continue
            ev.terminal = True
            ev.clutch = j
            evs.append(ev)
        return evs

    def lock(self, y, j):
        s = self.springs[self.cl_spring[j]]
        t = self.friction(j)
        rate = self.slip(y, j)
        raw = y[s["a"]] / s["ratio"] - y[s["b"]]
        self.offset[s["_i"]] = raw - (t - s["damping_nm_s_per_rad"] * rate) / s["stiffness_nm_per_rad"] \
            - s["backlash_half_rad"] * self.cdir[j]
        self.locked[j] = True
        self.locks[j] += 1

    def unlock(self, y, j):
        s = self.springs[self.cl_spring[j]]
        t = super().spring_torque(y, s)
        self.locked[j] = False
        self.cdir[j] = math.copysign(1.0, t) if t != 0.0 else 0.0

    def step_inputs(self, y, caps, gear):
        """The held inputs of a new step, as the plant applies them at its start."""
        cl2 = self.springs[self.cl_spring[1]]
        if not self.locked[1]:
            cl2["ratio"] = self.gear_ratios[int(gear) - 1]
        for j in range(2):
            self.cap[j] = caps[j]
            s = self.springs[self.cl_spring[j]]
            if self.locked[j]:
                t = super().spring_torque(y, s)
                if caps[j] == 0.0 or abs(t) > caps[j] * s["ratio"]:
                    self.unlock(y, j)
            else:
                sl = self.slip(y, j)
                if sl != 0.0:
                    self.cdir[j] = math.copysign(1.0, sl)
                elif caps[j] > 0.0:
                    self.lock(y, j)


def main():
    case_json, inputs_csv, out_csv = sys.argv[1:4]
    with open(case_json) as f:
        case = json.load(f)
    m = ClutchModel(case["topology"], case["locked"], case["dir"])
    d = np.genfromtxt(inputs_csv, delimiter=",", names=True)
    t = d["t_s"]
    tq = np.stack([d["torque_ice_nm"], d["torque_fem_nm"], d["torque_rem_nm"]], axis=1)
    brake = d["brake_torque_nm"]
    grade = np.arctan(d["grade_pct"] / 100.0)
    caps = np.stack([d["cap_cl1_nm"], d["cap_cl2_nm"]], axis=1)
    gear = d["gear"]
    n = m.n
    y = np.array(case["x0"], dtype=float)
    K = len(t)
    out = np.zeros((K, 6))

    def sample(i, yy, u):
        out[i] = [m.accel(yy, u), yy[n + m.body] * m.r,
                  0.0 if m.locked[0] else m.slip(yy, 0),
                  0.0 if m.locked[1] else m.slip(yy, 1) * m.springs[m.cl_spring[1]]["ratio"],
                  float(m.locked[0]), float(m.locked[1])]

    # The body's friction state at the start (stick model: moving, against the motion), as the
    # plant has it for its first sample.
    m.settle(y, (np.zeros(3), 0.0, 0.0), False)
    sample(0, y, (np.zeros(3), 0.0, 0.0))
    events = 0
    for k in range(K - 1):
        u = (tq[k], brake[k], grade[k])
        m.step_inputs(y, caps[k], gear[k])
        # The body's friction (the stick model: its direction held over the step; these cases
        # roll throughout, so it never sticks).
        m.settle(y, u, False)
        tc, t_end = t[k], t[k + 1]
        while True:
            sol = solve_ivp(m.rhs, (tc, t_end), y, method="Radau", rtol=1e-10, atol=1e-12,
                            args=(u,), events=m.events())
            if not sol.success:
                raise SystemExit(f"solve_ivp failed at t = {tc}: {sol.message}")
            y = sol.y[:, -1].copy()
            t_stop = sol.t[-1]
            if sol.status == 1 and t_stop < t_end:
                events += 1
                evs = m.events()
                for e, te in zip(evs, sol.t_events):
                    if len(te) and hasattr(e, "clutch"):
                        j = e.clutch
                        if m.locked[j]:
                            m.unlock(y, j)
                        else:
                            m.lock(y, j)
                t_next = min(t_stop + NUDGE_S, t_end)
                y = y + (t_next - t_stop) * m.rhs(t_stop, y, u)
                m.settle(y, u, False)
                tc = t_next
                if tc >= t_end:
                    break
                continue
            break
        sample(k + 1, y, u)
    with open(out_csv, "w") as f:
        f.write("t_s,accel_mps2,speed_mps,slip_cl1_rad_s,slip_cl2_rad_s,locked_cl1,locked_cl2\n")
        for i in range(K):
            f.write(",".join([repr(float(t[i]))] + [repr(float(v)) for v in out[i]]) + "\n")
    print(f"clutch reference: {K} samples, {events} events, locks {m.locks}", file=sys.stderr)


if __name__ == "__main__":
    main()
