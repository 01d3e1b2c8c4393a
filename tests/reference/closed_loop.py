#!/usr/bin/env python3
"""Independent closed-loop simulation: the bench's PI controller on the driveline with real
electric-machine actuators, in scipy, none of it from the Rust code.

The driveline is `reference.py`'s (the paper's nonlinear equations rebuilt from `model --json`,
Radau at rtol 1e-10 with event location at every backlash switch). Each electric machine's torque
is a *continuous* actuator state z inside the same ODE,

    dz/dt = clamp((r - z) / tau, -R, R)

(first-order current loop of time constant tau, inverter rate limit R: issue 14's model), with
events where the rate limit starts and stops holding; the plant samples it per step instead (the
exact lag sampled at the step and the mean torque over the step held), so the two agree only as
far as that sampling does. An engine (issue 14's ICE model) is its request delayed by whole steps, then a manifold lag z on
the air path, `dz/dt = (asked - z) / tau_m`, and a spark path that cuts at once what the air path
gives too much, down to `z - limit`: torque `max(asked, z - limit)` while `asked < z` (continuous
in z, so no events: the step control takes its corners; an event at `asked = z` would fire at every
step of an engine at rest, where both are 0). Every 1 ms step the controller (`controller/src/pi.rs`'s law, rewritten
here) reads the acceleration and the machine speeds at the sample, asks r for the step, and the
ODE runs to the next sample. The controller's feedforward and PI:

    u = m r a_d + kp e + I,   e = a_d - a,   I += ki e dt while the limits deliver u (clamping)

split by the mode's shares within the speed-dependent limits (the residual to the machines with
headroom, as the bench's allocation). a_d, the pedal map's static output, is read from the
bench's trace (`accel_desired_mps2`): a table of pedal and speed, not part of the loop's dynamics.

With OFFSET TAU DELAY the controller sees the acceleration through issue 14's sensor chain
(noise aside): an offset, a first-order anti-alias filter of time constant TAU s (the RC's
response to the sampled signal held, y_k = x_k + (y_{k-1} - x_k) e^{-dt/TAU}, settled at the
first sample) and a delay of DELAY samples (the first sample until then).

usage: closed_loop.py MODEL.json TRACE.csv KP KI OUT.csv [OFFSET TAU DELAY]
OUT.csv: t_s, accel_mps2, accel_meas_mps2, speed_mps, then per connected machine
torque_req_M_nm, torque_M_nm (the actuator's torque at the sample).
"""

import json
import math
import os
import sys

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reference import NUDGE_S, Model  # noqa: E402

MACHINES = ("ice", "fem", "rem")


def bounds(limit, w):
    """Admissible torque (lo, hi) at speed w, rad/s (the plant's `Limit::bounds`)."""
    w = abs(w)
    if "Electric" in limit:
        e = limit["Electric"]
        t = min(e["peak_torque_nm"], e["peak_power_w"] / w) if w > 0.0 else e["peak_torque_nm"]
        fade = 0.98 * e["max_speed_rad_s"]
        if w >= e["max_speed_rad_s"]:
            t = 0.0
        elif w > fade:
            t *= (e["max_speed_rad_s"] - w) / (e["max_speed_rad_s"] - fade)
        return -t, t
    g = limit["Engine"]
    return -g["max_drag_torque_nm"], float(np.interp(w, g["map_speed_rad_s"], g["map_max_torque_nm"]))


def main():
    model_json, trace_csv, kp, ki, out_csv = sys.argv[1:6]
    kp, ki = float(kp), float(ki)
    offset, tau_s, delay = (float(sys.argv[6]), float(sys.argv[7]), int(sys.argv[8])) \
        if len(sys.argv) > 8 else (0.0, 0.0, 0)
    with open(model_json) as f:
        topo = json.load(f)["topology"]
    m = Model(topo)
    n = m.n
    conn = [i for i, node in enumerate(m.src) if node is not None]
    # Per connected source: ("machine", tau, R) or ("engine", delay in steps, tau, spark limit).
    act = []
    dt0 = 0.001
    for i in conn:
        spec = topo["actuators"][MACHINES[i]]
        if "Machine" in spec and spec["Machine"]["time_constant_s"] > 0.0:
            e = spec["Machine"]
            act.append(("machine", e["time_constant_s"], e["rate_limit_nm_per_s"] or math.inf))
        elif "Engine" in spec and spec["Engine"]["manifold_time_constant_s"] > 0.0:
            e = spec["Engine"]
            act.append(("engine", int(round(e["delay_s"] / dt0)), e["manifold_time_constant_s"],
                        e["spark_reduction_limit_nm"]))
        else:
            raise SystemExit(f"{MACHINES[i]}: this reference models real actuators only (a lag)")
    ratio = [topo["wheel_ratio"][MACHINES[i]] for i in conn]
    split = [topo["split"][MACHINES[i]] for i in conn]
    limits = [topo["limits"][MACHINES[i]] for i in conn]
    mr = m.mass * m.r

    d = np.genfromtxt(trace_csv, delimiter=",", names=True)
    t = d["t_s"]
    a_d = d["accel_desired_mps2"]
    brake = d["brake_torque_nm"]
    grade = np.arctan(d["grade_pct"] / 100.0)
    if d["speed_mps"][0] != 0.0:
        raise SystemExit("this reference starts from rest")
    dt = t[1] - t[0]
    K = len(t)
    na = len(conn)
    x = np.zeros(2 * n + na)  # driveline positions, speeds, then the actuators' torques

    # `r`, per actuator, is what drives it over the step: a machine's request, an engine's
    # request of `delay` steps ago (0 before). An engine's torque is its air path's state z, or,
    # asked for less, the spark path's: max(asked, z - limit).
    def torque(j, zj, rj):
        if act[j][0] == "engine" and rj < zj:
            return max(rj, zj - act[j][3])
        return zj

    def full_torques(z, r):
        tq = np.zeros(3)
        for j, i in enumerate(conn):
            tq[i] = torque(j, z[j], r[j])
        return tq

    def rate(z, r):
        out = np.zeros(len(act))
        for j, a in enumerate(act):
            if a[0] == "machine":
                out[j] = min(a[2], max(-a[2], (r[j] - z[j]) / a[1]))
            else:
                out[j] = (r[j] - z[j]) / a[2]
        return out

    def rhs(_t, xx, r, u):
        dy = m.rhs(_t, xx[: 2 * n], (full_torques(xx[2 * n :], r), u[1], u[2]))
        return np.concatenate([dy, rate(xx[2 * n :], r)])

    def events(r, u):
        # The actuators' first: the driveline's stick event must stay the last (reference.py).
        evs = []
        for j, a in enumerate(act):
            if a[0] == "machine" and math.isfinite(a[2]):
                for sign in (1.0, -1.0):
                    def g(_t, xx, r_, u_, j=j, tau=a[1], R=a[2], sign=sign):
                        return (r_[j] - xx[2 * n + j]) - sign * R * tau
                    g.terminal = True
                    evs.append(g)
        for ev in m.events():
            def g(_t, xx, r_, u_, ev=ev):
                return ev(_t, xx[: 2 * n], (full_torques(xx[2 * n :], r_), u_[1], u_[2]))
            g.terminal = True
            evs.append(g)
        return evs

    def settle(xx, r, u, stick_event):
        # The stick state (reference.py's rule), on the driveline's part of the state in place.
        m.settle(xx[: 2 * n], (full_torques(xx[2 * n :], r), u[1], u[2]), stick_event)

    acc = np.zeros(K)
    meas = np.zeros(K)
    filt = np.zeros(K)
    decay = math.exp(-dt / tau_s) if tau_s > 0.0 else 0.0
    spd = np.zeros(K)
    req = np.zeros((K, na))
    tor = np.zeros((K, na))
    integral = 0.0
    u_prev = (np.zeros(3), 0.0, 0.0)
    events_seen = 0
    for k in range(K):
        y = x[: 2 * n]
        acc[k] = m.accel(y, u_prev)
        x_k = acc[k] + offset
        filt[k] = x_k if k == 0 else x_k + (filt[k - 1] - x_k) * decay
        a = filt[max(k - delay, 0)]
        meas[k] = a
        spd[k] = y[n + m.body] * m.r
        tor[k] = x[2 * n :]
        # The PI (controller/src/pi.rs): feedforward, P, clamped integral, split within limits.
        e = a_d[k] - a
        u_p = kp * e
        cand = integral + ki * e * dt
        u_ff = mr * a_d[k]
        total = u_ff + u_p + cand
        lo, hi, tw = [], [], []
        for j, i in enumerate(conn):
            l, h = bounds(limits[j], y[n + m.src[i]])
            lo.append(l * ratio[j])
            hi.append(h * ratio[j])
            tw.append(min(hi[j], max(lo[j], split[j] * total)))
        residual = total - sum(tw)
        if residual != 0.0:
            head = [(hi[j] if residual > 0.0 else lo[j]) - tw[j] for j in range(na)]
            if sum(head) != 0.0:
                f = min(1.0, max(0.0, residual / sum(head)))
                tw = [min(hi[j], max(lo[j], tw[j] + f * head[j])) for j in range(na)]
        if abs(sum(tw) - total) < 1e-9:
            integral = cand
        req[k] = [tw[j] / ratio[j] for j in range(na)]
        if k == K - 1:
            break
        # What drives each actuator over the step: a machine's request, an engine's of `delay`
        # steps ago (its induction-to-torque delay; nothing before).
        r = np.array([req[k, j] if a[0] == "machine" else (req[k - a[1], j] if k >= a[1] else 0.0)
                      for j, a in enumerate(act)])
        u = (None, brake[k], grade[k])
        tc, t_end = t[k], t[k + 1]
        settle(x, r, u, False)
        while True:
            sol = solve_ivp(rhs, (tc, t_end), x, method="Radau", rtol=1e-10, atol=1e-12,
                            args=(r, u), events=events(r, u))
            if not sol.success:
                raise SystemExit(f"solve_ivp failed at t = {tc}: {sol.message}")
            x = sol.y[:, -1].copy()
            tc = sol.t[-1]
            if sol.status == 1 and tc < t_end:
                events_seen += 1
                settle(x, r, u, m.stick and len(sol.t_events[-1]) > 0)
                # Past the switch with one explicit Euler step (reference.py's nudge).
                t_next = min(tc + NUDGE_S, t_end)
                x = x + (t_next - tc) * rhs(tc, x, r, u)
                settle(x, r, u, False)
                tc = t_next
                if tc < t_end:
                    continue
            break
        u_prev = (full_torques(x[2 * n :], r), brake[k], grade[k])
    with open(out_csv, "w") as f:
        names = [MACHINES[i] for i in conn]
        f.write("t_s,accel_mps2,accel_meas_mps2,speed_mps," + ",".join(
            f"torque_req_{s}_nm,torque_{s}_nm" for s in names) + "\n")
        for k in range(K):
            cols = [float(t[k]), float(acc[k]), float(meas[k]), float(spd[k])]
            for j in range(na):
                cols += [float(req[k, j]), float(tor[k, j])]
            f.write(",".join(repr(c) for c in cols) + "\n")
    print(f"closed loop: {K} samples, {events_seen} events", file=sys.stderr)


if __name__ == "__main__":
    main()
