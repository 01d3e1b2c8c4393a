#!/usr/bin/env python3
"""Checks a `bench-server run` report against its own counters, independently of the bench's
code: the verdict must list exactly the failures the counters call for, and its exit code must be
the one the process returned. Used by CI on the README's main command, whose realtime run may fail
its timing budgets on a slow VM (exit 3) but never lose data (exit 4).

usage: check_report.py REPORT.json EXIT_CODE [--require valid|pass]
  (default: consistency only; `valid`: also no data lost, timing budgets may fail; `pass`: all)
"""
import json
import sys


def main():
    report, code = sys.argv[1], int(sys.argv[2])
    require = sys.argv[4] if len(sys.argv) > 4 and sys.argv[3] == "--require" else None
    r = json.load(open(report))
    v, t = r["verdict"], r["timing"]
    kinds = [f["kind"] for f in v["failures"]]
    whats = " | ".join(f["what"] for f in v["failures"])
    problems = []

    def want(cond, msg):
        if not cond:
            problems.append(msg)

    enforced = {b["name"]: b for b in r["budgets"] if b["enforced"]}
    for name in ("late_commands_pct", "safe_state_steps", "can_frames_dropped"):
        want(name in enforced, f"{name} is not enforced")
    # The budgets count what injected faults do not explain.
    want(t["late_commands_outside_faults"] <= t["late_commands"], "more late commands outside faults than in all")
    want(t["safe_state_steps_outside_faults"] <= t["safe_state_steps"], "more safe-state steps outside faults than in all")
    late_pct = 100.0 * t["late_commands_outside_faults"] / max(t["steps"], 1)
    lim = enforced.get("late_commands_pct", {}).get("limit", 1.0)
    want((round(late_pct, 3) > lim) == ("late_commands_pct" in whats),
         f"late commands {late_pct:.3f} % vs limit {lim}: verdict says {whats!r}")
    lim = enforced.get("safe_state_steps", {}).get("limit", 0)
    want((t["safe_state_steps_outside_faults"] > lim) == ("safe_state_steps" in whats),
         f"safe-state steps {t['safe_state_steps_outside_faults']} outside faults: verdict says {whats!r}")
    lim = enforced.get("can_frames_dropped", {}).get("limit", 0)
    want((t["can_frames_dropped"] > lim) == ("can_frames_dropped" in whats),
         f"CAN frames dropped {t['can_frames_dropped']}: verdict says {whats!r}")
    lost = t["samples_lost"]
    want(lost["total"] == lost["commands"] + lost["states"] + lost["trace_rows"] + lost["driver_inputs"],
         f"samples_lost total is not the sum of its streams: {lost}")
    want((lost["total"] > 0) == ("samples_lost" in kinds), f"samples lost {lost}: {kinds}")
    want((not r["trace_complete"]) == ("trace_incomplete" in kinds),
         f"trace_complete {r['trace_complete']}: {kinds}")
    want(bool(r["failures"]) == ("process_failed" in kinds), f"failures {r['failures']}: {kinds}")
    for b in r["budgets"]:
        if b["enforced"] and not b["pass"]:
            want(b["name"] in whats, f"failing budget {b['name']} not in the verdict")
    invalid = any(k != "budget" for k in kinds)
    want(v["invalid"] == invalid, f"invalid {v['invalid']} with {kinds}")
    want(v["pass"] == (not kinds), f"pass {v['pass']} with {kinds}")
    expected = 0 if not kinds else (4 if invalid else 3)
    want(v["exit_code"] == expected == code, f"exit {code}, verdict {v['exit_code']}, expected {expected}")
    if r["trace_complete"]:
        want(t["rows"] == t["plant_rows"], f"a complete trace of {t['rows']} rows of {t['plant_rows']}")
    if require in ("valid", "pass"):
        want(not invalid, f"the run is invalid: {whats}")
    if require == "pass":
        want(v["pass"], f"the run failed: {whats}")
    if problems:
        print(f"{report}: verdict does not hold:\n  " + "\n  ".join(problems), file=sys.stderr)
        sys.exit(1)
    label = "PASS" if v["pass"] else f"FAIL ({'invalid' if invalid else 'timing'}: {whats})"
    print(f"{report}: verdict {label} matches its counters "
          f"({t['steps']} steps, {t['late_commands']} late, {t['safe_state_steps']} safe-state, "
          f"{lost['total']} lost, {t['rows']} rows)")


if __name__ == "__main__":
    main()
