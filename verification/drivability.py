"""Dynamic feasibility of a CommonRoad solution, judged by the CommonRoad drivability checker.

    python verification/drivability.py SCENARIO.xml SOLUTION.xml [--json OUT.json]

An independent tool (CONVENTIONS 68): this script imports nothing of sbomp. It reads the
scenario and the solution with commonroad-io's readers and runs, for every planning-problem
solution, ``commonroad_dc.feasibility.feasibility_checker.trajectory_feasibility`` with the
solution's own vehicle model and type (``VehicleDynamics.from_model``) at the scenario's time
step: each pair of consecutive states must be joined by an admissible input of that model
(steering rate, acceleration within the vehicle's limits) to within the checker's default
tolerances (position 0.02 m, orientation 0.03 rad). It also checks that the solution starts
at the planning problem's initial time step and position (within 1e-6 m).

Prints one JSON object ``{"ok": bool, "problems": [{id, vehicle_model, vehicle_type, states,
feasible, starts_at_initial_state, message}]}`` and exits 0 when every problem is feasible,
1 when one is not, 2 when the checker is missing or the files cannot be read.

Install (an optional extra of sbomp, ``pip install 'sbomp[drivability]'``):
``commonroad-drivability-checker`` 2025.4 imports ``commonroad.geometry.shape``, which
commonroad-io 2026.1 no longer has; it runs with commonroad-io < 2026 (2024.3 tested), so it
lives in its own environment when the planner's uses commonroad-io 2026 (docs/commonroad.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any


def check(scenario_xml: str, solution_xml: str) -> dict[str, Any]:
    """The drivability checker's verdict on every planning-problem solution of the file."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.solution import CommonRoadSolutionReader
    from commonroad_dc.feasibility.feasibility_checker import trajectory_feasibility
    from commonroad_dc.feasibility.vehicle_dynamics import VehicleDynamics

    scenario, pps = CommonRoadFileReader(scenario_xml).open()
    solution = CommonRoadSolutionReader.open(solution_xml)
    problems = []
    for sol in solution.planning_problem_solutions:
        pp = pps.planning_problem_dict[sol.planning_problem_id]
        states = sol.trajectory.state_list
        init = pp.initial_state
        first = states[0]
        gap = math.dist(tuple(first.position), tuple(init.position))
        starts = int(first.time_step) == int(init.time_step) and gap <= 1e-6
        dynamics = VehicleDynamics.from_model(sol.vehicle_model, sol.vehicle_type)
        message = ""
        try:
            feasible, _inputs = trajectory_feasibility(sol.trajectory, dynamics, scenario.dt)
        except Exception as e:  # the checker raises for a state it cannot reconstruct
            feasible, message = False, f"{type(e).__name__}: {e}"
        if not starts:
            message = (message + "; " if message else "") + (
                f"first state at step {first.time_step}, {gap:.3g} m from the initial state"
            )
        problems.append(
            {
                "id": int(sol.planning_problem_id),
                "vehicle_model": sol.vehicle_model.name,
                "vehicle_type": sol.vehicle_type.name,
                "states": len(states),
                "feasible": bool(feasible),
                "starts_at_initial_state": bool(starts),
                "message": message,
            }
        )
    ok = bool(problems) and all(p["feasible"] and p["starts_at_initial_state"] for p in problems)
    return {"ok": ok, "problems": problems}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", help="the CommonRoad scenario file (XML)")
    ap.add_argument("solution", help="the CommonRoad solution file (XML)")
    ap.add_argument("--json", help="also write the verdict to this file (default: none)")
    args = ap.parse_args(argv)
    try:
        import commonroad_dc.feasibility.feasibility_checker  # noqa: F401
    except Exception as e:
        print(f"error: commonroad-drivability-checker: not usable here ({e})", file=sys.stderr)
        return 2
    try:
        verdict = check(args.scenario, args.solution)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: input: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    text = json.dumps(verdict, indent=1)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0 if verdict["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
