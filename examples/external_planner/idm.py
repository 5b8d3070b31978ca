"""Another planner, as a user would write it: an IDM car-follower producing sbomp.trajectory/1.

The Intelligent Driver Model (Treiber, Hennecke, Helbing 2000) follows the nearest vehicle
ahead in the ego's lane (and stops before a stop line that is not green), at a desired speed
``v0``, integrated with a constant acceleration per ``h`` seconds, so the trajectory is exactly
piecewise-constant-acceleration (the accelerations form of sbomp.trajectory/1). It never
changes lanes. Then audit it against the lattice optimum and the continuous reference::

    python examples/external_planner/idm.py builtin:braking_lead --out plans/braking_lead
    sbomp audit --plans plans --out audit-idm        # plans/braking_lead.{scenario,trajectory}.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from sbomp.prediction import position_at
from sbomp.scenario import Scenario, load_scenario, scenario_to_dict
from sbomp.suite import builtin_scenario


def light_open(light: Any, t: float) -> bool:
    """May the light's stop line be crossed at time t (green, not in a closed interval)?"""
    if any(lo <= t <= hi for lo, hi in light.closed):
        return False
    return not light.cyclic or (t + light.offset) % light.cycle < light.green


def idm_trajectory(
    sc: Scenario, v0: float | None = None, h: float = 0.1, t_gap: float = 1.5
) -> dict[str, Any]:
    """IDM in the ego's lane, one acceleration per ``h`` s, until the goal or the time horizon."""
    veh, pl, ego = sc.vehicle, sc.planning, sc.ego
    v0 = v0 if v0 is not None else min(veh.v_max, 13.0)
    a_max, b = veh.a_max, 2.0
    s0 = pl.gap_min + 1.0  # jam distance, a little above the rule's minimum
    s_goal, t_end = ego.s + pl.horizon_s, ego.t + pl.horizon_t
    t, s, v = ego.t, ego.s, ego.v
    segments = []
    while s < s_goal - 1e-9 and t < t_end - 1e-9:
        gap, v_lead = math.inf, v0
        for o in sc.others:
            so, lanes = position_at(o, t, ego.t)
            so1, _ = position_at(o, t + h, ego.t)
            if ego.lane in lanes and so > s:
                if so - o.length - s < gap:
                    gap, v_lead = so - o.length - s, (so1 - so) / h
        for light in sc.traffic_lights:
            if light.s >= s and not light_open(light, t + max(light.s - s, 0.0) / max(v, 0.1)):
                if light.s - s + 0.5 < gap:  # a standing obstacle 0.5 m behind the line
                    gap, v_lead = light.s - s + 0.5, 0.0
        s_star = s0 + v * t_gap + v * (v - v_lead) / (2 * math.sqrt(a_max * b))
        acc = a_max * (1 - (v / v0) ** 4 - (max(s_star, 0.0) / max(gap, 0.1)) ** 2)
        acc = min(max(acc, veh.a_min), veh.a_max)
        if v + acc * h < 0:  # stop within the step, do not roll back
            acc = -v / h
        segments.append({"duration": h, "a": acc})
        s, v, t = s + v * h + 0.5 * acc * h * h, v + acc * h, t + h
    return {
        "schema": "sbomp.trajectory/1",
        "planner": "idm",
        "description": f"IDM car-follower, v0 = {v0:g} m/s, T = {t_gap:g} s, h = {h:g} s",
        "start": {"t": ego.t, "s": ego.s, "v": ego.v, "lane": ego.lane},
        "segments": segments,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", help="a scenario file or builtin:NAME")
    ap.add_argument("--out", required=True, help="OUT.scenario.json + OUT.trajectory.json")
    ap.add_argument("--v0", type=float, default=None, help="desired speed [m/s]")
    args = ap.parse_args(argv)
    if args.scenario.startswith("builtin:"):
        sc = builtin_scenario(args.scenario.split(":", 1)[1])
    else:
        sc = load_scenario(args.scenario)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Path(f"{out}.scenario.json").write_text(json.dumps(scenario_to_dict(sc), indent=1))
    Path(f"{out}.trajectory.json").write_text(json.dumps(idm_trajectory(sc, args.v0), indent=1))
    print(f"wrote {out}.scenario.json and {out}.trajectory.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
