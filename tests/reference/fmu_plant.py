"""The exported plant FMU against the bench's own trace, with fmpy (an independent FMI importer).

    python fmu_plant.py PLANT.fmu TRACE.csv

TRACE.csv is a `bench-server simulate --controller off` trace. fmpy validates the FMU's model
description, then drives it step by step with the trace's torque requests, brake and grade (set
at t_k, doStep(t_k, 1 ms)) and compares its outputs at every t_k with the trace's row k: bit for
bit is expected. It also runs fmpy's own simulate_fmu with the same inputs as an input table (its
master interpolates them) and reports the largest difference of that run. Prints one JSON line.
"""

import json
import sys

import numpy as np
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

OUTS = ["accel_mps2", "speed_mps", "speed_ice_rad_s", "speed_fem_rad_s", "speed_rem_rad_s"]
INS = ["torque_req_ice_nm", "torque_req_fem_nm", "torque_req_rem_nm", "brake_torque_nm", "grade_pct"]


def main():
    fmu, trace = sys.argv[1], sys.argv[2]
    problems = validate_fmu(fmu)
    tr = np.genfromtxt(trace, delimiter=",", names=True)
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(fmu)
    cls = FMU3Slave if md.fmiVersion.startswith("3") else FMU2Slave
    kw = dict(
        guid=md.guid,
        unzipDirectory=d,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="plant",
    )
    s = cls(**kw)
    s.instantiate()
    if md.fmiVersion.startswith("3"):
        s.enterInitializationMode(startTime=0.0)
    else:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
    s.exitInitializationMode()
    get = s.getFloat64 if md.fmiVersion.startswith("3") else s.getReal
    put = s.setFloat64 if md.fmiVersion.startswith("3") else s.setReal
    in_vrs = [vr[n] for n in INS]
    out_vrs = [vr[n] for n in OUTS]
    n = len(tr)
    diff_bits = 0
    max_abs = 0.0
    first = None
    for k in range(n):
        y = get(out_vrs)
        want = [float(tr[c][k]) for c in OUTS]
        for a, b, c in zip(y, want, OUTS):
            if a != b:
                diff_bits += 1
                if first is None:
                    first = {"k": k, "column": c, "fmu": a, "trace": b}
            max_abs = max(max_abs, abs(a - b))
        if k + 1 < n:
            put(in_vrs, [float(tr[c][k]) for c in INS])
            s.doStep(currentCommunicationPoint=k * 0.001, communicationStepSize=0.001)
    s.terminate()
    s.freeInstance()
    # fmpy's own master with the inputs as a table (step-wise: the bench holds inputs over a step).
    t = tr["t_s"]
    sig = np.zeros(n, dtype=[("time", np.float64)] + [(c, np.float64) for c in INS])
    sig["time"] = t
    for c in INS:
        sig[c] = tr[c]
    res = simulate_fmu(
        fmu,
        start_time=0.0,
        stop_time=float(t[-1]),
        step_size=0.001,
        output_interval=0.001,
        input=sig,
        output=OUTS,
    )
    m = min(len(res), n)
    sim_max = max(float(np.max(np.abs(res[c][:m] - tr[c][:m]))) for c in OUTS)
    scale = max(float(np.max(np.abs(tr[c]))) for c in OUTS)
    print(
        json.dumps(
            {
                "fmi_version": md.fmiVersion,
                "validation_problems": problems,
                "rows": n,
                "differing_values": diff_bits,
                "max_abs_difference": max_abs,
                "first_difference": first,
                "simulate_fmu_rows": len(res),
                "simulate_fmu_max_abs_difference": sim_max,
                "scale": scale,
            }
        )
    )


if __name__ == "__main__":
    main()
