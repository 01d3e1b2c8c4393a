"""A controller FMU replayed by fmpy against the bench's trace of the loop it closed.

    python fmu_controller.py CONTROLLER.fmu TRACE.csv

fmpy instantiates the FMU on its own, feeds it at every step k the trace's row k (the plant
outputs the controller saw: accel_mps2, speed_mps, pedal_pct, the machine speeds; those the FMU
declares; where the trace records a measurement beside the truth, `accel_meas_mps2` etc., the
measurement, which is what the controller got), calls doStep(t_k, 1 ms) and reads wheel_torque_req_nm (or the machine torque
requests): the bench's trace must hold the same command at row k. Prints one JSON line.
"""

import json
import os
import sys

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

INS = ["accel_mps2", "speed_mps", "pedal_pct", "brake_torque_nm",
       "speed_ice_rad_s", "speed_fem_rad_s", "speed_rem_rad_s"]


def measured(name):
    """The trace column of what the controller got for input `name` with a sensor chain."""
    if name == "speed_mps":
        return "speed_meas_mps"
    for tail in ("_mps2", "_rad_s"):
        if name.endswith(tail) and name != "pedal_pct":
            return name[: -len(tail)] + "_meas" + tail
    return name


def main():
    fmu, trace = sys.argv[1], sys.argv[2]
    tr = np.genfromtxt(trace, delimiter=",", names=True)
    md = read_model_description(fmu)
    v3 = md.fmiVersion.startswith("3")
    var = {v.name: v for v in md.modelVariables}
    ins = [n for n in INS if n in var and var[n].causality == "input"]
    outs = [n for n in ("torque_req_ice_nm", "torque_req_fem_nm", "torque_req_rem_nm")
            if n in var and var[n].causality == "output"] or ["wheel_torque_req_nm"]
    s = (FMU3Slave if v3 else FMU2Slave)(
        guid=md.guid, unzipDirectory=extract(fmu),
        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="controller")
    s.instantiate()
    if v3:
        s.enterInitializationMode(startTime=0.0, stopTime=float(tr["t_s"][-1]))
    else:
        s.setupExperiment(startTime=0.0, stopTime=float(tr["t_s"][-1]))
        s.enterInitializationMode()
    s.exitInitializationMode()
    put = s.setFloat64 if v3 else s.setReal
    get = s.getFloat64 if v3 else s.getReal
    in_vr = [var[n].valueReference for n in ins]
    cols = [measured(n) if measured(n) in tr.dtype.names else n for n in ins]
    out_vr = [var[n].valueReference for n in outs]
    differing, max_abs, first = 0, 0.0, None
    n = len(tr)
    for k in range(n):
        put(in_vr, [float(tr[c][k]) for c in cols])
        s.doStep(currentCommunicationPoint=k * 0.001, communicationStepSize=0.001)
        y = get(out_vr)
        for name, a in zip(outs, y):
            b = float(tr[name][k])
            if a != b:
                differing += 1
                first = first or {"k": k, "column": name, "fmpy": a, "trace": b}
            max_abs = max(max_abs, abs(a - b))
    s.terminate()
    print(json.dumps({"rows": n, "inputs": ins, "columns": cols, "outputs": outs, "differing_values": differing,
                      "max_abs_difference": max_abs, "first_difference": first}), flush=True)
    # Not freeInstance, and no interpreter teardown: a pythonfmu FMU, whose embedded Python lives
    # inside this Python process, now and then aborts there ("free(): corrupted unsorted chunks",
    # NTNU-IHB/PythonFMU#228; here in 5 of 20 runs of the test), after every value above was
    # compared. The process ends now; the OS frees what the instance held.
    os._exit(0)


if __name__ == "__main__":
    main()
